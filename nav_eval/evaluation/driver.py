"""The nav_eval driver: the whole evaluation, one scene at a time. One plan for every
scene (:func:`scene_plan`), one pure work item per scene that plays its single-object
episodes and its multi-object and sequential tasks (:func:`evaluate_scene`), mapped
over the scenes, and the driver that gathers them (:func:`evaluate_all`).

Work items are scenes: a scene's environment (its grids and all-pairs shortest
paths) is built once and serves every agent, protocol and task of the scene, and
the episodes, supplements and task draws are seeded per scene
(:func:`nav_eval.evaluation.episodes.scene_rng`), so a scene's results do not depend on which
other scenes ran, where, or in which order. The inputs every scene reads go to the
mapper as ``shared``: the scene tables and the sight table
(:class:`nav_eval.core.env.NavTables`, Arrow) and a plan holding the configs and every
prior's similarities (numpy matrices computed here once; the type-oracle control's
from every evaluated scene's type geodesics, themselves a first mapped pass over the
scenes, :func:`control_matrices`). Each scene returns its rows as Arrow tables; the
driver hands them to the stage's sink in scene order as they arrive (the episode
tables are those rows one scene after the other) and computes every statistic that
draws random numbers (bootstrap, sign-flip) itself, with fixed seeds: the outputs are
the same bytes for any mapper, executor and number of workers.

The mapper comes bound to where and on how many workers it runs
(:mod:`nav_eval.evaluation.mapping`): the library never chooses a worker count.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pyarrow as pa

from kg import vocabulary
from nav_eval.benchmark.controls import (
    TYPE_ORACLE_PRIOR,
    CooccurrencePrior,
    cooccurrence_prior,
    fixed_random_name,
    fixed_random_similarity,
    scene_type_geodesics,
    type_oracle_prior,
)
from nav_eval.benchmark.summary import model_seed_agents, seed_agent_name
from nav_eval.choices import EVALUATED_SPLITS
from nav_eval.config import NavConfig, TasksConfig
from nav_eval.core.agents import SimilarityMatrix
from nav_eval.core.env import BuiltEnvs, SceneEnv, SceneSource
from nav_eval.evaluation.context_agent import DecisionScorer
from nav_eval.evaluation.mapping import Mapper, Progress, map_here
from nav_eval.evaluation.single import (
    Embedding,
    LazyEnvs,
    NavResult,
    SceneEpisodes,
    SinglePlan,
    assemble_single,
    play_single_scene,
    single_plan,
)
from nav_eval.tasks.evaluation import (
    EpisodeIds,
    SceneTasks,
    TaskPlan,
    TaskResult,
    assemble_tasks,
    play_task_scene,
    task_table,
)

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)
#: rows of a row group of ``episodes.parquet`` and ``task_episodes.parquet`` (the last
#: row group: the rest), so the files' bytes do not depend on how the scenes arrived
ROW_GROUP_ROWS = 1 << 17
#: ``sink(episode_rows, task_rows)``: one scene's rows of ``episodes.parquet`` and of
#: ``task_episodes.parquet`` (None: the tasks are not played), handed over in scene
#: order as the scenes arrive (the stage writes them away: the library writes no file)
RowSink = Callable[[pa.Table, "pa.Table | None"], None]


# -- the plan ------------------------------------------------------------------------------
def scene_source(envs: Sequence[SceneEnv] | SceneSource) -> SceneSource:
    """A list of environments as a :class:`nav_eval.core.env.SceneSource` (a source as itself)."""
    if isinstance(envs, Sequence):
        return BuiltEnvs(tuple(envs))
    return envs


def split_scenes(source: SceneSource, split: str) -> list[str]:
    """The source's scenes of the evaluated split ``nav.split``, in order."""
    keep = EVALUATED_SPLITS[split]
    return [name for name, _, s in source.scenes if s in keep]


def candidate_types(source: SceneSource, queries: Sequence[str]) -> list[str]:
    """Every type a scene's objects may have (the source's) and every query type:
    the columns of the similarity matrices."""
    return sorted(set(queries) | source.object_types)


