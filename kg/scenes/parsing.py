"""AI2-THOR metadata -> the scene model: object entries and reachable positions.

Every reader checks what it reads and raises :class:`SceneDataError` naming the
file, scene, object and field of a missing or non-finite value.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from difflib import SequenceMatcher
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from kg.scenes.model import SceneDataError, SceneObject, Vec3

#: The keys of an object entry this parser reads (AI2-THOR 3.x-5.x names); other keys
#: (an entry has about 42) are ignored.
READ_KEYS = ("objectId", "objectType", "position", "axisAlignedBoundingBox", "objectOrientedBoundingBox",
             "parentReceptacles", "openable", "isOpen", "pickupable", "receptacle")
#: A key at least this similar to a read key it is not (difflib ratio, case and
#: underscores ignored) is a misspelling of it: ``parentReceptacle`` would otherwise
#: lose every on/in link in silence. No key of the real 5.0 dumps comes above 0.75.
MISSPELT_RATIO = 0.85


@lru_cache(maxsize=4096)
def misspelt_key(key: str) -> str | None:
    """The read key that ``key`` looks like a misspelling of, else None."""
    if key in READ_KEYS:
        return None

    def norm(k: str) -> str:
        return k.lower().replace("_", "")

    best = max(READ_KEYS, key=lambda r: SequenceMatcher(None, norm(key), norm(r)).ratio())
    return best if SequenceMatcher(None, norm(key), norm(best)).ratio() >= MISSPELT_RATIO else None


def _check_keys(raw: Mapping[str, Any], *, file: str | Path | None, scene: str, oid: str) -> None:
    """Refuse a key that misspells a read key the entry lacks (the value would be lost)."""
    for key in raw:
        near = misspelt_key(key) if isinstance(key, str) else None
        if near is not None and near not in raw:
            raise SceneDataError(f"unknown key {key!r}: did you mean {near!r}? (keys read: {', '.join(READ_KEYS)})",
                                 file=file, scene=scene, object_id=oid, field=key)


def _short(value: Any, limit: int = 60) -> str:
    """repr() cut to ``limit`` characters, for error messages about arbitrary input."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def finite_number(value: Any) -> bool:
    """A JSON number (not a boolean) that is finite as a float64."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond float64
        return False


def _vec3(raw: Any, key: str, *, file: str | Path | None, scene: str, oid: str, field_name: str) -> Vec3:
    def error(message: str, field: str) -> SceneDataError:
        return SceneDataError(message, file=file, scene=scene, object_id=oid, field=field)

    v = raw.get(key) if isinstance(raw, Mapping) else None
    if not isinstance(v, Mapping):
        raise error("missing or not an {x, y, z} object", field_name)
    out = []
    for axis in "xyz":
        c = v.get(axis)
        if c is None:
            raise error(f"missing {axis}", f"{field_name}.{axis}")
        if not finite_number(c):
            raise error(f"{axis} is {c!r}, not a finite number", f"{field_name}.{axis}")
        out.append(float(c))
    return (out[0], out[1], out[2])


def _corners(raw: Mapping[str, Any], *, file: str | Path | None, scene: str, oid: str) -> tuple[Vec3, ...] | None:
    obb = raw.get("objectOrientedBoundingBox")
    if obb is None:
        return None
    pts = obb.get("cornerPoints") if isinstance(obb, Mapping) else None
    if (
        not isinstance(pts, list)
        or len(pts) != 8
        or not all(isinstance(p, (list, tuple)) and len(p) == 3 and all(finite_number(c) for c in p) for p in pts)
    ):
        raise SceneDataError(
            "cornerPoints must be 8 finite [x, y, z] points", file=file, scene=scene, object_id=oid,
            field="objectOrientedBoundingBox.cornerPoints",
        )
    return tuple((float(p[0]), float(p[1]), float(p[2])) for p in pts)


def object_from_metadata(raw: Mapping[str, Any], *, scene: str, file: str | Path | None = None) -> SceneObject:
    """One entry of AI2-THOR ``event.metadata['objects']`` -> :class:`SceneObject`.

    Raises :class:`SceneDataError` naming file, scene, object and field on missing or
    non-finite values. The type is always ``objectType``, never parsed from the id.
    """
    if not isinstance(raw, Mapping):
        raise SceneDataError(f"object entry is {type(raw).__name__}, not a JSON object", file=file, scene=scene)
    oid = raw.get("objectId")
    if not isinstance(oid, str) or not oid:
        raise SceneDataError(
            "missing or empty objectId", file=file, scene=scene,
            object_id=raw.get("name") if isinstance(raw.get("name"), str) else None, field="objectId",
        )

    def error(message: str, field: str) -> SceneDataError:
        return SceneDataError(message, file=file, scene=scene, object_id=oid, field=field)

    _check_keys(raw, file=file, scene=scene, oid=oid)
    otype = raw.get("objectType")
    if not isinstance(otype, str) or not otype:
        raise error("missing or empty objectType", "objectType")
    pos = _vec3(raw, "position", file=file, scene=scene, oid=oid, field_name="position")
    aabb = raw.get("axisAlignedBoundingBox")
    if not isinstance(aabb, Mapping):
        if "objectBounds" in raw:
            raise error(
                "missing: this is AI2-THOR 2.x metadata (objectBounds); supported are dumps whose objects carry "
                "axisAlignedBoundingBox {center, size} (AI2-THOR 3.x-5.x; README, Supported AI2-THOR metadata)",
                "axisAlignedBoundingBox",
            )
        raise error("missing or not a {center, size} object", "axisAlignedBoundingBox")
    center = _vec3(aabb, "center", file=file, scene=scene, oid=oid, field_name="axisAlignedBoundingBox.center")
    size = _vec3(aabb, "size", file=file, scene=scene, oid=oid, field_name="axisAlignedBoundingBox.size")
    if any(s < 0 for s in size):
        raise error(f"negative size {size}", "axisAlignedBoundingBox.size")
    corners = _corners(raw, file=file, scene=scene, oid=oid)
    parents = raw.get("parentReceptacles") or []
    if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
        raise error("must be a list of object ids or null", "parentReceptacles")
    flags = {}
    for key in ("openable", "isOpen", "pickupable", "receptacle"):
        v = raw.get(key, False)
        if v is None:
            v = False
        if not isinstance(v, bool):
            raise error(f"{v!r} is not a boolean", key)
        flags[key] = v
    return SceneObject(
        object_id=oid,
        object_type=otype,
        position=pos,
        aabb_center=center,
        aabb_size=size,
        obb_corners=corners,
        parent_ids=tuple(parents),
        openable=flags["openable"],
        is_open=flags["isOpen"],
        pickupable=flags["pickupable"],
        receptacle=flags["receptacle"],
    )


def reachable_array(
    points: Any, *, scene: str, file: str | Path | None = None, field_name: str = "reachablePositions"
) -> np.ndarray:
    """A (N, 2) float64 (x, z) array from an (N, 2) array or a list of {x, y, z}.
    Anything else (a number, a string, a mapping) raises :class:`SceneDataError`."""
    if points is None:
        return np.zeros((0, 2), dtype=np.float64)
    if not isinstance(points, (np.ndarray, list, tuple)):
        raise SceneDataError(
            f"{type(points).__name__} {_short(points)}, expected a list of {{x, y, z}} points",
            file=file, scene=scene, field=field_name,
        )
    if isinstance(points, np.ndarray):
        arr = np.asarray(points)
        if arr.ndim != 2 or arr.shape[1] < 2 or not np.issubdtype(arr.dtype, np.number):
            raise SceneDataError(
                f"array of shape {arr.shape}, expected (N, 2)", file=file, scene=scene, field=field_name
            )
        arr = arr[:, :2].astype(np.float64)
    else:
        rows = []
        for i, p in enumerate(points):
            if not isinstance(p, Mapping) or not finite_number(p.get("x")) or not finite_number(p.get("z")):
                raise SceneDataError(
                    f"entry {i} is not a finite {{x, z}} point: {p!r}", file=file, scene=scene, field=field_name
                )
            rows.append((float(p["x"]), float(p["z"])))
        arr = np.array(rows, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(arr).all():
        raise SceneDataError("non-finite coordinate", file=file, scene=scene, field=field_name)
    return np.ascontiguousarray(arr)
