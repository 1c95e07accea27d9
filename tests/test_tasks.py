"""The multi-object and sequential tasks: the shortest tour on hand-made grids with a
known optimum, the memory agent and the joint agent's remembered targets on a
hand-made corridor scene, and, on real iTHOR scenes (stand-in sight, the paper's
released vectors), that one target reduces exactly to the single-object episode
and that every leg starts where the previous one ended."""
import itertools
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kg.errors import InputError
from kg.vocabulary import query_types
from nav_eval.benchmark.controls import FIXED_RANDOM, TYPE_ORACLE_PRIOR
from nav_eval.config import MultiConfig, NavConfig, SequentialConfig, TasksConfig
from nav_eval.core.agents import EmbeddingScorer, PolicyConfig
from nav_eval.core.env import SceneEnv, build_scene_env, build_scene_envs
from nav_eval.core.grid import build_grid
from nav_eval.core.task import TaskConfig
from nav_eval.evaluation.driver import evaluate_all
from nav_eval.tasks.evaluation import (
    MULTI,
    SEQUENTIAL,
    TargetsSpec,
    draw_target_sets,
    make_agents,
    make_priors,
    play_scene,
    task_table,
)
from nav_eval.tasks.multi import GREEDY, JOINT, MultiObjectAgent, MultiObjectTask, leg_lengths, shortest_tour
from nav_eval.tasks.priors import SimilarityPrior, joint_scores
from nav_eval.tasks.sequential import MEMORY, NO_MEMORY, SequentialAgent, SequentialTask
from tests.support.nav_standin import standin_visibility

QUERY = {"Apple", "Chair", "DiningTable", "Sofa"}
SIM = {"Chair": 0.95, "DiningTable": 0.9, "Sofa": 0.1, "Apple": 0.2}


# -- the shortest tour -------------------------------------------------------------------
def corridor_cells(n: int = 21) -> np.ndarray:
    return np.stack([np.arange(n) * 0.25, np.zeros(n)], axis=1)


def test_tour_on_a_corridor_takes_the_order_and_instances_worked_out_by_hand() -> None:
    # cells 0..20 in a line, start at 8; A has instances at cells 0 and 18, B at 12.
    # A@0, B: 8 + 12 = 20 hops; A@18, B: 10 + 6 = 16; B, A@18: 4 + 6 = 10 (the optimum);
    # B, A@0: 4 + 12 = 16. Nearest-instance-first (A@0, 8 hops away) would give 20.
    metric = build_grid(corridor_cells(), "metric", 0.25)
    length, cells = shortest_tour(leg_lengths(metric), 8, [np.array([0, 18]), np.array([12])])
    assert length == pytest.approx(10 * 0.25) and cells == (12, 18)
    # seed accounting: each leg counts its plan's nodes (hops + 1): (4 + 1) + (6 + 1)
    seed = build_grid(corridor_cells(), "seed", 0.25)
    length, cells = shortest_tour(leg_lengths(seed), 8, [np.array([0, 18]), np.array([12])])
    assert length == 12.0 and cells == (12, 18)
    # a third target C at cell 20: B(12), A(18), C(20): 4 + 6 + 2 = 12 hops
    length, cells = shortest_tour(leg_lengths(metric), 8, [np.array([0, 18]), np.array([12]), np.array([20])])
    assert length == pytest.approx(12 * 0.25) and cells == (12, 18, 20)
    assert shortest_tour(leg_lengths(metric), 8, [np.array([3]), np.array([], dtype=np.int64)]) == (math.inf, ())


def test_tour_on_an_l_shaped_grid_equals_brute_force_over_every_order_and_cell() -> None:
    # An L of cells (a 6 x 2 block and a 2 x 6 block): diagonals, corners, detours.
    cells = sorted({(x, z) for x in range(6) for z in range(2)} | {(x, z) for x in range(2) for z in range(6)})
    grid = build_grid(np.asarray(cells, dtype=np.float64) * 0.25, "metric", 0.25)
    lengths = leg_lengths(grid)
    rng = np.random.default_rng(5)
    for _ in range(30):
        sizes = rng.integers(1, 4, size=3)
        cut = np.cumsum(sizes)
        goals = np.split(rng.permutation(grid.n)[: cut[-1]], cut[:-1])  # three disjoint goal sets
        start = int(rng.integers(grid.n))
        got, picked = shortest_tour(lengths, start, goals)
        brute = min(
            lengths[start, g[o[0]]] + lengths[g[o[0]], g[o[1]]] + lengths[g[o[1]], g[o[2]]]
            for o in itertools.permutations(range(3)) for g in itertools.product(*goals))
        assert got == pytest.approx(brute, abs=1e-12)
        walk = [start, *picked]
        assert sum(lengths[a, b] for a, b in zip(walk[:-1], walk[1:])) == pytest.approx(got, abs=1e-12)
        assert sorted(i for c in picked for i, g in enumerate(goals) if c in g) == [0, 1, 2]


