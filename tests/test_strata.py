"""Episode strata on a hand-made corridor whose lengths are worked out by hand, their
agreement with the tasks' own l on real scenes, and the hard supplement."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kg.vocabulary import query_types
from nav_eval.benchmark.strata import StrataConfig, start_strata
from nav_eval.core.env import SceneEnv, build_scene_env, build_scene_envs
from nav_eval.core.task import TaskConfig, make_task
from nav_eval.evaluation.episodes import HARD_EXTRA_SET, eligible_starts, make_episodes, make_hard_episodes
from tests.support.nav_standin import standin_visibility

QUERY = {"Apple", "Sofa", "Chair", "DiningTable"}
SEED = TaskConfig("seed", "seed", 1.0, 5.0)
OBJECTNAV = TaskConfig("objectnav", "seed", 1.0, 5.0)


def corridor() -> SceneEnv:
    """Cells x = 0, 0.25, ..., 4.75 at z = 0 (cell c at x = c / 4).

    - Apple at (4, 2): its nearest cell is 16; cells 14..19 see it at 2% (above the
      1% threshold), the others not at all. Seed: within sqrt(5) m of it from x >= 3
      (cell 12 on); no cell is within 1 m of it, so objectnav has no success cell.
    - Sofa at (1, 0.5): every cell shows pixels of it (0.5%, under the threshold),
      cell 0 sees it at 3%. Success cells (objectnav): x in [0.25, 1.75] = cells 1..7.
    - Chair at (2, 3): never above the threshold, 3 m from every cell.
    - A DiningTable seen everywhere (a candidate sub-goal)."""
    cells = np.stack([np.arange(20) * 0.25, np.zeros(20)], axis=1)
    objs = [("Apple|a", "Apple", 4.0, 2.0), ("Sofa|s", "Sofa", 1.0, 0.5), ("Chair|c", "Chair", 2.0, 3.0),
            ("DiningTable|t", "DiningTable", 2.5, 0.5)]
    rows = []
    for c in range(20):
        rows.append((c, "DiningTable|t", 0.05, 900))
        if c >= 14:
            rows.append((c, "Apple|a", 0.02, 200))
        rows.append((c, "Sofa|s", 0.03 if c == 0 else 0.005, 50))
        rows.append((c, "Chair|c", 0.001, 5))
    vc, vo, va, vp = zip(*rows)
    return build_scene_env("Hand", "LivingRoom", "val", cells, [o[0] for o in objs], [o[1] for o in objs],
                           np.array([[o[2], o[3]] for o in objs]), np.array(vc), list(vo),
                           np.array(va, dtype=np.float32), np.array(vp), QUERY, 0.01, 0.25)


def strata_of(env: SceneEnv, query: str, task: TaskConfig, cells=range(20), cfg=StrataConfig()) -> list[str]:
    return list(start_strata(env, query, np.asarray(list(cells)), task, cfg).stratum)


def test_seed_strata_by_hand() -> None:
    env = corridor()
    got = strata_of(env, "Apple", SEED)
    # l = 17 - c nodes: >= 10 up to cell 7 (hard), 9..6 at cells 8..11 (medium);
    # cell 12 on lies within sqrt(5) m, and cells 14.. see the apple (trivial)
    assert got == ["hard"] * 8 + ["medium"] * 4 + ["trivial"] * 8
    st = start_strata(env, "Apple", np.arange(20), SEED)
    assert list(st.l) == [17 - c if c <= 16 else c - 15 for c in range(20)]
    # the threshold is a param: at 8 nodes cells 8 and 9 (l = 9, 8) become hard
    assert strata_of(env, "Apple", SEED, cfg=StrataConfig(hard_min_nodes=8))[:12] == ["hard"] * 10 + ["medium"] * 2
    # never seen above the threshold and 3 m from every cell: nothing can succeed
    assert set(strata_of(env, "Chair", SEED)) == {"unreachable"}


def test_objectnav_strata_by_hand() -> None:
    env = corridor()
    assert set(strata_of(env, "Apple", OBJECTNAV)) == {"unreachable"}  # no success cell
    got = strata_of(env, "Sofa", OBJECTNAV)
    # cell 0 sees it above the threshold, cells 1..7 are success cells; from cell c >= 8
    # l = (c - 7) * 0.25 m: hard from 2.5 m on (cell 17)
    assert got == ["trivial"] * 8 + ["medium"] * 9 + ["hard"] * 3
    st = start_strata(env, "Sofa", np.arange(20), OBJECTNAV)
    assert st.l[8:] == pytest.approx((np.arange(8, 20) - 7) * 0.25)
    assert strata_of(env, "Sofa", OBJECTNAV, cfg=StrataConfig(hard_min_metres=1.0))[8:] == ["medium"] * 3 + ["hard"] * 9


def test_strata_agree_with_the_tasks() -> None:
    env = corridor()
    for task in (SEED, OBJECTNAV, TaskConfig("seed", "metric", 1.0, 5.0)):
        for q in ("Apple", "Sofa", "Chair"):
            st = start_strata(env, q, np.arange(20), task)
            for c in range(20):
                t = make_task(env, q, c, task)
                if t.invalid:
                    assert st.stratum[c] == "unreachable"
                else:
                    assert st.l[c] == pytest.approx(t.l), (task, q, c)


@pytest.fixture(scope="module")
def real_envs(ithor_scenes: Path) -> list[SceneEnv]:
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    names = ["FloorPlan21", "FloorPlan204", "FloorPlan326", "FloorPlan428"]  # 204: a split grid
    return build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=names)


@pytest.mark.slow
def test_strata_lengths_equal_the_tasks_on_real_scenes(real_envs: list[SceneEnv]) -> None:
    counts: dict[str, int] = {}
    for env in real_envs:
        for q in sorted(set(env.objects.types)):
            cells = eligible_starts(env, q)
            for task in (SEED, OBJECTNAV):
                st = start_strata(env, q, cells, task)
                for c, l, s in zip(cells[::7], st.l[::7], st.stratum[::7]):
                    t = make_task(env, q, int(c), task)
                    assert (s == "unreachable") if t.invalid == "no_success_cell" else True
                    if not t.invalid:
                        assert l == pytest.approx(t.l)
                    counts[s] = counts.get(s, 0) + 1
    assert set(counts) == {"trivial", "medium", "hard", "unreachable"}


def test_hard_supplement(real_envs: list[SceneEnv]) -> None:
    base = make_episodes(real_envs, query_types(), 5, 33)
    by = {e.scene: e for e in real_envs}
    for task in (SEED, OBJECTNAV):
        extra = make_hard_episodes(real_envs, base, 3, 33, task, StrataConfig())
        assert extra == make_hard_episodes(real_envs, base, 3, 33, task, StrataConfig())
        assert len(extra) > 0 and {e.episode_set for e in extra} == {HARD_EXTRA_SET}
        starts = {(s.scene, s.query): {b.start for b in base if (b.scene, b.query) == (s.scene, s.query)}
                  for s in extra}
        keys = {(s.scene, s.query, s.draw) for s in base}
        for s in extra:
            assert s.start not in starts[(s.scene, s.query)] and s.draw >= 5 and (s.scene, s.query, s.draw) not in keys
            assert start_strata(by[s.scene], s.query, np.array([s.start]), task).stratum[0] == "hard"
        per_pair = pd.Series([(s.scene, s.query) for s in extra]).value_counts()
        assert per_pair.max() <= 3
    assert make_hard_episodes(real_envs, base, 0, 33, SEED, StrataConfig()) == []
