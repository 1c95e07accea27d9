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

    from kg.files import write_json
    from kg.params import from_section
    from nav_eval.sight.config import SightConfig
    from nav_eval.sight.table import cast_scenes, summary_from_best, write_visibility

    scenes = pd.read_parquet(ctx.dep("data/scenes/scenes.parquet"))
    objects = pd.read_parquet(ctx.dep("data/scenes/objects.parquet"))
    reachable = pd.read_parquet(ctx.dep("data/scenes/reachable.parquet"))
    config: SightConfig = from_section(SightConfig, ctx.param("sight"), "sight")
    cam, params, boxes = config.camera(), config.params(), config.boxes
    only = None if config.scenes is None else list(config.scenes)

    out = ctx.out("data/visibility/")
    t0 = time.perf_counter()
    sight = cast_scenes(
        objects, reachable, params, scenes=only,
        progress=lambda items: tqdm(items, total=len(only or reachable["scene"].unique()), desc="visibility",
                                    unit="scene"),
        imapper=ctx.imap,
    )
    written = write_visibility(out / "visibility.parquet", sight)
    seconds = time.perf_counter() - t0

    threshold = float(config.summary_threshold)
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
