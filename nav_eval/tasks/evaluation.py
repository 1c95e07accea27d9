"""The multi-object and sequential evaluations: episodes, every agent, the table and the
statistics; the driver that maps them is :func:`nav_eval.evaluation.driver.evaluate_all`.

Episodes (:func:`scene_target_specs`, the same for every agent and both protocols):
per scene and size (``nav.multi.n`` targets, ``nav.sequential.k`` legs),
``episodes_per_scene`` draws, each n distinct query types present in the scene
(in the order drawn: the given order), drawn from a generator seeded with
(seed, scene, task, size) among the query types whose instances *and* objectnav
success cells (``nav.success_distance``) share a metric component, and a start
cell drawn uniformly in a component holding all of them (so both protocols can
solve every target from the start). A draw whose types share no component is
redrawn (up to 100 times, then skipped).

Agents: each sub-goal prior (every embedding, its inversion, the cooccurrence
prior, random, scene-oracle-prior, and with a contextual scorer ``context`` and its
inversion; :mod:`nav_eval.tasks.priors`) with each strategy
(multi-object: ``greedy-sequential``, ``joint``; sequential: ``no-memory``,
``memory``), and the oracle (the shortest tour / every leg's shortest path).

The table (:data:`TASK_EPISODE_SCHEMA`, ``task_episodes.parquet``): one row per
multi-object episode (``leg`` 0) and one per leg of a sequence (``leg`` 0..k−1),
``episode_type`` ``multi`` or ``sequential``, ``episode_id`` shared by every agent
and protocol. Rows by scene, protocol, episode, agent, leg: each scene's rows are
a pure function of (its environment, its episodes, the agents, the config)
(:func:`play_scene`; :func:`play_task_scene` draws a scene's episodes and plays
them, the work an executor runs per scene). ``episode_id`` numbers each type's
episodes in scene order: a scene's work numbers its own from 0 and the driver
shifts them by the episodes of the scenes before it.

Statistics (:func:`multi_summary`, :func:`sequential_summary`): scene-clustered
bootstrap intervals and paired tests (:mod:`nav_eval.benchmark.stats`), as the benchmark's.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import pyarrow as pa

from kg import vocabulary
from nav_eval.benchmark.controls import (
    COOCCURRENCE_PRIOR,
    InvertedScorer,
    cooccurrence_prior,
    inverted_name,
)
from nav_eval.benchmark.stats import SceneBootstrap, paired_scene_test, sign_flip_p
from nav_eval.benchmark.summary import BenchmarkConfig
from nav_eval.config import NavConfig, TasksConfig
from nav_eval.core.agents import EmbeddingScorer, SimilarityMatrix
from nav_eval.core.env import SceneEnv
from nav_eval.core.metrics import EXCLUDED_REASONS, spl_terms
from nav_eval.evaluation.context_agent import CONTEXT, DecisionScorer
from nav_eval.evaluation.episodes import scene_rng, stable_seed
from nav_eval.evaluation.single import json_safe
from nav_eval.tasks.multi import (
    GREEDY,
    JOINT,
    MultiObjectAgent,
    MultiObjectTask,
    MultiOracle,
    MultiResult,
    SegmentCache,
)
from nav_eval.tasks.priors import ContextPrior, Prior, RandomPrior, SceneOraclePrior, SimilarityPrior
from nav_eval.tasks.sequential import (
    MEMORY,
    NO_MEMORY,
    SequenceResult,
    SequentialAgent,
    SequentialOracle,
    SequentialTask,
)

log = logging.getLogger(__name__)

MULTI = "multi"
SEQUENTIAL = "sequential"
ORACLE = "oracle"
#: redraws of a target set whose types share no component
MAX_DRAWS = 100
#: reasons left out of every mean (the episode has no target to reach)
INVALID_REASONS = (*EXCLUDED_REASONS, "no_success_cell")


class TaskDraw(NamedTuple):
    """One kind of a scene's task episodes: the task (``multi`` / ``sequential``), its
    size (targets / legs) and the draws per scene."""

    episode_type: str
    size: int
    per_scene: int


def task_draws(config: TasksConfig) -> tuple[TaskDraw, ...]:
    """The kinds of episodes each scene draws: every multi-object size, then the sequences."""
    out = [TaskDraw(MULTI, int(n), config.multi.episodes_per_scene) for n in config.multi.n] \
        if config.multi.enabled else []
    if config.sequential.enabled:
        out.append(TaskDraw(SEQUENTIAL, int(config.sequential.k), config.sequential.episodes_per_scene))
    return tuple(out)


# -- episodes -------------------------------------------------------------------------
@dataclass(frozen=True)
class TargetsSpec:
    """One multi-object episode or sequence: the same for every agent and protocol."""

    episode_type: str
    episode_id: int
    scene: str
    room_type: str
    targets: tuple[str, ...]
    start: int
    draw: int


def feasible_components(env: SceneEnv, query: str, success_distance: float) -> frozenset[int]:
    """Metric components holding the nearest cell of an instance and an objectnav success cell."""
    comp = env.grids["metric"].component
    inst = {int(c) for c in comp[env.obj_cell[env.type_indices(query)]]}
    success = {int(c) for c in np.unique(comp[env.success_cells(query, success_distance)])}
    return frozenset(inst & success)


def feasible_types(env: SceneEnv, queries: Sequence[str], success_distance: float,
                   ) -> tuple[list[str], dict[str, frozenset[int]]]:
    """The query types (in ``queries`` order) present in the scene with a component
    holding an instance and a success cell, and each present type's such components."""
    present = set(env.objects.types)
    comps = {q: feasible_components(env, q, success_distance) for q in queries if q in present}
    return [q for q in queries if comps.get(q)], comps


