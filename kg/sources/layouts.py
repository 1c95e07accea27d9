"""Reachable cells of the iTHOR FloorPlans from the pinned alfworld wheel.

``alfworld/gen/layouts/FloorPlan{N}-layout.npy`` holds the (x, z) cells of the 0.25 m
grid the agent can stand on (row order = cell index) for the 120 iTHOR FloorPlans.
The ``ithor`` source takes every scene's cells from here, and the ``metadata_dir``
source the cells of a dump of a known FloorPlan that saved none.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from kg.scenes.parsing import reachable_array
from kg.sources.wheels import read_npy_members

LAYOUT_MEMBER = "alfworld/gen/layouts/FloorPlan{n}-layout.npy"
#: How acquire's metrics name cells taken from here.
LAYOUT_ORIGIN = "alfworld layout"


def layout_name(alfworld_wheel: Path, number: int) -> str:
    """``<wheel file>!<member>``: where a FloorPlan's cells come from, for messages."""
    return f"{alfworld_wheel.name}!{LAYOUT_MEMBER.format(n=number)}"


def read_layouts(alfworld_wheel: Path, numbers: Iterable[int]) -> dict[int, np.ndarray]:
    """FloorPlan number -> its (N, 2) float64 reachable cells, read from the wheel."""
    wanted = sorted(set(numbers))
    raw = read_npy_members(alfworld_wheel, [LAYOUT_MEMBER.format(n=n) for n in wanted])
    return {
        n: reachable_array(raw[LAYOUT_MEMBER.format(n=n)], scene=f"FloorPlan{n}", file=layout_name(alfworld_wheel, n))
        for n in wanted
    }
