"""The navigation environment's geometry: a scene's reachable cells as a graph.

Two accountings of one 8-neighbour grid of reachable cells, ``cell_size`` apart (the scene's
``grid_size``, recorded in ``data/scenes/scenes.parquet``):

- ``seed`` (the reference code's): orthogonal edges weight 1, diagonal edges weight
  2, added whenever the diagonal cell is reachable (corners are not checked). A path
  is the min-weight path; its *length* is the number of nodes of the plan
  (``len`` of the A* node list), as the paper counted it.
- ``metric``: diagonal edges weight sqrt(2), only when both orthogonal corner cells
  are reachable (no corner cutting); lengths in metres (x cell size).

All-pairs geodesics are precomputed per scene (a scene has at most a few hundred
cells). Paths are reconstructed from a predecessor matrix with a deterministic
rule: among min-cost paths the fewest hops (seed accounting), and among those the
predecessor with the lowest cell index. Nothing depends on set or hash order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from kg.errors import InputError
from nav_eval.choices import ACCOUNTINGS

#: 8-neighbour offsets in a fixed order (dx, dz): orthogonal first.
OFFSETS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
#: seed accounting: cost = weight * _HOP_SCALE + hops, exact in float64.
_HOP_SCALE = 4096.0
#: Lengths are compared at this many decimals (of a metre, or of a weight unit):
#: the same steps summed in another order differ by round-off (3.0606601717798214
#: and 3.060660171779822), and lengths equal by construction must tie.
TIE_DECIMALS = 9
_TIE_SCALE = 10.0 ** TIE_DECIMALS


def tie_rounded(lengths: Any) -> Any:
    """``lengths`` (a number or an array of geodesics or squared distances) rounded to
    :data:`TIE_DECIMALS`: what every nearest / argmin over lengths compares, so that
    equal lengths tie and the documented tie-break (lowest cell index, then objectId)
    decides. ``inf`` stays ``inf``."""
    if isinstance(lengths, float | int | np.floating | np.integer):
        # One number (a sort key in the policy's inner loop): the same multiply, round half
        # to even and divide as np.round, bit for bit, without numpy's per-call cost.
        x = float(lengths)
        return round(x * _TIE_SCALE) / _TIE_SCALE if math.isfinite(x) else x
    return np.round(lengths, TIE_DECIMALS)


def tie_argmin(lengths: np.ndarray, axis: int | None = None) -> Any:
    """``np.argmin`` of :func:`tie_rounded` ``lengths``: among equal lengths the first."""
    return np.argmin(tie_rounded(np.asarray(lengths, dtype=np.float64)), axis=axis)


@dataclass(frozen=True)
class Grid:
    """A scene's reachable-cell graph with precomputed geodesics.

    ``dist[s, t]`` is the path length from cell ``s`` to ``t`` in the accounting's
    unit (seed: weight units; metric: metres), ``inf`` across components;
    ``nodes[s, t]`` the number of nodes of the chosen plan (hops + 1, 0 if none).
    """

    accounting: str
    cell_size: float
    xz: np.ndarray  # (N, 2) float64 cell centres
    neighbours: np.ndarray  # (N, 8) int32, -1 = none
    edge_len: np.ndarray  # (N, 8) float64 length (accounting unit) of each edge
    component: np.ndarray  # (N,) int32 connected-component label
    dist: np.ndarray  # (N, N) float64
    nodes: np.ndarray  # (N, N) int32
    pred: np.ndarray  # (N, N) int32 predecessor of t on the plan from s (-1 at s / none)

    @property
    def n(self) -> int:
        return int(self.xz.shape[0])

    # Scalar lookups for the policy loop: ``view[s, t]`` is a plain Python int or
    # float (the same value as the array's), at a third of numpy's indexing cost.
    @cached_property
    def dist_view(self) -> memoryview:
        """``dist`` as a memoryview: ``dist_view[s, t]`` is a float."""
        return np.ascontiguousarray(self.dist, dtype=np.float64).data

    @cached_property
    def nodes_view(self) -> memoryview:
        """``nodes`` as a memoryview: ``nodes_view[s, t]`` is an int."""
        return np.ascontiguousarray(self.nodes, dtype=np.int32).data

    @cached_property
    def pred_view(self) -> memoryview:
        """``pred`` as a memoryview: ``pred_view[s, t]`` is an int."""
        return np.ascontiguousarray(self.pred, dtype=np.int32).data

    def connected(self, s: int, t: int) -> bool:
        return bool(self.component[s] == self.component[t])

    def path(self, s: int, t: int) -> np.ndarray:
        """Cell indices of the plan from ``s`` to ``t`` (both included)."""
        if not self.connected(s, t):
            raise ValueError(f"cells {s} and {t} lie in different components")
        out = [t]
        row = self.pred[s]
        v = t
        while v != s:
            v = int(row[v])
            out.append(v)
        out.reverse()
        return np.asarray(out, dtype=np.int64)

    def step_along(self, s: int, t: int, k: int) -> int:
        """The node at index ``k`` of the plan from ``s`` to ``t`` (0 = s)."""
        back = self.nodes_view[s, t] - 1 - k
        if back < 0:
            raise ValueError("k beyond the end of the plan")
        pred = self.pred_view
        v = t
        for _ in range(back):
            v = pred[s, v]
        return v

    def plan_length(self, s: int, t: int) -> float:
        """Length of the plan ``s`` -> ``t`` as the accounting counts it: A* nodes
        (seed), metres (metric)."""
        if self.accounting == "seed":
            return float(self.nodes_view[s, t])
        return float(self.dist_view[s, t])

    def path_length(self, path: np.ndarray) -> float:
        """Length of a (sub-)path in the accounting's unit (sum of its edges)."""
        if len(path) < 2:
            return 0.0
        total = 0.0
        for a, b in zip(path[:-1], path[1:]):
            k = int(np.nonzero(self.neighbours[a] == b)[0][0])
            total += float(self.edge_len[a, k])
        return total


