"""The model-family table: every trained embedding's navigation value beside its
link-prediction quality and training time, and whether the one predicts the other.

    .venv/bin/python benchmarks/model_zoo.py [--models transe,rotate,complex,distmult] [--repeats 3]

Runs the project in a scratch copy (this checkout's code and params.yaml; its data/,
artifacts/ and lock are copied in, so only what the models make stale reruns; the
checkout's own embedding store is left alone):

1. node2vec: for each (p, q) of ``--node2vec-grid``, ``pipeline run export`` with
   ``-P deepwalk.p=P -P deepwalk.q=Q`` (train_deepwalk's walk kernel, everything else
   DeepWalk's) and the exported table imported as ``node2vec-pP-qQ`` (``pipeline
   embeddings import --format store-parquet``); the plain run of step 2 makes
   ``deepwalk`` the p = q = 1 table again;
2. ``pipeline run all -P kge.backend=pykeen -P kge.models=[...]``: train_kge trains the
   PyKEEN models, export stores them, nav_eval scores them with the others (the
   node2vec candidates included: one nav_eval, one Holm family);
3. the node2vec setting with the highest prior_gain on the **val** scenes (objectnav,
   hard) is the table's ``node2vec`` row, reported on the test scenes, with nav_eval's
   paired test against ``deepwalk`` on the test scenes (Holm-adjusted in nav_eval's
   family);
4. ``--repeats`` times ``pipeline run train_deepwalk train_analogy train_spatial
   train_kge --force --no-upstream`` with the same params: the training time of each
   model is the median of the engine's ``done in`` seconds of its stage (a PyKEEN model:
   its training loop's seconds, as train_kge logs them), on this machine with the
   params' thread counts; and each retrain's vectors are compared with the first
   run's bytes (determinism); the chosen node2vec setting is retrained the same way
   (train_deepwalk with its p and q);
5. prints the table (markdown) and one JSON line: per model ``prior_gain`` and
   ``static_gain`` on the benchmark's headline set (the test scenes, hard episodes,
   objectnav) with their scene-clustered intervals, the floor they are measured from
   (nav_eval's), test MRR / Hits@10 (filtered, realistic ties), and Spearman's rank
   correlation between MRR and prior_gain over the models that have an MRR, with its
   exact permutation p-value (all orderings enumerated).
"""
from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.vectors import read_vectors  # noqa: E402
from stages.trained import trained_models  # noqa: E402

DEFAULT_MODELS = ("transe", "rotate", "complex", "distmult")
#: node2vec's (p, q) tried, chosen on val: the two extremes of node2vec's own grid
#: {0.25, 0.5, 1, 2, 4} for each bias (p = q = 1 is the deepwalk row itself).
DEFAULT_NODE2VEC_GRID = ((0.25, 0.25), (0.25, 4.0), (4.0, 0.25), (4.0, 4.0))
NODE2VEC = "node2vec"
#: Copied into the scratch project besides the tracked code (what makes upstream fresh).
STATE = ("data", "artifacts", "reports", ".pipeline", "pipeline.lock")
_SKIP = shutil.ignore_patterns(".git", ".venv", ".bench-venvs", "__pycache__", "*.pyc", ".pytest_cache",
                               "*.egg-info", ".mypy_cache", ".ruff_cache")
PROTOCOL, STRATUM = "objectnav", "hard"
SELECT_SPLIT = "val"
TRAIN_STAGES = ("train_deepwalk", "train_analogy", "train_spatial", "train_kge")


def _ignore(folder: str, names: list[str]) -> set[str]:
    top = set(STATE) & set(names) if Path(folder) == ROOT else set()  # copied below, as they are
    return set(_SKIP(folder, names)) | top


def scratch_project(dest: Path) -> Path:
    shutil.copytree(ROOT, dest, ignore=_ignore, symlinks=True)
    for name in STATE:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, symlinks=True)
        elif src.is_file():
            shutil.copy2(src, dest / name)
    return dest


