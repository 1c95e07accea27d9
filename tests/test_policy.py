"""Algorithm 1 on a hand-made corridor scene whose accounting is worked out by hand."""

from collections.abc import Iterable, Mapping

import numpy as np
import pytest

from kg.errors import InputError
from nav_eval.core.agents import (
    BASELINES,
    EmbeddingScorer,
    EpisodeResult,
    OracleAgent,
    PolicyConfig,
    RandomAgent,
    SimilarityAgent,
    baseline_agent,
)
from nav_eval.core.env import SceneEnv, build_scene_env
from nav_eval.core.task import ObjectNavTask, SeedTask, Task, TaskConfig, make_task

QUERY = {"Apple", "DiningTable", "Sofa", "Chair"}


#: (object_id, object_type, x, z) and (cell, object_id, area fraction, visible pixels)
Obj = tuple[str, str, float, float]
VisRow = tuple[int, str, float, int]


def corridor_env(extra_objects: Iterable[Obj] = (), vis_rows: list[VisRow] | None = None,
                 threshold: float = 0.01) -> SceneEnv:
    """Cells x = 0, 0.25, ..., 4.75 (z = 0). Apple on a DiningTable at x = 4, z = 0.6;
    Sofa at x = -1. Cells 0..9 see table and sofa (5%), the apple tiny (0.2%, 20 px);
    cells 10..19 see the apple at 2%."""
    cells = np.stack([np.arange(20) * 0.25, np.zeros(20)], axis=1)
    objs = [("Apple|4|1|0.6", "Apple", 4.0, 0.6), ("DiningTable|4|0|0.5", "DiningTable", 4.0, 0.5),
            ("Sofa|-1|0|0", "Sofa", -1.0, 0.0), *extra_objects]
    if vis_rows is None:
        vis_rows = []
        for c in range(20):
            vis_rows += [(c, "DiningTable|4|0|0.5", 0.05, 900), (c, "Sofa|-1|0|0", 0.05, 900)]
            vis_rows.append((c, "Apple|4|1|0.6", 0.002 if c < 10 else 0.02, 20 if c < 10 else 200))
    vc, vo, va, vp = zip(*vis_rows) if vis_rows else ((), (), (), ())
    return build_scene_env(
        "Hand", "LivingRoom", "val", cells, [o[0] for o in objs], [o[1] for o in objs],
        np.array([[o[2], o[3]] for o in objs]), np.array(vc, dtype=np.int64), list(vo),
        np.array(va, dtype=np.float32), np.array(vp, dtype=np.int64), QUERY, threshold, 0.25)


SIM = {"DiningTable": 0.9, "Sofa": 0.1, "Chair": 0.5, "Apple": 1.0}


def agent(sim: Mapping[str, float] = SIM, mode: str = "fraction", factor: float = 10.0) -> SimilarityAgent:
    scorer = EmbeddingScorer(lambda _query, names: np.array([sim.get(n, np.nan) for n in names]))
    return SimilarityAgent("hand", scorer, PolicyConfig(5, mode, factor))


def play(env: SceneEnv, protocol: str = "seed", accounting: str = "seed", mode: str = "fraction", sq: float = 5.0,
         factor: float = 10.0, record: bool = True, sim: Mapping[str, float] = SIM) -> tuple[Task, EpisodeResult]:
    task = make_task(env, "Apple", 0, TaskConfig(protocol, accounting, 1.0, sq))
    return task, agent(sim, mode, factor).run(env, task, 0, record=record)


def test_seed_fraction_reference_accounting() -> None:
    env = corridor_env()
    task, r = play(env)
    assert isinstance(task, SeedTask)
    assert task.l == 17  # A* nodes from cell 0 to cell 16 (nearest the apple)
    # moves: 0->3 (+3), 3->5 (+2), 5->7 (+2), 7->9 (+2), 9->10 (+1); the check on the
    # position before the last move (x = 2.25: 1.75^2 + 0.6^2 <= 5) finds it: + 8 nodes 9->16
    assert r.success and r.steps == 5 and r.p == 18 and r.reason == "success"
    assert [c for c, _ in r.trajectory] == [0, 3, 5, 7, 9]
    assert {env.objects.ids[s] for _, s in r.trajectory} == {"DiningTable|4|0|0.5"}


def test_seed_scan_success_without_distance_check() -> None:
    env = corridor_env()
    _, r = play(env, sq=0.0)
    # at cell 10 the apple passes the 1% threshold: + 7 nodes (10 -> 16)
    assert r.success and r.steps == 5 and r.p == 10 + 7


def test_cells_mode_moves_fixed_cells() -> None:
    env = corridor_env()
    _, r = play(env, mode="cells")
    # 0->5, 5->10 (+5 each); scan at 10 sees the apple: + 7
    assert r.success and r.steps == 2 and r.p == 17


def test_objectnav_metric() -> None:
    env = corridor_env()
    task, r = play(env, protocol="objectnav")
    assert isinstance(task, ObjectNavTask)
    # success cells: within 1 m of the apple with a visible pixel: x in [3.25, 4.75]
    assert list(np.nonzero(task.success_mask)[0]) == list(range(13, 20))
    assert task.l == pytest.approx(13 * 0.25)
    assert r.success and r.final_cell == 13 and r.p == pytest.approx(task.l) and r.steps == 5


def test_objectnav_never_seen_is_no_success_cell() -> None:
    rows = [(c, "DiningTable|4|0|0.5", 0.05, 900) for c in range(20)]
    env = corridor_env(vis_rows=rows)
    task, r = play(env, protocol="objectnav")
    assert task.invalid == "no_success_cell" and not r.success and r.reason == "no_success_cell"
    assert not OracleAgent().run(env, task, 0).success


