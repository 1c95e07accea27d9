"""Stage `extract`: data/scenes/ -> typed relations per scene, data/relations/."""
from __future__ import annotations

import json
import time

from pipeline.stage import StageContext

DEP = "data/scenes/"
OUT = "data/relations/"


def run(ctx: StageContext) -> None:
    from kg.relations import ExtractOptions, extract_relations
    from kg.scenes import load_scenes, write_table

    t0 = time.perf_counter()
    opts = ExtractOptions(
        near_gap=float(ctx.param("extract.near_gap", 0.25)),
        keep_floor=bool(ctx.param("extract.keep_floor", True)),
        skip_invalid=bool(ctx.param("extract.skip_invalid", False)),
    )
    src = ctx.dep(DEP)
    scenes = load_scenes(src)
    result = extract_relations(scenes, opts, file=src / "objects.parquet")  # raises before anything is written
    out = ctx.out(OUT)
    write_table(result.table, out / "relations.parquet")
    (out / "invalid_scenes.json").write_text(json.dumps([i.to_json() for i in result.invalid], indent=2) + "\n")
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
    m = result.metrics
    ctx.log.info("extract: %d scenes (%d invalid skipped), %d objects, %d rows (%.2f s)",
                 m["scenes"], m["invalid_scenes"], m["objects"], m["rows"], time.perf_counter() - t0)
    for rel, v in m["relations"].items():
        ctx.log.info("  %-8s %6d rows %7d instances %5d unique (head, tail)", rel, v["rows"], v["instances"], v["unique_triples"])
    for inv in result.invalid:
        ctx.log.warning("  skipped %s: %s (object %s, field %s)", inv.scene, inv.reason, inv.object_id, inv.field)
