"""Geometric check that each scene's objects and reachable cells belong together."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kg.scenes.model import Scene


@dataclass(frozen=True)
class MappingCheck:
    """Result of :func:`check_mapping`: how many pickupable objects lie within
    ``radius`` (x, z) of a reachable cell of their own scene."""

    objects: int
    near: int
    radius: float
    min_fraction: float
    #: (scene, object_id) of the objects not near a cell.
    far: tuple[tuple[str, str], ...]

    @property
    def fraction(self) -> float:
        return self.near / self.objects if self.objects else 0.0

    @property
    def ok(self) -> bool:
        return self.objects > 0 and self.fraction >= self.min_fraction

    def metrics(self) -> dict[str, Any]:
        """The check as recorded in ``data/scenes/summary.json``."""
        return {
            "pickupable_objects": self.objects, "within_radius": self.near, "radius_m": self.radius,
            "fraction": round(self.fraction, 6), "min_fraction": self.min_fraction,
        }


def check_mapping(scenes: Sequence[Scene], *, radius: float = 1.5, min_fraction: float = 0.99) -> MappingCheck:
    """Geometric check of the scene-name <-> layout pairing: >= ``min_fraction`` of
    the pickupable objects must lie within ``radius`` metres (x, z) of a reachable
    cell of their scene. A wrong (e.g. shuffled) pairing fails it."""
    total = near = 0
    far: list[tuple[str, str]] = []
    for s in scenes:
        cells = np.asarray(s.reachable, dtype=np.float64).reshape(-1, 2)
        pts = [(o.object_id, o.position[0], o.position[2]) for o in s.objects if o.pickupable]
        if not pts:
            continue
        xy = np.array([(p[1], p[2]) for p in pts])
        if len(cells):
            d2 = ((xy[:, None, :] - cells[None, :, :]) ** 2).sum(-1).min(axis=1)
            ok = d2 <= radius * radius
        else:
            ok = np.zeros(len(pts), dtype=bool)
        total += len(pts)
        near += int(ok.sum())
        far.extend((s.name, p[0]) for p, k in zip(pts, ok) if not k)
    return MappingCheck(total, near, radius, min_fraction, tuple(far))
