"""The visibility table of many scenes (the `visibility` stage's library side).

Input: the acquire tables (``objects.parquet`` and ``reachable.parquet`` rows as
pandas frames); output: one row per (scene, cell, view, object) with at least
one visible pixel, sorted by (scene, cell, view, object_id), plus summaries.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from typing import Callable, Iterable

import numpy as np
import pandas as pd
import pyarrow as pa

from nav_eval.boxes import boxes_from_frame
from nav_eval.camera import CameraSpec
from nav_eval.sight import candidate_mask, cast_scene

SCHEMA = pa.schema([
    ("scene", pa.string()),
    ("cell", pa.int32()),
    ("view", pa.int8()),
    ("object_id", pa.string()),
    ("object_type", pa.string()),
    ("area_fraction", pa.float32()),
    ("visible_pixels", pa.int32()),
])

ROOM_TYPES = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")


def load_query_types() -> list[str]:
    """The paper's 111 query types (``nav_eval/data/query_types.txt``)."""
    text = resources.files("nav_eval").joinpath("data/query_types.txt").read_text()
    return [t.strip() for t in text.splitlines() if t.strip()]


@dataclass(frozen=True)
class SightParams:
    camera: CameraSpec = field(default_factory=CameraSpec)
    render_size: int = 300
    use_obb: bool = False


def scene_rows(scene: str, objects: pd.DataFrame, cells_xz: np.ndarray, params: SightParams,
               query_types: Iterable[str]) -> tuple[pd.DataFrame, int]:
    """Rows of one scene (sorted by cell, view, object_id) and its overflow pixel count."""
    objects = objects.sort_values("object_id", kind="stable").reset_index(drop=True)
    boxes = boxes_from_frame(objects, use_obb=params.use_obb)
    cand = candidate_mask(boxes, query_types)
    sight = cast_scene(boxes, cells_xz, params.camera, cand, render_size=params.render_size)
    cell, view, obj = np.nonzero(sight.counts)  # C-order: cell, view, object (= object_id order)
    area = sight.area_fraction()[cell, view, obj]
    pixels = sight.visible_pixels()[cell, view, obj]
    ids = np.asarray(boxes.object_id, dtype=object)
    types = np.asarray(boxes.object_type, dtype=object)
    frame = pd.DataFrame({
        "scene": np.full(len(cell), scene, dtype=object),
        "cell": cell.astype(np.int32),
        "view": view.astype(np.int8),
        "object_id": ids[obj],
        "object_type": types[obj],
        "area_fraction": area.astype(np.float32),
        "visible_pixels": pixels.astype(np.int32),
    })
    return frame, sight.overflow


def visibility_table(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
                     query_types: Iterable[str] | None = None,
                     scenes: Iterable[str] | None = None,
                     progress: Callable[[Iterable[str]], Iterable[str]] | None = None) -> tuple[pa.Table, dict]:
    """The whole table (scenes in name order) and run facts (views, overflow)."""
    query = list(query_types) if query_types is not None else load_query_types()
    names = sorted(set(scenes) if scenes is not None else set(reachable["scene"]))
    by_obj = dict(tuple(objects.groupby("scene", sort=False)))
    by_cell = dict(tuple(reachable.groupby("scene", sort=False)))
    frames, views, overflow = [], 0, 0
    for name in (progress(names) if progress else names):
        cells = by_cell[name][["x", "z"]].to_numpy(np.float64)  # row order = cell index
        frame, ov = scene_rows(name, by_obj[name], cells, params, query)
        frames.append(frame)
        views += len(cells) * params.camera.views
        overflow += ov
    table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), schema=SCHEMA, preserve_index=False)
    return table, {"views": views, "overflow_pixels": overflow, "scenes": names}


def visibility_summary(table: pd.DataFrame, objects: pd.DataFrame, scenes: pd.DataFrame,
                       threshold: float, query_types: Iterable[str] | None = None,
                       rendered: Iterable[str] | None = None) -> dict:
    """Per room type: query-list objects present, seen (>= 1 pixel) and visible
    (area fraction > threshold) from at least one cell; objects never seen.
    ``rendered``: the scenes that were cast (default: every scene of ``scenes``)."""
    query = set(query_types) if query_types is not None else set(load_query_types())
    keep = set(rendered) if rendered is not None else set(scenes["scene"])
    room = {s: r for s, r in zip(scenes["scene"], scenes["room_type"]) if s in keep}
    cand = objects[objects["object_type"].isin(query) & objects["scene"].isin(room)]
    best = table.groupby(["scene", "object_id"], sort=True)["area_fraction"].max()
    seen = set(best.index)
    above = set(best[best > threshold].index)
    per_room: dict[str, dict] = {}
    never: list[dict] = []
    for rt in [r for r in ROOM_TYPES if r in set(room.values())] + sorted(set(room.values()) - set(ROOM_TYPES)):
        rows = cand[cand["scene"].map(room) == rt]
        keys = list(zip(rows["scene"], rows["object_id"]))
        types_all = set(rows["object_type"])
        types_vis = {t for k, t in zip(keys, rows["object_type"]) if k in above}
        per_room[rt] = {
            "query_objects": len(keys),
            "seen_any_pixel": sum(k in seen for k in keys),
            "visible_above_threshold": sum(k in above for k in keys),
            "query_types_present": len(types_all),
            "query_types_visible_above_threshold": len(types_vis),
            "types_never_above_threshold": sorted(types_all - types_vis),
        }
        never += [{"scene": s, "object_id": o, "object_type": t, "room_type": rt}
                  for s, o, t in zip(rows["scene"], rows["object_id"], rows["object_type"]) if (s, o) not in seen]
    return {"threshold": threshold, "per_room_type": per_room, "never_seen": never}