def pipeline(project: Path, *args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(project), "TQDM_DISABLE": "1"}
    exe = Path(sys.executable).with_name("pipeline")
    proc = subprocess.run([str(exe), "--project", str(project), *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"model_zoo: pipeline {' '.join(args)} failed (exit {proc.returncode})")
    return proc.stdout + proc.stderr


def stage_seconds(log: str) -> dict[str, float]:
    """Training seconds per model from one run's log: each train stage's ``done in``, and
    each PyKEEN model's own line from train_kge."""
    out: dict[str, float] = {}
    for stage, secs in re.findall(r"^(train_\w+): done in ([0-9.]+) s", log, re.M):
        if stage != "train_kge":
            out[stage.removeprefix("train_")] = float(secs)
    for name, secs in re.findall(r"train_kge: (\S+) trained in ([0-9.]+) s", log):
        out[name] = float(secs)
    return out


def vector_hashes(project: Path, models: Sequence[str]) -> dict[str, str]:
    where = trained_models({"kge": {"models": list(models)}})
    return {m: hashlib.sha256((project / w.folder / "vectors.parquet").read_bytes()).hexdigest() for m, w in
            where.items()}


def vectors_digest(folder: Path) -> str:
    """A digest of a model's vectors (entity, kind, vector bytes), comparable between a
    training output and a store table."""
    vec = read_vectors(folder / "vectors.parquet")
    return _digest(vec.entities, vec.vectors)


def _digest(entities: Sequence[str], vectors: Any) -> str:
    import numpy as np

    order = sorted(range(len(entities)), key=lambda i: entities[i])
    h = hashlib.sha256("\n".join(entities[i] for i in order).encode())
    h.update(np.ascontiguousarray(np.asarray(vectors, dtype=np.float32)[order]).tobytes())
    return h.hexdigest()


def node2vec_table_hash(project: Path, name: str) -> str:
    from models.store import load_embeddings

    table = load_embeddings(name, "current", root=project / "artifacts/embeddings")
    return _digest(list(table.entities), table.vectors)


def node2vec_name(p: float, q: float) -> str:
    return f"{NODE2VEC}-p{p:g}-q{q:g}"


def node2vec_params(p: float, q: float) -> list[str]:
    return ["-P", f"deepwalk.p={p!r}", "-P", f"deepwalk.q={q!r}"]


def parse_grid(text: str) -> tuple[tuple[float, float], ...]:
    """``P:Q,P:Q,...`` -> the (p, q) pairs (an empty text: no node2vec row)."""
    out = []
    for item in (t.strip() for t in text.split(",")):
        if item:
            p, _, q = item.partition(":")
            out.append((float(p), float(q)))
    return tuple(out)


def train_node2vec(project: Path, grid: Sequence[tuple[float, float]], overrides: Sequence[str]) -> dict[str, float]:
    """Step 1: export each (p, q) setting's walks' vectors and import them under their
    names; the training seconds of each."""
    from models.store import table_path

    seconds = {}
    for p, q in grid:
        log = pipeline(project, "run", "export", *overrides, *node2vec_params(p, q))
        seconds[node2vec_name(p, q)] = stage_seconds(log).get("deepwalk", float("nan"))
        table = table_path("deepwalk", "current", root=project / "artifacts/embeddings")
        pipeline(project, "embeddings", "import", "--format", "store-parquet", str(table),
                 "--name", node2vec_name(p, q))
    return seconds


def split_set(bench: dict[str, Any], split: str) -> dict[str, Any]:
    return bench["protocols"][PROTOCOL]["splits"][split]["sets"][STRATUM]


def choose_node2vec(bench: dict[str, Any], grid: Sequence[tuple[float, float]]) -> dict[str, Any] | None:
    """The grid's setting with the highest prior_gain on the val scenes, and every
    setting's val prior_gain (the selection is reported, the choice scored on test)."""
    if not grid:
        return None
    val = split_set(bench, SELECT_SPLIT)["agents"]
    tried = [{"p": p, "q": q, "name": node2vec_name(p, q), "val_prior_gain": val[node2vec_name(p, q)]["prior_gain"]}
             for p, q in grid]
    best = max(tried, key=lambda t: t["val_prior_gain"])
    return {**best, "grid": tried, "selected_on": f"{SELECT_SPLIT} scenes, {PROTOCOL}, {STRATUM}, prior_gain",
            "deepwalk_val_prior_gain": val.get("deepwalk", {}).get("prior_gain")}


def comparison(bench: dict[str, Any], a: str, b: str) -> dict[str, Any] | None:
    """nav_eval's paired test of a against b on the headline scenes (signs as a - b)."""
    headline = split_set(bench, bench.get("headline_split", "test"))
    for c in headline["comparisons"]:
        if {c["a"], c["b"]} == {a, b}:
            sign = 1.0 if c["a"] == a else -1.0
            lo, hi = (sign * x for x in c["SPL_diff_ci"])
            return {"a": a, "b": b, "SPL_diff": sign * c["scene_mean_diff"], "SPL_diff_ci": sorted([lo, hi]),
                    "scenes_a_better": c["scenes_a_better"] if sign > 0 else c["scenes_b_better"],
                    "scenes": c["scenes"], "sign_flip_p": c["sign_flip_p"], "sign_flip_p_holm": c["sign_flip_p_holm"],
                    "holm_family_size": headline["holm_family_size"]}
    return None


def spearman(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """Spearman's rho and its exact two-sided permutation p-value (every ordering of y)."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x), rankdata(y)

    def rho(a: Sequence[float], b: Sequence[float]) -> float:
        ma, mb = statistics.fmean(a), statistics.fmean(b)
        num = sum((p - ma) * (q - mb) for p, q in zip(a, b))
        den = (sum((p - ma) ** 2 for p in a) * sum((q - mb) ** 2 for q in b)) ** 0.5
        return num / den if den else float("nan")

    observed = rho(rx, ry)
    perms = [rho(rx, p) for p in itertools.permutations(ry)]
    p_value = sum(abs(r) >= abs(observed) - 1e-12 for r in perms) / len(perms)
    return observed, p_value


def read_bench(project: Path) -> dict[str, Any]:
    bench: dict[str, Any] = json.loads((project / "artifacts/nav_eval/summary.json").read_text())["benchmark"]
    return bench


def navigation(agents: dict[str, Any], name: str) -> dict[str, Any]:
    a = agents.get(name, {})
    return {k: a.get(k) for k in ("prior_gain", "prior_gain_ci", "static_gain", "static_gain_ci")}


def table(project: Path, models: Sequence[str], seconds: dict[str, list[float]],
          same: dict[str, bool], chosen: dict[str, Any] | None = None) -> dict[str, Any]:
    bench = read_bench(project)
    roles = bench["roles"]
    split = bench.get("headline_split", "test")
    agents = split_set(bench, split)["agents"]
    floor = roles.get("floor") or roles.get("random")
    rows = []
    for name, where in trained_models({"kge": {"models": list(models)}}).items():
        folder = project / where.folder
        lp = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").is_file() else {}
        test = lp.get("test") or {}
        rows.append({"model": name, "stage": where.stage, **navigation(agents, name), "test_mrr": test.get("mrr"),
                     "test_hits@10": test.get("hits@10"), "dim": read_vectors(folder / "vectors.parquet").dim,
                     "train_seconds_median": statistics.median(seconds[name]) if seconds.get(name) else None,
                     "train_seconds": seconds.get(name, []), "same_bytes_on_retrain": same.get(name)})
    node2vec = None
    if chosen is not None:
        deepwalk_dim = next(r["dim"] for r in rows if r["model"] == "deepwalk")
        rows.append({"model": f"{NODE2VEC} (p={chosen['p']:g}, q={chosen['q']:g})", "stage": "train_deepwalk",
                     **navigation(agents, chosen["name"]), "test_mrr": None, "test_hits@10": None,
                     "dim": deepwalk_dim,
                     "train_seconds_median": statistics.median(seconds[NODE2VEC]) if seconds.get(NODE2VEC) else None,
                     "train_seconds": seconds.get(NODE2VEC, []), "same_bytes_on_retrain": same.get(NODE2VEC)})
        node2vec = {**chosen, "vs_deepwalk": comparison(bench, chosen["name"], "deepwalk")}
    ranked = [r for r in rows if r["test_mrr"] is not None and r["prior_gain"] is not None]
    rho, p = spearman([r["test_mrr"] for r in ranked], [r["prior_gain"] for r in ranked]) if len(ranked) > 2 else (
        float("nan"), float("nan"))
    return {"benchmark": "model_zoo", "protocol": PROTOCOL, "stratum": STRATUM, "split": split, "floor": floor,
            "ceiling": roles.get("scene_oracle_prior"), "static_ceiling": roles.get("type_oracle_prior"),
            "rows": rows, "node2vec": node2vec,
            "spearman_mrr_vs_prior_gain": {"rho": rho, "p_exact": p, "models": [r["model"] for r in ranked]},
            "cpus": os.cpu_count()}


def fmt(x: Any, nd: int = 3) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def markdown(result: dict[str, Any]) -> str:
    lines = [f"{result['split']} scenes, {result['protocol']}, {result['stratum']} episodes; floor "
             f"`{result['floor']}` = 0; prior_gain: `{result['ceiling']}` = 1, static_gain: "
             f"`{result['static_ceiling']}` = 1 (95% scene-clustered intervals)", "",
             "| model | trained by | prior_gain [95% CI] | static_gain [95% CI] | test MRR | test Hits@10 | dim | "
             "training s (median) |",
             "|---|---|---|---|---|---|---|---|"]

    def cell(x: Any, ci: Any) -> str:
        lo, hi = ci or (None, None)
        return f"{fmt(x)} [{fmt(lo)}, {fmt(hi)}]"

    for r in sorted(result["rows"], key=lambda r: -(r["prior_gain"] if r["prior_gain"] is not None else -9)):
        lines.append(f"| {r['model']} | {r['stage']} | {cell(r['prior_gain'], r['prior_gain_ci'])} | "
                     f"{cell(r['static_gain'], r['static_gain_ci'])} | {fmt(r['test_mrr'])} | "
                     f"{fmt(r['test_hits@10'])} | {r['dim'] or '–'} | {fmt(r['train_seconds_median'], 1)} |")
    n2v = result.get("node2vec")
    if n2v:
        grid = ", ".join(f"(p={t['p']:g}, q={t['q']:g}) {fmt(t['val_prior_gain'])}" for t in n2v["grid"])
        lines += ["", f"node2vec chosen on {n2v['selected_on']}: {grid} "
                      f"(deepwalk, p = q = 1: {fmt(n2v.get('deepwalk_val_prior_gain'))})"]
        c = n2v["vs_deepwalk"]
        if c:
            lines.append(f"node2vec (p={n2v['p']:g}, q={n2v['q']:g}) - deepwalk, SPL on {result['split']}: "
                         f"{c['SPL_diff']:+.3f} [{c['SPL_diff_ci'][0]:+.3f}, {c['SPL_diff_ci'][1]:+.3f}], "
                         f"{c['scenes_a_better']} of {c['scenes']} scenes better, sign-flip p = "
                         f"{fmt(c['sign_flip_p'])}, Holm p = {fmt(c['sign_flip_p_holm'])} "
                         f"(family of {c['holm_family_size']})")
    s = result["spearman_mrr_vs_prior_gain"]
    lines += ["", f"Spearman rho(test MRR, prior_gain) over {', '.join(s['models'])}: {fmt(s['rho'], 2)} "
                  f"(exact permutation p = {fmt(s['p_exact'], 2)}, n = {len(s['models'])})"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=",".join(DEFAULT_MODELS), help="PyKEEN model names, comma-separated")
    ap.add_argument("--repeats", type=int, default=3, help="forced retrains timed (median)")
    ap.add_argument("--node2vec-grid", default=",".join(f"{p:g}:{q:g}" for p, q in DEFAULT_NODE2VEC_GRID),
                    help="node2vec (p, q) settings tried, P:Q comma-separated ('' = no node2vec row)")
    ap.add_argument("--keep", type=Path, default=None, help="make the scratch project here and keep it")
    args = ap.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    grid = parse_grid(args.node2vec_grid)
    overrides = ["-P", "kge.backend=pykeen", "-P", f"kge.models=[{', '.join(models)}]"]
    with tempfile.TemporaryDirectory(prefix="model-zoo-") as tmp:
        project = scratch_project(args.keep or Path(tmp) / "project")
        train_node2vec(project, grid, overrides)
        pipeline(project, "run", "all", *overrides)
        chosen = choose_node2vec(read_bench(project), grid)
        first = vector_hashes(project, models)
        seconds: dict[str, list[float]] = {}
        same = {m: True for m in first}
        for _ in range(max(args.repeats, 0)):
            log = pipeline(project, "run", *TRAIN_STAGES, "--force", "--no-upstream", *overrides)
            for m, s in stage_seconds(log).items():
                seconds.setdefault(m, []).append(s)
            again = vector_hashes(project, models)
            same = {m: same[m] and again[m] == first[m] for m in first}
        if chosen is not None:
            chosen_hash = node2vec_table_hash(project, chosen["name"])
            same[NODE2VEC] = True
            for _ in range(max(args.repeats, 0)):
                log = pipeline(project, "run", "train_deepwalk", "--force", "--no-upstream", *overrides,
                               *node2vec_params(chosen["p"], chosen["q"]))
                seconds.setdefault(NODE2VEC, []).append(stage_seconds(log)["deepwalk"])
                same[NODE2VEC] = same[NODE2VEC] and vectors_digest(project / "artifacts/models/deepwalk") == chosen_hash
            pipeline(project, "run", "train_deepwalk", "--force", "--no-upstream", *overrides)
        result = table(project, models, seconds, same, chosen)
    print(markdown(result))
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
