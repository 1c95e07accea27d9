"""The ``data/scenes/`` tables (docs/CONTRACTS.md): Arrow schemas, scenes <-> tables,
metrics, and deterministic writing and reading of the folder."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kg.files import write_json
from kg.scenes.lattice import given_grid_size
from kg.scenes.model import Scene, SceneDataError, SceneObject, Vec3, sort_scenes
from kg.vocabulary import ROOM_TYPES

SCENES_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("room_type", pa.string()),
        ("split", pa.string()),
        ("source", pa.string()),
        ("grid_size", pa.float64()),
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
#: The few headline numbers (DVC's metric) and the full account.
METRICS_FILE = "metrics.json"
SUMMARY_FILE = "summary.json"


def _objects_table(scenes: Sequence[Scene]) -> pa.Table:
    cols: dict[str, list[Any]] = {f.name: [] for f in OBJECTS_SCHEMA}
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
    return pa.table(cols, schema=OBJECTS_SCHEMA)


def _reachable_table(scenes: Sequence[Scene]) -> pa.Table:
    rs: list[str] = []
    rx, rz = [], []
    for s in scenes:
        r = np.asarray(s.reachable, dtype=np.float64).reshape(-1, 2)
        rs.extend([s.name] * len(r))
        rx.append(r[:, 0])
        rz.append(r[:, 1])
    return pa.table(
        {
            "scene": pa.array(rs, pa.string()),
            "x": pa.array(np.concatenate(rx) if rx else np.zeros(0), pa.float64()),
            "z": pa.array(np.concatenate(rz) if rz else np.zeros(0), pa.float64()),
        },
        schema=REACHABLE_SCHEMA,
    )


def scene_grid_size(scene: Scene) -> float:
    """The spacing recorded for ``scene``: its source's, else read off its cells."""
    return float(scene.grid_size) if scene.grid_size is not None else given_grid_size(scene.reachable)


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
            "grid_size": [scene_grid_size(s) for s in scenes],
        },
        schema=SCENES_SCHEMA,
    )
    return st, _objects_table(scenes), _reachable_table(scenes)


def write_table(table: pa.Table, path: Path) -> None:
    """Deterministic Parquet: explicit schema, no pandas metadata, fixed options."""
    table = table.replace_schema_metadata(None)
    pq.write_table(table, path, compression="zstd", use_dictionary=True, write_statistics=True)


def scene_metrics(scenes: Sequence[Scene]) -> dict[str, Any]:
    """Counts of scenes, objects, object types and reachable cells, overall and per room type."""
    per_room: dict[str, dict[str, int]] = {}
    types: set[str] = set()
    for s in scenes:
        r = per_room.setdefault(s.room_type, {"scenes": 0, "objects": 0, "reachable_cells": 0})
        r["scenes"] += 1
        r["objects"] += len(s.objects)
        r["reachable_cells"] += int(len(s.reachable))
        types.update(o.object_type for o in s.objects)

    def room_order(room: str) -> int:
        return ROOM_TYPES.index(room) if room in ROOM_TYPES else 99

    return {
        "scenes": len(scenes),
        "objects": sum(len(s.objects) for s in scenes),
        "types": len(types),
        "reachable_cells": int(sum(len(s.reachable) for s in scenes)),
        "per_room_type": {k: per_room[k] for k in sorted(per_room, key=room_order)},
    }


