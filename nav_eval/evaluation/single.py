"""The single-object evaluation: its config, one scene's play of every agent (embedding,
baseline or control) × protocol on the same episodes (:func:`play_single_scene`, the
single-object part of :func:`nav_eval.evaluation.driver.evaluate_scene`), and the gathering of
every scene's rows into the per-episode table, the summary (the paper-layout part and
the benchmark part), the coverage table, example trajectories and each model's nearest
types (:func:`assemble_single`). The driver is :func:`nav_eval.evaluation.driver.evaluate_all`.

- The paper-layout summary (``summary["protocols"]``, :func:`nav_eval.core.metrics.summarize`):
  the embeddings and ``nav.baselines`` on the base episodes.
- The benchmark (``summary["benchmark"]``, :mod:`nav_eval.benchmark.summary`), in the
  ``independent`` episode mode only (``chained`` episodes differ between agents,
  so nothing is paired): the controls of :mod:`nav_eval.benchmark.controls`, the strata of
  :mod:`nav_eval.benchmark.strata` with the hard supplement, prior_gain and scene-clustered
  statistics.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pyarrow as pa

from kg import vocabulary
from kg.errors import InputError
from nav_eval.benchmark.controls import (
    COOCCURRENCE_PRIOR,
    TYPE_ORACLE_PRIOR,
    InvertedScorer,
    SceneOraclePriorAgent,
    fixed_random_name,
    inverted_name,
)
from nav_eval.benchmark.strata import start_strata
from nav_eval.benchmark.summary import Roles, benchmark_summary, headline_metrics
from nav_eval.config import NavConfig
from nav_eval.core.agents import (
    BASELINES,
    Agent,
    EmbeddingScorer,
    SimilarityAgent,
    SimilarityMatrix,
    baseline_agent,
)
from nav_eval.core.env import SceneEnv, SceneSource
from nav_eval.core.metrics import COVERAGE_SCHEMA, EPISODE_SCHEMA, episodes_table, summarize
from nav_eval.core.task import Task, TaskConfig, make_task
from nav_eval.evaluation.context_agent import CONTEXT, DecisionScorer, context_agents
from nav_eval.evaluation.episodes import (
    BASE_SET,
    EpisodeRecord,
    EpisodeSpec,
    make_episodes,
    make_hard_episodes,
    play,
)

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)
#: nearest types per model and query in ``similar.json``.
SIMILAR_K = 5


class Embedding(Protocol):
    """What the evaluation needs of an embedding table (``models.store.EmbeddingTable``)."""

    def similarity_to_many(self, query: str, names: list[str]) -> np.ndarray: ...

    def has(self, name: str) -> bool: ...


@dataclass
class NavResult:
    episodes: pa.Table
    summary: dict[str, Any]
    coverage: pa.Table
    examples: dict[str, dict[str, Any]]
    specs: list[EpisodeSpec] = field(default_factory=list)
    #: metrics.json: the headline numbers (:func:`nav_eval.benchmark.summary.headline_metrics`)
    metrics: dict[str, Any] = field(default_factory=dict)
    #: similar.json: per model (and the cooccurrence prior), each query type's nearest types
    similar: dict[str, Any] = field(default_factory=dict)


def seen_types(env: SceneEnv) -> tuple[str, ...]:
    """The scene's object types visible above the threshold from some cell (ascending object index)."""
    seen: list[int] = np.unique([j for row in env.visible for j in row]).tolist() if env.visible else []
    return tuple(env.objects.types[int(j)] for j in seen)