def similarity_matrices(embeddings: Mapping[str, Embedding], queries: Sequence[str], names: Sequence[str],
                        ) -> dict[str, SimilarityMatrix]:
    return {name: SimilarityMatrix.of(embeddings[name].similarity_to_many, queries, names)
            for name in sorted(embeddings)}


def prior_matrix(prior: CooccurrencePrior | None, queries: Sequence[str],
                 source: SceneSource) -> SimilarityMatrix | None:
    """The cooccurrence prior's :class:`nav_eval.core.agents.SimilarityMatrix` (None without one)."""
    if prior is None:
        return None
    return SimilarityMatrix.of(prior.similarity_to_many, queries, candidate_types(source, queries))


def control_matrices(config: NavConfig, source: SceneSource, names: Sequence[str], queries: Sequence[str],
                     mapper: Mapper | None = None) -> dict[str, SimilarityMatrix]:
    """The static controls' similarities (the independent mode only, else none): the
    fixed-random floor's ``nav.floor_seeds`` tables and the type-oracle prior, measured
    on the evaluated scenes ``names`` (their type geodesics mapped per scene like the
    episodes: the same values on any mapper). In report order."""
    if config.episode_mode != "independent":
        return {}
    columns = candidate_types(source, queries)
    out = {fixed_random_name(k): SimilarityMatrix.of(fixed_random_similarity(config.seed, k), queries, columns)
           for k in range(config.floor_seeds)}
    geodesics = list((mapper or map_here)(scene_type_geodesics, list(names), shared={"scenes": source}))
    oracle = type_oracle_prior(dict(zip(names, geodesics)))
    out[TYPE_ORACLE_PRIOR] = SimilarityMatrix.of(oracle.similarity_to_many, queries, columns)
    return out


@dataclass(frozen=True, eq=False)
class ScenePlan:
    """What every scene's work reads besides the scene: the single-object plan and
    the tasks' (None: not played)."""

    single: SinglePlan
    tasks: TaskPlan | None = None


def scene_plan(source: SceneSource, names: Sequence[str], embeddings: Mapping[str, Embedding], config: NavConfig,
               tasks: TasksConfig | None = None, relations: pd.DataFrame | None = None, *,
               mapper: Mapper | None = None, context: DecisionScorer | None = None,
               seed_embeddings: Mapping[str, Mapping[int, Embedding]] | None = None) -> ScenePlan:
    """The plan of the evaluation of the scenes ``names`` of ``source``: every
    embedding's similarities over the query types and the source's types, the
    cooccurrence prior's (``relations``: the rows of relations.parquet; without them
    that control is left out), the static controls' (:func:`control_matrices`, mapped
    over ``names``), the retraining seeds' tables of ``seed_embeddings`` (single-object
    only) and, when ``tasks`` has one enabled, the tasks' plan."""
    queries = tuple(vocabulary.query_types())
    matrices = similarity_matrices(embeddings, queries, candidate_types(source, queries))
    prior = cooccurrence_prior(relations, config.cooccurrence_room_weight) if relations is not None else None
    prior_sims = prior_matrix(prior, queries, source)
    seeds = {m: t for m, t in (seed_embeddings or {}).items() if m in embeddings and t}
    seed_tables = {seed_agent_name(m, s): table for m, t in seeds.items() for s, table in t.items()}
    statics = {**control_matrices(config, source, names, queries, mapper),
               **similarity_matrices(seed_tables, queries, candidate_types(source, queries))}
    single = single_plan(config, matrices, queries, prior_sims, source.cell_size, statics, context,
                         model_seed_agents({m: list(t) for m, t in seeds.items()}))
    more = TaskPlan(config, tasks, queries, matrices, prior_sims, context) \
        if tasks is not None and tasks.enabled else None
    return ScenePlan(single, more)


# -- one scene -----------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneResult:
    single: SceneEpisodes
    tasks: SceneTasks | None


