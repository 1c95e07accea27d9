"""The whole nav_eval evaluation, one scene at a time: the single-object episodes and
the multi-object and sequential tasks of a scene in one pure function
(:func:`evaluate_scene`), mapped over the scenes, and the driver that gathers them
(:func:`evaluate_all`).

Work items are scenes: a scene's environment (its grids and all-pairs shortest
paths) is built once and serves every agent, protocol and task of the scene, and
the episodes, supplements and task draws are seeded per scene, so a scene's
results do not depend on which other scenes ran, where, or in which order. The
inputs every scene reads go to the mapper as ``shared``: the scene tables and the
sight table (:class:`nav_eval.env.NavTables`, Arrow) and a plan holding the
configs and every prior's similarities (numpy matrices computed here once; the
type-oracle control's from every evaluated scene's type geodesics, themselves a
first mapped pass over the scenes, :func:`nav_eval.evaluate.control_matrices`). Each
scene returns its rows as Arrow tables; the driver puts them in the evaluation's
order and computes every statistic that draws random numbers (bootstrap,
sign-flip) itself, with the seeds it always used: the outputs are the same bytes
for any mapper, executor and number of workers.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from kg import vocabulary
from nav_eval.config import NavConfig, TasksConfig
from nav_eval.context_agent import DecisionScorer
from nav_eval.controls import cooccurrence_prior
from nav_eval.env import SceneEnv, SceneSource
from nav_eval.evaluate import (
    Embedding,
    LazyEnvs,
    NavResult,
    SceneEpisodes,
    SinglePlan,
    assemble_single,
    candidate_types,
    control_matrices,
    play_single_scene,
    prior_matrix,
    scene_source,
    similarity_matrices,
    single_plan,
    split_scenes,
)
from nav_eval.mapping import Mapper, Progress, map_here
from nav_eval.task_eval import SceneTasks, TaskPlan, TaskResult, assemble_tasks, play_task_scene, task_plan

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ScenePlan:
    """What every scene's work reads besides the scene: the single-object plan and
    the tasks' (None: not played)."""

    single: SinglePlan
    tasks: TaskPlan | None = None


@dataclass(frozen=True)
class SceneResult:
    single: SceneEpisodes
    tasks: SceneTasks | None


def evaluate_scene(scene: str, *, scenes: SceneSource, plan: ScenePlan) -> SceneResult:
    """Everything of one scene: its environment built once, its single-object episodes
    (:func:`nav_eval.evaluate.play_single_scene`) and its tasks
    (:func:`nav_eval.task_eval.play_task_scene`). Pure: the result depends only on the
    scene's rows and the plan."""
    env: SceneEnv = scenes.env(scene)
    return SceneResult(play_single_scene(env, plan.single),
                       play_task_scene(env, plan.tasks) if plan.tasks is not None else None)


def evaluate_all(all_envs: Sequence[SceneEnv] | SceneSource, embeddings: Mapping[str, Embedding], config: NavConfig,
                 tasks: TasksConfig | None = None, relations: pd.DataFrame | None = None, *,
                 mapper: Mapper | None = None, workers: int = 1, processes: bool = False,
                 progress: Progress | None = None, context: DecisionScorer | None = None,
                 ) -> tuple[NavResult, TaskResult | None]:
    """:func:`nav_eval.evaluate.evaluate` and, when ``tasks`` has one enabled,
    :func:`nav_eval.task_eval.evaluate_tasks`, with the same results, from one pass
    over the scenes through ``mapper`` (default :func:`nav_eval.mapping.map_here`;
    ``workers``, ``processes`` and ``progress`` are handed to it); ``context``: the
    contextual prior's scorer, played with its inversion beside the controls."""
    t0 = time.perf_counter()
    source = scene_source(all_envs)
    queries = tuple(vocabulary.query_types())
    matrices = similarity_matrices(embeddings, queries, candidate_types(source, queries))
    prior = cooccurrence_prior(relations, config.cooccurrence_room_weight) if relations is not None else None
    prior_sims = prior_matrix(prior, queries, source)
    names = split_scenes(source, config.split)
    single = single_plan(config, matrices, queries, prior_sims, source.cell_size,
                         control_matrices(config, source, names, queries, mapper, workers, processes), context)
    plan = ScenePlan(single, task_plan(config, tasks, matrices, queries, prior_sims)
                     if tasks is not None and tasks.enabled else None)
    shared: dict[str, Any] = {"scenes": source, "plan": plan}
    t1 = time.perf_counter()
    results: list[SceneResult] = (mapper or map_here)(evaluate_scene, names, shared=shared, workers=workers,
                                                      progress=progress, processes=processes)
    t2 = time.perf_counter()
    nav = assemble_single([r.single for r in results], single, embeddings, LazyEnvs(source), single.prior is not None)
    t3 = time.perf_counter()
    more = None
    if plan.tasks is not None:
        more = assemble_tasks([r.tasks for r in results if r.tasks is not None], plan.tasks)
    log.info("nav_eval: plan %.1f s, %d scenes played in %.1f s, gathered and summarised in %.1f s "
             "(single-object %.1f s, tasks %.1f s)", t1 - t0, len(names), t2 - t1, time.perf_counter() - t2,
             t3 - t2, time.perf_counter() - t3)
    return nav, more