def coverage_of(embeddings: Mapping[str, Embedding], seen: Mapping[str, Sequence[str]],
                specs: list[EpisodeSpec]) -> pa.Table:
    """Per embedding, every query type played and every candidate type seen (each
    scene's :func:`seen_types`): whether the embedding has the name."""
    q_scenes: dict[str, set[str]] = {}
    for s in specs:
        q_scenes.setdefault(s.query, set()).add(s.scene)
    c_scenes: dict[str, set[str]] = {}
    for scene, types in seen.items():
        for t in types:
            c_scenes.setdefault(t, set()).add(scene)
    rows: list[tuple[str, str, str, bool, int]] = []
    for name in sorted(embeddings):
        has = embeddings[name].has
        for role, table in (("query", q_scenes), ("candidate", c_scenes)):
            for t in sorted(table):
                rows.append((name, t, role, bool(has(t)), len(table[t])))
    cols: list[list[Any]] = [list(c) for c in zip(*rows)] if rows else [[] for _ in COVERAGE_SCHEMA]
    return pa.table({f.name: c for f, c in zip(COVERAGE_SCHEMA, cols)}, schema=COVERAGE_SCHEMA)


def _distinct_subgoals(trajectory: list[tuple[int, int]]) -> int:
    return len({j for _, j in trajectory})


def _example(envs: Mapping[str, SceneEnv], df: pd.DataFrame, agent: Agent, config: NavConfig,
             min_subgoals: int = 3, max_steps: int = 8, tries: int = 40) -> dict[str, Any] | None:
    """A typical successful episode with several sub-goals, replayed with its
    trajectory recorded: from the ``hard`` stratum of ``objectnav`` (else of the
    first protocol; else any stratum), among those with 3..``max_steps`` moves, the
    one whose SPL term is closest to their median (then the base episodes in scene
    order before the supplement's) whose replay shows at least ``min_subgoals``
    distinct sub-goals."""
    protocol = "objectnav" if "objectnav" in config.protocols else config.protocols[0]
    tc = config.task(protocol)
    mine = df[(df["embedding"] == agent.name) & (df["protocol"] == protocol) & df["success"]
              & (df["steps"] >= min_subgoals) & (df["steps"] <= max_steps)]
    # the table holds each scene's base and supplement rows together
    mine = mine.iloc[np.argsort((mine["episode_set"] != BASE_SET).to_numpy(), kind="stable")]
    for pool in (mine[mine["stratum"] == "hard"], mine):
        if len(pool) == 0:
            continue
        gap = (pool["spl"] - float(pool["spl"].median())).abs()
        order = pool.assign(_gap=gap.round(12), _row=np.arange(len(pool))).sort_values(["_gap", "_row"],
                                                                                       kind="stable")
        for row in order.head(tries).itertuples(index=False):
            env = envs[str(row.scene)]
            task = make_task(env, str(row.query), int(row.start), tc)
            r = agent.run(env, task, int(row.draw), record=True)
            if r.success and _distinct_subgoals(r.trajectory) >= min_subgoals:
                return _example_json(env, task, r, agent.name, row)
    return None


def _example_json(env: SceneEnv, task: Task, r: Any, agent: str, row: Any) -> dict[str, Any]:
    targets = env.type_indices(task.query)
    final = env.cells[r.final_cell]
    nearest = int(targets[np.argmin(((env.objects.xz[targets] - final) ** 2).sum(axis=1))]) if len(targets) else -1
    target = int(getattr(task, "target", -1))
    if target < 0:
        target = nearest
    mask = getattr(task, "success_mask", None)
    return {
        "agent": agent, "protocol": task.protocol, "stratum": str(row.stratum), "episode_set": str(row.episode_set),
        "scene": env.scene, "room_type": env.room_type, "query": task.query, "start": task.start,
        "draw": int(row.draw), "p": r.p, "l": r.l, "success": r.success,
        "unit": "metres" if task.grid.accounting == "metric" else "nodes",
        "cells_xz": env.cells.round(4).tolist(),
        "path": [int(c) for c in r.cells],
        "subgoals": [{"from_cell": int(c), "object_id": env.objects.ids[j], "object_type": env.objects.types[j],
                      "xz": env.objects.xz[j].round(4).tolist()} for c, j in r.trajectory],
        "objects": [{"object_id": o, "object_type": t, "xz": xz.round(4).tolist()}
                    for o, t, xz in zip(env.objects.ids, env.objects.types, env.objects.xz)],
        "target_xz": env.objects.xz[target].round(4).tolist() if target >= 0 else None,
        "targets_xz": [env.objects.xz[int(m)].round(4).tolist() for m in targets],
        "success_cells": [int(c) for c in np.nonzero(mask)[0]] if mask is not None else [],
    }


