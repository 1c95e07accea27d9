"""Box sanity: object boxes too large to be what their type says.

A few dumps carry boxes that cannot be right (a 4.45 x 2.53 x 6.23 m Window in an
AI2-THOR 5.0 dump of FloorPlan204): such a box lies within ``near`` range of
everything around it. The rule, over all scenes acquired together:

* two sizes are compared per box, both independent of how the object is turned
  about the vertical axis (a 90 degree turn swaps x and z; any turn changes
  ``size.x + size.z`` by at most a factor sqrt 2): the **height** ``size.y`` and the
  **horizontal extent** ``size.x + size.z``;
* a box is an outlier when either exceeds :data:`FACTOR` (3) times the median of its
  type over all acquired scenes *and* that median by more than :data:`SLACK` (1 m),
  so that small types never trip it by centimetres;
* or when it is larger than its room: wider in x or z than the scene's Floor box
  by more than :data:`ROOM_MARGIN` (0.1 m);
* or when it covers most of its floor: a footprint (``size.x * size.z``) above
  :data:`COVER_FRACTION` (half) of the Floor box's, unless it is a thin slab (less
  than :data:`SLAB_HEIGHT` tall: an L-shaped counter top's box spans walkable floor,
  72% of FloorPlan3's). A type's median is no guard here: a 2.16 x 3.19 m
  BathtubBasin box (the wheel's is 2.10 x 0.49 m) stays under three times the median
  extent, yet blocks a whole bathroom's floor.

Outliers are reported in ``data/scenes/summary.json`` (acquire), left out of ``near``
(extract) and of the obstacles of derived reachable cells; sight keeps them (a wrong
box still hides and shows what it covers). The Floor itself is never an outlier.
On the 120 iTHOR scenes of the procthor wheel the rule flags 13 boxes, on the 60
AI2-THOR 5.0 dumps 3 (the FloorPlan204 Window among them).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kg.scenes.model import Scene, SceneObject
from kg.vocabulary import FLOOR_TYPE

FACTOR = 3.0
SLACK = 1.0
ROOM_MARGIN = 0.1
COVER_FRACTION = 0.5
#: Boxes thinner than this (metres) are slabs: counter tops, shelf boards (no obstacle
#: to derived cells either, ``kg.sources.derived_cells``).
SLAB_HEIGHT = 0.1


@dataclass(frozen=True)
class BoxOutlier:
    scene: str
    object_id: str
    object_type: str
    #: "height", "horizontal extent", "larger than the room" or "floor covered".
    measure: str
    value: float
    #: the type's median of that measure (the Floor box's extent for "larger than the room",
    #: the fraction the rule allows for "floor covered": ``value`` is then the fraction covered).
    reference: float

    def to_json(self) -> dict[str, Any]:
        return {
            "scene": self.scene, "object_id": self.object_id, "object_type": self.object_type,
            "measure": self.measure, "value": round(self.value, 4), "reference": round(self.reference, 4),
        }


def _measures(o: SceneObject) -> tuple[float, float]:
    sx, sy, sz = o.aabb_size
    return float(sy), float(sx + sz)


def box_outliers(scenes: Sequence[Scene]) -> list[BoxOutlier]:
    """Every outlier box of ``scenes`` (validated scenes), in scene and object order."""
    per_type: dict[str, list[tuple[float, float]]] = {}
    for s in scenes:
        for o in s.objects:
            if o.object_type != FLOOR_TYPE:
                per_type.setdefault(o.object_type, []).append(_measures(o))
    medians = {t: np.median(np.array(v), axis=0) for t, v in per_type.items()}
    out: list[BoxOutlier] = []
    for s in scenes:
        floors = [o for o in s.objects if o.object_type == FLOOR_TYPE]
        room_x = max((f.aabb_size[0] for f in floors), default=None)
        room_z = max((f.aabb_size[2] for f in floors), default=None)
        for o in s.objects:
            if o.object_type == FLOOR_TYPE:
                continue
            m = medians[o.object_type]
            for k, (name, value) in enumerate(zip(("height", "horizontal extent"), _measures(o))):
                ref = float(m[k])
                if value > FACTOR * ref and value - ref > SLACK:
                    out.append(BoxOutlier(s.name, o.object_id, o.object_type, name, value, ref))
                    break
            else:
                if room_x is not None and room_z is not None:
                    b = _room_outlier(s.name, o, room_x, room_z)
                    if b is not None:
                        out.append(b)
    return out


def _room_outlier(scene: str, o: SceneObject, room_x: float, room_z: float) -> BoxOutlier | None:
    """The box against its room's Floor box: larger than it, or covering most of it."""
    for value, ref in ((o.aabb_size[0], room_x), (o.aabb_size[2], room_z)):
        if value > ref + ROOM_MARGIN:
            return BoxOutlier(scene, o.object_id, o.object_type, "larger than the room", float(value), float(ref))
    floor = room_x * room_z
    covered = o.aabb_size[0] * o.aabb_size[2] / floor if floor > 0 else 0.0
    if covered > COVER_FRACTION and o.aabb_size[1] >= SLAB_HEIGHT:
        return BoxOutlier(scene, o.object_id, o.object_type, "floor covered", float(covered), COVER_FRACTION)
    return None


def outlier_metrics(outliers: Sequence[BoxOutlier]) -> dict[str, Any]:
    """The ``box_outliers`` entry of ``data/scenes/summary.json``."""
    return {
        "rule": f"height or size.x+size.z > {FACTOR:g} x the type's median and > median + {SLACK:g} m, "
                f"or wider than the Floor box + {ROOM_MARGIN:g} m, "
                f"or a footprint over {COVER_FRACTION:g} of the Floor box's (boxes {SLAB_HEIGHT:g} m tall or more)",
        "count": len(outliers),
        "objects": [b.to_json() for b in outliers],
    }
