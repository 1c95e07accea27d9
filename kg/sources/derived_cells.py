"""Reachable cells derived from object metadata alone (``data.reachable=derive``).

An explicit approximation, for dumps that saved no ``GetReachablePositions``: object
metadata carries no walls, so the room is bounded by what the metadata offers and
the free floor is rasterised with the ProcTHOR source's rasteriser
(:func:`kg.sources.procthor_geometry.rasterise_floor`):

1. **Bounds**: the Floor box (x, z), cut to ``sceneBounds`` when the dump has it, and
   to the bounding rectangle of every other object's box (furniture stands against
   the walls, paintings, windows and light switches hang on them), then shrunk by
   :data:`WALL_MARGIN` (the agent's radius plus the walls' thickness).
2. **Obstacles**: every object whose box bottom lies less than :data:`BLOCK_BELOW`
   above the Floor's top, its (x, z) footprint grown by the agent's radius; except
   thin raised slabs (less than :data:`SLAB_HEIGHT` thick, their bottom at least
   :data:`SLAB_ABOVE` above the floor: counter tops, shelf boards; the cabinets and
   legs under them are objects of their own, and L-shaped counter boxes cover
   walkable floor) and the box outliers of ``kg.scenes.sanity``.
3. **One component**: the 8-connected component of the lattice holding the cell
   nearest the agent's position when the dump has ``agent.position``, else the
   largest.

A scene whose cells cannot be derived (no Floor box, no room inside the bounds, no
free cell) raises :class:`SceneDataError` naming the cause (e.g. the box that
covers the floor); the sources leave such a scene out (:func:`derive_or_skip`).

``benchmarks/reachable.py`` measures the result against the ALFRED layouts of the
120 iTHOR scenes (README, "Supported AI2-THOR metadata"): good enough to navigate,
not a substitute for saved cells.
"""
from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kg.scenes.model import SceneDataError, SceneObject
from kg.scenes.sanity import SLAB_HEIGHT
from kg.sources.config import THOR_GRID_SIZE
from kg.sources.procthor_geometry import Footprint, rasterise_floor
from kg.vocabulary import FLOOR_TYPE

AGENT_RADIUS = 0.2
WALL_MARGIN = 0.45
BLOCK_BELOW = 1.5
SLAB_ABOVE = 0.6
#: More lattice points than this in the bounds is no room (a malformed Floor box).
MAX_CELLS = 200_000
#: How acquire's metrics name cells made here.
DERIVED_ORIGIN = "derived"


@dataclass(frozen=True)
class SceneHints:
    """What a dump offers beyond its objects: ``sceneBounds`` as (x0, z0, x1, z1)
    and the agent's (x, z) position; None when absent."""

    bounds: tuple[float, float, float, float] | None = None
    agent: tuple[float, float] | None = None


def _box(o: SceneObject) -> tuple[float, float, float, float]:
    cx, _, cz = o.aabb_center
    hx, hz = o.aabb_size[0] / 2, o.aabb_size[2] / 2
    return cx - hx, cz - hz, cx + hx, cz + hz


def _components(cells: np.ndarray, grid_size: float) -> np.ndarray:
    """Label of the 8-connected component of every cell (labels in row order)."""
    keys = {(round(x / grid_size), round(z / grid_size)): i for i, (x, z) in enumerate(cells)}
    labels = np.full(len(cells), -1, dtype=np.int64)
    label = 0
    for start in range(len(cells)):
        if labels[start] >= 0:
            continue
        labels[start] = label
        stack = [start]
        while stack:
            i = stack.pop()
            gx, gz = round(cells[i][0] / grid_size), round(cells[i][1] / grid_size)
            for dx in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    j = keys.get((gx + dx, gz + dz))
                    if j is not None and labels[j] < 0:
                        labels[j] = label
                        stack.append(j)
        label += 1
    return labels


def _blocked_cause(blocking: Sequence[SceneObject], blockers: list[Footprint], poly: np.ndarray,
                   grid_size: float) -> str:
    """Why no lattice point is free: the obstacle box (``blocking[k]``'s footprint is
    ``blockers[k]``) that covers most of the room, or all of them."""
    (x0, z0), (x1, z1) = poly[0], poly[2]
    area = (x1 - x0) * (z1 - z0)

    def covered(b: Footprint) -> float:
        cx, cz, hx, hz, _ = b
        w = max(0.0, min(x1, cx + hx) - max(x0, cx - hx))
        d = max(0.0, min(z1, cz + hz) - max(z0, cz - hz))
        return w * d / area if area > 0 else 0.0

    if blockers:
        k = max(range(len(blockers)), key=lambda i: covered(blockers[i]))
        share = covered(blockers[k])
        if share >= 0.5:
            o = blocking[k]
            return f"the {o.object_type} box {o.object_id} covers {share:.0%} of the floor"
    return f"the {len(blockers)} obstacle boxes leave no free point of the {grid_size:g} m lattice"


