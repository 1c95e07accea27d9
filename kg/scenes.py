"""The scene model: typed scenes and objects, and the `data/scenes/` tables.

`acquire` turns any source (iTHOR wheels, AI2-THOR metadata dumps, ProcTHOR houses)
into a list of :class:`Scene` and writes them with :func:`write_scenes`; every later
stage reads them back with :func:`load_scenes`. Tables follow docs/CONTRACTS.md.
"""
from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOM_TYPES: tuple[str, ...] = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")
SPLITS: tuple[str, ...] = ("train", "val", "test")

#: iTHOR floor-plan numbering: kitchens 1-30, living rooms 201-230, bedrooms 301-330,
#: bathrooms 401-430.
FLOORPLAN_BASE: dict[str, int] = {"Kitchen": 0, "LivingRoom": 200, "Bedroom": 300, "Bathroom": 400}

SCENES_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("room_type", pa.string()),
        ("split", pa.string()),
        ("source", pa.string()),
    ]
)

OBJECTS_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("object_id", pa.string()),
        ("object_type", pa.string()),
        ("pos_x", pa.float64()),
        ("pos_y", pa.float64()),
        ("pos_z", pa.float64()),
        ("aabb_cx", pa.float64()),
        ("aabb_cy", pa.float64()),
        ("aabb_cz", pa.float64()),
        ("aabb_sx", pa.float64()),
        ("aabb_sy", pa.float64()),
        ("aabb_sz", pa.float64()),
        ("obb_corners", pa.list_(pa.float64())),
        ("parent_ids", pa.list_(pa.string())),
        ("openable", pa.bool_()),
        ("is_open", pa.bool_()),
        ("pickupable", pa.bool_()),
        ("receptacle", pa.bool_()),
    ]
)

REACHABLE_SCHEMA = pa.schema([("scene", pa.string()), ("x", pa.float64()), ("z", pa.float64())])

SCENES_FILE = "scenes.parquet"
OBJECTS_FILE = "objects.parquet"
REACHABLE_FILE = "reachable.parquet"
METRICS_FILE = "metrics.json"


class SceneDataError(ValueError):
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


@dataclass(frozen=True)
class SceneObject:
    object_id: str
    object_type: str
    position: tuple[float, float, float]
    aabb_center: tuple[float, float, float]
    aabb_size: tuple[float, float, float]
    #: 8 corners x (x, y, z), or None when the source has no oriented box.
    obb_corners: tuple[tuple[float, float, float], ...] | None = None
    #: parentReceptacles as listed by the source (may be several, may be empty).
    parent_ids: tuple[str, ...] = ()
    openable: bool = False
    is_open: bool = False
    pickupable: bool = False
    receptacle: bool = False

    @property
    def aabb_min(self) -> tuple[float, float, float]:
        return tuple(c - s / 2 for c, s in zip(self.aabb_center, self.aabb_size))  # type: ignore[return-value]

    @property
    def aabb_max(self) -> tuple[float, float, float]:
        return tuple(c + s / 2 for c, s in zip(self.aabb_center, self.aabb_size))  # type: ignore[return-value]


@dataclass(frozen=True)
class Scene:
    name: str
    room_type: str
    split: str
    source: str
    objects: tuple[SceneObject, ...]
    #: (N, 2) float64 array of reachable (x, z) cells; row i is cell index i.
    reachable: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), compare=False)

    def object(self, object_id: str) -> SceneObject:
        for o in self.objects:
            if o.object_id == object_id:
                return o
        raise KeyError(f"scene {self.name} has no object {object_id!r}")


# --------------------------------------------------------------------------- naming

_FLOORPLAN_RE = re.compile(r"FloorPlan(\d+)(?:_physics)?$")


def floorplan_number(scene: str) -> int | None:
    m = _FLOORPLAN_RE.search(scene)
    return int(m.group(1)) if m else None


def room_type_for_floorplan(number: int) -> str:
    """iTHOR convention: 1-30 Kitchen, 201-230 LivingRoom, 301-330 Bedroom, 401-430 Bathroom."""
    for room, base in FLOORPLAN_BASE.items():
        if base + 1 <= number <= base + 30:
            return room
    raise ValueError(f"FloorPlan{number} is not an iTHOR room scene (1-30, 201-230, 301-330, 401-430)")


