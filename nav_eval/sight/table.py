"""The visibility table of many scenes (the `visibility` stage's library side).

Input: the acquire tables (``objects.parquet`` and ``reachable.parquet`` rows as
pandas frames); output: one row per (scene, cell, view, object) with at least
one visible pixel, sorted by (scene, cell, view, object_id), plus summaries.
Scenes are independent: :func:`cast_one` casts one from the :class:`SceneTables`
every cast shares. :func:`cast_scenes` streams the casts in scene order through any
streaming mapper (the pipeline's ``ctx.imap``) and :func:`write_visibility` writes
each scene's rows into the Parquet file as it arrives, in fixed-size row groups, so
the caller holds a bounded number of rows however many scenes there are;
:func:`visibility_table` gathers the whole table instead (a library call).
"""
from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from kg import vocabulary
from kg.errors import InputError
from kg.params import default_of
from nav_eval.sight.boxes import SceneBoxes, boxes_from_frame
from nav_eval.sight.camera import CameraSpec
from nav_eval.sight.config import SightConfig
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

#: Rows per row group of ``visibility.parquet`` (docs/CONTRACTS.md): every row group
#: but the last holds exactly this many rows, whatever the scenes' sizes, so the file's
#: bytes depend on its rows alone, and a writer holds at most about this many rows.
ROW_GROUP_ROWS = 1 << 17
#: The Parquet compression of ``visibility.parquet``.
COMPRESSION = "zstd"
#: The best area fraction of each object a scene sees: one row per seen object.
BEST_SCHEMA = pa.schema([("object_id", pa.string()), ("area_fraction", pa.float32())])


@dataclass(frozen=True)
class SightParams:
    """The render settings of the ``sight`` section (:meth:`SightConfig.params`; the defaults are SightConfig's)."""

    camera: CameraSpec = field(default_factory=CameraSpec)
    render_size: int = int(default_of(SightConfig, "render_size"))
    use_obb: bool = default_of(SightConfig, "boxes") == "obb"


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
    #: The largest area fraction of each object with a row (:data:`BEST_SCHEMA`, in
    #: object_id order): what the summary reads, so it never needs the rows.
    best: pa.Table = field(default_factory=BEST_SCHEMA.empty_table)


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
    best = np.full(len(ids), -np.inf, dtype=np.float32)
    np.maximum.at(best, obj, area.astype(np.float32))
    seen = np.unique(obj)  # ascending: object_id order
    best_rows = pa.Table.from_arrays([pa.array(ids[seen], pa.string()), pa.array(best[seen])], schema=BEST_SCHEMA)
    return SceneCast(scene=scene, rows=rows, overflow=int(sight.overflow), never_seen=never, best=best_rows)


def cast_one(scene: str, *, tables: SceneTables, params: SightParams, query_types: Sequence[str]) -> SceneCast:
    """The per-scene work of the table: a pure function of its arguments (an executor
    may run it in another process or on another machine)."""
    objects, cells = tables.scene(scene)
    return scene_rows(scene, objects, cells, params, query_types)


#: ``mapper(fn, items, shared=..., progress=...)``: the results of ``fn(item, **shared)``
#: in item order, on the mapper's own workers (the pipeline's ``ctx.map``: the run's).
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


#: ``imapper(fn, items, shared=..., progress=...)``: an iterator of the results of
#: ``fn(item, **shared)`` in item order (the stage passes ``ctx.imap``: the run's workers).
IMapper = Callable[..., Iterator[Any]]


