"""The transfer table: embeddings trained on one dataset, navigating in the other.

    .venv/bin/python benchmarks/transfer.py [--houses 600] [--ithor-scenes all] [--work DIR] [--json FILE]

The recipe, in two throwaway projects (copies of this checkout, so the repository's own
artifacts are untouched), driven with the real ``pipeline`` command:

1. ``ithor/``: the default project (the 120 iTHOR scenes, or ``--ithor-scenes``), and
   ``procthor/``: ``data.source=procthor`` on ``../shared/data/procthor_1k/``, read in
   place (no licence: never copied), ``--houses N`` of its 600 single-room houses
   (the first N - round(N/6) of train.jsonl.gz and the first round(N/6) of
   val.jsonl.gz, so 600 = all 500 train and 100 val houses). Each trains on its own
   train scenes: ``pipeline run export`` (acquire, extract, build_kg, the three
   trained models, export).
2. Each project's trained tables (deepwalk, analogy, spatial; their ``current``
   versions) go into the other project with
   ``pipeline embeddings import --format store-parquet .../embeddings.parquet --name MODEL-SOURCE``
   (``deepwalk-ithor`` in procthor/, ``deepwalk-procthor`` in ithor/): the stored
   table itself, vectors, kinds and alias rule unchanged.
3. ``pipeline run nav_eval`` in each: nav_eval scores every model of its store, the
   in-domain ones and the transferred ones, and its own contextual prior (``context``,
   trained by train_context on its train scenes), with every control, on the same episodes
   (``nav.protocols``: ``--protocols``, objectnav by default, the benchmark's).
   iTHOR evaluates its 40 unseen (val + test) scenes (``nav.split=unseen``, as the
   project does); ProcTHOR evaluates every house (``nav.split=all``).
   The other project's contextual model (``artifacts/models/context/model.json``) is
   played on the same hard/objectnav episodes by ``benchmarks/context.py``'s replay
   (``context-<source>``; the replay of the project's own model must give nav_eval's
   ``context`` rows exactly) and joins the benchmark as one more prior.
4. The table: the benchmark's cells, ``hard`` stratum under ``objectnav``, recomputed
   with :func:`nav_eval.benchmark.summary.benchmark_summary` (the same code, seeds and
   settings nav_eval used) on three episode sets: iTHOR's unseen scenes, ProcTHOR's
   unseen (val) houses -- neither side trained on them: the fair comparison -- and
   every ProcTHOR house (the in-domain ProcTHOR models trained on the train houses
   among them). Where a set is the whole of nav_eval's, the recomputed numbers are
   checked equal to its summary.json. Per row SPL and prior_gain with scene-clustered
   95% intervals; per model the paired difference transferred - in-domain on the
   identical episodes (interval, sign-flip p, power line); and the coverage: the
   query types each model lacks (its episodes then tie every candidate: the names it
   lacks rank last, as everywhere in nav_eval).

Prints markdown tables and writes the JSON (``--json``, default WORK/transfer.json).
Needs ``../shared/data`` (``$SPATIAL_SHARED_DATA``): the procthor_1k houses and the
data wheels. The 600-house run takes several minutes (visibility dominates).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kg.files import write_json  # noqa: E402
from stages.trained import NATIVE  # noqa: E402

SHARED_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))
PROCTHOR_TRAIN, PROCTHOR_VAL = 500, 100
#: the trained tables carried from one store to the other (stages/trained.py owns the list)
TRAINED = NATIVE
#: the contextual prior (stage train_context): the other project's model is replayed on this one's episodes
CONTEXT = "context"
#: every prior with an in-domain and a transferred row
PRIORS = (*TRAINED, CONTEXT)
DATASETS = {"ithor": "iTHOR", "procthor": "ProcTHOR"}
LANGUAGE = ("glove50",)
#: glove50's vectors are GloVe's, for the names of the project's own trained tables (export's rule)
LANGUAGE_LABEL = "GloVe (names: the eval dataset's trained ones)"
COUNTS_LABEL = "the eval dataset's train scenes (counts)"
PROTOCOL, EPISODE_SET = "objectnav", "hard"
EPISODE_ID = ["scene", "query", "start", "draw", "episode_set"]


def pipeline_command() -> Path:
    here = Path(sys.executable).with_name("pipeline")
    return here if here.exists() else ROOT / ".venv" / "bin" / "pipeline"


def log(msg: str) -> None:
    print(f"[transfer] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- projects

def copy_checkout(dest: Path) -> Path:
    """This checkout's files (tracked and untracked-but-not-ignored: what a clone of the
    working tree holds) copied into ``dest``; a new project starts without a lock (it
    has never run), an existing one keeps its own."""
    fresh = not (dest / "params.yaml").is_file()
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    if fresh:
        (dest / "pipeline.lock").unlink(missing_ok=True)
    return dest


def set_params(project: Path, values: dict[str, Any]) -> None:
    """Set dotted keys (``data.scenes``) in the project's params.yaml."""
    path = project / "params.yaml"
    params = yaml.safe_load(path.read_text(encoding="utf-8"))
    for key, value in values.items():
        section, name = key.split(".", 1)
        params[section][name] = value
    path.write_text(yaml.safe_dump(params, sort_keys=False), encoding="utf-8")


