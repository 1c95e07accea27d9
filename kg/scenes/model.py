"""The scene model: typed scenes and objects, their contract order, and the error of
bad scene input.

Every source (iTHOR wheels, AI2-THOR metadata dumps, ProcTHOR houses) yields a list
of :class:`Scene`; ``kg.scenes.tables`` writes them as the ``data/scenes/`` tables of
docs/CONTRACTS.md and reads them back.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kg.errors import InputError
from kg.vocabulary import ROOM_TYPES, floorplan_number


class SceneDataError(InputError):
    """Bad scene input. The message names the file, scene, object and field."""

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        scene: str | None = None,
        object_id: str | None = None,
        field: str | None = None,
    ) -> None:
        self.file = None if file is None else str(file)
        self.scene = scene
        self.object_id = object_id
        self.field = field
        where = []
        if file is not None:
            where.append(f"file {self.file}")
        if scene is not None:
            where.append(f"scene {scene}")
        if object_id is not None:
            where.append(f"object {object_id}")
        if field is not None:
            where.append(f"field {field}")
        self.reason = message
        super().__init__(f"{', '.join(where)}: {message}" if where else message)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SceneObject:
    object_id: str
    object_type: str
    position: Vec3
    aabb_center: Vec3
    aabb_size: Vec3
    #: 8 corners x (x, y, z), or None when the source has no oriented box.
    obb_corners: tuple[Vec3, ...] | None = None
    #: parentReceptacles as listed by the source (may be several, may be empty).
    parent_ids: tuple[str, ...] = ()
    openable: bool = False
    is_open: bool = False
    pickupable: bool = False
    receptacle: bool = False


@dataclass(frozen=True)
class Scene:
    name: str
    room_type: str
    split: str
    source: str
    objects: tuple[SceneObject, ...]
    #: (N, 2) float64 array of reachable (x, z) cells; row i is cell index i.
    reachable: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), compare=False)
    #: spacing of the lattice of ``reachable`` in metres (``kg.scenes.lattice``); None:
    #: read off the cells when the tables are written.
    grid_size: float | None = None


def _natural_key(name: str) -> tuple[int | str, ...]:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def scene_sort_key(scene: Scene) -> tuple[int, int, int, tuple[int | str, ...]]:
    room = ROOM_TYPES.index(scene.room_type) if scene.room_type in ROOM_TYPES else len(ROOM_TYPES)
    n = floorplan_number(scene.name)
    return (room, 0 if n is not None else 1, n if n is not None else 0, _natural_key(scene.name))


def sort_scenes(scenes: Iterable[Scene]) -> list[Scene]:
    """Contract order: room type (Kitchen, LivingRoom, Bedroom, Bathroom), then
    floor-plan number (other names in natural order); objects by object_id."""
    out = []
    for s in sorted(scenes, key=scene_sort_key):
        objs = tuple(sorted(s.objects, key=lambda o: o.object_id))
        out.append(Scene(s.name, s.room_type, s.split, s.source, objs, s.reachable, s.grid_size))
    return out


def select_scenes(scenes: Sequence[Scene], names: Iterable[object] | None) -> list[Scene]:
    """Keep only the scenes named by the ``data.scenes`` param (None = all), in the
    given order. An unknown name raises :class:`InputError` naming it."""
    if names is None:
        return list(scenes)
    wanted = [str(n) for n in names]
    known = {s.name for s in scenes}
    unknown = [n for n in wanted if n not in known]
    if unknown:
        raise InputError(f"params data.scenes: unknown scene(s) {unknown} (the source has {len(known)} scenes)")
    keep = set(wanted)
    return [s for s in scenes if s.name in keep]