def write_scenes(scenes: Sequence[Scene], folder: Path, metrics: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Write scenes/objects/reachable Parquet, summary.json (the counts, checks and
    lists) and metrics.json (their headline numbers) into ``folder``.

    All tables are built in memory first, so a bad scene raises before any file is
    written. ``metrics`` adds to (or overrides) the counts of :func:`scene_metrics`.
    Returns the metrics written.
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
    write_json(m, folder / SUMMARY_FILE)
    write_json(scene_headline(m), folder / METRICS_FILE)
    return m


def scene_headline(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The numbers of summary.json worth a column in ``dvc metrics show``."""
    keys = ("scenes", "objects", "types", "reachable_cells")
    out: dict[str, Any] = {k: summary[k] for k in keys if k in summary}
    if isinstance(summary.get("mapping_check"), Mapping):
        out["mapping_check_fraction"] = summary["mapping_check"].get("fraction")
    if isinstance(summary.get("box_outliers"), Mapping):
        out["box_outliers"] = summary["box_outliers"].get("count")
    origins = summary.get("reachable_origin", {})
    if isinstance(origins, Mapping) and isinstance(origins.get("counts"), Mapping):
        out["cells_derived_scenes"] = sum(n for k, n in origins["counts"].items() if "derived" in k)
    return out


def _read(folder: Path, name: str, schema: pa.Schema) -> pa.Table:
    path = folder / name
    if not path.is_file():
        raise SceneDataError("file not found", file=path)
    t = pq.read_table(path)
    for f in schema:
        if f.name not in t.column_names:
            raise SceneDataError("missing column", file=path, field=f.name)
    return t


def _vec(columns: dict[str, list[Any]], keys: tuple[str, str, str], row: int) -> Vec3:
    """Three float columns of one row; a null reads as NaN (validation names it)."""
    x, y, z = (float("nan") if columns[k][row] is None else float(columns[k][row]) for k in keys)
    return (x, y, z)


def _objects_by_scene(folder: Path, ot: pa.Table, scene_names: Sequence[str]) -> dict[str, list[SceneObject]]:
    by_scene: dict[str, list[SceneObject]] = {n: [] for n in scene_names}
    file = folder / OBJECTS_FILE
    od = ot.to_pydict()
    for i in range(ot.num_rows):
        sc = od["scene"][i]
        oid = od["object_id"][i]
        if sc not in by_scene:
            raise SceneDataError(
                f"object of a scene not in {SCENES_FILE}", file=file, scene=sc, object_id=oid, field="scene"
            )
        flat = od["obb_corners"][i]
        corners: tuple[Vec3, ...] | None = None
        if flat is not None:
            if len(flat) != 24:
                raise SceneDataError(
                    f"{len(flat)} values, expected 24", file=file, scene=sc, object_id=oid, field="obb_corners"
                )
            corners = tuple((flat[j], flat[j + 1], flat[j + 2]) for j in range(0, 24, 3))
        by_scene[sc].append(
            SceneObject(
                object_id=oid or "",
                object_type=od["object_type"][i] or "",
                position=_vec(od, ("pos_x", "pos_y", "pos_z"), i),
                aabb_center=_vec(od, ("aabb_cx", "aabb_cy", "aabb_cz"), i),
                aabb_size=_vec(od, ("aabb_sx", "aabb_sy", "aabb_sz"), i),
                obb_corners=corners,
                parent_ids=tuple(od["parent_ids"][i] or ()),
                openable=bool(od["openable"][i]),
                is_open=bool(od["is_open"][i]),
                pickupable=bool(od["pickupable"][i]),
                receptacle=bool(od["receptacle"][i]),
            )
        )
    return by_scene


def load_scenes(folder: str | Path) -> list[Scene]:
    """Read a ``data/scenes/`` folder back into :class:`Scene` objects (no validation:
    call ``kg.scenes.validation.validate_scene``). Scene order and object order as in
    the files."""
    folder = Path(folder)
    st = _read(folder, SCENES_FILE, SCENES_SCHEMA).to_pydict()
    ot = _read(folder, OBJECTS_FILE, OBJECTS_SCHEMA)
    rt = _read(folder, REACHABLE_FILE, REACHABLE_SCHEMA)
    by_scene = _objects_by_scene(folder, ot, st["scene"])
    rscene = np.asarray(rt.column("scene").to_numpy(zero_copy_only=False))
    rx = rt.column("x").to_numpy()
    rz = rt.column("z").to_numpy()
    out = []
    for name, room, split, source, grid in zip(st["scene"], st["room_type"], st["split"], st["source"],
                                               st["grid_size"]):
        mask = rscene == name
        cells = np.stack([rx[mask], rz[mask]], axis=1).astype(np.float64)
        spacing = None if grid is None else float(grid)
        out.append(Scene(name, room, split, source, tuple(by_scene[name]), cells, spacing))
    return out
