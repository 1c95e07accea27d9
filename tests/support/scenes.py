"""Builders of small scenes, objects and AI2-THOR metadata entries for kg tests."""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from kg.scenes.model import Scene, SceneObject, Vec3
from kg.vocabulary import floorplan_number, split_for_floorplan


def obj(
    oid: str, otype: str, center: Sequence[float], size: Sequence[float], parents: Iterable[str] = (), **flags: bool
) -> SceneObject:
    """An object whose position is its box centre; ``flags``: openable, is_open, pickupable, receptacle."""
    c: Vec3 = (center[0], center[1], center[2])
    return SceneObject(oid, otype, c, c, (size[0], size[1], size[2]), None, tuple(parents), **flags)


def scene(
    objects: Iterable[SceneObject],
    name: str = "FloorPlan1",
    room: str = "Kitchen",
    split: str | None = None,
    cells: Sequence[Sequence[float]] = ((0.0, 0.0),),
) -> Scene:
    """A scene of source ``test``; the split defaults to the FloorPlan number's (else train)."""
    if split is None:
        n = floorplan_number(name)
        split = "train" if n is None else split_for_floorplan(n)
    return Scene(name, room, split, "test", tuple(objects), np.array(cells, dtype=float))


def raw_object(oid: str = "Mug|1", otype: str = "Mug", **over: Any) -> dict[str, Any]:
    """One AI2-THOR ``event.metadata['objects']`` entry (a pickupable 10 cm box at (0, 1, 0))."""
    o: dict[str, Any] = {
        "objectId": oid, "objectType": otype, "position": {"x": 0, "y": 1, "z": 0},
        "axisAlignedBoundingBox": {"center": {"x": 0, "y": 1, "z": 0}, "size": {"x": 0.1, "y": 0.1, "z": 0.1}},
        "objectOrientedBoundingBox": None, "parentReceptacles": None, "openable": False, "isOpen": False,
        "pickupable": True, "receptacle": False,
    }
    o.update(over)
    return o