def procthor_houses(n: int) -> tuple[list[str], list[str]]:
    """(train, val) house names of an ``n``-house selection: the first houses of each file."""
    if not 2 <= n <= PROCTHOR_TRAIN + PROCTHOR_VAL:
        raise SystemExit(f"--houses must be between 2 and {PROCTHOR_TRAIN + PROCTHOR_VAL}, got {n}")
    n_val = min(PROCTHOR_VAL, max(1, round(n / 6)))
    n_train = min(PROCTHOR_TRAIN, n - n_val)
    return [f"train-{i:04d}" for i in range(n_train)], [f"val-{i:04d}" for i in range(n_val)]


@dataclass
class Project:
    key: str  # ithor | procthor
    path: Path
    env: dict[str, str]

    @property
    def label(self) -> str:
        return DATASETS[self.key]

    @property
    def store(self) -> Path:
        return self.path / "artifacts" / "embeddings"

    def pipeline(self, *args: str) -> str:
        """Run ``pipeline --project P ARGS``; its output, or exit with it on failure."""
        cmd = [str(pipeline_command()), "--project", str(self.path), *args]
        proc = subprocess.run(cmd, env=self.env, text=True, capture_output=True)
        out = proc.stdout + proc.stderr
        if proc.returncode != 0:
            raise SystemExit(f"{shlex.join(cmd)} exited {proc.returncode}:\n{out[-4000:]}")
        return out


def make_projects(work: Path, houses: int, ithor_scenes: list[str] | None, protocols: list[str]) -> list[Project]:
    wheels = SHARED_DATA / "wheels"
    houses_dir = SHARED_DATA / "procthor_1k"
    if not houses_dir.is_dir():
        raise SystemExit(f"{houses_dir} not found (set SPATIAL_SHARED_DATA to the folder holding procthor_1k/)")
    common: dict[str, Any] = {"nav.protocols": protocols}
    if wheels.is_dir():
        common["data.wheelhouse"] = str(wheels)
    train, val = procthor_houses(houses)
    out = []
    for key, values in (
        ("ithor", {"data.scenes": ithor_scenes}),
        ("procthor", {"data.source": "procthor", "data.path": str(houses_dir.resolve()),
                      "data.scenes": None if houses == PROCTHOR_TRAIN + PROCTHOR_VAL else train + val,
                      "nav.split": "all"}),
    ):
        path = work / key
        # (again) over an existing project of --work: the code is this checkout's, and what
        # the pipeline already made there stays fresh where inputs and params are unchanged
        copy_checkout(path)
        set_params(path, {**common, **values})
        env = dict(os.environ, XDG_CACHE_HOME=str(work / "cache"))
        out.append(Project(key, path, env))
    return out


