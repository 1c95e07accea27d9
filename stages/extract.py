"""Stage `extract`: data/scenes/ -> typed relations per scene, data/relations/."""
from __future__ import annotations

import time

from pipeline.stage import StageContext

DEP = "data/scenes/"
OUT = "data/relations/"


def run(ctx: StageContext) -> None:
    from kg.params import from_section
    from kg.relations.config import ExtractOptions
    from kg.relations.extract import extract_relations
    from kg.relations.tables import write_relations
    from kg.scenes.tables import OBJECTS_FILE, REACHABLE_FILE, SCENES_FILE, load_scenes

    t0 = time.perf_counter()
    opts: ExtractOptions = from_section(ExtractOptions, ctx.param("extract"), "extract")
    # the tables only (the stage's deps), read from their folder
    src = [ctx.dep(DEP + name) for name in (SCENES_FILE, OBJECTS_FILE, REACHABLE_FILE)][0].parent
    scenes = load_scenes(src)
    result = extract_relations(scenes, opts, file=src / OBJECTS_FILE)  # raises before anything is written
    write_relations(result, ctx.out(OUT))
    m = result.metrics
    ctx.log.info("extract: %d scenes (%d invalid skipped), %d objects, %d rows (%.2f s)",
                 m["scenes"], m["invalid_scenes"], m["objects"], m["rows"], time.perf_counter() - t0)
    for rel, v in m["relations"].items():
        ctx.log.info("  %-8s %6d rows %7d instances %5d unique (head, tail)",
                     rel, v["rows"], v["instances"], v["unique_triples"])
    for inv in result.invalid:
        ctx.log.warning("  skipped %s: %s (object %s, field %s)", inv.scene, inv.reason, inv.object_id, inv.field)
