"""The checks a scene must pass before later stages trust it.

:func:`validate_scene` is what every stage reading ``data/scenes/`` relies on;
:func:`validate_navigable` adds what sight and navigation need (a Floor, reachable
cells) and is checked by ``acquire``, so that a scene missing them fails there,
naming its file, instead of in ``visibility``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kg.scenes.model import Scene, SceneDataError, SceneObject
from kg.vocabulary import FLOOR_TYPE, ROOM_TYPES, SCENE_SPLITS

#: Coordinates and sizes beyond this (metres) are no AI2-THOR scene's.
MAX_COORDINATE = 1000.0


def validate_scene(scene: Scene, *, file: str | Path | None = None) -> None:
    """Raise :class:`SceneDataError` (naming file, scene, object and field) on a scene
    that later stages cannot trust: unknown room type or split, no objects,
    empty/duplicate object ids, empty type, NaN/inf or negative sizes, a parent id
    that is not in the scene, a non-finite reachable cell."""
    name = scene.name

    def error(message: str, field: str, object_id: str | None = None) -> SceneDataError:
        return SceneDataError(message, file=file, scene=name, object_id=object_id, field=field)

    if scene.room_type not in ROOM_TYPES:
        raise error(f"unknown room type {scene.room_type!r} (expected one of {', '.join(ROOM_TYPES)})", "room_type")
    if scene.split not in SCENE_SPLITS:
        raise error(f"unknown split {scene.split!r} (expected one of {', '.join(SCENE_SPLITS)})", "split")
    if not scene.objects:
        raise error("scene has no objects", "objects")
    ids: set[str] = set()
    for o in scene.objects:
        if not o.object_id:
            raise error("empty object id", "object_id")
        if o.object_id in ids:
            raise error("duplicate object id", "object_id", o.object_id)
        ids.add(o.object_id)
    for o in scene.objects:
        found = _object_error(o, ids)
        if found is not None:
            raise error(*found, o.object_id)
    if scene.reachable.size and not (np.isfinite(scene.reachable).all() and
                                     (np.abs(scene.reachable) <= MAX_COORDINATE).all()):
        raise error(f"a reachable cell is not finite or beyond +-{MAX_COORDINATE:g} m", "reachable")


def _object_error(o: SceneObject, ids: set[str]) -> tuple[str, str] | None:
    """(message, field) of the first thing wrong with one object, or None."""
    if not o.object_type:
        return "empty object type", "object_type"
    for vec_name, vec in (("position", o.position), ("aabb_center", o.aabb_center), ("aabb_size", o.aabb_size)):
        for axis, c in zip("xyz", vec):
            if c is None or not math.isfinite(c):
                return f"{c!r} is not a finite number", f"{vec_name}.{axis}"
            if abs(c) > MAX_COORDINATE:
                return f"{c!r} is beyond +-{MAX_COORDINATE:g} m, not a scene coordinate", f"{vec_name}.{axis}"
    if any(s < 0 for s in o.aabb_size):
        return f"negative size {o.aabb_size}", "aabb_size"
    if o.obb_corners is not None and not all(
        math.isfinite(c) and abs(c) <= MAX_COORDINATE for p in o.obb_corners for c in p
    ):
        return f"a corner is not finite or beyond +-{MAX_COORDINATE:g} m", "obb_corners"
    for p in o.parent_ids:
        if p not in ids:
            return f"parent id {p!r} is not an object of the scene", "parent_ids"
    return None


def validate_navigable(
    scene: Scene, *, file: str | Path | None = None, cells_field: str = "reachablePositions"
) -> None:
    """Raise :class:`SceneDataError` unless the scene has a ``Floor`` object (sight
    puts the eye above its box) and at least one reachable cell. ``cells_field``
    names where the cells were to come from, for the message."""
    if not any(o.object_type == FLOOR_TYPE for o in scene.objects):
        raise SceneDataError(
            f"no object of type {FLOOR_TYPE} (sight and navigation stand on it)", file=file, scene=scene.name,
            field="objects",
        )
    if len(scene.reachable) == 0:
        raise SceneDataError("no reachable cells", file=file, scene=scene.name, field=cells_field)