def _integer_coords(xz: np.ndarray, cell_size: float) -> np.ndarray:
    return np.rint(np.asarray(xz, dtype=np.float64) / cell_size).astype(np.int64)


#: More than this fraction of cells without a neighbour: the cells are no lattice of
#: that spacing (a real layout has a few stray cells, not a majority).
MAX_ISOLATED_FRACTION = 0.5


def _check_lattice(index: dict[tuple[int, int], int], cell_size: float) -> None:
    """Refuse cells that mostly have no neighbour ``cell_size`` away: the spacing
    given is not the spacing of the cells (every distance would be infinite)."""
    n = len(index)
    isolated = sum(1 for a, b in index if not any((a + dx, b + dz) in index for dx, dz in OFFSETS))
    if n >= 2 and isolated > MAX_ISOLATED_FRACTION * n:
        raise InputError(
            f"{isolated} of {n} reachable cells have no neighbour {cell_size:g} m away: the cells are not a "
            f"lattice of grid size {cell_size:g} m (the grid_size of data/scenes/scenes.parquet must be the "
            "spacing the cells were made at)"
        )


def build_grid(xz: np.ndarray, accounting: str, cell_size: float) -> Grid:
    """Build the grid graph of reachable cells ``xz`` (rows = cell indices) on the
    lattice of spacing ``cell_size`` metres; cells that are no such lattice raise
    :class:`kg.errors.InputError`."""
    if accounting not in ACCOUNTINGS:
        raise InputError(f"nav.accounting must be one of {ACCOUNTINGS}, got {accounting!r}")
    xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
    n = len(xz)
    ij = _integer_coords(xz, cell_size)
    index = {(int(a), int(b)): k for k, (a, b) in enumerate(ij)}
    if len(index) != n:
        raise InputError(f"{n - len(index)} duplicate reachable cell(s) (same x, z at grid size {cell_size:g} m: "
                         "cells closer than the grid size)")
    _check_lattice(index, cell_size)
    nbr = _neighbours(ij, index, accounting)
    diag = np.arange(8) >= 4
    if accounting == "seed":
        unit = np.where(diag, 2.0, 1.0)
    else:
        unit = np.where(diag, np.sqrt(2.0) * cell_size, cell_size)
    edge_len = np.where(nbr >= 0, unit[None, :], np.inf)

    rows, cols = np.nonzero(nbr >= 0)
    targets = nbr[rows, cols]
    if accounting == "seed":
        cost = edge_len[rows, cols] * _HOP_SCALE + 1.0
    else:
        cost = edge_len[rows, cols]
    graph = csr_matrix((cost, (rows, targets)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    total = dijkstra(graph, directed=False) if n else np.zeros((0, 0))

    pred = _predecessors(nbr, edge_len, total, accounting)
    dist, nodes = _lengths(total, pred, accounting)
    return Grid(
        accounting=accounting,
        cell_size=float(cell_size),
        xz=xz,
        neighbours=nbr,
        edge_len=edge_len,
        component=labels.astype(np.int32),
        dist=dist,
        nodes=nodes,
        pred=pred,
    )


def _neighbours(ij: np.ndarray, index: dict[tuple[int, int], int], accounting: str) -> np.ndarray:
    """(n, 8) neighbour cell per direction of OFFSETS (-1: none; the metric accounting
    cuts no corner)."""
    nbr = np.full((len(ij), 8), -1, dtype=np.int32)
    for k, (a, b) in enumerate(ij):
        a, b = int(a), int(b)
        for o, (dx, dz) in enumerate(OFFSETS):
            j = index.get((a + dx, b + dz))
            if j is None:
                continue
            if o >= 4 and accounting == "metric":
                if (a + dx, b) not in index or (a, b + dz) not in index:
                    continue  # no corner cutting
            nbr[k, o] = j
    return nbr


def _predecessors(nbr: np.ndarray, edge_len: np.ndarray, total: np.ndarray, accounting: str) -> np.ndarray:
    """Deterministic predecessors: the lowest-index neighbour u of t on a min-cost path."""
    n = len(nbr)
    tol = 0.0 if accounting == "seed" else 1e-9
    pred = np.full((n, n), -1, dtype=np.int32)
    for o in range(8):
        u = nbr[:, o]  # neighbour of each t in direction o
        ok = u >= 0
        if not ok.any():
            continue
        tt = np.nonzero(ok)[0]
        uu = u[ok]
        if accounting == "seed":
            c = edge_len[tt, o] * _HOP_SCALE + 1.0
        else:
            c = edge_len[tt, o]
        cand = total[:, uu] + c[None, :]
        ref = total[:, tt]
        with np.errstate(invalid="ignore"):
            match = np.isfinite(ref) & (np.abs(cand - ref) <= tol)
        cur = pred[:, tt]
        better = match & ((cur < 0) | (uu[None, :] < cur))
        pred[:, tt] = np.where(better, uu[None, :], cur)
    np.fill_diagonal(pred, -1)
    return pred


def _lengths(total: np.ndarray, pred: np.ndarray, accounting: str) -> tuple[np.ndarray, np.ndarray]:
    """The shortest lengths and the nodes of each plan, from the min costs ``total``."""
    if accounting == "seed":
        finite = np.isfinite(total)
        safe = np.where(finite, total, 0.0)
        hops = np.mod(safe, _HOP_SCALE)
        dist = np.where(finite, (safe - hops) / _HOP_SCALE, np.inf)
        return dist, np.where(finite, hops + 1, 0).astype(np.int32)
    # hops of the reconstructed path: count along predecessors (vectorised by levels)
    return total, _node_counts(pred, np.isfinite(total))


def _node_counts(pred: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """Nodes of every reconstructed plan (hops + 1) from the predecessor matrix."""
    n = pred.shape[0]
    nodes = np.where(finite, 0, 0).astype(np.int32)
    if n == 0:
        return nodes
    np.fill_diagonal(nodes, 1)
    known = np.eye(n, dtype=bool)
    rows = np.arange(n)[:, None]
    for _ in range(n):
        todo = finite & ~known
        if not todo.any():
            break
        p = np.where(pred >= 0, pred, 0)
        pk = known[rows, p] & todo & (pred >= 0)
        nodes = np.where(pk, nodes[rows, p] + 1, nodes)
        known |= pk
    return nodes