def stage_seconds(output: str) -> dict[str, float]:
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s+ran\s+([\d.]+)$", output, re.M)}


def transferred_name(model: str, source: Project) -> str:
    return f"{model}-{source.key}"


def run_recipe(projects: Sequence[Project]) -> dict[str, dict[str, float]]:
    """Steps 1-3 of the module docstring; the seconds of each stage run, per project."""
    from models.store import table_path

    timings: dict[str, dict[str, float]] = {}
    for p in projects:
        t0 = time.perf_counter()
        log(f"{p.label}: training (pipeline run export) in {p.path}")
        timings[p.key] = stage_seconds(p.pipeline("run", "export"))
        timings[p.key]["train_wall"] = time.perf_counter() - t0
    for src in projects:
        for dst in projects:
            if dst is src:
                continue
            for model in TRAINED:
                path = table_path(model, "current", root=src.store)
                name = transferred_name(model, src)
                log(f"{src.label} -> {dst.label}: import {model} as {name}")
                dst.pipeline("embeddings", "import", "--format", "store-parquet", str(path), "--name", name)
    for p in projects:
        t0 = time.perf_counter()
        log(f"{p.label}: evaluating (pipeline run nav_eval)")
        for stage, s in stage_seconds(p.pipeline("run", "nav_eval")).items():
            timings[p.key][stage] = timings[p.key].get(stage, 0.0) + s
        timings[p.key]["eval_wall"] = time.perf_counter() - t0
    return timings


# --------------------------------------------------------------------------- the table

@dataclass(frozen=True)
class EvalSet:
    name: str
    project: Project
    label: str
    scenes: frozenset[str] | None  # None: every scene nav_eval evaluated
    #: the other dataset's project (its contextual model is replayed here)
    other: Project | None = None


def eval_sets(projects: Sequence[Project]) -> list[EvalSet]:
    import pandas as pd

    by = {p.key: p for p in projects}
    ithor, procthor = by["ithor"], by["procthor"]
    scenes = pd.read_parquet(procthor.path / "data" / "scenes" / "scenes.parquet", columns=["scene", "split"])
    unseen = frozenset(str(s) for s, sp in zip(scenes["scene"], scenes["split"]) if sp != "train")
    n_all, n_ithor = len(scenes), _n_scenes(ithor)
    return [
        EvalSet("ithor-unseen", ithor, f"iTHOR, {n_ithor} unseen scenes", None, procthor),
        EvalSet("procthor-unseen", procthor, f"ProcTHOR, {len(unseen)} unseen houses", unseen, ithor),
        EvalSet("procthor-all", procthor, f"ProcTHOR, all {n_all} houses", None, ithor),
    ]


def _n_scenes(project: Project) -> int:
    summary = json.loads((project.path / "artifacts" / "nav_eval" / "summary.json").read_text(encoding="utf-8"))
    return int(summary["scenes"])


def _summary(project: Project) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((project.path / "artifacts" / "nav_eval" / "summary.json")
                                      .read_text(encoding="utf-8"))
    return data


def roles_of(bench: dict[str, Any]) -> Any:
    from nav_eval.benchmark.summary import Roles

    return Roles.from_dict(bench["roles"])


def episode_digest(ids: Any) -> str:
    rows = sorted(map(tuple, ids.astype(str).to_numpy().tolist()))
    return hashlib.sha256(json.dumps(rows).encode("utf-8")).hexdigest()