def test_joint_scores_max_and_softmax() -> None:
    s = np.array([[0.9, 0.1, np.nan], [0.2, 0.8, np.nan]])
    assert joint_scores(s, "max").tolist()[:2] == [0.9, 0.8] and np.isnan(joint_scores(s, "max")[2])
    soft = joint_scores(np.array([[0.5, 0.5], [0.5, 0.0]]), "softmax", 0.1)
    # an object good for both targets scores above one good for one only
    assert soft[0] > soft[1] and soft[0] == pytest.approx(0.5 + 0.1 * math.log(2))
    with pytest.raises(InputError, match="joint_score"):
        joint_scores(s, "mean")


# -- a hand-made corridor scene ----------------------------------------------------------------
def corridor_env() -> SceneEnv:
    """Cells x = 0, 0.25, ..., 4.75 (z = 0). A Sofa at x = 0 and an Apple at x = 4.75
    (both z = 0.5: success cells 0..3 and 16..19), a DiningTable at x = 2.5 and a Chair
    behind the sofa (x = -1; the prior's favourite: a detour). Every cell sees the
    chair, the table and the sofa (5%); the apple is seen (2%) from cells 8..19 only."""
    cells = corridor_cells(20)
    objs = [("Apple|1", "Apple", 4.75, 0.5), ("Chair|1", "Chair", -1.0, 0.0),
            ("DiningTable|1", "DiningTable", 2.5, 0.6), ("Sofa|1", "Sofa", 0.0, 0.5)]
    rows = []
    for c in range(20):
        rows += [(c, "Chair|1", 0.05, 900), (c, "DiningTable|1", 0.05, 900), (c, "Sofa|1", 0.05, 900)]
        if c >= 8:
            rows.append((c, "Apple|1", 0.02, 200))
    vc, vo, va, vp = zip(*rows)
    return build_scene_env("Hand", "LivingRoom", "val", cells, [o[0] for o in objs], [o[1] for o in objs],
                           np.array([[o[2], o[3]] for o in objs]), np.array(vc), list(vo),
                           np.array(va, dtype=np.float32), np.array(vp), QUERY, 0.01, 0.25)


def prior() -> SimilarityPrior:
    return SimilarityPrior("hand", EmbeddingScorer(lambda _q, names: np.array([SIM.get(n, np.nan) for n in names])))


@pytest.mark.parametrize("protocol", ["objectnav", "seed"])
def test_a_memory_agent_that_has_seen_the_next_target_walks_straight_to_it(protocol: str) -> None:
    env = corridor_env()
    cfg = TaskConfig(protocol, "seed" if protocol == "seed" else "metric")
    # leg 0 (Sofa) from cell 10: the start scan shows the sofa, and the apple (seen from
    # cell 10); leg 1 (Apple) starts by the sofa, where the apple is out of sight
    task = SequentialTask.make(env, ("Sofa", "Apple"), 10, cfg)
    memory = SequentialAgent(prior(), MEMORY, PolicyConfig())
    fresh = SequentialAgent(prior(), NO_MEMORY, PolicyConfig())
    mem, new = memory.run(env, task, 0), fresh.run(env, task, 0)
    assert mem.legs[0] == new.legs[0]  # nothing remembered before the first leg
    start, leg = mem.starts[1], mem.legs[1]
    assert start == mem.legs[0].final_cell and env.visible[start] == (1, 2, 3)  # the apple is not in view
    grid = env.grids[cfg.accounting if protocol == "seed" else "metric"]
    assert leg.success and leg.steps == 0 and mem.direct == [False, True] and new.direct == [False, False]
    # no search: the path is the geodesic (seed: the plan's nodes) to the apple, and that is l
    assert leg.p == leg.l == grid.plan_length(start, leg.final_cell)
    if protocol == "objectnav":
        assert leg.final_cell == 16 and leg.p == pytest.approx(13 * 0.25)
    assert new.starts[1] == start and new.legs[1].success and new.legs[1].p > leg.l and new.legs[1].steps > 0