def evaluate_scene(scene: str, *, scenes: SceneSource, plan: ScenePlan) -> SceneResult:
    """Everything of one scene: its environment built once, its single-object episodes
    (:func:`nav_eval.evaluation.single.play_single_scene`) and its tasks
    (:func:`nav_eval.tasks.evaluation.play_task_scene`). Pure: the result depends only on the
    scene's rows and the plan."""
    env: SceneEnv = scenes.env(scene)
    return SceneResult(play_single_scene(env, plan.single),
                       play_task_scene(env, plan.tasks) if plan.tasks is not None else None)


# -- the driver ----------------------------------------------------------------------------
def evaluate_all(all_envs: Sequence[SceneEnv] | SceneSource, embeddings: Mapping[str, Embedding], config: NavConfig,
                 tasks: TasksConfig | None = None, relations: pd.DataFrame | None = None, *,
                 mapper: Mapper | None = None, progress: Progress | None = None,
                 context: DecisionScorer | None = None, sink: RowSink | None = None,
                 seed_embeddings: Mapping[str, Mapping[int, Embedding]] | None = None,
                 ) -> tuple[NavResult, TaskResult | None]:
    """Play every agent on every protocol on the scenes of ``config.split``: one
    :class:`nav_eval.core.agents.SimilarityAgent` per embedding (by name) and the
    baselines of ``config.baselines``; in the independent mode also the controls
    (``relations`` for the cooccurrence prior; ``context``: the contextual prior's
    scorer, played with its inversion) on the base episodes and the hard
    supplement; and, when ``tasks`` has one enabled, the multi-object and
    sequential tasks (else the second result is None).

    ``all_envs``: the environments, or a :class:`nav_eval.core.env.SceneSource` (the
    stage's :class:`nav_eval.core.env.NavTables`). Each scene is one
    :func:`evaluate_scene` through ``mapper`` (default :func:`nav_eval.evaluation.mapping.map_here`;
    ``progress`` is handed to it); each scene's rows of both tables go to ``sink`` as
    they arrive, in scene order (the tables are those rows one scene after the
    other); the statistics are computed here from the gathered rows, so the result
    does not depend on where the scenes ran. ``seed_embeddings``: a retrained model's
    tables of its retraining seeds (model -> seed -> table), each played as an agent of
    the single-object benchmark on the same episodes and pooled with the model
    (:func:`nav_eval.benchmark.summary.model_seed_agents`)."""
    t0 = time.perf_counter()
    source = scene_source(all_envs)
    names = split_scenes(source, config.split)
    plan = scene_plan(source, names, embeddings, config, tasks, relations, mapper=mapper, context=context,
                      seed_embeddings=seed_embeddings)
    t1 = time.perf_counter()
    scenes: list[SceneEpisodes] = []
    tasks_of: list[SceneTasks] = []
    task_rows: list[pa.Table] = []
    ids = EpisodeIds()
    for r in (mapper or map_here)(evaluate_scene, names, shared={"scenes": source, "plan": plan}, progress=progress):
        scenes.append(r.single)
        numbered = None
        if r.tasks is not None:
            tasks_of.append(r.tasks)
            numbered = ids(r.tasks)
            task_rows.append(numbered)
        if sink is not None:
            sink(r.single.rows, numbered)
    t2 = time.perf_counter()
    single = plan.single
    nav = assemble_single(scenes, single, embeddings, LazyEnvs(source), single.prior is not None)
    t3 = time.perf_counter()
    more = None
    if plan.tasks is not None:
        table = pa.concat_tables(task_rows).combine_chunks() if task_rows else task_table([])
        more = assemble_tasks(tasks_of, plan.tasks, table)
    log.info("nav_eval: plan %.1f s, %d scenes played in %.1f s, gathered and summarised in %.1f s "
             "(single-object %.1f s, tasks %.1f s)", t1 - t0, len(names), t2 - t1, time.perf_counter() - t2,
             t3 - t2, time.perf_counter() - t3)
    return nav, more