def _target_sets(env: SceneEnv, types: Sequence[str], comps: Mapping[str, frozenset[int]], size: int, count: int,
                 rng: np.random.Generator) -> list[tuple[tuple[str, ...], int]]:
    if len(types) < size:
        return []
    component = env.grids["metric"].component
    out = []
    for _ in range(count):
        for _ in range(MAX_DRAWS):
            pick = tuple(types[int(i)] for i in rng.choice(len(types), size=size, replace=False))
            common = frozenset.intersection(*(comps[q] for q in pick))
            if common:
                break
        else:
            continue
        cells = np.nonzero(np.isin(component, sorted(common)))[0]
        out.append((pick, int(cells[int(rng.integers(len(cells)))])))
    return out


def draw_target_sets(env: SceneEnv, queries: Sequence[str], size: int, count: int, seed: int, tag: str,
                     success_distance: float) -> list[tuple[tuple[str, ...], int]]:
    """Up to ``count`` (target types in the given order, start cell) of one scene (module docstring)."""
    types, comps = feasible_types(env, queries, success_distance)
    return _target_sets(env, types, comps, size, count, scene_rng(seed, env.scene, tag, str(size)))


def scene_target_specs(env: SceneEnv, draws: Sequence[TaskDraw], seed: int, success_distance: float,
                       queries: Sequence[str]) -> list[TargetsSpec]:
    """One scene's episodes of every kind in ``draws`` (in that order, then draw):
    the feasible types found once, each kind's sets from its own generator
    (:func:`nav_eval.evaluation.episodes.scene_rng` of (seed, scene, task, size)); each task's
    ``episode_id`` numbered from 0 within the scene."""
    types, comps = feasible_types(env, queries, success_distance)
    out: list[TargetsSpec] = []
    ids: dict[str, int] = {}
    for d in draws:
        rng = scene_rng(seed, env.scene, d.episode_type, str(d.size))
        for k, (targets, start) in enumerate(_target_sets(env, types, comps, d.size, d.per_scene, rng)):
            i = ids[d.episode_type] = ids.get(d.episode_type, -1) + 1
            out.append(TargetsSpec(d.episode_type, i, env.scene, env.room_type, targets, start, k))
    return out


def make_target_specs(envs: Iterable[SceneEnv], episode_type: str, sizes: Sequence[int], per_scene: int, seed: int,
                      success_distance: float, queries: Sequence[str] | None = None) -> list[TargetsSpec]:
    """Every scene's draws of every size (scene order, then size, then draw), the
    ``episode_id`` numbered across the scenes."""
    qs = list(vocabulary.query_types() if queries is None else queries)
    draws = [TaskDraw(episode_type, int(size), per_scene) for size in sizes]
    out: list[TargetsSpec] = []
    for env in envs:
        out += [replace(spec, episode_id=len(out) + i)
                for i, spec in enumerate(scene_target_specs(env, draws, seed, success_distance, qs))]
    return out


