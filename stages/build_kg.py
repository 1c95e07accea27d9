"""Stage `build_kg`: relation table (or an OpenKE KB) -> data/kg/ (thin glue over kg.graph)."""
from __future__ import annotations

from pathlib import Path

from pipeline.stage import StageContext


def run(ctx: StageContext) -> None:
    from kg.graph.build import kg_from_openke, kg_from_relations
    from kg.graph.config import KGConfig, KGInputError
    from kg.graph.io import read_relations, write_kg

    cfg = KGConfig.from_params(ctx.param("kg"), seed=ctx.param("seed"))
    source = cfg.source
    if source == "relations":
        kg = kg_from_relations(read_relations(ctx.dep("data/relations/relations.parquet")), cfg)
    else:
        raw = cfg.openke_path
        if not raw:
            raise KGInputError("params.yaml: kg.openke_path must name the OpenKE folder when kg.source is 'openke'")
        folder = Path(raw) if Path(raw).is_absolute() else ctx.root / raw
        rels = cfg.openke_relations
        kg = kg_from_openke(folder, relations=None if rels is None else list(rels))
    metrics = write_kg(ctx.out("data/kg/"), kg)
    ctx.log.info(
        "build_kg: %d nodes, %d triples (%s) from %s",
        metrics["nodes"]["total"], metrics["edges"]["total"], metrics["edges"]["by_split"], source,
    )