def test_joint_agent_walks_to_the_nearest_target_seen_then_to_the_remembered_one() -> None:
    env = corridor_env()
    cfg = TaskConfig("objectnav", "metric")
    task = MultiObjectTask.make(env, ("Sofa", "Apple"), 10, cfg)
    # the tour: Apple (cell 16, 6 cells) then Sofa (cell 3, 13 cells) = 19 cells; the other order 20
    assert task.l == pytest.approx(19 * 0.25) and task.tour == (16, 3)
    joint = MultiObjectAgent(prior(), JOINT, PolicyConfig()).run(env, task, 0)
    # the start scan shows both: the apple is nearer, the sofa is remembered and walked to directly
    assert joint.success and joint.targets_found == 2 and joint.steps == 0 and joint.p == pytest.approx(task.l)
    assert joint.final_cell == 3 and joint.direct == 1
    greedy = MultiObjectAgent(prior(), GREEDY, PolicyConfig()).run(env, task, 0)
    # the given order: the sofa first, then a search for the apple out of sight
    assert greedy.success and greedy.targets_found == 2 and greedy.p > task.l and greedy.steps > 0


def test_config_errors_name_the_key() -> None:
    with pytest.raises(InputError, match=r"nav\.multi.*unknown key.*\['size'\]"):
        NavConfig.from_params({"multi": {"size": 2}}, 33)
    with pytest.raises(InputError, match=r"nav\.multi\.n"):
        NavConfig.from_params({"multi": {"n": [4]}}, 33)
    with pytest.raises(InputError, match=r"nav\.sequential\.k"):
        NavConfig.from_params({"sequential": {"k": 0}}, 33)
    # nav is parsed once: its nested sections are the tasks' config
    cfg = NavConfig.from_params({"multi": {"n": [2]}, "sequential": {"enabled": False}}, 33).tasks
    assert cfg.multi.n == (2,) and cfg.enabled and cfg.multi.enabled and not cfg.sequential.enabled


# -- real scenes ---------------------------------------------------------------------------------
SCENES = ["FloorPlan21", "FloorPlan226", "FloorPlan204", "FloorPlan327"]  # 204: a split grid


@pytest.fixture(scope="module")
def real(ithor_scenes: Path, ithor_relations: Path, shared_data: Path, tmp_path_factory: pytest.TempPathFactory,
         ) -> tuple[list[SceneEnv], dict, pd.DataFrame]:
    from models.store import load_embeddings
    from models.store.formats import import_vectors

    root = tmp_path_factory.mktemp("tasks-store")
    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=root)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=root)
    embs = {n: load_embeddings(n, root=root) for n in ("reference-graph", "reference-robocse")}
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    envs = build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=SCENES)
    return envs, embs, pd.read_parquet(ithor_relations / "relations.parquet")


COMMON = ["scene", "room_type", "query", "start", "draw", "embedding", "protocol", "success", "p", "l", "spl",
          "steps", "reason", "final_cell"]


@pytest.mark.slow
def test_one_target_is_exactly_the_single_object_episode(real: tuple[list[SceneEnv], dict, pd.DataFrame]) -> None:
    envs, embs, relations = real
    nav = NavConfig(split="all", bootstrap_samples=20, permutation_samples=20, hard_starts_per_pair=0)
    single, _ = evaluate_all(envs, embs, nav, relations=relations)
    rows = single.episodes.to_pandas()
    rows = rows[rows["episode_set"] == "base"][COMMON].reset_index(drop=True)
    agents = make_agents(make_priors(embs, nav.seed, relations, nav.cooccurrence_room_weight), nav.tasks,
                         nav.policy())
    specs = [TargetsSpec(MULTI, i, s.scene, s.room_type, (s.query,), s.start, s.draw)
             for i, s in enumerate(single.specs)]
    by = {e.scene: e for e in envs}
    records = []
    for env in envs:
        records += play_scene(env, [s for s in specs if s.scene == env.scene], type(agents)(agents.multi, []),
                              nav.protocols, nav.task)
    multi = task_table(records).to_pandas()
    assert set(multi["strategy"]) == {GREEDY, JOINT, "oracle"} and len(by) == len(SCENES)
    key = ["protocol", "embedding", "scene", "query", "draw"]
    # The benchmark's static controls (the fixed-random floor's seeds, the type-oracle
    # ceiling) are single-object agents only; every other prior and control, and the
    # oracle, plays both.
    static = {n for n in rows["embedding"] if n.startswith(FIXED_RANDOM) or n == TYPE_ORACLE_PRIOR}
    assert static and not static & set(multi["embedding"])
    rows = rows[~rows["embedding"].isin(static)]
    expected = rows.sort_values(key, kind="stable").reset_index(drop=True)
    assert set(expected["embedding"]) == set(multi["embedding"])
    for strategy in (GREEDY, JOINT, "oracle"):
        got = multi[multi["strategy"] == strategy][COMMON].sort_values(key, kind="stable").reset_index(drop=True)
        if strategy == "oracle":
            want = expected[expected["embedding"] == "oracle"].reset_index(drop=True)
        else:
            want = expected[expected["embedding"] != "oracle"].reset_index(drop=True)
        pd.testing.assert_frame_equal(got.astype(want.dtypes.to_dict()), want, check_exact=True)


