"""The visibility table of many scenes (the `visibility` stage's library side).

Input: the acquire tables (``objects.parquet`` and ``reachable.parquet`` rows as
pandas frames); output: one row per (scene, cell, view, object) with at least
one visible pixel, sorted by (scene, cell, view, object_id), plus summaries.
Scenes are independent: :func:`cast_one` casts one from the :class:`SceneTables`
every cast shares, and :func:`visibility_table` maps it over the scenes with any
mapper (this process's threads, or the pipeline's executor: ``ctx.map``).
"""
from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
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


#: The columns of ``objects.parquet`` a cast reads.
CAST_COLUMNS = ("object_id", "object_type", "aabb_cx", "aabb_cy", "aabb_cz", "aabb_sx", "aabb_sy", "aabb_sz",
                "parent_ids", "openable", "is_open", "obb_corners")


@dataclass(frozen=True)
class SceneTables:
    """The scenes to cast, as every per-scene cast reads them: their rows of
    ``objects.parquet`` (the columns a cast reads) and their reachable cells (x, z)
    as Arrow tables, each scene's rows together and in input order (a cell's row
    within its scene is its cell index), and where each scene's rows are. Built once
    per table (:func:`scene_tables`) and shared by every cast: an executor on many
    machines ships it once per machine, and its Arrow buffers are read in place."""

    objects: pa.Table
    cells: pa.Table
    #: scene -> (first object row, object rows, first cell row, cell rows)
    spans: Mapping[str, tuple[int, int, int, int]]

    def scene(self, name: str) -> tuple[pd.DataFrame, np.ndarray]:
        """One scene's objects (a frame) and cells (n x 2 float64, x and z)."""
        o0, on, c0, cn = self.spans[name]
        cells = self.cells.slice(c0, cn)
        xz = np.column_stack([cells.column("x").to_numpy(), cells.column("z").to_numpy()]).astype(np.float64)
        return self.objects.slice(o0, on).to_pandas(), xz


def scene_tables(objects: pd.DataFrame, reachable: pd.DataFrame, names: Sequence[str]) -> SceneTables:
    """:class:`SceneTables` of the scenes ``names`` (each must be in both tables)."""
    obj_rows = objects.groupby("scene", sort=False).indices
    cell_rows = reachable.groupby("scene", sort=False).indices
    spans: dict[str, tuple[int, int, int, int]] = {}
    o = c = 0
    for n in names:
        spans[n] = (o, len(obj_rows[n]), c, len(cell_rows[n]))
        o, c = o + len(obj_rows[n]), c + len(cell_rows[n])
    empty = np.zeros(0, dtype=np.intp)
    take_o = np.concatenate([obj_rows[n] for n in names]) if names else empty
    take_c = np.concatenate([cell_rows[n] for n in names]) if names else empty
    columns = [col for col in CAST_COLUMNS if col in objects.columns]
    return SceneTables(
        objects=pa.Table.from_pandas(objects.iloc[take_o][columns], preserve_index=False),
        cells=pa.Table.from_pandas(reachable.iloc[take_c][["x", "z"]].astype(np.float64), preserve_index=False),
        spans=spans,
    )


@dataclass(frozen=True)
class SceneCast:
    """What casting one scene gives: its rows of the table (:data:`SCHEMA`, sorted by
    cell, view, object_id), the pixels outside the render, and why each query-list
    object no cell sees is never seen."""

    scene: str
    rows: pa.Table
    overflow: int
    never_seen: list[dict[str, Any]]


def scene_rows(scene: str, objects: pd.DataFrame, cells_xz: np.ndarray, params: SightParams,
               query_types: Iterable[str]) -> SceneCast:
    """Cast one scene from its objects' rows and its cells (x, z; row = cell index)."""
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
    rows = pa.Table.from_arrays([
        pa.array(np.full(len(cell), scene, dtype=object), pa.string()),
        pa.array(cell.astype(np.int32)),
        pa.array(view.astype(np.int8)),
        pa.array(ids[obj], pa.string()),
        pa.array(types[obj], pa.string()),
        pa.array(area.astype(np.float32)),
        pa.array(pixels.astype(np.int32)),
    ], schema=SCHEMA)
    never = [{"scene": scene, **r} for r in never_seen(boxes, sight, cand)]
    return SceneCast(scene=scene, rows=rows, overflow=int(sight.overflow), never_seen=never)


def cast_one(scene: str, *, tables: SceneTables, params: SightParams, query_types: Sequence[str]) -> SceneCast:
    """The per-scene work of the table: a pure function of its arguments (an executor
    may run it in another process or on another machine)."""
    objects, cells = tables.scene(scene)
    return scene_rows(scene, objects, cells, params, query_types)


#: ``mapper(fn, items, shared=..., workers=..., progress=...)``: the results of
#: ``fn(item, **shared)`` in item order (the `visibility` stage passes ``ctx.map``).
Mapper = Callable[..., list[Any]]


def map_here(fn: Callable[..., Any], items: Sequence[Any], *, shared: Mapping[str, Any], workers: int = 1,
             progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> list[Any]:
    """The mapper of a plain library call: this process, serially or on ``workers``
    threads (the kernel releases the GIL); results in item order."""
    if workers > 1 and len(items) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            in_order = pool.map(lambda item: fn(item, **shared), items)
            return list(progress(in_order) if progress else in_order)
    return [fn(item, **shared) for item in (progress(items) if progress else items)]


def visibility_table(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
                     query_types: Iterable[str] | None = None,
                     scenes: Iterable[str] | None = None,
                     progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
                     workers: int = 1, mapper: Mapper | None = None) -> tuple[pa.Table, dict[str, Any]]:
    """The whole table (scenes in name order) and run facts (views, overflow, never seen).

    Each scene is cast by :func:`cast_one` through ``mapper`` (default
    :func:`map_here`: ``workers`` > 1 casts scenes on that many threads); the results
    are gathered in scene order, so the output does not depend on where they ran."""
    query = tuple(query_types) if query_types is not None else tuple(vocabulary.query_types())
    names = sorted(set(scenes) if scenes is not None else set(reachable["scene"]))
    unknown = sorted(set(names) - set(reachable["scene"]) | set(names) - set(objects["scene"]))
    if unknown:
        raise InputError(f"sight.scenes: scene(s) {unknown} are not in the acquired scenes (data/scenes/)")
    tables = scene_tables(objects, reachable, names)
    results: list[SceneCast] = (mapper or map_here)(
        cast_one, names, shared={"tables": tables, "params": params, "query_types": query},
        workers=workers, progress=progress)
    facts = {
        "views": int(sum(tables.spans[n][3] for n in names) * params.camera.views),
        "overflow_pixels": int(sum(r.overflow for r in results)),
        "never_seen": [row for r in results for row in r.never_seen],
        "scenes": names,
    }
    table = pa.concat_tables([r.rows for r in results]).combine_chunks() if results else SCHEMA.empty_table()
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