def derive_or_skip(
    objects: Sequence[SceneObject], skipped: dict[str, str], *, scene: str, **options: Any
) -> np.ndarray | None:
    """:func:`derive_cells`, or None after recording in ``skipped`` (scene -> cause) why
    the scene's cells cannot be derived."""
    try:
        return derive_cells(objects, scene=scene, **options)
    except SceneDataError as e:
        skipped[scene] = e.reason
        return None


def all_skipped_error(skipped: dict[str, str]) -> SceneDataError:
    """Every scene failed derivation: one error naming them and their causes."""
    first = "; ".join(f"{s}: {c}" for s, c in list(skipped.items())[:3])
    more = f" (and {len(skipped) - 3} more)" if len(skipped) > 3 else ""
    return SceneDataError(f"no scene left: the reachable cells of every scene could not be derived ({first}{more})",
                          field="objects")


def derive_cells(
    objects: Sequence[SceneObject],
    *,
    scene: str,
    hints: SceneHints = SceneHints(),
    ignore: Collection[str] = (),
    grid_size: float = THOR_GRID_SIZE,
    agent_radius: float = AGENT_RADIUS,
    file: str | None = None,
) -> np.ndarray:
    """(N, 2) reachable (x, z) cells of one scene, row-major (z, then x); ``ignore``:
    object ids that are no obstacles and no bounds (box outliers)."""
    floors = [o for o in objects if o.object_type == FLOOR_TYPE]
    if not floors:
        raise SceneDataError(
            f"no object of type {FLOOR_TYPE}: derived reachable cells need its box", file=file, scene=scene,
            field="objects",
        )
    boxes = np.array([_box(f) for f in floors])
    x0, z0 = boxes[:, 0].min(), boxes[:, 1].min()
    x1, z1 = boxes[:, 2].max(), boxes[:, 3].max()
    floor_top = max(f.aabb_center[1] + f.aabb_size[1] / 2 for f in floors)
    if hints.bounds is not None:
        bx0, bz0, bx1, bz1 = hints.bounds
        x0, z0, x1, z1 = max(x0, bx0), max(z0, bz0), min(x1, bx1), min(z1, bz1)
    others = [o for o in objects if o.object_type != FLOOR_TYPE and o.object_id not in ignore]
    if others:
        ob = np.array([_box(o) for o in others])
        x0, z0 = max(x0, ob[:, 0].min()), max(z0, ob[:, 1].min())
        x1, z1 = min(x1, ob[:, 2].max()), min(z1, ob[:, 3].max())
    inset = max(WALL_MARGIN - agent_radius, 0.0)
    x0, z0, x1, z1 = x0 + inset, z0 + inset, x1 - inset, z1 - inset
    if x1 <= x0 or z1 <= z0:
        raise SceneDataError("no reachable cells derived: the object boxes leave no room inside the Floor box",
                             file=file, scene=scene, field="objects")
    if (x1 - x0) * (z1 - z0) / (grid_size * grid_size) > MAX_CELLS:
        raise SceneDataError(
            f"the room bounds ({x1 - x0:.0f} x {z1 - z0:.0f} m) hold more than {MAX_CELLS} cells of "
            f"{grid_size} m: not a room", file=file, scene=scene, field="objects",
        )
    blockers: list[Footprint] = []
    blocking: list[SceneObject] = []
    for o in others:
        bottom = o.aabb_center[1] - o.aabb_size[1] / 2 - floor_top
        if bottom >= BLOCK_BELOW or (o.aabb_size[1] < SLAB_HEIGHT and bottom >= SLAB_ABOVE):
            continue
        blockers.append((o.aabb_center[0], o.aabb_center[2], o.aabb_size[0] / 2, o.aabb_size[2] / 2, 0.0))
        blocking.append(o)
    poly = np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]], dtype=np.float64)
    cells = rasterise_floor(poly, blockers, grid_size, agent_radius)
    if len(cells) == 0:
        raise SceneDataError(f"no reachable cells derived: {_blocked_cause(blocking, blockers, poly, grid_size)}",
                             file=file, scene=scene, field="objects")
    labels = _components(cells, grid_size)
    if hints.agent is not None:
        d2 = ((cells - np.asarray(hints.agent)) ** 2).sum(axis=1)
        keep = labels[int(np.argmin(d2))]
    else:
        keep = int(np.argmax(np.bincount(labels)))
    out: np.ndarray = np.ascontiguousarray(cells[labels == keep], dtype=np.float64)
    return out
