"""Stage `train_deepwalk`: data/kg/ -> artifacts/models/deepwalk/ (thin glue over models.deepwalk)."""
from __future__ import annotations

import time

from pipeline.stage import StageContext

OUT = "artifacts/models/deepwalk/"


def run(ctx: StageContext) -> None:
    import logging

    import numpy as np
    import pandas as pd

    from kg.files import content_hash, write_json
    from kg.graph.io import load_kg, read_relations
    from models.deepwalk.config import DeepWalkConfig
    from models.deepwalk.graph import kg_walk_graph
    from models.deepwalk.intrinsic import receptacle_check, small_pickupable_types
    from models.deepwalk.skipgram import train_skipgram
    from models.deepwalk.walks import random_walks
    from models.vectors import EntityVectors, write_vectors
    from stages.trained import seed_vectors, training_seeds

    logging.getLogger("gensim").setLevel(max(logging.WARNING, logging.getLogger("gensim").getEffectiveLevel()))
    cfg = DeepWalkConfig.from_params(ctx.param("deepwalk"), seed=ctx.param("seed"))
    kg = load_kg(ctx.dep("data/kg"))
    g = kg_walk_graph(kg, cfg.triple_splits)
    t0 = time.perf_counter()
    walks = random_walks(g, cfg.num_walks, cfg.walk_length, cfg.seed, weighted=cfg.weighted, workers=cfg.workers,
                         p=cfg.p, q=cfg.q)
    t1 = time.perf_counter()
    vectors = train_skipgram(walks, g.num_nodes, cfg)
    t2 = time.perf_counter()
    ctx.log.info("train_deepwalk: %d walks in %.3f s, skip-gram %.2f s", len(walks), t1 - t0, t2 - t1)

    objects_path = ctx.dep("data/scenes/objects.parquet")
    if not objects_path.exists():
        raise FileNotFoundError(f"{objects_path}: needed for the intrinsic check (pickupable types and sizes)")
    objects = pd.read_parquet(objects_path, columns=["object_type", "pickupable", "aabb_sx", "aabb_sy", "aabb_sz"])
    relations = read_relations(ctx.dep("data/relations/relations.parquet"))
    small = small_pickupable_types(objects, cfg.small_volume)
    check = receptacle_check(vectors, kg.entities, relations, small, cfg)
    metrics = {
        "model": "deepwalk",
        "kg_source": kg.source,
        "nodes": g.num_nodes,
        "undirected_edges": int((np.repeat(np.arange(g.num_nodes), g.degree()) <= g.indices).sum()),
        "walks": int(len(walks)),
        "tokens": int(walks.size),
        "dim": cfg.dim,
        "intrinsic_receptacle_top_k": check,
    }
    out = ctx.out(OUT)
    write_vectors(out / "vectors.parquet", EntityVectors(
        list(kg.entities), list(kg.kinds), vectors,
        metadata={"model": "deepwalk", "params": cfg.to_dict(), "metrics": metrics,
                  "input_hash": content_hash(ctx.dep("data/kg")), "code_hash": ctx.code_hash},
    ))
    write_json(metrics, out / "summary.json", indent=2, sort_keys=True)
    headline = {"dim": cfg.dim, "nodes": g.num_nodes, "walks": int(len(walks)),
                "receptacle_hit_rate": check.get("hit_rate"), "receptacle_chance": check.get("chance"),
                "receptacle_random_vectors": check.get("random_vectors", {}).get("mean")}
    write_json(headline, out / "metrics.json", indent=2, sort_keys=True)
    for seed in training_seeds(ctx.params)[1:]:  # the retraining seeds: their vectors only
        seeded = DeepWalkConfig.from_params(dict(ctx.param("deepwalk")), seed=seed)
        walks = random_walks(g, seeded.num_walks, seeded.walk_length, seeded.seed, weighted=seeded.weighted,
                             workers=seeded.workers, p=seeded.p, q=seeded.q)
        path = out / seed_vectors("", seed, cfg.seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_vectors(path, EntityVectors(
            list(kg.entities), list(kg.kinds), train_skipgram(walks, g.num_nodes, seeded),
            metadata={"model": "deepwalk", "params": seeded.to_dict(), "metrics": {},
                      "input_hash": content_hash(ctx.dep("data/kg")), "code_hash": ctx.code_hash},
        ))
        ctx.log.info("train_deepwalk: retraining seed %d -> %s", seed, path)
    ctx.log.info("train_deepwalk: receptacle top-%d hit rate %s (random vectors %s)",
                 check["k"], check.get("hit_rate"), check.get("random_vectors", {}).get("mean"))