# -- records ----------------------------------------------------------------------------
TASK_EPISODE_SCHEMA = pa.schema([
    ("episode_type", pa.string()), ("episode_id", pa.int32()), ("leg", pa.int32()),
    ("scene", pa.string()), ("room_type", pa.string()),
    ("targets", pa.string()),  # the target types in the given order, comma-separated
    ("n", pa.int32()),  # number of target types (multi) / legs (sequential)
    ("query", pa.string()),  # the leg's type (sequential); the targets joined by "+" (multi)
    ("start", pa.int32()),  # the row's start cell (a sequence's leg: where the last leg ended)
    ("draw", pa.int32()), ("embedding", pa.string()), ("strategy", pa.string()), ("protocol", pa.string()),
    ("success", pa.bool_()), ("targets_found", pa.int32()),
    ("direct", pa.int32()),  # targets walked to from memory (seen before), without a search
    ("p", pa.float64()), ("l", pa.float64()), ("spl", pa.float64()), ("steps", pa.int32()),
    ("reason", pa.string()), ("final_cell", pa.int32()),
])


class TaskRecord(NamedTuple):
    episode_type: str
    episode_id: int
    leg: int
    scene: str
    room_type: str
    targets: str
    n: int
    query: str
    start: int
    draw: int
    embedding: str
    strategy: str
    protocol: str
    success: bool
    targets_found: int
    direct: int
    p: float
    l: float
    steps: int
    reason: str
    final_cell: int


def task_table(records: Sequence[TaskRecord]) -> pa.Table:
    names = list(TaskRecord._fields)
    cols: dict[str, list[Any]] = dict(zip(names, (list(c) for c in zip(*records)))) if records else \
        {n: [] for n in names}
    cols["spl"] = spl_terms(np.asarray(cols["success"], dtype=bool), np.asarray(cols["p"], dtype=np.float64),
                            np.asarray(cols["l"], dtype=np.float64)).tolist()
    return pa.table({f.name: cols[f.name] for f in TASK_EPISODE_SCHEMA}, schema=TASK_EPISODE_SCHEMA)


def _multi_record(spec: TargetsSpec, agent: MultiObjectAgent | MultiOracle, strategy: str, protocol: str,
                  r: MultiResult) -> TaskRecord:
    return TaskRecord(spec.episode_type, spec.episode_id, 0, spec.scene, spec.room_type, ",".join(spec.targets),
                      len(spec.targets), "+".join(spec.targets), spec.start, spec.draw, agent.name, strategy,
                      protocol, bool(r.success), int(r.targets_found), int(r.direct), float(r.p), float(r.l),
                      int(r.steps),
                      r.reason, int(r.final_cell))


def _sequence_records(spec: TargetsSpec, agent: SequentialAgent | SequentialOracle, strategy: str, protocol: str,
                      r: SequenceResult) -> list[TaskRecord]:
    return [TaskRecord(spec.episode_type, spec.episode_id, i, spec.scene, spec.room_type, ",".join(spec.targets),
                       len(spec.targets), q, int(s), spec.draw, agent.name, strategy, protocol, bool(leg.success),
                       int(leg.success), int(d), float(leg.p), float(leg.l), int(leg.steps), leg.reason,
                       int(leg.final_cell))
            for i, (q, s, leg, d) in enumerate(zip(spec.targets, r.starts, r.legs, r.direct))]


@dataclass
class TaskAgents:
    """Every agent of the two tasks (report order: priors, then the oracle)."""

    multi: list[MultiObjectAgent | MultiOracle]
    sequential: list[SequentialAgent | SequentialOracle]


def play_scene(env: SceneEnv, specs: Sequence[TargetsSpec], agents: TaskAgents, protocols: Sequence[str],
               task_config: Any) -> list[TaskRecord]:
    """Every agent on one scene's episodes under every protocol (``task_config(protocol)``
    gives the protocol's :class:`nav_eval.core.task.TaskConfig`)."""
    out: list[TaskRecord] = []
    for protocol in protocols:
        tc = task_config(protocol)
        cache = SegmentCache()
        for spec in specs:
            if spec.scene != env.scene:
                raise ValueError(f"episode {spec.episode_id} is of scene {spec.scene}, not {env.scene}")
            if spec.episode_type == MULTI:
                mt = MultiObjectTask.make(env, spec.targets, spec.start, tc, cache)
                for a in agents.multi:
                    out.append(_multi_record(spec, a, a.strategy, protocol, a.run(env, mt, spec.draw)))
            else:
                st = SequentialTask.make(env, spec.targets, spec.start, tc, cache)
                for s in agents.sequential:
                    out += _sequence_records(spec, s, s.strategy, protocol, s.run(env, st, spec.draw))
    return out


