"""The contextual sub-goal prior: train_context's time, one decision's ranking time,
and navigation on iTHOR's hard/objectnav episodes against the static priors, a
fixed-random floor and a static ceiling, with the ablation by feature group.

    .venv/bin/python benchmarks/context.py [--project .] [--repeats 3] [--floor-seeds 5] [--ablation]
        [--skip-train-time] [--skip-navigation]

Needs a project where `pipeline run all` has run (data/, artifacts/models/*,
artifacts/nav_eval/episodes.parquet). Measured:

* train: the `train_context` stage body run in-process ``--repeats`` times into a
  temporary project whose inputs are links to the project's; median wall and CPU
  seconds (the CPU figure is the one to read on a shared machine);
* rank: the in-process ranking of one decision (features + trees), over decision
  points recorded on the evaluation scenes; median microseconds;
* navigation, on the hard/objectnav episodes of the evaluation scenes (those in
  episodes.parquet): SPL (mean over episodes) of `context` and of every compared
  agent, for the unseen scenes (val + test), test alone and val alone. Agents not in
  episodes.parquet are played here on the same episodes: `context` (the project's
  model), `fixed-random` (a seeded random score per (query type, candidate type),
  constant through the episode, ``--floor-seeds`` seeds pooled: the floor) and
  `type-oracle-prior` (privileged: minus the evaluation scenes' own mean per-scene
  minimum geodesic between the types: the best a static type-to-type table could
  do; the ceiling). static_gain = (SPL - floor) / (ceiling - floor). Paired
  comparisons of `context` with each other prior: the mean over scenes of the
  per-scene mean SPL difference, a two-sided sign-flip test on those per-scene
  differences (scenes are the units), Holm-adjusted over the comparisons of a split;
* ablation (``--ablation``): `context` retrained with the groups of
  models.context.spec.ABLATION, each played on the same episodes.

Prints one JSON object and markdown tables.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

INPUTS = ("data/scenes", "data/visibility", "artifacts/models/spatial", "artifacts/models/deepwalk",
          "artifacts/models/analogy")
COMPARED = ("type-oracle-prior", "spatial", "cooccurrence-prior", "fixed-random", "random")
FLOOR, CEILING = "fixed-random", "type-oracle-prior"
SPEC = ["scene", "query", "start", "draw"]


def time_stage(project: Path, params: dict[str, Any], repeats: int) -> dict[str, Any]:
    from pipeline.stage import StageContext
    from stages.train_context import run

    wall, cpu = [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for rel in INPUTS:
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).symlink_to((project / rel).resolve())
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            run(StageContext(root=root, params=params))
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        metrics = json.loads((root / "artifacts/models/context/metrics.json").read_text())
    return {"wall_s_median": statistics.median(wall), "cpu_s_median": statistics.median(cpu), "wall_s": wall,
            "cpu_s": cpu, "rows": metrics["rows"], "decisions": metrics["decisions"]}


class Setup:
    """The evaluation scenes' environments and layouts, and the hard/objectnav episodes."""

    def __init__(self, project: Path, params: dict[str, Any]) -> None:
        import pyarrow.parquet as pq

        from kg import vocabulary
        from models.context.layout import LAYOUT_COLUMNS, scene_layouts
        from nav_eval.env import NAV_CELL_COLUMNS, NAV_OBJECT_COLUMNS, NAV_SIGHT_COLUMNS, nav_tables
        from nav_eval.evaluate import NavConfig

        self.nav = NavConfig.from_params(params["nav"], params["seed"])
        ep = pd.read_parquet(project / "artifacts/nav_eval/episodes.parquet")
        self.episodes = ep[(ep["protocol"] == "objectnav") & (ep["stratum"] == "hard")].copy()
        self.episodes["spl"] = np.where(self.episodes["success"], self.episodes["l"] /
                                        np.maximum(self.episodes["p"], self.episodes["l"]), 0.0)
        self.specs = self.episodes[SPEC].drop_duplicates().sort_values(SPEC).reset_index(drop=True)
        d = project / "data"
        scenes = pq.read_table(d / "scenes/scenes.parquet")
        objects = pq.read_table(d / "scenes/objects.parquet")
        names = sorted(set(self.specs["scene"]))
        self.queries = vocabulary.query_types()
        self.tables = nav_tables(scenes, objects.select(["scene", *NAV_OBJECT_COLUMNS]),
                                 pq.read_table(d / "scenes/reachable.parquet", columns=["scene", *NAV_CELL_COLUMNS]),
                                 pq.read_table(d / "visibility/visibility.parquet",
                                               columns=["scene", *NAV_SIGHT_COLUMNS]),
                                 self.queries, self.nav.visible_area_threshold, scene_names=names)
        self.split = {n: s for n, _, s in self.tables.scenes}
        self.layouts = scene_layouts(self.tables.scenes, {c: objects.column(c).to_pylist()
                                                          for c in ("scene", *LAYOUT_COLUMNS)}, self.queries)
        self.envs = {n: self.tables.env(n) for n in names}

    def play(self, agent: Any) -> pd.DataFrame:
        from nav_eval.task import make_task

        tc = self.nav.task("objectnav")
        rows = []
        for r in self.specs.itertuples(index=False):
            env = self.envs[r.scene]
            res = agent.run(env, make_task(env, r.query, int(r.start), tc), int(r.draw))
            rows.append((r.scene, r.query, int(r.start), int(r.draw), res.success * res.l / max(res.p, res.l)
                         if res.success else 0.0))
        return pd.DataFrame(rows, columns=[*SPEC, "spl"])

    def rows_of(self, agent: str) -> pd.DataFrame | None:
        got = self.episodes[self.episodes["embedding"] == agent]
        return got[[*SPEC, "spl"]].sort_values(SPEC).reset_index(drop=True) if len(got) else None


