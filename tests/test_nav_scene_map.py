"""nav_eval one scene at a time (nav_eval.evaluation.driver): the per-scene work, mapped
serially, on threads or on the pipeline's local process pool, gives exactly what the
loop over every agent and every scene gives (the evaluation before it was split by
scene), and the Arrow scene tables build the environments build_scene_envs builds.

Real iTHOR scenes (one a split grid) with the occlusion-free stand-in sight, the
paper's released vectors and the real relations. The stage on Ray and on processes is
tests/test_ray_executor.py's.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kg.vocabulary import query_types
from nav_eval.benchmark.controls import cooccurrence_prior
from nav_eval.config import MultiConfig, NavConfig, SequentialConfig, TasksConfig
from nav_eval.core.env import SceneEnv, build_scene_envs, nav_tables
from nav_eval.core.metrics import episodes_table
from nav_eval.evaluation.driver import control_matrices, evaluate_all, prior_matrix, similarity_matrices, split_scenes
from nav_eval.evaluation.episodes import make_episodes, make_hard_episodes, play
from nav_eval.evaluation.single import _strata_column, single_agents, single_plan
from nav_eval.tasks.evaluation import (
    MULTI,
    SEQUENTIAL,
    make_agents,
    make_priors,
    make_target_specs,
    play_scene,
    task_table,
)
from pipeline.executor import LocalExecutor
from tests.support.nav_standin import standin_visibility

SCENES = ["FloorPlan21", "FloorPlan226", "FloorPlan204", "FloorPlan327", "FloorPlan428"]  # 204: a split grid
TASKS = TasksConfig(MultiConfig(True, (2, 3), 3), SequentialConfig(True, 3, 3))


@pytest.fixture(scope="module")
def real(ithor_scenes: Path, ithor_relations: Path, shared_data: Path, tmp_path_factory: pytest.TempPathFactory,
         ) -> dict[str, Any]:
    from models.store import load_embeddings
    from models.store.formats import import_vectors

    root = tmp_path_factory.mktemp("scene-map-store")
    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=root)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=root)
    frames = {n: pd.read_parquet(ithor_scenes / f"{n}.parquet") for n in ("scenes", "objects", "reachable")}
    vis = standin_visibility(frames["objects"], frames["reachable"], query_types())
    envs = build_scene_envs(frames["scenes"], frames["objects"], frames["reachable"], vis, query_types(), 0.01,
                            scene_names=SCENES)
    arrow = {n: pa.Table.from_pandas(f, preserve_index=False) for n, f in frames.items()}
    tables = nav_tables(arrow["scenes"], arrow["objects"], arrow["reachable"],
                        pa.Table.from_pandas(vis, preserve_index=False), query_types(), 0.01, scene_names=SCENES)
    return {"envs": envs, "tables": tables, "relations": pd.read_parquet(ithor_relations / "relations.parquet"),
            "embs": {n: load_embeddings(n, root=root) for n in ("reference-graph", "reference-robocse")}}


def _on_two(processes: bool) -> Any:
    """The pipeline's local executor bound to 2 workers: threads, or processes."""
    def mapper(fn, items, *, shared, progress=None):  # noqa: ANN001, ANN202
        return LocalExecutor().map(fn, items, shared, 2, progress, processes=processes)
    return mapper