def make_priors(embeddings: Mapping[str, Any], seed: int, relations: pd.DataFrame | None,
                cooccurrence_room_weight: float, joint: str = "max", temperature: float = 0.1,
                context: DecisionScorer | None = None) -> list[Prior]:
    """The sub-goal priors, in report order: each embedding (by name), their
    inversions, the cooccurrence prior (with ``relations``), random, scene-oracle-prior,
    then (with a ``context`` scorer) the contextual prior and its inversion."""
    co = cooccurrence_prior(relations, cooccurrence_room_weight).similarity_to_many if relations is not None else None
    return priors_of({n: embeddings[n].similarity_to_many for n in embeddings}, co, seed, joint, temperature,
                     context)


def priors_of(similarities: Mapping[str, Callable[[str, list[str]], np.ndarray]],
              cooccurrence: Callable[[str, list[str]], np.ndarray] | None, seed: int, joint: str = "max",
              temperature: float = 0.1, context: DecisionScorer | None = None) -> list[Prior]:
    """:func:`make_priors` from each embedding's ``similarity_to_many`` (by name), the
    cooccurrence prior's (None: left out) and the contextual scorer (None: left out)."""
    scorers = {n: EmbeddingScorer(similarities[n]) for n in sorted(similarities)}
    priors: list[Prior] = [SimilarityPrior(n, s, joint, temperature) for n, s in scorers.items()]
    priors += [SimilarityPrior(inverted_name(n), InvertedScorer(s), joint, temperature) for n, s in scorers.items()]
    if cooccurrence is not None:
        priors.append(SimilarityPrior(COOCCURRENCE_PRIOR, EmbeddingScorer(cooccurrence), joint, temperature))
    priors += [RandomPrior(seed), SceneOraclePrior()]
    if context is not None:
        priors += [ContextPrior(CONTEXT, context, 1.0, joint, temperature),
                   ContextPrior(inverted_name(CONTEXT), context, -1.0, joint, temperature)]
    return priors


def make_agents(priors: Sequence[Prior], config: TasksConfig, policy: Any) -> TaskAgents:
    multi: list[MultiObjectAgent | MultiOracle] = []
    for pr in priors:
        multi += [MultiObjectAgent(pr, GREEDY, policy), MultiObjectAgent(pr, JOINT, policy)]
    multi.append(MultiOracle())
    seq: list[SequentialAgent | SequentialOracle] = []
    for pr in priors:
        seq += [SequentialAgent(pr, NO_MEMORY, policy, config.sequential.remembered_candidates),
                SequentialAgent(pr, MEMORY, policy, config.sequential.remembered_candidates)]
    seq.append(SequentialOracle())
    return TaskAgents(multi, seq)


@dataclass
class TaskResult:
    episodes: pa.Table
    summary: dict[str, Any]


# -- one scene's episodes ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TaskPlan:
    """What every scene's task work reads besides the scene itself: the configs, the
    query types and each prior's similarities (numpy, computed once on the driver)."""

    nav: NavConfig
    config: TasksConfig
    queries: tuple[str, ...]
    models: Mapping[str, SimilarityMatrix]
    #: the cooccurrence prior's (with relations), else None
    prior: SimilarityMatrix | None = None
    #: the contextual prior's scorer (:mod:`nav_eval.evaluation.context_agent`), else None
    context: DecisionScorer | None = None

    def priors(self) -> list[Prior]:
        return priors_of({n: m.similarity_to_many for n, m in self.models.items()},
                         self.prior.similarity_to_many if self.prior is not None else None, self.nav.seed,
                         self.config.multi.joint_score, self.config.multi.temperature, self.context)


@dataclass(frozen=True)
class SceneTasks:
    """One scene's task work (:func:`play_task_scene`): its rows of the task table
    (``episode_id`` numbered from 0 per type within the scene) and its numbers of
    multi-object episodes and sequences."""

    rows: pa.Table
    multi: int
    sequential: int


