"""The lattice spacing of the reachable cells has one owner: acquire records it per
scene (scenes.parquet ``grid_size``), every consumer reads it from there; a grid
built at a spacing its cells do not have is refused; and geodesics equal by
construction tie whatever their round-off."""
from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kg.errors import InputError
from kg.scenes.lattice import lattice_spacing
from kg.scenes.tables import load_scenes, write_scenes
from kg.sources.config import THOR_GRID_SIZE
from nav_eval.core.env import build_scene_env
from nav_eval.core.grid import build_grid, tie_argmin, tie_rounded
from tests.support.project import copy_checkout, run_in_process, set_params
from tests.support.scenes import obj, scene


def _block(n: int, spacing: float) -> np.ndarray:
    return np.array([(i * spacing, j * spacing) for j in range(n) for i in range(n)], dtype=np.float64)


def test_spacing_read_off_given_cells_and_written_with_the_scene(tmp_path: Path) -> None:
    assert lattice_spacing(_block(4, 0.25)) == 0.25
    assert lattice_spacing(_block(4, 0.5) + 0.1) == 0.5
    assert lattice_spacing(np.array([[1.0, 2.0]])) is None
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (4, 0.1, 4))
    given = scene([floor], "FloorPlan1", cells=_block(3, 0.5))  # grid size read off the cells
    lone = scene([floor], "FloorPlan2")  # one cell: AI2-THOR's default
    write_scenes([given, lone], tmp_path)
    assert pq.read_table(tmp_path / "scenes.parquet").column("grid_size").to_pylist() == [0.5, THOR_GRID_SIZE]
    assert [s.grid_size for s in load_scenes(tmp_path)] == [0.5, THOR_GRID_SIZE]


def test_a_grid_at_a_spacing_its_cells_do_not_have_is_refused() -> None:
    cells = _block(5, 0.5)
    assert build_grid(cells, "metric", 0.5).component.max() == 0  # one component at its own spacing
    with pytest.raises(InputError, match=r"25 of 25 reachable cells have no neighbour 0\.25 m away"):
        build_grid(cells, "metric", 0.25)
    with pytest.raises(InputError, match=r"duplicate reachable cell.*grid size 1 m"):
        build_grid(_block(5, 0.25), "seed", 1.0)
    # the environment names the scene
    with pytest.raises(InputError, match=r"scene Hand: 25 of 25 reachable cells .* 0\.25 m"):
        build_scene_env("Hand", "LivingRoom", "val", cells, [], [], np.zeros((0, 2)), np.zeros(0, np.int64), [],
                        np.zeros(0, np.float32), np.zeros(0, np.int64), [], 0.01, 0.25)
    # a real layout's few stray cells are no reason to refuse: one stray among 9
    stray = np.concatenate([_block(3, 0.25), [[5.0, 5.0]]])
    assert build_grid(stray, "metric", 0.25).component.max() == 1


def test_equal_geodesics_tie_whatever_their_round_off() -> None:
    # Two routes of one length: one orthogonal and two diagonal steps, summed
    # orthogonal-first and diagonal-first, differ in the last bit.
    steps = [0.25, 0.25 * math.sqrt(2), 0.25 * math.sqrt(2)]
    a = sum(steps)
    b = sum(reversed(steps))
    assert a != b and abs(a - b) < 1e-12  # equal by construction, not in float64
    lengths = np.array([max(a, b), min(a, b)])
    assert int(np.argmin(lengths)) == 1  # the raw argmin picks by round-off
    assert int(tie_argmin(lengths)) == 0  # rounded: a tie, so the lowest index
    assert tie_rounded(a) == tie_rounded(b) and tie_rounded(math.inf) == math.inf
    # on a grid: the nearest of two instances at one geodesic from the start is the one
    # the documented rule names (the lowest index), not the one round-off favours
    from nav_eval.core.geodesics import nearest_cells

    cells = np.array([[0.0, 0.0], [1.0, 0.0]])
    point = np.array([[np.nextafter(0.5, 1.0), 0.0]])  # midway but for the last bit: round-off, not geometry
    assert (point[0, 0] - 0.0) ** 2 != (point[0, 0] - 1.0) ** 2
    assert nearest_cells(cells, point).tolist() == [0]


def _metric_geodesics(cells: np.ndarray, spacing: float, start: int) -> np.ndarray:
    """Dijkstra on the 8-neighbour lattice, no corner cutting, metres (written apart
    from nav_eval.core.grid)."""
    key = {(round(x / spacing), round(z / spacing)): k for k, (x, z) in enumerate(cells)}
    ij = [(round(x / spacing), round(z / spacing)) for x, z in cells]
    dist = np.full(len(cells), np.inf)
    dist[start] = 0.0
    heap = [(0.0, start)]
    while heap:
        d, k = heapq.heappop(heap)
        if d > dist[k]:
            continue
        a, b = ij[k]
        for dx in (-1, 0, 1):
            for dz in (-1, 0, 1):
                j = key.get((a + dx, b + dz))
                if j is None or (dx, dz) == (0, 0):
                    continue
                if dx and dz and ((a + dx, b) not in key or (a, b + dz) not in key):
                    continue
                nd = d + spacing * (math.sqrt(2) if dx and dz else 1.0)
                if nd < dist[j] - 1e-12:
                    dist[j] = nd
                    heapq.heappush(heap, (nd, j))
    return dist


