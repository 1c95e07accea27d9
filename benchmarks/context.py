"""The contextual sub-goal prior: train_context's time, one decision's ranking time,
the navigation headline from nav_eval's benchmark summary, and the ablation by feature group.

    .venv/bin/python benchmarks/context.py [--project .] [--repeats 3] [--ablation] [--variants]
        [--skip-train-time] [--skip-navigation]

Needs a project where `pipeline run all` has run (data/, artifacts/models/*,
artifacts/nav_eval/). Measured:

* train: the `train_context` stage body run in-process ``--repeats`` times into a
  temporary project whose inputs are links to the project's; median wall and CPU
  seconds (the CPU figure is the one to read on a shared machine);
* rank: the in-process ranking of one decision (features + trees), over decision
  points recorded on the evaluation scenes; median microseconds;
* navigation: read from artifacts/nav_eval/summary.json (nav_eval owns the floor
  `fixed-random`, the static ceiling `type-oracle-prior`, static_gain and the paired
  tests, Holm-adjusted over its family), hard/objectnav, for the evaluated scenes and
  the test and val scene groups: SPL and static_gain of every agent, and every
  comparison that involves `context`;
* ablation (``--ablation``): `context` retrained with the groups of
  models.context.spec.ABLATION, each played on nav_eval's hard/objectnav episodes
  (the full model's replay must give nav_eval's own rows); per scene group the mean
  over scenes of per-scene SPL, static_gain against the summary's floor and ceiling
  (nav_eval.benchmark.stats.prior_gain), and each variant against the full model: per-scene
  mean difference, sign-flip p (scenes are the units), Holm over the variants;
* variants (``--variants``): the model selection, each of :data:`VARIANTS` retrained and
  played the same way (SPL and static_gain per scene group; the choice reads val only).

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
CONTEXT = "context"
PROTOCOL, EPISODE_SET = "objectnav", "hard"
SPEC = ["scene", "query", "start", "draw"]
#: what :meth:`Setup.play` gives of each episode (episodes.parquet's columns)
OUTCOME = ["spl", "success", "p", "steps", "reason", "final_cell"]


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
    """The evaluation scenes' environments and layouts, and nav_eval's hard/objectnav episodes."""

    def __init__(self, project: Path, params: dict[str, Any]) -> None:
        import pyarrow.parquet as pq

        from kg import vocabulary
        from models.context.layout import LAYOUT_COLUMNS, scene_layouts
        from nav_eval.config import NavConfig
        from nav_eval.core.env import NAV_CELL_COLUMNS, NAV_OBJECT_COLUMNS, NAV_SIGHT_COLUMNS, nav_tables

        self.nav = NavConfig.from_params(params["nav"], params["seed"])
        ep = pd.read_parquet(project / "artifacts/nav_eval/episodes.parquet")
        self.episodes = ep[(ep["protocol"] == PROTOCOL) & (ep["stratum"] == EPISODE_SET)].copy()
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
        self.layouts = scene_layouts(self.tables.scenes, {c: objects.column(c).to_pylist()
                                                          for c in ("scene", *LAYOUT_COLUMNS)}, self.queries)
        self.envs = {n: self.tables.env(n) for n in names}

    def play(self, agent: Any) -> pd.DataFrame:
        """The agent's outcome (:data:`OUTCOME`) of every episode of :attr:`specs` (the same
        tasks nav_eval played)."""
        from nav_eval.core.task import make_task

        tc = self.nav.task(PROTOCOL)
        rows = []
        for r in self.specs.itertuples(index=False):
            env = self.envs[r.scene]
            res = agent.run(env, make_task(env, r.query, int(r.start), tc), int(r.draw))
            rows.append((r.scene, r.query, int(r.start), int(r.draw), res.l / max(res.p, res.l)
                         if res.success else 0.0, bool(res.success), float(res.p), int(res.steps), res.reason,
                         int(res.final_cell)))
        return pd.DataFrame(rows, columns=[*SPEC, *OUTCOME])

    def play_model(self, model: Any) -> pd.DataFrame:
        from models.context.model import ContextScorer
        from nav_eval.evaluation.context_agent import ContextAgent

        return self.play(ContextAgent(CONTEXT, ContextScorer(model, self.layouts), self.nav.policy()))

    def rows_of(self, agent: str) -> pd.DataFrame:
        got = self.episodes[self.episodes["embedding"] == agent]
        return got[[*SPEC, "spl"]].sort_values(SPEC).reset_index(drop=True)


def scene_groups(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """nav_eval's hard/objectnav sets: every evaluated scene, then each scene group."""
    proto = summary["benchmark"]["protocols"][PROTOCOL]
    groups = {"evaluated": {**proto["sets"][EPISODE_SET], "scene_names": None}}
    for name, g in sorted(proto.get("splits", {}).items()):
        groups[name] = {**g["sets"][EPISODE_SET], "scene_names": list(g["scenes"])}
    return groups