def play_task_scene(env: SceneEnv, plan: TaskPlan) -> SceneTasks:
    """One scene's episodes of the enabled tasks, drawn and played by every agent
    under every protocol: a pure function of the environment and the plan."""
    nav, config = plan.nav, plan.config
    success_distance = float(nav.success_distance)
    specs = scene_target_specs(env, task_draws(config), nav.seed, success_distance, plan.queries)
    n_multi = sum(1 for spec in specs if spec.episode_type == MULTI)
    agents = make_agents(plan.priors(), config, nav.policy())
    records = play_scene(env, specs, agents, nav.protocols, nav.task)
    return SceneTasks(task_table(records), n_multi, len(specs) - n_multi)


class EpisodeIds:
    """Numbers each task's episodes across the scenes: called on every scene's
    :class:`SceneTasks` in scene order, it returns the scene's rows with each type's
    ``episode_id`` shifted by the episodes of that type in the scenes before."""

    def __init__(self) -> None:
        self.multi = self.sequential = 0

    def __call__(self, result: SceneTasks) -> pa.Table:
        t = result.rows
        if t.num_rows:
            field_index = TASK_EPISODE_SCHEMA.get_field_index("episode_id")
            kind = np.asarray(t.column("episode_type").to_numpy(zero_copy_only=False))
            ids = t.column("episode_id").to_numpy() + np.where(kind == MULTI, self.multi, self.sequential)
            t = t.set_column(field_index, TASK_EPISODE_SCHEMA.field(field_index), pa.array(ids, pa.int32()))
        self.multi += result.multi
        self.sequential += result.sequential
        return t


def tasks_in_order(results: Sequence[SceneTasks]) -> pa.Table:
    """The task table of every scene's rows, in scene order, the ``episode_id`` numbered
    across the scenes (:class:`EpisodeIds`)."""
    ids = EpisodeIds()
    tables = [ids(r) for r in results]
    return pa.concat_tables(tables).combine_chunks() if tables else task_table([])


def assemble_tasks(results: Sequence[SceneTasks], plan: TaskPlan, table: pa.Table | None = None) -> TaskResult:
    """The :class:`TaskResult` of every scene's :class:`SceneTasks` (in scene order):
    the task table (``table``: already made of them, else :func:`tasks_in_order`)
    and its scene-clustered statistics."""
    nav, config = plan.nav, plan.config
    table = tasks_in_order(results) if table is None else table
    log.info("nav_eval tasks: %d multi-object episodes, %d sequences per agent and protocol",
             sum(r.multi for r in results), sum(r.sequential for r in results))
    df = table.to_pandas()
    bench = nav.benchmark()
    names = [p.name for p in plan.priors()]
    units = {p: nav.unit_name(p) for p in nav.protocols}
    summary: dict[str, Any] = {"config": config.as_dict(), "priors": names, "embeddings": sorted(plan.models),
                               "scenes": len(results),
                               "statistics_note": TASK_STATISTICS_NOTE, "confidence": bench.confidence,
                               "bootstrap_samples": bench.samples, "permutation_samples": bench.permutation_samples}
    if config.multi.enabled:
        summary["multi"] = multi_summary(df[df["episode_type"] == MULTI], names, bench, units)
    if config.sequential.enabled:
        summary["sequential"] = sequential_summary(df[df["episode_type"] == SEQUENTIAL], names, bench, units)
    return TaskResult(table, json_safe(summary))


# -- statistics ------------------------------------------------------------------------
TASK_STATISTICS_NOTE = (
    "Every interval is a scene-clustered 95% bootstrap interval (scenes resampled with all their episodes); paired "
    "differences are on the same episodes (multi-object) or the same sequence and leg index (sequential), tested "
    "with a sign-flip permutation test on per-scene mean differences."
)


def _rng(seed: int, *parts: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), *stable_seed(*parts)])


def agent_key(prior: str, strategy: str) -> str:
    return prior if strategy == ORACLE else f"{prior}/{strategy}"


def _by_agent(d: pd.DataFrame, keys: Sequence[str]) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """Each agent's rows in one episode order; checks that all played the same ones."""
    per: dict[str, pd.DataFrame] = {}
    for (prior, strategy), g in d.groupby(["embedding", "strategy"], sort=False):
        per[agent_key(str(prior), str(strategy))] = g.sort_values(list(keys), kind="stable").reset_index(drop=True)
    first_key = next(iter(per))
    first = per[first_key][list(keys)]
    for a, g in per.items():
        if not g[list(keys)].equals(first):
            raise ValueError(f"task statistics: agents {first_key!r} and {a!r} did not play the same episodes")
    return first, per