def imap_gathered(fn: Callable[..., Any], items: Sequence[Any], *, shared: Mapping[str, Any], workers: int = 1,
                  progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> Iterator[Any]:
    """The streaming mapper of a plain library call: :func:`map_here`'s list, iterated
    (the pipeline's ``ctx.imap`` is the one that holds a bounded number of results)."""
    return iter(map_here(fn, items, shared=shared, workers=workers, progress=progress))


@dataclass(frozen=True)
class SightRun:
    """The scenes a table is cast from (in name order), their views, and the casts as
    they come, in that order."""

    scenes: list[str]
    views: int
    casts: Iterator[SceneCast]


def cast_scenes(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
                query_types: Iterable[str] | None = None, scenes: Iterable[str] | None = None,
                progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
                workers: int = 1, imapper: IMapper | None = None) -> SightRun:
    """Check the scenes and start casting them: each by :func:`cast_one` through
    ``imapper`` (default :func:`imap_gathered` on ``workers`` threads), the casts
    streamed in scene order."""
    query = tuple(query_types) if query_types is not None else tuple(vocabulary.query_types())
    names = sorted(set(scenes) if scenes is not None else set(reachable["scene"]))
    unknown = sorted(set(names) - set(reachable["scene"]) | set(names) - set(objects["scene"]))
    if unknown:
        raise InputError(f"sight.scenes: scene(s) {unknown} are not in the acquired scenes (data/scenes/)")
    tables = scene_tables(objects, reachable, names)
    mapper = imapper or partial(imap_gathered, workers=workers)
    casts = mapper(cast_one, names, shared={"tables": tables, "params": params, "query_types": query},
                   progress=progress)
    return SightRun(scenes=names, views=int(sum(tables.spans[n][3] for n in names) * params.camera.views),
                    casts=casts)


def table_schema(scenes: Sequence[str]) -> pa.Schema:
    """:data:`SCHEMA` with the scenes that were cast, so a reader can tell "nothing
    visible" from "not rendered"."""
    return SCHEMA.with_metadata({b"rendered_scenes": json.dumps(list(scenes)).encode()})


@dataclass(frozen=True)
class WrittenSight:
    """What :func:`write_visibility` wrote and gathered on the way: the row count, the
    pixels outside the render, why each never-seen object is never seen, and each
    seen object's best area fraction (index (scene, object_id)), for the summary."""

    rows: int
    overflow_pixels: int
    never_seen: list[dict[str, Any]]
    best: pd.Series


def write_visibility(path: Path, run: SightRun, row_group_rows: int = ROW_GROUP_ROWS) -> WrittenSight:
    """Write the casts of ``run`` into the Parquet file ``path`` as they arrive, in scene
    order, in row groups of exactly ``row_group_rows`` rows (the last one: the rest).

    At most one row group plus one scene's rows are held at a time. Every row group is
    written from one contiguous array per column, so the bytes are those of writing the
    whole table at once with this row-group size: the same for any executor, worker
    count or arrival order. Written to a sibling file renamed into place at the end, so
    a failed cast never leaves a partial file at ``path``."""
    partial = path.with_name(path.name + ".partial")
    held: list[pa.Table] = []
    held_rows = rows = overflow = 0
    never: list[dict[str, Any]] = []
    best: list[pa.Table] = []
    try:
        with pq.ParquetWriter(partial, table_schema(run.scenes), compression=COMPRESSION) as writer:
            for cast in run.casts:
                rows, overflow = rows + cast.rows.num_rows, overflow + cast.overflow
                never += cast.never_seen
                best.append(cast.best.append_column("scene", pa.array([cast.scene] * cast.best.num_rows,
                                                                      pa.string())))
                held.append(cast.rows)
                held_rows += cast.rows.num_rows
                if held_rows >= row_group_rows:
                    block = pa.concat_tables(held).combine_chunks()
                    full = held_rows - held_rows % row_group_rows
                    writer.write_table(block.slice(0, full), row_group_size=row_group_rows)
                    held, held_rows = [block.slice(full)], held_rows - full
            if held_rows:
                writer.write_table(pa.concat_tables(held).combine_chunks(), row_group_size=row_group_rows)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return WrittenSight(rows=rows, overflow_pixels=overflow, never_seen=never, best=best_series(best))


def best_series(best: Sequence[pa.Table]) -> pd.Series:
    """The per-scene best-area tables as one series indexed by (scene, object_id)."""
    frame = (pa.concat_tables(best).to_pandas() if best
             else pd.DataFrame({"object_id": pd.Series(dtype=object), "area_fraction": pd.Series(dtype=np.float32),
                                "scene": pd.Series(dtype=object)}))
    return frame.set_index(["scene", "object_id"])["area_fraction"].sort_index()


def visibility_table(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
                     query_types: Iterable[str] | None = None,
                     scenes: Iterable[str] | None = None,
                     progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
                     workers: int = 1, mapper: Mapper | None = None) -> tuple[pa.Table, dict[str, Any]]:
    """The whole table (scenes in name order) and run facts (views, overflow, never seen).

    Each scene is cast by :func:`cast_one` through ``mapper`` (default
    :func:`map_here`: ``workers`` > 1 casts scenes on that many threads); the results
    are gathered in scene order, so the output does not depend on where they ran."""
    gathered = mapper or partial(map_here, workers=workers)
    run = cast_scenes(objects, reachable, params, query_types, scenes, progress,
                      imapper=lambda *a, **k: iter(gathered(*a, **k)))
    results: list[SceneCast] = list(run.casts)
    facts = {
        "views": run.views,
        "overflow_pixels": int(sum(r.overflow for r in results)),
        "never_seen": [row for r in results for row in r.never_seen],
        "scenes": run.scenes,
    }
    table = pa.concat_tables([r.rows for r in results]).combine_chunks() if results else SCHEMA.empty_table()
    return table.replace_schema_metadata(table_schema(run.scenes).metadata), facts


def visibility_summary(table: pd.DataFrame, objects: pd.DataFrame, scenes: pd.DataFrame,
                       threshold: float, query_types: Iterable[str] | None = None,
                       rendered: Iterable[str] | None = None,
                       never_seen_rows: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Per room type: query-list objects present, seen (>= 1 pixel) and visible
    (area fraction > threshold) from at least one cell; objects never seen.
    ``rendered``: the scenes that were cast (default: every scene of ``scenes``)."""
    best = table.groupby(["scene", "object_id"], sort=True)["area_fraction"].max()
    return summary_from_best(best, objects, scenes, threshold, query_types, rendered, never_seen_rows)


def summary_from_best(best: pd.Series, objects: pd.DataFrame, scenes: pd.DataFrame,
                      threshold: float, query_types: Iterable[str] | None = None,
                      rendered: Iterable[str] | None = None,
                      never_seen_rows: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """:func:`visibility_summary` from each seen object's best area fraction (a series
    indexed by (scene, object_id): :attr:`WrittenSight.best`), not from the rows."""
    query = set(query_types) if query_types is not None else set(vocabulary.query_types())
    keep = set(rendered) if rendered is not None else set(scenes["scene"])
    room = {s: r for s, r in zip(scenes["scene"], scenes["room_type"]) if s in keep}
    cand = objects[objects["object_type"].isin(query) & objects["scene"].isin(room)]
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