def most_similar_types(score: Any, query: str, candidates: Sequence[str], k: int = SIMILAR_K,
                       ) -> list[tuple[str, float]]:
    """The ``k`` candidates most similar to ``query`` (ties by name); names a model
    lacks are left out, and a query it lacks gives []."""
    names = sorted(set(candidates) - {query})
    try:
        sims = np.asarray(score(query, names), dtype=np.float64)
    except KeyError:
        return []
    ok = [i for i in range(len(names)) if math.isfinite(sims[i])]
    ok.sort(key=lambda i: (-sims[i], names[i]))
    return [(names[i], round(float(sims[i]), 6)) for i in ok[:k]]


def _strata_column(envs: dict[str, SceneEnv], records: list[EpisodeRecord], config: NavConfig) -> list[str]:
    """The stratum of every record's (protocol, scene, query, start)."""
    wanted: dict[tuple[str, str, str], set[int]] = {}
    for r in records:
        wanted.setdefault((r.protocol, r.scene, r.query), set()).add(r.start)
    strata = config.strata()
    lookup: dict[tuple[str, str, str, int], str] = {}
    for (protocol, scene, query), starts in wanted.items():
        cells = np.asarray(sorted(starts), dtype=np.int64)
        st = start_strata(envs[scene], query, cells, config.task(protocol), strata)
        for c, name in zip(cells.tolist(), st.stratum.tolist()):
            lookup[(protocol, scene, query, c)] = name
    return [lookup[(r.protocol, r.scene, r.query, r.start)] for r in records]


# -- one scene's episodes ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SinglePlan:
    """What every scene's single-object work reads besides the scene itself: the
    config, the query types, and each sub-goal prior's similarities (numpy, computed
    once on the driver: :class:`nav_eval.core.agents.SimilarityMatrix`)."""

    config: NavConfig
    queries: tuple[str, ...]
    #: every embedding's, by name
    models: Mapping[str, SimilarityMatrix]
    #: the grid size the scenes share (:attr:`nav_eval.core.env.SceneSource.cell_size`)
    cell_size: float
    #: the cooccurrence-prior control's (independent mode, with relations), else None
    prior: SimilarityMatrix | None = None
    #: the controls that are static type-to-type tables, by agent name (independent
    #: mode): the fixed-random floor's seeds and the type-oracle prior
    #: (:func:`control_matrices`); each plays as a :class:`SimilarityAgent`
    static_controls: Mapping[str, SimilarityMatrix] = field(default_factory=dict)
    #: the contextual prior's scorer (:mod:`nav_eval.evaluation.context_agent`), else None
    context: DecisionScorer | None = None
    #: a retrained model -> its retraining seeds' agents (their matrices in
    #: ``static_controls``; :func:`nav_eval.benchmark.summary.model_seed_agents`)
    model_seeds: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


def single_plan(config: NavConfig, models: Mapping[str, SimilarityMatrix], queries: Sequence[str],
                prior: SimilarityMatrix | None, cell_size: float,
                static_controls: Mapping[str, SimilarityMatrix] | None = None,
                context: DecisionScorer | None = None,
                model_seeds: Mapping[str, tuple[str, ...]] | None = None) -> SinglePlan:
    """The plan of the single-object work on scenes of grid size ``cell_size``; the
    cooccurrence prior, the static controls, the contextual prior and the retraining
    seeds' agents only where the benchmark plays them (the independent mode)."""
    bench = config.episode_mode == "independent"
    plan = SinglePlan(config, tuple(queries), dict(models), cell_size, prior if bench else None,
                      dict(static_controls or {}) if bench else {}, context if bench else None,
                      dict(model_seeds or {}) if bench else {})
    names = [a.name for a in single_agents(plan).all]
    clash = sorted({n for n in names if names.count(n) > 1})
    if clash:
        raise InputError(f"nav.models: agent name(s) {clash} would be played twice (a model named like a control?)")
    return plan