@pytest.mark.slow
def test_sequential_legs_start_where_the_previous_leg_ended(real: tuple[list[SceneEnv], dict, pd.DataFrame]) -> None:
    envs, embs, relations = real
    nav = NavConfig(split="all", bootstrap_samples=50, permutation_samples=50)
    cfg = TasksConfig(MultiConfig(True, (2, 3), 4), SequentialConfig(True, 3, 4))
    _, a = evaluate_all(envs, embs, nav, cfg, relations)
    _, b = evaluate_all(envs, embs, nav, cfg, relations)
    assert a is not None and b is not None
    assert a.episodes.equals(b.episodes) and a.summary == b.summary  # deterministic
    df = a.episodes.to_pandas()
    seq = df[df["episode_type"] == SEQUENTIAL]
    assert set(seq["strategy"]) == {NO_MEMORY, MEMORY, "oracle"} and set(seq["leg"]) == {0, 1, 2}
    for _, g in seq.groupby(["embedding", "strategy", "protocol", "episode_id"]):
        g = g.sort_values("leg")
        assert g["leg"].tolist() == [0, 1, 2]
        assert (g["start"].to_numpy()[1:] == g["final_cell"].to_numpy()[:-1]).all()
        assert g["query"].tolist() == g["targets"].iloc[0].split(",")
    # leg 0 is the same search with and without memory; so the memory gain there is 0
    leg0 = seq[seq["leg"] == 0]
    for (_, _), g in leg0[leg0["strategy"] != "oracle"].groupby(["embedding", "protocol"]):
        m = g[g["strategy"] == MEMORY].sort_values("episode_id")
        n = g[g["strategy"] == NO_MEMORY].sort_values("episode_id")
        assert m[["p", "success", "final_cell"]].reset_index(drop=True).equals(
            n[["p", "success", "final_cell"]].reset_index(drop=True))
    # multi-object: every agent plays the same episodes; the oracle walks the tour (p = l)
    multi = df[df["episode_type"] == MULTI]
    per = multi.groupby(["embedding", "strategy", "protocol"])["episode_id"].apply(tuple)
    assert len(set(per)) == 1 and set(multi["n"]) == {2, 3}
    orc = multi[multi["strategy"] == "oracle"]
    assert orc["success"].all() and np.allclose(orc["p"], orc["l"])
    # only the joint and memory agents walk to targets from memory
    assert (multi[multi["strategy"] != JOINT]["direct"] == 0).all()
    assert (seq[seq["strategy"] != MEMORY]["direct"] == 0).all() and seq[seq["strategy"] == MEMORY]["direct"].any()
    assert (multi["targets_found"] <= multi["n"]).all() and (multi["success"] == (multi["targets_found"]
                                                                                   == multi["n"])).all()
    s = a.summary
    g = s["multi"]["protocols"]["objectnav"]["n"]["all"]
    assert {c["prior"] for c in g["comparisons"]} == set(s["priors"])
    assert g["agents"]["oracle"]["SPL"] == 1.0
    leg1 = s["sequential"]["protocols"]["seed"]["legs"]["1"]
    assert {c["prior"] for c in leg1["gains"]} == set(s["priors"])
    assert all(c["SPL_diff"] == 0 for c in s["sequential"]["protocols"]["seed"]["legs"]["0"]["gains"])