def split_for_index(index: int) -> str:
    """iTHOR split by the scene's 1-based index within its room type: 1-20 train,
    21-25 val, 26-30 test."""
    if not 1 <= index <= 30:
        raise ValueError(f"iTHOR scene index {index} not in 1..30")
    return "train" if index <= 20 else "val" if index <= 25 else "test"


def split_for_floorplan(number: int) -> str:
    return split_for_index(number % 100 if number > 100 else number)


def normalise_room_type(value: str) -> str | None:
    """Map spellings like 'kitchens', 'living_room', 'Living Room', 'LivingRoom' to
    the contract's room type; None when it is not one of the four."""
    key = re.sub(r"[^a-z]", "", str(value).lower())
    if key.endswith("s"):
        key = key[:-1]
    return {"kitchen": "Kitchen", "livingroom": "LivingRoom", "bedroom": "Bedroom", "bathroom": "Bathroom"}.get(key)


def _natural_key(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def scene_sort_key(scene: Scene) -> tuple:
    room = ROOM_TYPES.index(scene.room_type) if scene.room_type in ROOM_TYPES else len(ROOM_TYPES)
    n = floorplan_number(scene.name)
    return (room, 0 if n is not None else 1, n if n is not None else 0, _natural_key(scene.name))


def sort_scenes(scenes: Iterable[Scene]) -> list[Scene]:
    """Contract order: room type (Kitchen, LivingRoom, Bedroom, Bathroom), then
    floor-plan number (other names in natural order); objects by object_id."""
    out = []
    for s in sorted(scenes, key=scene_sort_key):
        objs = tuple(sorted(s.objects, key=lambda o: o.object_id))
        out.append(Scene(s.name, s.room_type, s.split, s.source, objs, s.reachable))
    return out


# --------------------------------------------------------------------------- parsing


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _vec3(raw: Mapping, key: str, *, file, scene, oid, field_name) -> tuple[float, float, float]:
    v = raw.get(key) if isinstance(raw, Mapping) else None
    if not isinstance(v, Mapping):
        raise SceneDataError("missing or not an {x, y, z} object", file=file, scene=scene, object_id=oid, field=field_name)
    out = []
    for axis in "xyz":
        c = v.get(axis)
        if c is None:
            raise SceneDataError(f"missing {axis}", file=file, scene=scene, object_id=oid, field=f"{field_name}.{axis}")
        if not _finite(c):
            raise SceneDataError(f"{axis} is {c!r}, not a finite number", file=file, scene=scene, object_id=oid, field=f"{field_name}.{axis}")
        out.append(float(c))
    return tuple(out)  # type: ignore[return-value]


def object_from_metadata(raw: Mapping[str, Any], *, scene: str, file: str | Path | None = None) -> SceneObject:
    """One entry of AI2-THOR ``event.metadata['objects']`` -> :class:`SceneObject`.

    Raises :class:`SceneDataError` naming file, scene, object and field on missing or
    non-finite values. The type is always ``objectType``, never parsed from the id.
    """
    if not isinstance(raw, Mapping):
        raise SceneDataError(f"object entry is {type(raw).__name__}, not a JSON object", file=file, scene=scene)
    oid = raw.get("objectId")
    if not isinstance(oid, str) or not oid:
        raise SceneDataError("missing or empty objectId", file=file, scene=scene, object_id=raw.get("name"), field="objectId")
    otype = raw.get("objectType")
    if not isinstance(otype, str) or not otype:
        raise SceneDataError("missing or empty objectType", file=file, scene=scene, object_id=oid, field="objectType")
    kw = dict(file=file, scene=scene, oid=oid)
    pos = _vec3(raw, "position", field_name="position", **kw)
    aabb = raw.get("axisAlignedBoundingBox")
    if not isinstance(aabb, Mapping):
        raise SceneDataError("missing", file=file, scene=scene, object_id=oid, field="axisAlignedBoundingBox")
    center = _vec3(aabb, "center", field_name="axisAlignedBoundingBox.center", **kw)
    size = _vec3(aabb, "size", field_name="axisAlignedBoundingBox.size", **kw)
    if any(s < 0 for s in size):
        raise SceneDataError(f"negative size {size}", file=file, scene=scene, object_id=oid, field="axisAlignedBoundingBox.size")
    obb = raw.get("objectOrientedBoundingBox")
    corners = None
    if obb is not None:
        pts = obb.get("cornerPoints") if isinstance(obb, Mapping) else None
        if (
            not isinstance(pts, list)
            or len(pts) != 8
            or not all(isinstance(p, (list, tuple)) and len(p) == 3 and all(_finite(c) for c in p) for p in pts)
        ):
            raise SceneDataError(
                "cornerPoints must be 8 finite [x, y, z] points", file=file, scene=scene, object_id=oid,
                field="objectOrientedBoundingBox.cornerPoints",
            )
        corners = tuple(tuple(float(c) for c in p) for p in pts)
    parents = raw.get("parentReceptacles") or []
    if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
        raise SceneDataError("must be a list of object ids or null", file=file, scene=scene, object_id=oid, field="parentReceptacles")
    flags = {}
    for key in ("openable", "isOpen", "pickupable", "receptacle"):
        v = raw.get(key, False)
        if v is None:
            v = False
        if not isinstance(v, bool):
            raise SceneDataError(f"{v!r} is not a boolean", file=file, scene=scene, object_id=oid, field=key)
        flags[key] = v
    return SceneObject(
        object_id=oid,
        object_type=otype,
        position=pos,
        aabb_center=center,
        aabb_size=size,
        obb_corners=corners,  # type: ignore[arg-type]
        parent_ids=tuple(parents),
        openable=flags["openable"],
        is_open=flags["isOpen"],
        pickupable=flags["pickupable"],
        receptacle=flags["receptacle"],
    )


def reachable_array(points: Any, *, scene: str, file: str | Path | None = None, field_name: str = "reachablePositions") -> np.ndarray:
    """A (N, 2) float64 (x, z) array from an (N, 2) array or a list of {x, y, z}."""
    if points is None:
        return np.zeros((0, 2), dtype=np.float64)
    if isinstance(points, np.ndarray):
        arr = np.asarray(points, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] < 2:
            raise SceneDataError(f"array of shape {arr.shape}, expected (N, 2)", file=file, scene=scene, field=field_name)
        arr = arr[:, :2]
    else:
        rows = []
        for i, p in enumerate(points):
            if not isinstance(p, Mapping) or not _finite(p.get("x")) or not _finite(p.get("z")):
                raise SceneDataError(f"entry {i} is not a finite {{x, z}} point: {p!r}", file=file, scene=scene, field=field_name)
            rows.append((float(p["x"]), float(p["z"])))
        arr = np.array(rows, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(arr).all():
        raise SceneDataError("non-finite coordinate", file=file, scene=scene, field=field_name)
    return np.ascontiguousarray(arr)


# --------------------------------------------------------------------------- validation


def validate_scene(scene: Scene, *, file: str | Path | None = None) -> None:
    """Raise :class:`SceneDataError` on a scene that later stages cannot trust:
    unknown room type or split, no objects, empty/duplicate object ids, empty type,
    NaN/inf or negative sizes, a parent id that is not in the scene."""
    kw = dict(file=file, scene=scene.name)
    if scene.room_type not in ROOM_TYPES:
        raise SceneDataError(f"unknown room type {scene.room_type!r} (expected one of {', '.join(ROOM_TYPES)})", field="room_type", **kw)
    if scene.split not in SPLITS:
        raise SceneDataError(f"unknown split {scene.split!r} (expected one of {', '.join(SPLITS)})", field="split", **kw)
    if not scene.objects:
        raise SceneDataError("scene has no objects", field="objects", **kw)
    ids: set[str] = set()
    for o in scene.objects:
        if not o.object_id:
            raise SceneDataError("empty object id", field="object_id", **kw)
        if o.object_id in ids:
            raise SceneDataError("duplicate object id", object_id=o.object_id, field="object_id", **kw)
        ids.add(o.object_id)
    for o in scene.objects:
        if not o.object_type:
            raise SceneDataError("empty object type", object_id=o.object_id, field="object_type", **kw)
        for name, vec in (("position", o.position), ("aabb_center", o.aabb_center), ("aabb_size", o.aabb_size)):
            for axis, c in zip("xyz", vec):
                if c is None or not math.isfinite(c):
                    raise SceneDataError(f"{c!r} is not a finite number", object_id=o.object_id, field=f"{name}.{axis}", **kw)
        if any(s < 0 for s in o.aabb_size):
            raise SceneDataError(f"negative size {o.aabb_size}", object_id=o.object_id, field="aabb_size", **kw)
        if o.obb_corners is not None and not all(math.isfinite(c) for p in o.obb_corners for c in p):
            raise SceneDataError("non-finite corner", object_id=o.object_id, field="obb_corners", **kw)
        for p in o.parent_ids:
            if p not in ids:
                raise SceneDataError(f"parent id {p!r} is not an object of the scene", object_id=o.object_id, field="parent_ids", **kw)
    if scene.reachable.size and not np.isfinite(scene.reachable).all():
        raise SceneDataError("non-finite reachable cell", field="reachable", **kw)


# --------------------------------------------------------------------------- tables


def scenes_to_tables(scenes: Sequence[Scene]) -> tuple[pa.Table, pa.Table, pa.Table]:
    """(scenes, objects, reachable) Arrow tables in contract order and schema."""
    scenes = sort_scenes(scenes)
    names = [s.name for s in scenes]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SceneDataError(f"duplicate scene names {dup}", field="scene")
    st = pa.table(
        {
            "scene": names,
            "room_type": [s.room_type for s in scenes],
            "split": [s.split for s in scenes],
            "source": [s.source for s in scenes],
        },
        schema=SCENES_SCHEMA,
    )
    cols: dict[str, list] = {f.name: [] for f in OBJECTS_SCHEMA}
    for s in scenes:
        for o in s.objects:
            cols["scene"].append(s.name)
            cols["object_id"].append(o.object_id)
            cols["object_type"].append(o.object_type)
            for k, v in zip(("pos_x", "pos_y", "pos_z"), o.position):
                cols[k].append(float(v))
            for k, v in zip(("aabb_cx", "aabb_cy", "aabb_cz"), o.aabb_center):
                cols[k].append(float(v))
            for k, v in zip(("aabb_sx", "aabb_sy", "aabb_sz"), o.aabb_size):
                cols[k].append(float(v))
            cols["obb_corners"].append(None if o.obb_corners is None else [float(c) for p in o.obb_corners for c in p])
            cols["parent_ids"].append(list(o.parent_ids))
            cols["openable"].append(bool(o.openable))
            cols["is_open"].append(bool(o.is_open))
            cols["pickupable"].append(bool(o.pickupable))
            cols["receptacle"].append(bool(o.receptacle))
    ot = pa.table(cols, schema=OBJECTS_SCHEMA)
    rs, rx, rz = [], [], []
    for s in scenes:
        r = np.asarray(s.reachable, dtype=np.float64).reshape(-1, 2)
        rs.extend([s.name] * len(r))
        rx.append(r[:, 0])
        rz.append(r[:, 1])
    rt = pa.table(
        {
            "scene": pa.array(rs, pa.string()),
            "x": pa.array(np.concatenate(rx) if rx else np.zeros(0), pa.float64()),
            "z": pa.array(np.concatenate(rz) if rz else np.zeros(0), pa.float64()),
        },
        schema=REACHABLE_SCHEMA,
    )
    return st, ot, rt


def write_table(table: pa.Table, path: Path) -> None:
    """Deterministic Parquet: explicit schema, no pandas metadata, fixed options."""
    table = table.replace_schema_metadata(None)
    pq.write_table(table, path, compression="zstd", use_dictionary=True, write_statistics=True)


def scene_metrics(scenes: Sequence[Scene]) -> dict[str, Any]:
    per_room: dict[str, dict[str, int]] = {}
    types: set[str] = set()
    for s in scenes:
        r = per_room.setdefault(s.room_type, {"scenes": 0, "objects": 0, "reachable_cells": 0})
        r["scenes"] += 1
        r["objects"] += len(s.objects)
        r["reachable_cells"] += int(len(s.reachable))
        types.update(o.object_type for o in s.objects)
    return {
        "scenes": len(scenes),
        "objects": sum(len(s.objects) for s in scenes),
        "types": len(types),
        "reachable_cells": int(sum(len(s.reachable) for s in scenes)),
        "per_room_type": {k: per_room[k] for k in sorted(per_room, key=lambda k: ROOM_TYPES.index(k) if k in ROOM_TYPES else 99)},
    }


def write_json(obj: Any, path: Path) -> None:
    path.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_scenes(scenes: Sequence[Scene], folder: Path, metrics: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Write scenes/objects/reachable Parquet + metrics.json into ``folder``.

    All tables are built in memory first, so a bad scene raises before any file is
    written. Returns the metrics written.
    """
    folder = Path(folder)
    st, ot, rt = scenes_to_tables(scenes)
    m = scene_metrics(scenes)
    if metrics:
        m.update(metrics)
    folder.mkdir(parents=True, exist_ok=True)
    write_table(st, folder / SCENES_FILE)
    write_table(ot, folder / OBJECTS_FILE)
    write_table(rt, folder / REACHABLE_FILE)
    write_json(m, folder / METRICS_FILE)
    return m


def _read(folder: Path, name: str, schema: pa.Schema) -> pa.Table:
    path = folder / name
    if not path.is_file():
        raise SceneDataError("file not found", file=path)
    t = pq.read_table(path)
    for f in schema:
        if f.name not in t.column_names:
            raise SceneDataError("missing column", file=path, field=f.name)
    return t


def load_scenes(folder: str | Path) -> list[Scene]:
    """Read a `data/scenes/` folder back into :class:`Scene` objects (no validation:
    call :func:`validate_scene`). Scene order and object order as in the files."""
    folder = Path(folder)
    st = _read(folder, SCENES_FILE, SCENES_SCHEMA).to_pydict()
    ot = _read(folder, OBJECTS_FILE, OBJECTS_SCHEMA)
    rt = _read(folder, REACHABLE_FILE, REACHABLE_SCHEMA)
    by_scene: dict[str, list[SceneObject]] = {n: [] for n in st["scene"]}
    od = ot.to_pydict()
    for i in range(ot.num_rows):
        sc = od["scene"][i]
        if sc not in by_scene:
            raise SceneDataError(f"object of a scene not in {SCENES_FILE}", file=folder / OBJECTS_FILE, scene=sc, object_id=od["object_id"][i], field="scene")
        corners = od["obb_corners"][i]
        if corners is not None:
            if len(corners) != 24:
                raise SceneDataError(f"{len(corners)} values, expected 24", file=folder / OBJECTS_FILE, scene=sc, object_id=od["object_id"][i], field="obb_corners")
            corners = tuple(tuple(corners[j : j + 3]) for j in range(0, 24, 3))

        def f(k: str) -> float:
            v = od[k][i]
            return float("nan") if v is None else float(v)

        by_scene[sc].append(
            SceneObject(
                object_id=od["object_id"][i] or "",
                object_type=od["object_type"][i] or "",
                position=(f("pos_x"), f("pos_y"), f("pos_z")),
                aabb_center=(f("aabb_cx"), f("aabb_cy"), f("aabb_cz")),
                aabb_size=(f("aabb_sx"), f("aabb_sy"), f("aabb_sz")),
                obb_corners=corners,
                parent_ids=tuple(od["parent_ids"][i] or ()),
                openable=bool(od["openable"][i]),
                is_open=bool(od["is_open"][i]),
                pickupable=bool(od["pickupable"][i]),
                receptacle=bool(od["receptacle"][i]),
            )
        )
    rscene = np.asarray(rt.column("scene").to_numpy(zero_copy_only=False))
    rx = rt.column("x").to_numpy()
    rz = rt.column("z").to_numpy()
    out = []
    for name, room, split, source in zip(st["scene"], st["room_type"], st["split"], st["source"]):
        mask = rscene == name
        out.append(Scene(name, room, split, source, tuple(by_scene[name]), np.stack([rx[mask], rz[mask]], axis=1).astype(np.float64)))
    return out


# --------------------------------------------------------------------------- geometry check


@dataclass(frozen=True)
class MappingCheck:
    """Result of :func:`check_mapping`: how many pickupable objects lie within
    ``radius`` (x, z) of a reachable cell of their own scene."""

    objects: int
    near: int
    radius: float
    min_fraction: float
    far: tuple[tuple[str, str], ...]  # (scene, object_id) of the objects not near

    @property
    def fraction(self) -> float:
        return self.near / self.objects if self.objects else 0.0

    @property
    def ok(self) -> bool:
        return self.objects > 0 and self.fraction >= self.min_fraction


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
