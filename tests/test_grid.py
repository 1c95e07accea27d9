"""Grid accountings on hand-made layouts and on the 120 real reachable-cell grids."""
import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from nav_eval.core.grid import build_grid

S = 0.25


def cells(*ij: tuple[int, int]) -> np.ndarray:
    return np.asarray(ij, dtype=np.float64) * S


def test_seed_cuts_corners_metric_does_not() -> None:
    # (0,0) and (1,1) touch only diagonally; (1,0) and (0,1) are missing
    g_seed = build_grid(cells((0, 0), (1, 1)), "seed", S)
    g_metric = build_grid(cells((0, 0), (1, 1)), "metric", S)
    assert g_seed.connected(0, 1) and g_seed.dist[0, 1] == 2 and g_seed.nodes[0, 1] == 2
    assert not g_metric.connected(0, 1) and np.isinf(g_metric.dist[0, 1])
    with pytest.raises(ValueError):
        g_metric.path(0, 1)


def test_lengths_in_each_accounting() -> None:
    # a full 3x3 block: corner to corner
    xz = cells(*[(i, j) for i in range(3) for j in range(3)])
    g = build_grid(xz, "seed", S)
    a, b = 0, 8  # (0,0) -> (2,2)
    # seed: two diagonals weigh 4 = four orthogonal moves; the tie goes to fewer hops
    assert g.dist[a, b] == 4 and g.nodes[a, b] == 3
    assert list(g.path(a, b)) == [0, 4, 8]
    m = build_grid(xz, "metric", S)
    assert m.dist[a, b] == pytest.approx(2 * np.sqrt(2) * S)
    assert list(m.path(a, b)) == [0, 4, 8]
    assert m.path_length(m.path(a, b)) == pytest.approx(m.dist[a, b])
    # straight line: 3 nodes, 2 weight units / 0.5 m
    assert g.nodes[0, 2] == 3 and g.dist[0, 2] == 2 and m.dist[0, 2] == pytest.approx(0.5)


def test_ties_go_to_the_lowest_cell_index() -> None:
    # a 2x2 block: (0,0)->(1,1) orthogonally via (0,1) or (1,0) costs 2 = one diagonal,
    # the diagonal has fewer hops in seed; in metric the diagonal is shorter.
    xz = cells((0, 0), (0, 1), (1, 0), (1, 1))
    assert list(build_grid(xz, "seed", S).path(0, 3)) == [0, 3]
    # a ring without the diagonal shortcut: two equal routes, lowest index wins
    ring = cells((0, 0), (0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1), (2, 2))
    g = build_grid(ring, "metric", S)
    p = list(g.path(1, 6))  # (0,1) -> (2,1): around either side
    assert len(p) == 5 and p == list(build_grid(ring, "metric", S).path(1, 6))
    # the side through lower indices: predecessor of 6 is min(5, 7) on equal cost
    assert g.pred[1, 6] == 5
    # the order of the input never matters beyond index labels: reversed input mirrors
    perm = np.arange(len(ring))[::-1]
    g2 = build_grid(ring[perm], "metric", S)
    assert g2.dist[perm.tolist().index(1), perm.tolist().index(6)] == pytest.approx(g.dist[1, 6])


def test_components() -> None:
    xz = cells((0, 0), (1, 0), (5, 5), (5, 6))
    g = build_grid(xz, "seed", S)
    assert g.component[0] == g.component[1] != g.component[2] == g.component[3]
    assert np.isinf(g.dist[0, 3]) and g.nodes[0, 3] == 0


@pytest.fixture(scope="module")
def layouts(wheelhouse: Path) -> dict[str, np.ndarray]:
    z = zipfile.ZipFile(wheelhouse / "alfworld-0.4.2-py3-none-any.whl")
    names = sorted(n for n in z.namelist() if n.endswith("-layout.npy"))
    return {n.rsplit("/", 1)[1][: -len("-layout.npy")]: np.load(io.BytesIO(z.read(n))) for n in names}


@pytest.mark.slow
def test_real_grids(layouts: dict[str, np.ndarray]) -> None:
    assert len(layouts) == 120 and sum(len(v) for v in layouts.values()) == 14642
    split = {acc: sorted(s for s, xz in layouts.items() if build_grid(xz, acc, S).component.max() > 0)
             for acc in ("seed", "metric")}
    assert len(split["metric"]) == 10  # 10 scenes have split grids (more than one component)
    assert set(split["seed"]) <= set(split["metric"]) and len(split["seed"]) == 7
    rng = np.random.default_rng(0)
    for name in ("FloorPlan1", "FloorPlan204", "FloorPlan330", "FloorPlan408"):
        for acc in ("seed", "metric"):
            g = build_grid(layouts[name], acc, S)
            for s, t in rng.integers(0, g.n, size=(40, 2)):
                if not g.connected(s, t):
                    continue
                path = g.path(int(s), int(t))
                assert path[0] == s and path[-1] == t and len(path) == g.nodes[s, t]
                assert g.path_length(path) == pytest.approx(g.dist[s, t])
                steps = np.abs(np.diff(g.xz[path], axis=0)).max(axis=1)
                assert np.allclose(steps, S)  # 8-neighbour moves only