@pytest.mark.slow
def test_scene_tables_build_the_same_environments(real: dict[str, Any]) -> None:
    tables = real["tables"]
    assert [name for name, _, _ in tables.scenes] == SCENES
    for env in real["envs"]:
        got: SceneEnv = tables.env(env.scene)
        assert (got.scene, got.room_type, got.split) == (env.scene, env.room_type, env.split)
        assert got.objects.ids == env.objects.ids and got.objects.types == env.objects.types
        for name in ("cells", "area", "seen_px", "obj_dist2", "obj_cell"):
            a, b = getattr(got, name), getattr(env, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert np.array_equal(got.objects.xz, env.objects.xz) and got.visible == env.visible
        for acc, grid in env.grids.items():
            assert np.array_equal(got.grids[acc].dist, grid.dist) and np.array_equal(got.grids[acc].component,
                                                                                     grid.component)


def _loop_over_agents(envs: list[SceneEnv], embs: dict, nav: NavConfig, relations: pd.DataFrame) -> pa.Table:
    """The single-object episode table as one loop over the agents playing every scene,
    its rows then put scene by scene (a stable sort on the scene's place)."""
    queries = tuple(query_types())
    names = sorted(set(queries))
    prior = cooccurrence_prior(relations, nav.cooccurrence_room_weight) if nav.episode_mode == "independent" else None
    source = real_source(envs)
    plan = single_plan(nav, similarity_matrices(embs, queries, names), queries, prior_matrix(prior, queries, source),
                       source.cell_size, control_matrices(nav, source, split_scenes(source, nav.split), queries))
    by_name = {e.scene: e for e in envs}
    specs = make_episodes(envs, queries, nav.starts_per_pair, nav.seed)
    records: list[Any] = []
    tasks: dict = {}
    for protocol in nav.protocols:
        tc = nav.task(protocol)
        extra = make_hard_episodes(envs, specs, nav.hard_starts_per_pair, nav.seed, tc, nav.strata()) \
            if nav.episode_mode == "independent" else []
        for agent in single_agents(plan).all:
            records.extend(play(by_name, specs + extra, agent, tc, nav.episode_mode, tasks))
    table = episodes_table(records, _strata_column(by_name, records, nav))
    place = {e.scene: i for i, e in enumerate(envs)}
    order = np.argsort([place[str(s)] for s in table.column("scene").to_pylist()], kind="stable")
    return table.take(pa.array(order))


def _same(a: pa.Table, b: pa.Table) -> bool:
    """Same schema and values, a nan equal to a nan in the same cell (Arrow's equals
    says nan != nan; an unreachable episode's l is nan)."""
    return a.schema.equals(b.schema) and a.num_rows == b.num_rows and a.to_pandas().equals(b.to_pandas())


def real_source(envs: list[SceneEnv]) -> Any:
    from nav_eval.core.env import BuiltEnvs

    return BuiltEnvs(tuple(envs))


@pytest.mark.parametrize("mode", ["independent", "chained"])
@pytest.mark.slow
def test_scene_by_scene_is_the_loop_over_every_agent_and_scene(real: dict[str, Any], mode: str) -> None:
    nav = NavConfig(split="all", episode_mode=mode, bootstrap_samples=30, permutation_samples=30)
    expected = _loop_over_agents(real["envs"], real["embs"], nav, real["relations"])
    got, _ = evaluate_all(real["envs"], real["embs"], nav, relations=real["relations"])
    assert _same(got.episodes, expected)
    assert got.episodes.num_rows > 0 and got.summary["scenes"] == len(SCENES)


@pytest.mark.slow
def test_task_scenes_are_the_loop_over_every_scene(real: dict[str, Any]) -> None:
    envs, embs, relations = real["envs"], real["embs"], real["relations"]
    nav = NavConfig(split="all", bootstrap_samples=30, permutation_samples=30)
    specs = make_target_specs(envs, MULTI, TASKS.multi.n, TASKS.multi.episodes_per_scene, nav.seed,
                              nav.success_distance)
    specs += make_target_specs(envs, SEQUENTIAL, (TASKS.sequential.k,), TASKS.sequential.episodes_per_scene, nav.seed,
                               nav.success_distance)
    agents = make_agents(make_priors(embs, nav.seed, relations, nav.cooccurrence_room_weight), TASKS, nav.policy())
    records = []
    for env in envs:
        records += play_scene(env, [s for s in specs if s.scene == env.scene], agents, nav.protocols, nav.task)
    _, got = evaluate_all(envs, embs, nav, TASKS, relations)
    assert got is not None
    assert _same(got.episodes, task_table(records))
    ids = got.episodes.to_pandas().groupby("episode_type")["episode_id"].agg(["min", "max", "nunique"])
    # numbered across scenes
    assert ids.loc[MULTI, "min"] == 0 and ids.loc[MULTI, "max"] + 1 == ids.loc[MULTI, "nunique"]


@pytest.mark.parametrize("how", ["here", "threads", "processes"])
@pytest.mark.slow
def test_the_driver_gives_the_same_results_on_any_mapper(real: dict[str, Any], how: str) -> None:
    embs, relations = real["embs"], real["relations"]
    nav = NavConfig(split="all", bootstrap_samples=40, permutation_samples=40)
    single, tasks = evaluate_all(real["envs"], embs, nav, TASKS, relations)  # built environments, one by one
    mapper = None if how == "here" else _on_two(how == "processes")
    a, b = evaluate_all(real["tables"], embs, nav, TASKS, relations, mapper=mapper)
    assert b is not None and tasks is not None
    assert _same(a.episodes, single.episodes) and _same(a.coverage, single.coverage)
    assert (a.summary, a.metrics, a.examples, a.similar) == (single.summary, single.metrics, single.examples,
                                                             single.similar)
    assert a.specs == single.specs
    assert _same(b.episodes, tasks.episodes) and b.summary == tasks.summary
    no_tasks = TasksConfig(MultiConfig(enabled=False), SequentialConfig(enabled=False))
    none, off = evaluate_all(real["tables"], embs, nav, no_tasks, relations)
    assert off is None and _same(none.episodes, single.episodes)


def _written(real: dict[str, Any], tmp: Path, workers: int) -> dict[str, str]:
    """The two episode files as the stage's writer writes them from the driver's
    sink (row groups of 1,000 rows: several a scene, and scenes split between them),
    the scenes on the local executor's ``workers`` processes; each file's sha256."""
    import hashlib

    from nav_eval.core.metrics import EPISODE_SCHEMA
    from nav_eval.tasks.evaluation import TASK_EPISODE_SCHEMA
    from stages.nav_eval import RowGroupWriter

    nav = NavConfig(split="all", bootstrap_samples=20, permutation_samples=20)
    tmp.mkdir()
    single = RowGroupWriter(tmp / "episodes.parquet", EPISODE_SCHEMA, 1000)
    tasks = RowGroupWriter(tmp / "task_episodes.parquet", TASK_EPISODE_SCHEMA, 1000)
    calls: list[str] = []

    def sink(rows: pa.Table, task_rows: pa.Table | None) -> None:
        calls.append(str(rows.column("scene")[0]))
        single.write(rows)
        assert task_rows is not None
        tasks.write(task_rows)

    def mapper(fn, items, *, shared, progress=None):  # noqa: ANN001, ANN202
        return LocalExecutor().imap(fn, items, shared, workers, progress, processes=True)

    a, b = evaluate_all(real["tables"], real["embs"], nav, TASKS, real["relations"], mapper=mapper, sink=sink)
    single.close()
    tasks.close()
    assert calls == SCENES and b is not None  # one call a scene, in scene order
    for name, table in (("episodes.parquet", a.episodes), ("task_episodes.parquet", b.episodes)):
        meta = pq.ParquetFile(tmp / name).metadata
        sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
        assert sizes[:-1] == [1000] * (len(sizes) - 1) and 0 < sizes[-1] <= 1000 and sum(sizes) == table.num_rows
        assert _same(pq.read_table(tmp / name), table)  # the file is the driver's table
    return {name: hashlib.sha256((tmp / name).read_bytes()).hexdigest()
            for name in ("episodes.parquet", "task_episodes.parquet")}


@pytest.mark.slow
def test_streamed_episode_files_are_the_same_bytes_on_one_or_two_workers(real: dict[str, Any],
                                                                         tmp_path: Path) -> None:
    assert _written(real, tmp_path / "one", 1) == _written(real, tmp_path / "two", 2)