def _agent_stats(boot: SceneBootstrap, g: pd.DataFrame, n_targets: np.ndarray | None) -> dict[str, Any]:
    sr = g["success"].to_numpy(np.float64)
    spl = g["spl"].to_numpy(np.float64)
    p = g["p"].to_numpy(np.float64)
    out = {"SR": float(sr.mean()), "SR_ci": boot.mean_ci(sr), "SPL": float(spl.mean()), "SPL_ci": boot.mean_ci(spl),
           "path_length": float(p.mean()), "path_length_ci": boot.mean_ci(p),
           "direct": float(g["direct"].to_numpy(np.float64).mean())}
    if n_targets is not None:
        found = g["targets_found"].to_numpy(np.float64) / n_targets
        out.update(targets_found=float(found.mean()), targets_found_ci=boot.mean_ci(found))
    return out


def _diff(boot: SceneBootstrap, a: np.ndarray, b: np.ndarray, samples: int, rng: np.random.Generator,
          ) -> dict[str, Any]:
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return {"diff": float(d.mean()), "diff_ci": boot.mean_ci(d),
            "sign_flip_p": sign_flip_p(boot.scene_means(d), samples, rng)}


def multi_summary(df: pd.DataFrame, priors: Sequence[str], cfg: BenchmarkConfig, units: Mapping[str, str],
                  ) -> dict[str, Any]:
    """Per protocol and number of targets (and all sizes pooled): per agent SR, SPL
    (tour), targets-found fraction and path length with scene-clustered intervals;
    per prior the paired ΔSPL (and ΔSR, Δ targets found) joint − greedy-sequential."""
    out: dict[str, Any] = {"sizes": sorted(int(v) for v in df["n"].unique()), "protocols": {}}
    for protocol in sorted(df["protocol"].unique()):
        dp = df[df["protocol"] == protocol]
        invalid = dp["reason"].isin(INVALID_REASONS)
        groups: dict[str, Any] = {}
        for label in [*(str(v) for v in out["sizes"]), "all"]:
            d = dp[~invalid] if label == "all" else dp[~invalid & (dp["n"] == int(label))]
            if len(d) == 0:
                groups[label] = {"episodes": 0, "scenes": 0, "agents": {}, "comparisons": []}
                continue
            keys, per = _by_agent(d, ["episode_id"])
            scenes = d.drop_duplicates("episode_id").sort_values("episode_id", kind="stable")["scene"].tolist()
            n_t = d.drop_duplicates("episode_id").sort_values("episode_id", kind="stable")["n"].to_numpy(np.float64)
            boot = SceneBootstrap(scenes, cfg.samples, _rng(cfg.seed, "multi", protocol, label), cfg.confidence)
            agents = {a: {"prior": str(g["embedding"].iloc[0]), "strategy": str(g["strategy"].iloc[0]),
                          **_agent_stats(boot, g, n_t)} for a, g in per.items()}
            comparisons = []
            for prior in priors:
                a, b = agent_key(prior, JOINT), agent_key(prior, GREEDY)
                if a not in per or b not in per:
                    continue
                ga, gb = per[a], per[b]
                test = paired_scene_test(boot, ga["spl"].to_numpy(), gb["spl"].to_numpy(), cfg.permutation_samples,
                                         _rng(cfg.seed, "multi-sign-flip", protocol, label, prior), cfg.power)
                found = _diff(boot, ga["targets_found"].to_numpy() / n_t, gb["targets_found"].to_numpy() / n_t,
                              cfg.permutation_samples, _rng(cfg.seed, "multi-found", protocol, label, prior))
                comparisons.append({"prior": prior, "a": a, "b": b, **test,
                                    "SR_diff": float(ga["success"].mean() - gb["success"].mean()),
                                    "targets_found_diff": found["diff"], "targets_found_diff_ci": found["diff_ci"]})
            groups[label] = {"episodes": int(len(keys)), "scenes": boot.n_scenes, "agents": agents,
                             "comparisons": comparisons}
        out["protocols"][protocol] = {"unit": units.get(protocol, "nodes"),
                                      "invalid_episodes": int(dp[invalid]["episode_id"].nunique()), "n": groups}
    return out


