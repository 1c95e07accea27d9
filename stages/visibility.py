"""Stage `visibility`: per (scene, cell, view), every query-list object's visible
pixels and visible-bbox area fraction (box ray casting, nav_eval.sight). Scenes are
cast through ``ctx.map``: on the run's executor (local threads, or a Ray cluster)."""
from __future__ import annotations

import time

from pipeline.stage import StageContext


def run(ctx: StageContext) -> None:
    import pandas as pd
    import pyarrow.parquet as pq
    from tqdm import tqdm

    from kg.errors import InputError
    from kg.files import write_json
    from nav_eval.sight.camera import CameraSpec
    from nav_eval.sight.table import SightParams, visibility_summary, visibility_table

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

    t0 = time.perf_counter()
    table, facts = visibility_table(
        objects, reachable, params, scenes=only,
        progress=lambda items: tqdm(items, total=len(only or reachable["scene"].unique()), desc="visibility",
                                    unit="scene"),
        workers=int(ctx.param("sight.workers", 1)), mapper=ctx.map,
    )
    seconds = time.perf_counter() - t0

    out = ctx.out("data/visibility/")
    pq.write_table(table, out / "visibility.parquet", compression="zstd")
    threshold = float(ctx.param("sight.summary_threshold"))
    summary = visibility_summary(table.to_pandas(), objects, scenes, threshold, rendered=facts["scenes"],
                                 never_seen_rows=facts["never_seen"])
    metrics = {
        "scenes": len(facts["scenes"]),
        "views": facts["views"],
        "rows": table.num_rows,
        "render_size": params.render_size,
        "image_size": cam.image_size,
        "boxes": boxes,
        "overflow_pixels": facts["overflow_pixels"],
        **summary,
    }
    # No timings in the file: same scenes -> the same bytes, so a forced rerun keeps
    # nav_eval fresh (the timing is logged, and benchmarks/visibility.py measures it).
    write_json(metrics, out / "summary.json")
    headline = {k: metrics[k] for k in ("scenes", "views", "rows", "overflow_pixels", "never_seen_count")}
    write_json(headline, out / "metrics.json")
    ctx.log.info("visibility: %d views in %.1f s (%.0f views/s), %d rows",
                 facts["views"], seconds, facts["views"] / seconds if seconds > 0 else 0, table.num_rows)
