"""The model-family table: every trained embedding's navigation value beside its
link-prediction quality and training time, and whether the one predicts the other.

    .venv/bin/python benchmarks/model_zoo.py [--models transe,rotate,complex,distmult] [--repeats 3]

Runs the project in a scratch copy (this checkout's code and params.yaml; its data/,
artifacts/ and lock are copied in, so only what the models make stale reruns; the
checkout's own embedding store is left alone):

1. ``pipeline run all -P kge.backend=pykeen -P kge.models=[...]``: train_kge trains the
   PyKEEN models, export stores them, nav_eval scores them with the others;
2. ``--repeats`` times ``pipeline run train_deepwalk train_analogy train_spatial
   train_kge --force --no-upstream`` with the same params: the training time of each
   model is the median of the engine's ``done in`` seconds of its stage (a PyKEEN model:
   its training loop's seconds, as train_kge logs them), on this machine with the
   params' thread counts; and each retrain's vectors are compared with the first
   run's bytes (determinism);
3. prints the table (markdown) and one JSON line: per model ``prior_gain`` on the
   benchmark's headline set (hard episodes, objectnav) with its scene-clustered
   interval, the floor it is measured from, test MRR / Hits@10 (filtered, realistic
   ties), and Spearman's rank correlation between MRR and prior_gain over the models
   that have an MRR, with its exact permutation p-value (all orderings enumerated).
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
#: Copied into the scratch project besides the tracked code (what makes upstream fresh).
STATE = ("data", "artifacts", "reports", ".pipeline", "pipeline.lock")
_SKIP = shutil.ignore_patterns(".git", ".venv", ".bench-venvs", "__pycache__", "*.pyc", ".pytest_cache",
                               "*.egg-info", ".mypy_cache", ".ruff_cache")
PROTOCOL, STRATUM = "objectnav", "hard"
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


def table(project: Path, models: Sequence[str], seconds: dict[str, list[float]],
          same: dict[str, bool]) -> dict[str, Any]:
    summary = json.loads((project / "artifacts/nav_eval/summary.json").read_text())
    bench = summary["benchmark"]
    roles = bench["roles"]
    agents = bench["protocols"][PROTOCOL]["sets"][STRATUM]["agents"]
    floor = roles.get("floor") or roles.get("random")
    rows = []
    for name, where in trained_models({"kge": {"models": list(models)}}).items():
        folder = project / where.folder
        lp = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").is_file() else {}
        test = lp.get("test") or {}
        a = agents.get(name, {})
        rows.append({"model": name, "stage": where.stage, "prior_gain": a.get("prior_gain"),
                     "prior_gain_ci": a.get("prior_gain_ci"), "test_mrr": test.get("mrr"),
                     "test_hits@10": test.get("hits@10"), "dim": read_vectors(folder / "vectors.parquet").dim,
                     "train_seconds_median": statistics.median(seconds[name]) if seconds.get(name) else None,
                     "train_seconds": seconds.get(name, []), "same_bytes_on_retrain": same.get(name)})
    ranked = [r for r in rows if r["test_mrr"] is not None and r["prior_gain"] is not None]
    rho, p = spearman([r["test_mrr"] for r in ranked], [r["prior_gain"] for r in ranked]) if len(ranked) > 2 else (
        float("nan"), float("nan"))
    return {"benchmark": "model_zoo", "protocol": PROTOCOL, "stratum": STRATUM, "floor": floor,
            "ceiling": roles.get("scene_oracle_prior"), "rows": rows,
            "spearman_mrr_vs_prior_gain": {"rho": rho, "p_exact": p, "models": [r["model"] for r in ranked]},
            "cpus": os.cpu_count()}


def fmt(x: Any, nd: int = 3) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def markdown(result: dict[str, Any]) -> str:
    lines = [f"prior_gain: {result['protocol']}, {result['stratum']} episodes, floor `{result['floor']}` = 0, "
             f"`{result['ceiling']}` = 1 (95% scene-clustered interval)", "",
             "| model | trained by | prior_gain [95% CI] | test MRR | test Hits@10 | dim | training s (median) |",
             "|---|---|---|---|---|---|---|"]
    for r in sorted(result["rows"], key=lambda r: -(r["prior_gain"] or -9)):
        ci = r["prior_gain_ci"] or [None, None]
        lines.append(f"| {r['model']} | {r['stage']} | {fmt(r['prior_gain'])} [{fmt(ci[0])}, {fmt(ci[1])}] | "
                     f"{fmt(r['test_mrr'])} | {fmt(r['test_hits@10'])} | {r['dim'] or '–'} | "
                     f"{fmt(r['train_seconds_median'], 1)} |")
    s = result["spearman_mrr_vs_prior_gain"]
    lines += ["", f"Spearman rho(test MRR, prior_gain) over {', '.join(s['models'])}: {fmt(s['rho'], 2)} "
                  f"(exact permutation p = {fmt(s['p_exact'], 2)}, n = {len(s['models'])})"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=",".join(DEFAULT_MODELS), help="PyKEEN model names, comma-separated")
    ap.add_argument("--repeats", type=int, default=3, help="forced retrains timed (median)")
    ap.add_argument("--keep", type=Path, default=None, help="make the scratch project here and keep it")
    args = ap.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    overrides = ["-P", "kge.backend=pykeen", "-P", f"kge.models=[{', '.join(models)}]"]
    with tempfile.TemporaryDirectory(prefix="model-zoo-") as tmp:
        project = scratch_project(args.keep or Path(tmp) / "project")
        pipeline(project, "run", "all", *overrides)
        first = vector_hashes(project, models)
        seconds: dict[str, list[float]] = {}
        same = {m: True for m in first}
        for _ in range(max(args.repeats, 0)):
            log = pipeline(project, "run", *TRAIN_STAGES, "--force", "--no-upstream", *overrides)
            for m, s in stage_seconds(log).items():
                seconds.setdefault(m, []).append(s)
            again = vector_hashes(project, models)
            same = {m: same[m] and again[m] == first[m] for m in first}
        result = table(project, models, seconds, same)
    print(markdown(result))
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
