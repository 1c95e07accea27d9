"""The lattice of a scene's reachable cells: its spacing (``grid_size``, metres).

Every scene table records the spacing of its cells (``scenes.parquet`` column
``grid_size``, docs/CONTRACTS.md) and every consumer reads it from there. A source
that rasterises the floor (ProcTHOR houses, derived cells) knows it: ``data.grid_size``.
Cells a source is given (the alfworld layouts, a dump's ``reachablePositions``) carry
no spacing, so it is read off the cells: the smallest gap between two distinct x or
z coordinates.
"""
from __future__ import annotations

import numpy as np

from kg.sources.config import THOR_GRID_SIZE

#: Coordinates closer than this are one (float noise of saved positions).
COORD_RESOLUTION = 1e-4


def lattice_spacing(cells: np.ndarray) -> float | None:
    """The spacing of the lattice the (N, 2) ``cells`` lie on: the smallest positive
    gap between two distinct x (or z) coordinates, to :data:`COORD_RESOLUTION`; None
    when no two cells differ in x or in z."""
    xz = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    gaps = []
    for axis in range(2):
        values = np.unique(np.round(xz[:, axis] / COORD_RESOLUTION))
        if len(values) > 1:
            gaps.append(float(np.diff(values).min()))
    if not gaps:
        return None
    return round(min(gaps) * COORD_RESOLUTION, 6)


def given_grid_size(cells: np.ndarray) -> float:
    """The spacing of cells a source was given: :func:`lattice_spacing`, else
    :data:`THOR_GRID_SIZE` (a lone cell has no neighbour at any spacing)."""
    spacing = lattice_spacing(cells)
    return THOR_GRID_SIZE if spacing is None else spacing