@dataclass(frozen=True)
class SingleAgents:
    """Every agent of the single-object evaluation, in table order."""

    similarity: list[SimilarityAgent]
    all: list[Agent]


def single_agents(plan: SinglePlan) -> SingleAgents:
    """One :class:`SimilarityAgent` per embedding (by name), the baselines of
    ``config.baselines``; in the independent mode also every other baseline and the
    controls (each embedding inverted, the scene-oracle prior, the cooccurrence prior,
    and the static controls of ``plan.static_controls``: the fixed-random floor's seeds
    and the type-oracle prior)."""
    config = plan.config
    policy = config.policy()
    similarity = [SimilarityAgent(name, EmbeddingScorer(plan.models[name].similarity_to_many), policy)
                  for name in sorted(plan.models)]
    bench = config.episode_mode == "independent"
    baselines = list(config.baselines) + ([b for b in BASELINES if b not in config.baselines] if bench else [])
    controls: list[Agent] = []
    if bench:
        controls += [SimilarityAgent(inverted_name(a.name), InvertedScorer(a.scorer), policy) for a in similarity]
        controls.append(SceneOraclePriorAgent(policy))
        if plan.prior is not None:
            controls.append(SimilarityAgent(COOCCURRENCE_PRIOR, EmbeddingScorer(plan.prior.similarity_to_many),
                                            policy))
        controls += [SimilarityAgent(name, EmbeddingScorer(m.similarity_to_many), policy)
                     for name, m in plan.static_controls.items()]
    if plan.context is not None:
        controls += context_agents(plan.context, policy)
    return SingleAgents(similarity, [*similarity, *(baseline_agent(b, config.seed, policy) for b in baselines),
                                     *controls])


@dataclass(frozen=True)
class SceneEpisodes:
    """One scene's single-object work (:func:`play_single_scene`): its base episodes,
    its rows of the episode table (strata included) by protocol, agent, episode set
    (base, then the hard supplement), the hard supplement's size per protocol, and the
    types it shows (for the coverage)."""

    scene: str
    specs: tuple[EpisodeSpec, ...]
    rows: pa.Table
    hard_extra: Mapping[str, int]
    seen: tuple[str, ...]
    split: str = ""


def play_single_scene(env: SceneEnv, plan: SinglePlan) -> SceneEpisodes:
    """Every agent on one scene's episodes under every protocol: a pure function of
    the environment and the plan (an executor may run it in another process or on
    another machine). The scene's episodes, hard supplement and strata are those
    the whole evaluation draws for it: each is seeded by (seed, scene, ...) alone."""
    config = plan.config
    envs = {env.scene: env}
    agents = single_agents(plan).all
    specs = make_episodes([env], plan.queries, config.starts_per_pair, config.seed)
    bench = config.episode_mode == "independent"
    records: list[EpisodeRecord] = []
    tasks: dict[tuple[str, str, int, TaskConfig], Task] = {}
    extra_counts: dict[str, int] = {}
    for protocol in config.protocols:
        tc = config.task(protocol)
        extra = make_hard_episodes([env], specs, config.hard_starts_per_pair, config.seed, tc, config.strata()) \
            if bench else []
        extra_counts[protocol] = len(extra)
        for agent in agents:
            for group in (specs, extra):
                records.extend(play(envs, group, agent, tc, config.episode_mode, tasks))
    rows = episodes_table(records, _strata_column(envs, records, config))
    return SceneEpisodes(env.scene, tuple(specs), rows, extra_counts, seen_types(env), env.split)


def episodes_in_order(results: Sequence[SceneEpisodes]) -> pa.Table:
    """The episode table: every scene's rows in scene order (the order
    ``episodes.parquet`` is written in, scene by scene)."""
    if not results:
        return EPISODE_SCHEMA.empty_table()
    return pa.concat_tables([r.rows for r in results]).combine_chunks()


# -- gathering -------------------------------------------------------------------------
class LazyEnvs(dict[str, SceneEnv]):
    """The source's environments, each built on first use (the examples replay a few)."""

    def __init__(self, source: SceneSource) -> None:
        super().__init__()
        self.source = source

    def __missing__(self, name: str) -> SceneEnv:
        env = self[name] = self.source.env(name)
        return env