def static_agent(name: str, values: np.ndarray, types: tuple[str, ...], queries: tuple[str, ...], policy: Any) -> Any:
    from nav_eval.agents import EmbeddingScorer, SimilarityAgent, SimilarityMatrix

    index = {t: i for i, t in enumerate(types)}

    def sims(query: str, names: list[str]) -> np.ndarray:
        if query not in index:
            raise KeyError(query)
        return np.asarray([values[index[query], index[n]] if n in index else np.nan for n in names])

    matrix = SimilarityMatrix.of(sims, queries, sorted(set(queries) | set(types)))
    return SimilarityAgent(name, EmbeddingScorer(matrix.similarity_to_many), policy)


def type_oracle(setup: Setup) -> pd.DataFrame:
    from models.context.tables import mean_geodesics
    from nav_eval.context_agent import scene_type_geodesics

    types = tuple(sorted(setup.queries))
    table = -mean_geodesics(types, [scene_type_geodesics(e) for e in setup.envs.values()])
    return setup.play(static_agent(CEILING, table, types, setup.queries, setup.nav.policy()))


def fixed_random(setup: Setup, seeds: int) -> list[pd.DataFrame]:
    types = tuple(sorted(setup.queries))
    out = []
    for s in range(seeds):
        values = np.random.default_rng([setup.nav.seed, 24, s]).random((len(types), len(types)))
        out.append(setup.play(static_agent(f"{FLOOR}-{s}", values, types, setup.queries, setup.nav.policy())))
    return out


def context_rows(setup: Setup, model: Any) -> pd.DataFrame:
    from models.context.model import ContextScorer
    from nav_eval.context_agent import ContextAgent

    return setup.play(ContextAgent("context", ContextScorer(model, setup.layouts), setup.nav.policy()))