def sequential_summary(df: pd.DataFrame, priors: Sequence[str], cfg: BenchmarkConfig, units: Mapping[str, str],
                       ) -> dict[str, Any]:
    """Per protocol and leg index: per agent SR and SPL (the leg's l from the leg's
    start) with scene-clustered intervals, and per prior the memory gain (paired
    ΔSPL memory − no-memory on the same sequence and leg); per agent the whole
    sequence's SR, and per prior its paired ΔSR."""
    legs = sorted(int(v) for v in df["leg"].unique())
    out: dict[str, Any] = {"legs": legs, "protocols": {}}
    for protocol in sorted(df["protocol"].unique()):
        dp = df[df["protocol"] == protocol]
        bad = set(dp[dp["reason"].isin(INVALID_REASONS)]["episode_id"])
        dv = dp[~dp["episode_id"].isin(bad)]
        per_leg: dict[str, Any] = {}
        for leg in legs:
            d = dv[dv["leg"] == leg]
            if len(d) == 0:
                per_leg[str(leg)] = {"episodes": 0, "scenes": 0, "agents": {}, "gains": []}
                continue
            keys, per = _by_agent(d, ["episode_id"])
            scenes = d.drop_duplicates("episode_id").sort_values("episode_id", kind="stable")["scene"].tolist()
            boot = SceneBootstrap(scenes, cfg.samples, _rng(cfg.seed, "sequential", protocol, str(leg)),
                                  cfg.confidence)
            agents = {a: {"prior": str(g["embedding"].iloc[0]), "strategy": str(g["strategy"].iloc[0]),
                          **_agent_stats(boot, g, None)} for a, g in per.items()}
            gains = []
            for prior in priors:
                a, b = agent_key(prior, MEMORY), agent_key(prior, NO_MEMORY)
                if a not in per or b not in per:
                    continue
                test = paired_scene_test(boot, per[a]["spl"].to_numpy(), per[b]["spl"].to_numpy(),
                                         cfg.permutation_samples,
                                         _rng(cfg.seed, "sequential-sign-flip", protocol, str(leg), prior), cfg.power)
                gains.append({"prior": prior, "a": a, "b": b, **test,
                              "SR_diff": float(per[a]["success"].mean() - per[b]["success"].mean())})
            per_leg[str(leg)] = {"episodes": int(len(keys)), "scenes": boot.n_scenes, "agents": agents, "gains": gains}
        # whole sequences: success iff every leg succeeded
        whole = dv.groupby(["embedding", "strategy", "episode_id"], sort=False).agg(
            success=("success", "all"), scene=("scene", "first"), p=("p", "sum")).reset_index()
        seq: dict[str, Any] = {"sequences": int(whole["episode_id"].nunique()), "agents": {}, "gains": []}
        if len(whole):
            keys, per = _by_agent(whole, ["episode_id"])
            boot = SceneBootstrap(per[next(iter(per))]["scene"].tolist(), cfg.samples,
                                  _rng(cfg.seed, "sequential", protocol, "sequence"), cfg.confidence)
            seq["scenes"] = boot.n_scenes
            for a, g in per.items():
                sr = g["success"].to_numpy(np.float64)
                p = g["p"].to_numpy(np.float64)
                seq["agents"][a] = {"prior": str(g["embedding"].iloc[0]), "strategy": str(g["strategy"].iloc[0]),
                                    "SR": float(sr.mean()), "SR_ci": boot.mean_ci(sr),
                                    "path_length": float(p.mean()), "path_length_ci": boot.mean_ci(p)}
            for prior in priors:
                a, b = agent_key(prior, MEMORY), agent_key(prior, NO_MEMORY)
                if a in per and b in per:
                    d = _diff(boot, per[a]["success"].to_numpy(np.float64), per[b]["success"].to_numpy(np.float64),
                              cfg.permutation_samples, _rng(cfg.seed, "sequence-sign-flip", protocol, prior))
                    seq["gains"].append({"prior": prior, "a": a, "b": b, "SR_diff": d["diff"],
                                         "SR_diff_ci": d["diff_ci"], "sign_flip_p": d["sign_flip_p"]})
        out["protocols"][protocol] = {"unit": units.get(protocol, "nodes"), "invalid_sequences": len(bad),
                                      "legs": per_leg, "sequence": seq}
    return out