def test_failures() -> None:
    env = corridor_env(vis_rows=[(c, "Apple|4|1|0.6", 0.001, 5) for c in range(20)])
    _, r = play(env)
    assert not r.success and r.reason == "nothing_visible" and r.steps == 0
    _, r = play(corridor_env(), factor=0.1, sq=0.0)
    assert not r.success and r.reason == "path_limit" and r.steps == 1 and r.p == 3


def test_missing_name_ranks_last_and_ties() -> None:
    env = corridor_env()
    _, r = play(env, sim={"Sofa": 0.1}, sq=0.0)  # DiningTable missing -> the sofa first
    assert env.objects.ids[r.trajectory[0][1]] == "Sofa|-1|0|0"
    # two equally similar chairs: the nearer (geodesic) first, then the lower objectId
    chairs = [("Chair|b|0|0", "Chair", 1.0, 0.3), ("Chair|a|0|0", "Chair", 3.0, 0.3),
              ("Chair|c|0|0", "Chair", 1.0, -0.3)]
    rows = [(c, o[0], 0.05, 900) for c in range(20) for o in chairs]
    env2 = corridor_env(extra_objects=chairs, vis_rows=rows)
    _, r = play(env2, sq=0.0)
    firsts = [env2.objects.ids[s] for _, s in r.trajectory]
    assert firsts[0] == "Chair|b|0|0"  # x = 1 beats x = 3; b < c at equal distance
    assert firsts[1] == "Chair|c|0|0"  # b visited: c (same cell) before a


def test_random_baseline_is_seeded_and_oracle_walks_l() -> None:
    env = corridor_env()
    task = make_task(env, "Apple", 0, TaskConfig("seed", "seed"))
    a = RandomAgent(seed=33).run(env, task, 0, record=True)
    b = RandomAgent(seed=33).run(env, task, 0, record=True)
    assert a.trajectory == b.trajectory and a.p == b.p
    o = OracleAgent().run(env, task, 0)
    assert o.success and o.p == o.l == 17


def test_seed_protocol_metric_accounting_counts_metres() -> None:
    env = corridor_env()
    task, r = play(env, accounting="metric")
    assert task.l == pytest.approx(16 * 0.25)  # geodesic metres to cell 16
    # same moves as the reference accounting, true lengths: 0.75 + 3 * 0.5 + 0.25,
    # then the plan from the pre-move cell 9 to cell 16: 1.75 m
    assert r.success and r.steps == 5 and r.p == pytest.approx(2.5 + 1.75)


def test_start_draws() -> None:
    from nav_eval.evaluation.episodes import draw_starts, eligible_starts, make_episodes

    env = corridor_env()
    a = draw_starts(env, "Apple", 5, 33)
    assert a == draw_starts(env, "Apple", 5, 33) and len(set(a)) == 5
    assert a != draw_starts(env, "Apple", 5, 42)
    # a second component (an island at x = 10 m) holds no apple's nearest cell
    cells = np.concatenate([env.cells, [[10.0, 0.0], [10.25, 0.0]]])
    island = build_scene_env("Hand2", "LivingRoom", "val", cells, list(env.objects.ids), list(env.objects.types),
                             env.objects.xz, np.zeros(0, np.int64), [], np.zeros(0, np.float32),
                             np.zeros(0, np.int64), QUERY, 0.01, env.cell_size)
    assert island.grids["seed"].component.max() == 1
    assert set(eligible_starts(island, "Apple")) == set(range(20))
    assert all(s < 20 for s in draw_starts(island, "Apple", 22, 33))
    eps = make_episodes([env], ["Apple", "Sofa", "Bed"], 5, 33)
    assert [e.query for e in eps] == ["Apple"] * 5 + ["Sofa"] * 5  # Bed absent from the scene
    assert [e.start for e in eps[:5]] == a


def test_objectnav_auto_stop_is_what_finds_small_objects() -> None:
    # The apple never passes 1% but shows pixels everywhere: only standing on a
    # success cell (auto stop) can end the search; without it the scan never detects it.
    rows = []
    for c in range(20):
        rows += [(c, "DiningTable|4|0|0.5", 0.05, 900), (c, "Sofa|-1|0|0", 0.05, 900), (c, "Apple|4|1|0.6", 0.002, 20)]
    env = corridor_env(vis_rows=rows)
    results = {}
    for auto in (True, False):
        task = make_task(env, "Apple", 0, TaskConfig("objectnav", "seed", 1.0, 5.0, objectnav_auto_stop=auto))
        results[auto] = agent().run(env, task, 0)
    assert results[True].success and results[True].final_cell in range(13, 20)
    assert not results[False].success


def test_protocols_and_agents_are_types() -> None:
    env = corridor_env()
    assert isinstance(make_task(env, "Apple", 0, TaskConfig("seed")), SeedTask)
    on = make_task(env, "Apple", 0, TaskConfig("objectnav", "seed"))
    assert isinstance(on, ObjectNavTask) and on.grid.accounting == "metric"  # objectnav is always metric
    assert [type(baseline_agent(b, 33, PolicyConfig())) for b in BASELINES] == [RandomAgent, OracleAgent]


def test_bad_nav_params_are_input_errors() -> None:
    from nav_eval.config import NavConfig

    for bad in ({"protocols": ("seed", "pointnav")}, {"move_mode": "half"}, {"accounting": "euclid"},
                {"episode_mode": "loop"}, {"split": "val"}, {"baselines": ("random", "greedy")}, {"step_multiple": 0}):
        with pytest.raises(InputError):
            NavConfig(**bad)
    with pytest.raises(InputError, match="step_multipel"):
        NavConfig.from_params({"step_multipel": 4}, seed=33)
    with pytest.raises(InputError):
        baseline_agent("greedy", 33, PolicyConfig())