def _num(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def _ci(pair: Sequence[Any] | None) -> list[float | None]:
    return [_num(v) for v in (pair or [None, None])]


def set_summary(es: EvalSet) -> dict[str, Any]:
    """The benchmark's hard/objectnav cells of one episode set, every agent; the episode
    ids each agent played (a digest, the same for all or it fails), and, where the set
    is nav_eval's own, whether the numbers equal its summary.json."""
    import pandas as pd

    from nav_eval.benchmark.summary import BenchmarkConfig, benchmark_summary

    summary = _summary(es.project)
    bench = summary["benchmark"]
    if PROTOCOL not in bench.get("protocols", {}):
        raise SystemExit(f"{es.project.path}: nav_eval ran no {PROTOCOL!r} episodes in the independent mode")
    cfg = BenchmarkConfig(int(summary["config"]["bootstrap_samples"]), float(bench["confidence"]),
                          int(bench["permutation_samples"]), float(bench["power"]), int(summary["config"]["seed"]))
    df = pd.read_parquet(es.project.path / "artifacts" / "nav_eval" / "episodes.parquet")
    df = df[df["protocol"] == PROTOCOL]
    if es.scenes is not None:
        df = df[df["scene"].isin(es.scenes)]
    roles = roles_of(bench)
    unit = {PROTOCOL: bench["protocols"][PROTOCOL]["unit"]}
    # only the hard rows: the other episode sets come out empty (or a subset of
    # these), and the hard set's cells are computed from exactly these rows
    hard = df[df["stratum"] == EPISODE_SET]
    moved = transferred_context(es, hard)
    if moved is not None:
        hard = pd.concat([hard, moved], ignore_index=True)
        roles = replace(roles, embeddings=(*roles.embeddings, str(moved["embedding"].iloc[0])))
    mine = benchmark_summary(hard, roles, unit, cfg, bench["strata_definition"])["protocols"][PROTOCOL]
    cells = mine["sets"][EPISODE_SET]
    digests = {a: episode_digest(g[EPISODE_ID]) for a, g in hard.groupby("embedding", sort=True)}
    if len(set(digests.values())) > 1:
        raise SystemExit(f"{es.name}: the agents did not play identical {EPISODE_SET} episodes")
    matches = None
    if es.scenes is None:
        theirs = bench["protocols"][PROTOCOL]["sets"][EPISODE_SET]["agents"]
        keys = ("SPL", "SPL_ci", "prior_gain", "prior_gain_ci", "SR")
        matches = all(_num_tree(cells["agents"][a][k]) == _num_tree(theirs[a][k]) for a in theirs for k in keys)
    return {"cells": cells, "digest": next(iter(digests.values()), None), "matches_nav_eval_summary": matches,
            "episodes_frame": df}


_REPLAYS: dict[tuple[str, str], Any] = {}


def transferred_context(es: EvalSet, hard: Any) -> Any:
    """The other project's contextual model on this set's hard/objectnav episodes: nav_eval's
    ``context`` rows with the replayed outcomes, as agent ``context-<source>`` (None when
    nav_eval played no contextual prior here). The replay of the project's own model is
    checked equal to nav_eval's rows first."""
    import numpy as np
    import pandas as pd

    from benchmarks.context import OUTCOME, SPEC, Setup
    from models.context.model import read_model

    own = hard[hard["embedding"] == CONTEXT]
    other = es.other
    if own.empty or other is None or not (other.path / "artifacts" / "models" / CONTEXT).is_dir():
        return None
    key = (str(es.project.path), str(other.path))
    if key not in _REPLAYS:
        params = yaml.safe_load((es.project.path / "params.yaml").read_text(encoding="utf-8"))
        setup = Setup(es.project.path, params)
        mine = setup.play_model(read_model(es.project.path / "artifacts" / "models" / CONTEXT))
        recorded = setup.rows_of(CONTEXT)
        if not (len(mine) == len(recorded) and np.array_equal(mine[[*SPEC, "spl"]].to_numpy(),
                                                              recorded[[*SPEC, "spl"]].to_numpy())):
            raise SystemExit(f"{es.project.path}: the replay of its contextual model differs from nav_eval's rows")
        _REPLAYS[key] = setup.play_model(read_model(other.path / "artifacts" / "models" / CONTEXT))
    played = _REPLAYS[key]
    rows = own.drop(columns=OUTCOME).merge(played[[*SPEC, *OUTCOME]], on=SPEC, how="left", validate="many_to_one")
    if rows["success"].isna().any():
        raise SystemExit(f"{es.name}: the replay missed episodes of nav_eval's {CONTEXT!r} rows")
    rows["embedding"] = transferred_name(CONTEXT, other)
    return pd.DataFrame(rows[own.columns])


def _num_tree(v: Any) -> Any:
    return [_num(x) for x in v] if isinstance(v, list) else _num(v)


def agent_rows(es: EvalSet, cells: dict[str, Any], digest: str | None,
               projects: Sequence[Project]) -> list[dict[str, Any]]:
    """One row per (model, trained-on) and per language model and control of one set."""
    other = next(p for p in projects if p is not es.project)
    agents = cells.get("agents", {})
    bench_roles = _summary(es.project)["benchmark"]["roles"]
    wanted: list[tuple[str, str, str, str]] = []  # agent, model, trained_on, role
    for model in PRIORS:
        wanted.append((model, model, es.project.label, "in-domain"))
        wanted.append((transferred_name(model, other), model, other.label, "transferred"))
    for model in LANGUAGE:
        wanted.append((model, model, LANGUAGE_LABEL, "language"))
    if bench_roles["cooccurrence_prior"]:
        wanted.append((bench_roles["cooccurrence_prior"], "control: cooccurrence-prior", COUNTS_LABEL, "control"))
    wanted.append((bench_roles["random"], "control: random", "—", "control"))
    wanted.append((bench_roles["scene_oracle_prior"], "control: scene-oracle-prior", "— (privileged)", "control"))
    rows = []
    for agent, model, trained_on, role in wanted:
        a = agents.get(agent)
        if a is None:
            continue
        rows.append({"set": es.name, "eval": es.label, "model": model, "trained_on": trained_on, "agent": agent,
                     "role": role, "SPL": _num(a["SPL"]), "SPL_ci": _ci(a["SPL_ci"]), "SR": _num(a["SR"]),
                     "prior_gain": _num(a["prior_gain"]), "prior_gain_ci": _ci(a["prior_gain_ci"]),
                     "episodes": int(cells["episodes"]), "scenes": int(cells["scenes"]),
                     "episode_ids_sha256": digest})
    return rows


def pair_rows(es: EvalSet, cells: dict[str, Any], projects: Sequence[Project]) -> list[dict[str, Any]]:
    """Transferred - in-domain, per trained model, from the benchmark's paired comparisons."""
    other = next(p for p in projects if p is not es.project)
    out = []
    for model in PRIORS:
        tr = transferred_name(model, other)
        for c in cells.get("comparisons", []):
            if {c["a"], c["b"]} != {model, tr}:
                continue
            sign = 1.0 if c["a"] == tr else -1.0
            lo, hi = _ci(c["SPL_diff_ci"])
            ci = [None, None] if lo is None or hi is None else sorted([sign * lo, sign * hi])
            out.append({"set": es.name, "eval": es.label, "model": model, "in_domain": model, "transferred": tr,
                        "transferred_trained_on": other.label, "SPL_diff": sign * float(c["SPL_diff"]),
                        "SPL_diff_ci": ci, "sign_flip_p": _num(c["sign_flip_p"]),
                        "min_detectable_diff": _num(c["min_detectable_diff"]), "episodes": int(c["episodes"]),
                        "scenes": int(c["scenes"])})
    return out


def coverage_rows(es: EvalSet, df: Any, projects: Sequence[Project]) -> list[dict[str, Any]]:
    """Per embedding: the query types played in the set (base episodes) that it lacks,
    the hard episodes they make, the candidate types it lacks (nav_eval's
    coverage.parquet: over every scene it evaluated), and how many of the paper's
    query types it lacks at all."""
    import pandas as pd

    from kg.vocabulary import query_types
    from models.store import load_embeddings

    other = next(p for p in projects if p is not es.project)
    coverage = pd.read_parquet(es.project.path / "artifacts" / "nav_eval" / "coverage.parquet")
    agents = [(m, m, es.project.label) for m in TRAINED]
    agents += [(transferred_name(m, other), m, other.label) for m in TRAINED]
    agents += [(m, m, LANGUAGE_LABEL) for m in LANGUAGE]
    random_rows = df[df["embedding"] == _summary(es.project)["benchmark"]["roles"]["random"]]
    played = sorted(set(random_rows.loc[random_rows["episode_set"] == "base", "query"]))
    hard = random_rows[random_rows["stratum"] == EPISODE_SET]
    paper = sorted(set(query_types()))
    rows = []
    for agent, model, trained_on in agents:
        try:
            table = load_embeddings(agent, "current", root=es.project.store)
        except LookupError:  # not in this store (glove50 without its package)
            continue
        missing = [q for q in played if not table.has(q)]
        cand = coverage[(coverage["embedding"] == agent) & (coverage["role"] == "candidate")]
        rows.append({"set": es.name, "eval": es.label, "agent": agent, "model": model, "trained_on": trained_on,
                     "query_types_played": len(played), "query_types_missing": len(missing), "missing": missing,
                     "hard_episodes": int(len(hard)),
                     "hard_episodes_missing_query": int(hard["query"].isin(missing).sum()),
                     "candidate_types_seen": int(len(cand)), "candidate_types_missing": int((~cand["present"]).sum()),
                     "paper_query_types": len(paper),
                     "paper_query_types_missing": sum(not table.has(q) for q in paper)})
    return rows


def build_table(projects: Sequence[Project]) -> dict[str, Any]:
    sets, rows, pairs, cov = {}, [], [], []
    for es in eval_sets(projects):
        s = set_summary(es)
        cells = s["cells"]
        sets[es.name] = {"eval": es.label, "dataset": es.project.label, "episodes": int(cells["episodes"]),
                         "scenes": int(cells["scenes"]), "headroom": _num(cells.get("headroom")),
                         "headroom_ci": _ci(cells.get("headroom_ci")), "episode_ids_sha256": s["digest"],
                         "matches_nav_eval_summary": s["matches_nav_eval_summary"]}
        rows += agent_rows(es, cells, s["digest"], projects)
        pairs += pair_rows(es, cells, projects)
        cov += coverage_rows(es, s["episodes_frame"], projects)
    return {"protocol": PROTOCOL, "episode_set": EPISODE_SET, "sets": sets, "rows": rows, "pairs": pairs,
            "coverage": cov}


# --------------------------------------------------------------------------- printing

def _fmt(v: float | None, ci: Sequence[float | None] | None = None, digits: int = 3) -> str:
    if v is None:
        return "—"
    text = f"{v:.{digits}f}"
    if ci and ci[0] is not None and ci[1] is not None:
        text += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return text


def _p(v: float | None) -> str:
    return "—" if v is None else "< 0.001" if v < 0.001 else f"{v:.3f}"


def markdown(result: dict[str, Any]) -> str:
    sets = result["sets"]
    names = list(sets)
    head = "| model | trained on | " + " | ".join(f"{sets[n]['eval']}: SPL | prior_gain" for n in names) + " |"
    lines = [head, "| --- | --- |" + " --- | --- |" * len(names)]
    order: list[tuple[str, str]] = []
    for r in result["rows"]:
        if (r["model"], r["trained_on"]) not in order:
            order.append((r["model"], r["trained_on"]))
    for model, trained in order:
        cells = []
        for n in names:
            hit = [r for r in result["rows"] if (r["set"], r["model"], r["trained_on"]) == (n, model, trained)]
            cells += [_fmt(hit[0]["SPL"], hit[0]["SPL_ci"]), _fmt(hit[0]["prior_gain"], hit[0]["prior_gain_ci"])] \
                if hit else ["—", "—"]
        lines.append(f"| {model} | {trained} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| eval | episodes (hard, objectnav) | scenes | identical episode ids | equals nav_eval's summary |")
    lines.append("| --- | --- | --- | --- | --- |")
    for n in names:
        s = sets[n]
        same = "yes" if s["episode_ids_sha256"] else "—"
        eq = {True: "yes", False: "NO", None: "(a subset: recomputed)"}[s["matches_nav_eval_summary"]]
        lines.append(f"| {s['eval']} | {s['episodes']:,} | {s['scenes']} | {same} "
                     f"(sha256 {str(s['episode_ids_sha256'])[:12]}) | {eq} |")
    lines.append("")
    lines.append("| eval | model | transferred − in-domain ΔSPL [95% CI] | sign-flip p | power line |")
    lines.append("| --- | --- | --- | --- | --- |")
    for p in result["pairs"]:
        lines.append(f"| {p['eval']} | {p['model']} ({p['transferred_trained_on']}-trained − in-domain) | "
                     f"{_fmt(p['SPL_diff'], p['SPL_diff_ci'])} | {_p(p['sign_flip_p'])} | "
                     f"{_fmt(p['min_detectable_diff'])} |")
    lines.append("")
    lines.append("| eval | models | trained on | query types lacked (of those played) | hard episodes with a lacked "
                 "query | candidate types lacked (of those seen) | paper's query types lacked |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- |")
    # models with the same names (the three trained on one KG) share a line
    groups: dict[tuple[Any, ...], list[str]] = {}
    for c in result["coverage"]:
        key = (c["eval"], c["trained_on"], c["query_types_missing"], c["query_types_played"],
               c["hard_episodes_missing_query"], c["hard_episodes"], c["candidate_types_missing"],
               c["candidate_types_seen"], c["paper_query_types_missing"], c["paper_query_types"])
        groups.setdefault(key, []).append(c["model"])
    for (ev, trained, qm, qp, hm, h, cm, cs, pm, pt), models in groups.items():
        lines.append(f"| {ev} | {', '.join(models)} | {trained} | {qm} of {qp} | {hm:,} of {h:,} | {cm} of {cs} | "
                     f"{pm} of {pt} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--houses", type=int, default=PROCTHOR_TRAIN + PROCTHOR_VAL,
                        help="ProcTHOR houses (default all 600: 500 train, 100 val)")
    parser.add_argument("--ithor-scenes", default="all",
                        help="'all' (the 120 iTHOR scenes) or comma-separated FloorPlan names")
    parser.add_argument("--protocols", default=PROTOCOL, help="nav.protocols of both projects (comma-separated)")
    parser.add_argument("--work", type=Path, default=None,
                        help="folder for the two projects (kept, and reused by a later run; default: a temporary "
                             "folder, removed)")
    parser.add_argument("--json", type=Path, default=None, help="where to write the JSON (default WORK/transfer.json)")
    args = parser.parse_args(argv)
    protocols = [p for p in args.protocols.split(",") if p]
    if PROTOCOL not in protocols:
        raise SystemExit(f"--protocols must include {PROTOCOL!r}: the table is the {EPISODE_SET}/{PROTOCOL} benchmark")
    ithor_scenes = None if args.ithor_scenes == "all" else [s for s in args.ithor_scenes.split(",") if s]
    command = shlex.join(["python", "benchmarks/transfer.py", *(argv if argv is not None else sys.argv[1:])])
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="transfer-")
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        projects = make_projects(work, args.houses, ithor_scenes, protocols)
        timings = run_recipe(projects)
        result = build_table(projects)
        train, val = procthor_houses(args.houses)
        result = {"command": command, "houses": {"total": args.houses, "train": len(train), "val": len(val)},
                  "ithor_scenes": ithor_scenes or "all", "protocols": protocols, **result,
                  "timings_s": {**timings, "total": time.perf_counter() - t0}}
        out = args.json or work / "transfer.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        write_json(result, out, indent=1, sort_keys=True)
        print(f"`{command}` ({args.houses} ProcTHOR houses: {len(train)} train, {len(val)} val; "
              f"{result['timings_s']['total']:.0f} s)\n")
        print(markdown(result))
        log(f"wrote {out}")
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main()
