"""Geodesic distances between object types on a scene's reachable grid.

For the `train_spatial` statistics: how far an agent walks from an instance of one
type to an instance of another. Each instance stands for the reachable cell nearest
its (x, z) position (ties: the lowest cell index, the navigation environment's rule);
the distance of two instances is the shortest path between their cells on the grid
of :func:`nav_eval.core.grid.build_grid` in the ``metric`` accounting (8-neighbour moves,
diagonals sqrt(2) cells without corner cutting, metres). The distance of two *types*
in the scene is the minimum over their instance pairs; instances in different grid
components are not connected (``inf``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kg.errors import InputError
from nav_eval.core.grid import build_grid, tie_argmin


@dataclass(frozen=True)
class TypeGeodesics:
    """Per-scene type-to-type geodesics: ``dist[i, j]`` in metres between ``types[i]``
    and ``types[j]`` (minimum over instance pairs; ``inf`` when no pair is connected;
    the diagonal is the minimum over *distinct* instances of one type, ``inf`` for a
    single instance)."""

    types: tuple[str, ...]  # sorted, unique
    dist: np.ndarray  # (T, T) float64, symmetric


def nearest_cells(cells_xz: np.ndarray, points_xz: np.ndarray) -> np.ndarray:
    """Index of the cell nearest each point in (x, z); ties -> the lowest cell index."""
    cells = np.asarray(cells_xz, dtype=np.float64).reshape(-1, 2)
    points = np.asarray(points_xz, dtype=np.float64).reshape(-1, 2)
    if len(cells) == 0:
        raise InputError("no reachable cell: cannot place objects on the grid")
    d2 = ((points[:, None, :] - cells[None, :, :]) ** 2).sum(-1)
    return np.asarray(tie_argmin(d2, axis=1), dtype=np.int64)


def type_geodesics(
    cells_xz: np.ndarray, object_types: Sequence[str], object_xz: np.ndarray, cell_size: float
) -> TypeGeodesics:
    """Minimum geodesic (metres) between the instances of every two types of one scene."""
    xz = np.asarray(object_xz, dtype=np.float64).reshape(-1, 2)
    if len(object_types) != len(xz):
        raise InputError(f"{len(object_types)} object types for {len(xz)} positions")
    types = tuple(sorted(set(object_types)))
    if not types:
        return TypeGeodesics((), np.zeros((0, 0)))
    grid = build_grid(cells_xz, "metric", cell_size)
    cell = nearest_cells(grid.xz, xz)
    # Instances grouped by type (stable within a type), then a min-reduce per group on both axes.
    code = np.searchsorted(np.asarray(types), np.asarray(object_types))
    order = np.argsort(code, kind="stable")
    starts = np.searchsorted(code[order], np.arange(len(types)))
    d = grid.dist[np.ix_(cell[order], cell[order])].copy()
    same = np.equal.outer(np.arange(len(order)), np.arange(len(order)))
    d[same] = np.inf  # an instance is not its own neighbour
    rows = np.minimum.reduceat(d, starts, axis=0)
    dist = np.minimum.reduceat(rows, starts, axis=1)
    return TypeGeodesics(types, np.minimum(dist, dist.T))
