"""The visibility table of many scenes (the `visibility` stage's library side).

Input: the acquire tables (``objects.parquet`` and ``reachable.parquet`` rows as
pandas frames); output: one row per (scene, cell, view, object) with at least
one visible pixel, sorted by (scene, cell, view, object_id), plus summaries.
"""
from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from kg import vocabulary
from kg.errors import InputError
from nav_eval.sight.boxes import SceneBoxes, boxes_from_frame
from nav_eval.sight.camera import CameraSpec
from nav_eval.sight.occlusion import ancestors
from nav_eval.sight.raycast import SceneSight, candidate_mask, cast_scene

SCHEMA = pa.schema([
    ("scene", pa.string()),
    ("cell", pa.int32()),
    ("view", pa.int8()),
    ("object_id", pa.string()),
    ("object_type", pa.string()),
    ("area_fraction", pa.float32()),
    ("visible_pixels", pa.int32()),
])


@dataclass(frozen=True)
class SightParams:
    camera: CameraSpec = field(default_factory=CameraSpec)
    render_size: int = 300
    use_obb: bool = False


def never_seen(boxes: SceneBoxes, sight: SceneSight, candidates: np.ndarray) -> list[dict[str, Any]]:
    """Why each candidate with no visible pixel from any cell is never seen:
    ``closed_container`` (a closed openable ancestor), ``ignored_at_every_cell``
    (the camera rule), ``never_in_view`` (no ray of any view hits it), or
    ``occluded`` with the box that most often hides it."""
    anc = ancestors(boxes)
    closed = boxes.openable & ~boxes.is_open
    out = []
    for t in np.flatnonzero(candidates & (sight.counts.sum(axis=(0, 1)) == 0)):
        row: dict[str, Any] = {"object_id": boxes.object_id[t], "object_type": boxes.object_type[t]}
        if any(closed[a] for a in anc[t]):
            row["reason"] = "closed_container"
        elif sight.ignored is not None and sight.ignored[:, t].all():
            row["reason"] = "ignored_at_every_cell"
        elif sight.blocked is None or sight.blocked[t].sum() == 0:
            row["reason"] = "never_in_view"
        else:
            o = int(np.argmax(sight.blocked[t]))
            row.update(reason="occluded", hidden_by=boxes.object_id[o], hidden_by_type=boxes.object_type[o],
                       hidden_share=round(float(sight.blocked[t, o] / sight.blocked[t].sum()), 3))
        out.append(row)
    return out


def scene_rows(scene: str, objects: pd.DataFrame, cells_xz: np.ndarray, params: SightParams,
               query_types: Iterable[str]) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Rows of one scene (sorted by cell, view, object_id) and its facts (overflow, never seen)."""
    objects = objects.sort_values("object_id", kind="stable").reset_index(drop=True)
    boxes = boxes_from_frame(objects, use_obb=params.use_obb)
    cand = candidate_mask(boxes, query_types)
    try:
        sight = cast_scene(boxes, cells_xz, params.camera, cand, render_size=params.render_size)
    except InputError as e:
        raise InputError(f"data/scenes/objects.parquet, scene {scene}: {e}") from e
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
    never = [{"scene": scene, **r} for r in never_seen(boxes, sight, cand)]
    return frame, {"overflow": sight.overflow, "never_seen": never}


def visibility_table(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
                     query_types: Iterable[str] | None = None,
                     scenes: Iterable[str] | None = None,
                     progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
                     workers: int = 1) -> tuple[pa.Table, dict[str, Any]]:
    """The whole table (scenes in name order) and run facts (views, overflow, never seen).

    ``workers`` > 1 casts scenes on that many threads (the kernel releases the
    GIL); results are gathered in scene order, so the output does not change."""
    query = list(query_types) if query_types is not None else list(vocabulary.query_types())
    names = sorted(set(scenes) if scenes is not None else set(reachable["scene"]))
    unknown = sorted(set(names) - set(reachable["scene"]) | set(names) - set(objects["scene"]))
    if unknown:
        raise InputError(f"sight.scenes: scene(s) {unknown} are not in the acquired scenes (data/scenes/)")
    by_obj = dict(tuple(objects.groupby("scene", sort=False)))
    by_cell = dict(tuple(reachable.groupby("scene", sort=False)))
    cells = {n: by_cell[n][["x", "z"]].to_numpy(np.float64) for n in names}  # row order = cell index

    def one(name: str) -> tuple[pd.DataFrame, dict[str, Any]]:
        return scene_rows(name, by_obj[name], cells[name], params, query)

    results: list[tuple[pd.DataFrame, dict[str, Any]]]
    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            in_order = pool.map(one, names)
            results = list(progress(in_order) if progress else in_order)
    else:
        results = [one(n) for n in (progress(names) if progress else names)]
    frames = [r[0] for r in results]
    facts = {
        "views": int(sum(len(cells[n]) for n in names) * params.camera.views),
        "overflow_pixels": int(sum(r[1]["overflow"] for r in results)),
        "never_seen": [row for r in results for row in r[1]["never_seen"]],
        "scenes": names,
    }
    table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), schema=SCHEMA, preserve_index=False)
    # Which scenes were cast, so a reader can tell "nothing visible" from "not rendered".
    table = table.replace_schema_metadata({b"rendered_scenes": json.dumps(names).encode()})
    return table, facts


def visibility_summary(table: pd.DataFrame, objects: pd.DataFrame, scenes: pd.DataFrame,
                       threshold: float, query_types: Iterable[str] | None = None,
                       rendered: Iterable[str] | None = None,
                       never_seen_rows: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Per room type: query-list objects present, seen (>= 1 pixel) and visible
    (area fraction > threshold) from at least one cell; objects never seen.
    ``rendered``: the scenes that were cast (default: every scene of ``scenes``)."""
    query = set(query_types) if query_types is not None else set(vocabulary.query_types())
    keep = set(rendered) if rendered is not None else set(scenes["scene"])
    room = {s: r for s, r in zip(scenes["scene"], scenes["room_type"]) if s in keep}
    cand = objects[objects["object_type"].isin(query) & objects["scene"].isin(room)]
    best = table.groupby(["scene", "object_id"], sort=True)["area_fraction"].max()
    seen = set(best.index)
    above = set(best[best > threshold].index)
    per_room: dict[str, dict[str, Any]] = {}
    never: list[dict[str, Any]] = []
    known = vocabulary.ROOM_TYPES
    for rt in [r for r in known if r in set(room.values())] + sorted(set(room.values()) - set(known)):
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
    if never_seen_rows is not None:  # the casters' diagnostics: why each is never seen
        why = {(r["scene"], r["object_id"]): r for r in never_seen_rows}
        never = [{**why.get((r["scene"], r["object_id"]), {}), **r} for r in never]
    reasons: dict[str, int] = {}
    for r in never:
        reasons[r.get("reason", "unknown")] = reasons.get(r.get("reason", "unknown"), 0) + 1
    return {"threshold": threshold, "per_room_type": per_room, "never_seen_count": len(never),
            "never_seen_reasons": dict(sorted(reasons.items())), "never_seen": never}