@pytest.mark.slow
def test_procthor_houses_at_half_a_metre_end_to_end(shared_data: Path, wheelhouse: Path, tmp_path: Path) -> None:
    houses = shared_data / "procthor_1k"
    if not houses.is_dir():
        pytest.skip(f"{houses} not found")
    project = copy_checkout(tmp_path / "p")
    set_params(project, data={"source": "procthor", "path": str(houses), "max_houses": 6, "grid_size": 0.5,
                              "wheelhouse": str(wheelhouse), "cache_dir": str(tmp_path / "cache")},
               nav={"split": "all", "models": ["spatial"]},
               # the models only feed the evaluation here: trained briefly
               deepwalk={"num_walks": 2, "epochs": 1}, analogy={"epochs": 10}, spatial={"max_iter": 200})
    code, out = run_in_process(project, "run", "nav_eval")
    assert code == 0, out
    scenes_dir = project / "data" / "scenes"
    scenes = pd.read_parquet(scenes_dir / "scenes.parquet")
    assert len(scenes) == 6 and set(scenes["grid_size"]) == {0.5}
    reachable = pd.read_parquet(scenes_dir / "reachable.parquet")
    for _, cells in reachable.groupby("scene"):
        xz = cells[["x", "z"]].to_numpy()
        assert np.allclose(xz / 0.5, np.round(xz / 0.5)) and lattice_spacing(xz) == 0.5
    episodes = pd.read_parquet(project / "artifacts" / "nav_eval" / "episodes.parquet")
    base = episodes[episodes["episode_set"] == "base"]
    reachable_share = float((base["stratum"] != "unreachable").mean())
    assert reachable_share > 0.8, reachable_share  # at 0.25 m spacing every episode was unreachable
    import json

    assert json.loads((project / "artifacts" / "nav_eval" / "summary.json").read_text())["grid_size"] == 0.5
    # l of objectnav episodes, recomputed: the nearest success cell (within 1 m of an
    # instance of the query type, seen from there) by Dijkstra on the 0.5 m lattice
    objects = pd.read_parquet(scenes_dir / "objects.parquet")
    sight = pd.read_parquet(project / "data" / "visibility" / "visibility.parquet")
    nav = episodes[(episodes["protocol"] == "objectnav") & (episodes["stratum"] != "unreachable")]
    checked = 0
    for (name, query, start), _ in list(nav.groupby(["scene", "query", "start"]))[:: max(1, len(nav) // 200)][:6]:
        cells = reachable[reachable["scene"] == name][["x", "z"]].to_numpy()
        inst = objects[(objects["scene"] == name) & (objects["object_type"] == query)]
        seen = sight[(sight["scene"] == name) & sight["object_id"].isin(inst["object_id"])
                     & (sight["visible_pixels"] > 0)]
        success = np.zeros(len(cells), dtype=bool)
        for _, o in inst.iterrows():
            near = ((cells - [o["pos_x"], o["pos_z"]]) ** 2).sum(axis=1) <= 1.0 + 1e-12
            seen_from = np.zeros(len(cells), dtype=bool)
            seen_from[seen[seen["object_id"] == o["object_id"]]["cell"].to_numpy()] = True
            success |= near & seen_from
        want = _metric_geodesics(cells, 0.5, int(start))[success].min()
        got = nav[(nav["scene"] == name) & (nav["query"] == query) & (nav["start"] == start)]["l"].unique()
        assert len(got) == 1 and got[0] == pytest.approx(want, abs=1e-9), (name, query, start)
        checked += 1
    assert checked >= 3


def test_one_length_rounds_as_an_array_of_them_does() -> None:
    from nav_eval.core.grid import tie_rounded

    rng = np.random.default_rng(7)
    lengths = np.concatenate([rng.uniform(0, 40, 20_000), rng.integers(0, 160, 5_000) * 0.25
                              + rng.integers(0, 80, 5_000) * 0.25 * np.sqrt(2), [np.inf, 0.0, 1e-10]])
    one_by_one = np.array([tie_rounded(v) for v in lengths] + [tie_rounded(float(v)) for v in lengths[:100]])
    whole = tie_rounded(lengths)
    assert one_by_one[:len(lengths)].tobytes() == whole.tobytes()
    assert one_by_one[len(lengths):].tobytes() == whole[:100].tobytes()
