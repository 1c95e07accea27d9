"""Stage `acquire`: scenes from the source named by `data.source` -> data/scenes/."""
from __future__ import annotations

import time

from pipeline.stage import StageContext

OUT = "data/scenes/"


def run(ctx: StageContext) -> None:
    from kg.params import from_section
    from kg.scenes.model import select_scenes
    from kg.scenes.sanity import box_outliers, outlier_metrics
    from kg.scenes.tables import write_scenes
    from kg.scenes.validation import validate_navigable, validate_scene
    from kg.sources.base import SourceError, load_source
    from kg.sources.config import DataConfig

    t0 = time.perf_counter()
    data: DataConfig = from_section(DataConfig, ctx.param("data"), "data")
    opts = data.options(ctx.root)
    result = load_source(opts)
    wanted = None if data.scenes is None else list(data.scenes)
    skipped = {s: c for s, c in result.skipped.items() if wanted is None or s in {str(n) for n in wanted}}
    for name, cause in skipped.items():
        ctx.log.warning("acquire: scene %s left out: %s (file %s)", name, cause, result.files.get(name, "?"))
    if wanted is not None:
        wanted = [n for n in wanted if str(n) not in result.skipped]
        if not wanted:
            raise SourceError(f"params data.scenes: every scene named was left out ({skipped})")
    scenes = select_scenes(result.scenes, wanted)
    for s in scenes:  # every scene checked here, so later stages never meet a bad one
        file = result.files.get(s.name)
        validate_scene(s, file=file)
        origin = result.reachable_origin.get(s.name, "")
        validate_navigable(s, file=file, cells_field="reachable (derived)" if origin == "derived" else
                           "reachablePositions")
    for s in scenes:  # a renamed or dropped parentReceptacles key would lose every on/in link in silence
        if any(o.receptacle for o in s.objects) and not any(o.parent_ids for o in s.objects):
            ctx.log.warning("acquire: scene %s has receptacles but no object lists parentReceptacles: it will have "
                            "no on/in relations (file %s)", s.name, result.files.get(s.name, "?"))
    outliers = box_outliers(scenes)
    extra: dict[str, object] = {"source": opts.source, "reachable": opts.reachable}
    if len(scenes) != len(result.scenes):
        extra["selected_scenes"] = [s.name for s in scenes]
    if skipped:
        extra["skipped_scenes"] = skipped
    if result.mapping is not None:
        extra["mapping_check"] = result.mapping.metrics()
    if result.wheels:
        extra["wheels"] = result.wheels
    origins = [result.reachable_origin.get(s.name, "source") for s in scenes]
    extra["reachable_origin"] = {
        "counts": {o: origins.count(o) for o in sorted(set(origins))},
        "scenes": {s.name: o for s, o in zip(scenes, origins)},
    }
    extra["box_outliers"] = outlier_metrics(outliers)
    metrics = write_scenes(scenes, ctx.out(OUT), extra)
    ctx.log.info(
        "acquire: %d scenes, %d objects, %d types, %d reachable cells (source %s, %.2f s)",
        metrics["scenes"], metrics["objects"], metrics["types"], metrics["reachable_cells"], opts.source,
        time.perf_counter() - t0,
    )
    for room, r in metrics["per_room_type"].items():
        ctx.log.info("  %-10s %3d scenes %5d objects %6d cells", room, r["scenes"], r["objects"], r["reachable_cells"])
    ctx.log.info("  reachable cells from: %s",
                 ", ".join(f"{o} ({n} scenes)" for o, n in metrics["reachable_origin"]["counts"].items()))
    for b in outliers:
        ctx.log.info("  box outlier %s %s: %s %.2f m (reference %.2f m), left out of near",
                     b.scene, b.object_id, b.measure, b.value, b.reference)
    if result.mapping is not None:
        ctx.log.info("  mapping check: %d/%d pickupable objects within %.1f m of a reachable cell",
                     result.mapping.near, result.mapping.objects, result.mapping.radius)