def assemble_single(results: Sequence[SceneEpisodes], plan: SinglePlan, embeddings: Mapping[str, Embedding],
                    envs: Mapping[str, SceneEnv], with_prior: bool) -> NavResult:
    """The :class:`NavResult` of every scene's :class:`SceneEpisodes` (in scene order):
    the episode table, the summaries with their seeded statistics, the coverage, the
    examples (replayed on ``envs``) and each model's nearest types."""
    config = plan.config
    agents = single_agents(plan)
    similarity = agents.similarity
    specs = [s for r in results for s in r.specs]
    log.info("nav_eval: %d scenes, %d episodes per agent and protocol", len(results), len(specs))
    log.info("nav_eval: hard supplement %s episodes per agent",
             {p: sum(r.hard_extra[p] for r in results) for p in config.protocols})
    bench = config.episode_mode == "independent"
    table = episodes_in_order(results)
    df = table.to_pandas()
    paper_agents = [a.name for a in similarity] + list(config.baselines)
    paper = df[(df["episode_set"] == BASE_SET) & df["embedding"].isin(paper_agents)]
    units = {p: config.unit(p, plan.cell_size) for p in config.protocols}
    summary = summarize(paper.drop(columns=["episode_set", "stratum"]), units, config.bootstrap_samples,
                        config.confidence, config.seed)
    summary["config"] = config.recorded()
    summary["grid_size"] = plan.cell_size
    summary["episodes_per_agent_protocol"] = len(specs)
    summary["scenes"] = len(results)
    metrics: dict[str, Any] = {}
    if bench:
        priors = [a.name for a in similarity] + ([CONTEXT] if plan.context is not None else [])
        roles = Roles(tuple(priors), {name: inverted_name(name) for name in priors},
                      cooccurrence=COOCCURRENCE_PRIOR if with_prior else None,
                      floor_seeds=tuple(n for n in map(fixed_random_name, range(config.floor_seeds))
                                        if n in plan.static_controls),
                      static_ceiling=TYPE_ORACLE_PRIOR if TYPE_ORACLE_PRIOR in plan.static_controls else None,
                      model_seeds={m: a for m, a in plan.model_seeds.items() if m in priors})
        strata_definition = {
            "hard_min_nodes": config.hard_min_nodes, "hard_min_metres": config.hard_min_metres,
            "hard_starts_per_pair": config.hard_starts_per_pair, "starts_per_pair": config.starts_per_pair,
            "visible_area_threshold": config.visible_area_threshold,
        }
        summary["benchmark"] = benchmark_summary(
            df, roles, {p: "nodes" if units[p] == 1.0 else "metres" for p in config.protocols},
            config.benchmark(), strata_definition, {r.scene: r.split for r in results})
        metrics = headline_metrics(summary["benchmark"])
    else:
        summary["benchmark"] = {"skipped": "nav.episode_mode is chained: the episodes differ between agents, "
                                           "so strata, controls and paired statistics are not computed"}
    examples = {}
    for agent in similarity:
        ex = _example(envs, df, agent, config)
        if ex is not None:
            examples[agent.name] = ex
    candidates = sorted(set(vocabulary.query_types()))
    played = sorted({s.query for s in specs})
    similar: dict[str, Any] = {"k": SIMILAR_K, "candidates": "the paper's query types", "models": {}}
    for name in sorted(plan.models):
        similar["models"][name] = {q: most_similar_types(plan.models[name].similarity_to_many, q, candidates)
                                   for q in played}
    if with_prior and plan.prior is not None:
        similar["models"][COOCCURRENCE_PRIOR] = {q: most_similar_types(plan.prior.similarity_to_many, q, candidates)
                                                 for q in played}
    coverage = coverage_of(embeddings, {r.scene: r.seen for r in results}, specs)
    return NavResult(table, json_safe(summary), coverage, examples, specs, json_safe(metrics), json_safe(similar))


def json_safe(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