def headline(summary: dict[str, Any]) -> dict[str, Any]:
    """The navigation figures of `context` as nav_eval's summary has them."""
    roles = summary["benchmark"]["roles"]
    out = {}
    for name, s in scene_groups(summary).items():
        agents = s["agents"]
        out[name] = {"episodes": s["episodes"], "scenes": s["scenes"], "floor": roles["floor"],
                     "ceiling": roles.get("static_ceiling", "type-oracle-prior"),
                     "SPL": {a: v["SPL"] for a, v in agents.items()},
                     "static_gain": {a: v.get("static_gain") for a, v in agents.items()},
                     "comparisons": [{k: c.get(k) for k in ("a", "b", "kind", "scenes", "scene_mean_diff",
                                                            "sign_flip_p", "sign_flip_p_holm")}
                                     for c in s["comparisons"] if CONTEXT in (c["a"], c["b"])],
                     "holm_family_size": s["holm_family_size"]}
    return out


def rank_time(setup: Setup, model: Any, decisions: int) -> dict[str, Any]:
    from models.context.model import ContextScorer
    from nav_eval.evaluation.context_agent import decision_points

    scorer = ContextScorer(model, setup.layouts)
    points = []
    for env in setup.envs.values():
        points += [(env, p) for p in decision_points(env, setup.queries, 1, setup.nav.seed, setup.nav.task(PROTOCOL),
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


#: the variants of the model selection's first step (``--variants``): context params over
#: params.yaml's, with every feature group (the groups are the ablation's step), each
#: retrained and played; the selection reads splits.val only
VARIANTS: dict[str, dict[str, Any]] = {
    "commit_margin 0 (the previous rule but for a tie with the current sub-goal, kept)": {"commit_margin": 0.0},
    "commit_margin 0.25": {"commit_margin": 0.25},
    "commit_margin 0.5": {"commit_margin": 0.5},
    "commit_margin 1 (params.yaml)": {},
    "commit_margin 1000 (keep until reached)": {"commit_margin": 1000.0},
    "+ train-instance feature": {"embeddings": ["spatial", "deepwalk", "train-geodesic", "train-instance"]},
    "+ 2 hard starts per pair": {"hard_starts_per_pair": 2},
    "1 base + 1 hard start per pair": {"starts_per_pair": 1, "hard_starts_per_pair": 1},
    "target: distance": {"target": "distance"},
    "300 trees, rate 0.05, leaves >= 100": {"max_iter": 300, "learning_rate": 0.05, "min_samples_leaf": 100},
}


def variant_rows(setup: Setup, project: Path, params: dict[str, Any], summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Each of :data:`VARIANTS` retrained (a change of ``commit_margin`` alone: the project's
    trees with that margin) and played: the mean over scenes of per-scene SPL and
    static_gain per scene group."""
    from dataclasses import replace

    from models.context.model import read_model
    from models.context.spec import GROUPS
    from nav_eval.benchmark.stats import SceneMeans, prior_gain

    roles = summary["benchmark"]["roles"]
    floor, ceiling = roles["floor"], roles.get("static_ceiling", "type-oracle-prior")
    every = {**params, "context": {**params["context"], "groups": list(GROUPS)}}
    base = read_model(project / "artifacts/models/context")
    if base.spec.groups != tuple(GROUPS):
        base = train_variant(project, every, None)
    out = []
    for name, over in VARIANTS.items():
        if set(over) <= {"commit_margin"}:  # the fit does not read it: the trained trees, another margin
            model = replace(base, config=replace(base.config, **over))
        else:
            model = train_variant(project, {**every, "context": {**every["context"], **over}}, None)
        rows = setup.play_model(model)
        row: dict[str, Any] = {"variant": name, "params": over}
        for group, s in scene_groups(summary).items():
            keep = rows["scene"].isin(s["scene_names"]).to_numpy() if s["scene_names"] is not None else \
                np.ones(len(rows), bool)
            spl = SceneMeans(rows["scene"][keep].tolist()).mean(rows["spl"][keep].to_numpy())
            row[group] = {"SPL": spl, "static_gain": prior_gain(spl, s["agents"][floor]["SPL"],
                                                                 s["agents"][ceiling]["SPL"])}
        out.append(row)
    return out


def train_variant(project: Path, params: dict[str, Any], groups: tuple[str, ...] | None) -> Any:
    from models.context.spec import ContextConfig
    from pipeline.stage import StageContext
    from stages.train_context import NAV_KEYS, read_inputs, train

    over = {} if groups is None else {"groups": list(groups)}
    config = ContextConfig.from_params({**params["context"], **over}, params["seed"])
    ctx = StageContext(root=project, params=params)
    inputs = read_inputs(ctx, config)
    return train(config, {k: params["nav"][k] for k in NAV_KEYS}, inputs["scenes"], inputs["objects"],
                 inputs["reachable"], inputs["sight"], inputs["vectors"], sorted(params["kg"]["scene_splits"])).model


def ablation(summary: dict[str, Any], variants: dict[tuple[str, ...], pd.DataFrame], samples: int,
             seed: int) -> list[dict[str, Any]]:
    """Each variant's SPL (mean over scenes of per-scene means, nav_eval's estimand),
    static_gain against the summary's floor and ceiling, and its paired comparison with
    the full model on the same episodes (Holm over the variants, per scene group)."""
    from nav_eval.benchmark.stats import SceneMeans, holm, prior_gain, sign_flip_p

    roles = summary["benchmark"]["roles"]
    floor, ceiling = roles["floor"], roles.get("static_ceiling", "type-oracle-prior")
    from models.context.spec import GROUPS

    full = variants[tuple(GROUPS)]
    out: list[dict[str, Any]] = [{"groups": list(g)} for g in variants]
    for name, s in scene_groups(summary).items():
        names = s["scene_names"]
        keep = full["scene"].isin(names).to_numpy() if names is not None else np.ones(len(full), bool)
        means = SceneMeans(full["scene"][keep].tolist())
        base = full["spl"][keep].to_numpy()
        spl_floor, spl_ceiling = s["agents"][floor]["SPL"], s["agents"][ceiling]["SPL"]
        pvals: list[float | None] = []
        for row, (groups, rows) in zip(out, variants.items()):
            v = rows["spl"][keep].to_numpy()
            spl = means.mean(v)
            row[name] = {"SPL": spl, "static_gain": prior_gain(spl, spl_floor, spl_ceiling)}
            if groups == tuple(GROUPS):
                pvals.append(None)  # the full model itself: not a comparison
                continue
            diff = means.scene_means(v - base)
            p = sign_flip_p(diff, samples, np.random.default_rng([seed, len(pvals)]))
            pvals.append(p)
            row[name].update({"vs_full_scene_mean_diff": float(diff.mean()), "sign_flip_p": p})
        for row, adj in zip(out, holm(pvals)):
            if adj is not None:
                row[name]["sign_flip_p_holm"] = adj
    return out


def markdown(result: dict[str, Any]) -> str:
    lines = []
    if "train_context" in result:
        t = result["train_context"]
        lines.append(f"train_context: median {t['wall_s_median']:.1f} s wall, {t['cpu_s_median']:.1f} s CPU")
    r = result["rank"]
    lines.append(f"one decision ranked in {r['median_us']:.0f} us (median, {r['decisions']} decisions, "
                 f"p90 {r['p90_us']:.0f} us)")
    for split, t in result.get("navigation", {}).items():
        lines += [f"\n### {PROTOCOL}/{EPISODE_SET}, {split}: {t['episodes']} episodes, {t['scenes']} scenes "
                  f"(nav_eval summary)\n", "| agent | SPL | static_gain |", "|---|---|---|"]
        for a, v in sorted(t["SPL"].items(), key=lambda kv: -kv[1]):
            g = t["static_gain"].get(a)
            lines.append(f"| {a} | {v:.3f} | {'' if g is None else f'{g:.2f}'} |")
        lines += ["", f"| a | b | scenes | mean per-scene ΔSPL | sign-flip p | Holm p (family of "
                      f"{t['holm_family_size']}) |", "|---|---|---|---|---|---|"]
        for c in t["comparisons"]:
            lines.append(f"| {c['a']} | {c['b']} | {c['scenes']} | {c['scene_mean_diff']:+.3f} | "
                         f"{c['sign_flip_p']:.4f} | {c['sign_flip_p_holm']:.4f} |")
    if "ablation" in result:
        splits = [k for k in result["ablation"][0] if k != "groups"]
        lines += ["\n### ablation (context retrained per group set; SPL, static_gain, Holm p vs the full model)\n",
                  "| groups | " + " | ".join(splits) + " |", "|---|" + "---|" * len(splits)]
        for a in result["ablation"]:
            cells = [f"{a[s]['SPL']:.3f}, {a[s]['static_gain']:.2f}"
                     + (f", p={a[s]['sign_flip_p_holm']:.3f}" if "sign_flip_p_holm" in a[s] else "") for s in splits]
            lines.append(f"| {'+'.join(a['groups'])} | " + " | ".join(cells) + " |")
    if "variants" in result:
        splits = [k for k in result["variants"][0] if k not in ("variant", "params")]
        lines += ["\n### model selection (each variant retrained; SPL, static_gain; chosen on val)\n",
                  "| variant | " + " | ".join(splits) + " |", "|---|" + "---|" * len(splits)]
        for v in result["variants"]:
            lines.append(f"| {v['variant']} | " + " | ".join(f"{v[s]['SPL']:.3f}, {v[s]['static_gain']:.2f}"
                                                            for s in splits) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--project", type=Path, default=ROOT)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--decisions", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=10000)
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--variants", action="store_true", help="the model selection: each of VARIANTS retrained")
    ap.add_argument("--skip-train-time", action="store_true")
    ap.add_argument("--skip-navigation", action="store_true", help="only the times")
    args = ap.parse_args(argv)
    from models.context.model import read_model
    from models.context.spec import ABLATION

    project = args.project.resolve()
    params = yaml.safe_load((project / "params.yaml").read_text())
    result: dict[str, Any] = {}
    if not args.skip_train_time:
        result["train_context"] = time_stage(project, params, args.repeats)
    setup = Setup(project, params)
    model = read_model(project / "artifacts/models/context")
    result["rank"] = rank_time(setup, model, args.decisions)
    if not args.skip_navigation:
        summary = json.loads((project / "artifacts/nav_eval/summary.json").read_text())
        result["navigation"] = headline(summary)
        if args.ablation:
            variants = {}
            for groups in ABLATION:
                variants[tuple(groups)] = setup.play_model(model if tuple(groups) == model.spec.groups else
                                                           train_variant(project, params, tuple(groups)))
            # the project's own model (params.yaml's groups) replays nav_eval's rows
            played, recorded = variants[model.spec.groups], setup.rows_of(CONTEXT)
            result["replay_matches_nav_eval"] = bool(len(played) == len(recorded) and np.array_equal(
                played[[*SPEC, "spl"]].to_numpy(), recorded[[*SPEC, "spl"]].to_numpy()))
            result["ablation"] = ablation(summary, variants, args.samples, params["seed"])
        if args.variants:
            result["variants"] = variant_rows(setup, project, params, summary)
    print(json.dumps(result, indent=1, sort_keys=True, default=float))
    print(markdown(result))


if __name__ == "__main__":
    main()