def sign_flip(diffs: np.ndarray, samples: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    obs = abs(diffs.mean())
    flips = rng.choice([-1.0, 1.0], size=(samples, len(diffs)))
    return float(((np.abs((flips * diffs).mean(axis=1)) >= obs - 1e-12).sum() + 1) / (samples + 1))


def holm(p: list[float]) -> list[float]:
    order = np.argsort(p)
    adj = np.empty(len(p))
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def per_scene(rows: pd.DataFrame) -> pd.Series:
    return rows.groupby("scene")["spl"].mean()


def table(agents: dict[str, pd.DataFrame], floors: list[pd.DataFrame], split: dict[str, str], which: tuple[str, ...],
          samples: int, seed: int) -> dict[str, Any]:
    keep = {n for n, s in split.items() if s in which}
    pick = {a: r[r["scene"].isin(keep)] for a, r in agents.items()}
    floor_rows = [f[f["scene"].isin(keep)] for f in floors]
    spl = {a: float(r["spl"].mean()) for a, r in pick.items()}
    if floor_rows:
        spl[FLOOR] = float(np.mean([f["spl"].mean() for f in floor_rows]))
    floor, ceiling = spl.get(FLOOR), spl.get(CEILING)
    gains = {a: (v - floor) / (ceiling - floor) for a, v in spl.items()} if floor is not None and ceiling else {}
    scene_means = {a: per_scene(r) for a, r in pick.items()}
    if floor_rows:
        scene_means[FLOOR] = pd.concat([per_scene(f) for f in floor_rows], axis=1).mean(axis=1)
    comps = []
    for other in COMPARED:
        if other not in scene_means or "context" not in scene_means:
            continue
        d = (scene_means["context"] - scene_means[other]).dropna().to_numpy()
        comps.append({"vs": other, "scenes": len(d), "mean_scene_diff": float(d.mean()),
                      "sign_flip_p": sign_flip(d, samples, seed)})
    for c, adj in zip(comps, holm([c["sign_flip_p"] for c in comps])):
        c["holm_p"] = adj
    return {"episodes": int(len(pick["context"])), "scenes": len(keep & set(pick["context"]["scene"])),
            "SPL": spl, "static_gain": gains, "comparisons": comps,
            "floor_seed_SPL": [float(f["spl"].mean()) for f in floor_rows]}


def rank_time(setup: Setup, model: Any, decisions: int) -> dict[str, Any]:
    from models.context.model import ContextScorer
    from nav_eval.context_agent import decision_points

    scorer = ContextScorer(model, setup.layouts)
    points = []
    for env in setup.envs.values():
        points += [(env, p) for p in decision_points(env, setup.queries, 1, setup.nav.seed, setup.nav.task("objectnav"),
                                                     setup.nav.policy(), 4)]
        if len(points) >= decisions:
            break
    bound = {n: scorer.bind(n, e.objects.ids) for n, e in setup.envs.items()}
    times = []
    for env, p in points[:decisions]:
        seen = np.zeros(len(env.objects.ids), dtype=bool)
        seen[list(p.seen)] = True
        t0 = time.perf_counter()
        bound[env.scene].scores(p.query, p.candidates, seen)
        times.append(time.perf_counter() - t0)
    return {"decisions": len(times), "median_us": 1e6 * statistics.median(times),
            "p90_us": 1e6 * float(np.quantile(times, 0.9)),
            "median_candidates": statistics.median(len(p.candidates) for _, p in points[:decisions])}


def train_variant(project: Path, params: dict[str, Any], groups: tuple[str, ...]) -> Any:
    from models.context.spec import ContextConfig
    from pipeline.stage import StageContext
    from stages.train_context import NAV_KEYS, read_inputs, train

    config = ContextConfig.from_params({**params["context"], "groups": list(groups)}, params["seed"])
    ctx = StageContext(root=project, params=params)
    inputs = read_inputs(ctx, config)
    return train(config, {k: params["nav"][k] for k in NAV_KEYS}, inputs["scenes"], inputs["objects"],
                 inputs["reachable"], inputs["sight"], inputs["vectors"], sorted(params["kg"]["scene_splits"])).model


def markdown(result: dict[str, Any]) -> str:
    lines = []
    for split, t in result["navigation"].items():
        lines += [f"\n### hard/objectnav, {split}: {t['episodes']} episodes, {t['scenes']} scenes\n",
                  "| agent | SPL | static_gain |", "|---|---|---|"]
        for a, v in sorted(t["SPL"].items(), key=lambda kv: -kv[1]):
            g = t["static_gain"].get(a)
            lines.append(f"| {a} | {v:.3f} | {'' if g is None else f'{g:.2f}'} |")
        lines += ["", "| context vs | scenes | mean per-scene ΔSPL | sign-flip p | Holm p |", "|---|---|---|---|---|"]
        for c in t["comparisons"]:
            lines.append(f"| {c['vs']} | {c['scenes']} | {c['mean_scene_diff']:+.3f} | {c['sign_flip_p']:.4f} | "
                         f"{c['holm_p']:.4f} |")
    if "ablation" in result:
        lines += ["\n### ablation (context retrained per group set; hard/objectnav SPL, static_gain)\n",
                  "| groups | unseen | static_gain | val | test |", "|---|---|---|---|---|"]
        for a in result["ablation"]:
            lines.append(f"| {'+'.join(a['groups'])} | {a['unseen']:.3f} | {a['static_gain_unseen']:.2f} | "
                         f"{a['val']:.3f} | {a['test']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--project", type=Path, default=ROOT)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--floor-seeds", type=int, default=5)
    ap.add_argument("--decisions", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=10000)
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--skip-train-time", action="store_true")
    ap.add_argument("--skip-navigation", action="store_true", help="only the times")
    args = ap.parse_args(argv)
    from models.context.model import read_model

    project = args.project.resolve()
    params = yaml.safe_load((project / "params.yaml").read_text())
    result: dict[str, Any] = {}
    if not args.skip_train_time:
        result["train_context"] = time_stage(project, params, args.repeats)
    setup = Setup(project, params)
    model = read_model(project / "artifacts/models/context")
    result["rank"] = rank_time(setup, model, args.decisions)
    if args.skip_navigation:
        print(json.dumps(result, indent=1, sort_keys=True, default=float))
        return
    agents: dict[str, pd.DataFrame] = {}
    for a in ("spatial", "cooccurrence-prior", "random", "scene-oracle-prior", "context", CEILING):
        got = setup.rows_of(a)
        if got is not None:
            agents[a] = got
    if "context" not in agents:
        agents["context"] = context_rows(setup, model)
    if CEILING not in agents:
        agents[CEILING] = type_oracle(setup)
    floors = [] if setup.rows_of(FLOOR) is not None else fixed_random(setup, args.floor_seeds)
    if not floors:
        agents[FLOOR] = setup.rows_of(FLOOR)  # type: ignore[assignment]
    splits = {"unseen": ("val", "test"), "test": ("test",), "val": ("val",)}
    result["navigation"] = {name: table(agents, floors, setup.split, which, args.samples, params["seed"])
                            for name, which in splits.items()}
    if args.ablation:
        from models.context.spec import ABLATION

        result["ablation"] = []
        nav = result["navigation"]["unseen"]
        for groups in ABLATION:
            rows = context_rows(setup, train_variant(project, params, groups))
            by = {s: float(rows[rows["scene"].map(setup.split).isin(w)]["spl"].mean()) for s, w in splits.items()}
            floor, ceiling = nav["SPL"].get(FLOOR), nav["SPL"][CEILING]
            result["ablation"].append({"groups": list(groups), **by,
                                       "static_gain_unseen": (by["unseen"] - floor) / (ceiling - floor)})
    print(json.dumps(result, indent=1, sort_keys=True, default=float))
    print(markdown(result))


if __name__ == "__main__":
    main()