def test_target_sets_are_drawn_deterministically_among_types_both_protocols_can_solve(
        real: tuple[list[SceneEnv], dict, pd.DataFrame]) -> None:
    envs, _, _ = real
    split = next(e for e in envs if e.scene == "FloorPlan204")
    for env in envs:
        draws = draw_target_sets(env, query_types(), 3, 10, 33, MULTI, 1.0)
        assert draws == draw_target_sets(env, query_types(), 3, 10, 33, MULTI, 1.0) and len(draws) == 10
        for targets, start in draws:
            assert len(set(targets)) == 3
            for protocol in ("seed", "objectnav"):
                task = MultiObjectTask.make(env, targets, start, TaskConfig(protocol, "seed"))
                assert not task.invalid and math.isfinite(task.l)
    assert len(set(split.grids["metric"].component.tolist())) > 1


@pytest.mark.slow
def test_stage_with_the_tasks_on_adds_their_files_and_changes_no_single_object_byte(
        tmp_path: Path, ithor_scenes: Path, ithor_relations: Path, shared_data: Path) -> None:
    import json
    import shutil

    import pyarrow.parquet as pq
    import yaml

    from models.store.formats import import_vectors
    from pipeline.stage import StageContext
    from stages.nav_eval import run
    from tests.conftest import ROOT

    keep = ["FloorPlan21", "FloorPlan226", "FloorPlan327", "FloorPlan428"]  # val / test scenes
    (tmp_path / "data" / "scenes").mkdir(parents=True)
    for name in ("scenes", "objects", "reachable"):
        t = pd.read_parquet(ithor_scenes / f"{name}.parquet")
        t[t["scene"].isin(keep)].to_parquet(tmp_path / "data" / "scenes" / f"{name}.parquet")
    objects = pd.read_parquet(tmp_path / "data" / "scenes" / "objects.parquet")
    reachable = pd.read_parquet(tmp_path / "data" / "scenes" / "reachable.parquet")
    (tmp_path / "data" / "visibility").mkdir(parents=True)
    standin_visibility(objects, reachable, query_types()).to_parquet(tmp_path / "data" / "visibility" /
                                                                      "visibility.parquet")
    shutil.copytree(ithor_relations, tmp_path / "data" / "relations")
    store = tmp_path / "artifacts" / "embeddings"
    import_vectors("spatialembeddings-graph", shared_data / "spatialembeddings", "reference-graph", root=store)
    (tmp_path / "artifacts" / "export_manifest.json").write_text('{"versions": []}')
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["nav"].update(bootstrap_samples=100, permutation_samples=200)
    assert params["nav"]["multi"]["enabled"] is True and params["nav"]["sequential"]["enabled"] is True  # run all's
    params["nav"]["multi"]["enabled"] = params["nav"]["sequential"]["enabled"] = False
    out = tmp_path / "artifacts" / "nav_eval"

    def files() -> dict[str, bytes]:
        return {p.name: p.read_bytes() for p in out.iterdir()}

    run(StageContext(root=tmp_path, params=params))
    off = files()
    assert "task_episodes.parquet" not in off and "task_summary.json" not in off
    shutil.rmtree(out)
    params["nav"]["multi"].update(enabled=True, episodes_per_scene=3)
    params["nav"]["sequential"].update(enabled=True, episodes_per_scene=3)
    run(StageContext(root=tmp_path, params=params))
    on = files()
    assert set(on) == set(off) | {"task_episodes.parquet", "task_summary.json"}
    assert all(on[name] == off[name] for name in off)  # episodes, summary, metrics, ...: the same bytes
    ep = pq.read_table(out / "task_episodes.parquet")
    assert ep.schema.names[:3] == ["episode_type", "episode_id", "leg"]
    df = ep.to_pandas()
    assert set(df["episode_type"]) == {MULTI, SEQUENTIAL} and set(df["scene"]) == set(keep)
    # 4 scenes x (3 per n = 2, 3 + 3 sequences) episodes, every agent, both protocols
    agents = df.groupby("episode_type")[["embedding", "strategy"]].apply(lambda g: len(g.drop_duplicates()))
    assert agents[MULTI] == agents[SEQUENTIAL] == 2 * 5 + 1  # (graph, inverted, cooccurrence, random, oracle prior) x 2
    summary = json.loads((out / "task_summary.json").read_text())
    assert summary["embeddings"] == ["reference-graph"] and summary["config"]["multi"]["n"] == [2, 3]
