"""Stage `visibility`: per (scene, cell, view), every query-list object's visible
pixels and visible-bbox area fraction (box ray casting, nav_eval.sight). Scenes are
cast through ``ctx.imap`` on the run's executor (local threads, or a Ray cluster) and
each scene's rows are written into the Parquet file as they arrive, in scene order, so
the driver holds a bounded number of rows however many scenes there are."""
from __future__ import annotations

import time

from pipeline.stage import StageContext


def run(ctx: StageContext) -> None:
    import pandas as pd
    from tqdm import tqdm

    from kg.errors import InputError
    from kg.files import write_json
    from nav_eval.sight.camera import CameraSpec
    from nav_eval.sight.table import SightParams, cast_scenes, summary_from_best, write_visibility

    scenes = pd.read_parquet(ctx.dep("data/scenes/scenes.parquet"))
    objects = pd.read_parquet(ctx.dep("data/scenes/objects.parquet"))
    reachable = pd.read_parquet(ctx.dep("data/scenes/reachable.parquet"))
    cam = CameraSpec(
        image_size=int(ctx.param("sight.image_size")),
        fov_deg=float(ctx.param("sight.fov_deg")),
        horizon_deg=float(ctx.param("sight.horizon_deg")),
        eye_above_floor_top=float(ctx.param("sight.eye_above_floor_top")),
        views=int(ctx.param("sight.views")),
    )
    boxes = ctx.param("sight.boxes")
    if boxes not in ("aabb", "obb"):
        raise InputError(f"sight.boxes must be aabb or obb, not {boxes!r}")
    params = SightParams(camera=cam, render_size=int(ctx.param("sight.render_size")), use_obb=boxes == "obb")
    only = ctx.param("sight.scenes", None)

    out = ctx.out("data/visibility/")
    t0 = time.perf_counter()
    sight = cast_scenes(
        objects, reachable, params, scenes=only,
        progress=lambda items: tqdm(items, total=len(only or reachable["scene"].unique()), desc="visibility",
                                    unit="scene"),
        workers=int(ctx.param("sight.workers", 1)), imapper=ctx.imap,
    )
    written = write_visibility(out / "visibility.parquet", sight)
    seconds = time.perf_counter() - t0

    threshold = float(ctx.param("sight.summary_threshold"))
    summary = summary_from_best(written.best, objects, scenes, threshold, rendered=sight.scenes,
                                never_seen_rows=written.never_seen)
    metrics = {
        "scenes": len(sight.scenes),
        "views": sight.views,
        "rows": written.rows,
        "render_size": params.render_size,
        "image_size": cam.image_size,
        "boxes": boxes,
        "overflow_pixels": written.overflow_pixels,
        **summary,
    }
    # No timings in the file: same scenes -> the same bytes, so a forced rerun keeps
    # nav_eval fresh (the timing is logged, and benchmarks/visibility.py measures it).
    write_json(metrics, out / "summary.json")
    headline = {k: metrics[k] for k in ("scenes", "views", "rows", "overflow_pixels", "never_seen_count")}
    write_json(headline, out / "metrics.json")
    ctx.log.info("visibility: %d views in %.1f s (%.0f views/s), %d rows",
                 sight.views, seconds, sight.views / seconds if seconds > 0 else 0, written.rows)
