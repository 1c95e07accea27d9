"""Stage `train_analogy`: ANALOGY on the project KG's link-prediction splits.

Reads ``data/kg/openke/`` (train/valid/test) and ``data/kg/nodes.parquet`` (kinds),
trains on train with early stopping on filtered valid MRR, and writes
``artifacts/models/analogy/vectors.parquet`` (each entity's full d-dim row: real
part, then complex part), ``summary.json`` (filtered valid/test MRR, Hits@k, per relation) and its
headline ``metrics.json``.
"""
from __future__ import annotations

import json
from typing import Any

from pipeline.stage import StageContext

OUT = "artifacts/models/analogy/"
#: The figures recorded with the vectors and in metrics.json (summary.json has them all).
HEADLINE = ("mrr", "hits@1", "hits@3", "hits@10")


def entity_kinds(ctx: StageContext, entities: list[str], stage: str = "train_analogy") -> list[str]:
    """Each entity's kind from data/kg/nodes.parquet (``object`` where it has none)."""
    path = ctx.dep("data/kg/nodes.parquet")
    known: dict[str, str] = {}
    if path.exists():
        import pyarrow.parquet as pq

        table = pq.read_table(path, columns=["entity", "kind"])
        known = dict(zip(table.column("entity").to_pylist(), table.column("kind").to_pylist()))
    else:
        ctx.log.warning("%s: %s not found; every entity gets kind 'object'", stage, path)
    return [known.get(e) or "object" for e in entities]


def figures(m: dict[str, Any]) -> dict[str, Any]:
    """The figures of an evaluation kept in summary.json (no per-triple data)."""
    keep = ("mrr", "hits@1", "hits@3", "hits@10", "mean_rank", "count")
    out = {k: m[k] for k in keep if k in m}
    for side in ("head", "tail"):
        if side in m:
            out[side] = {k: m[side][k] for k in keep if k in m[side]}
    if "per_relation" in m:
        out["per_relation"] = m["per_relation"]
    return out


def run(ctx: StageContext) -> None:
    from kg.files import content_hash, write_json
    from kg.openke import read_openke
    from models.kge.data import TripleSplits
    from models.kge.experiment import make_config, run_experiment
    from models.kge.training import entity_matrix
    from models.vectors import EntityVectors, write_vectors
    from stages.trained import seed_vectors, training_seeds

    config = make_config(ctx.param("analogy"), seed=int(ctx.param("seed")))
    ds = read_openke(ctx.dep("data/kg/openke"))
    data = TripleSplits.from_openke(ds)
    ctx.log.info(
        "train_analogy: %d entities, %d relations, splits %s",
        data.num_entities, data.num_relations, {k: len(v) for k, v in data.splits.items()},
    )
    exp = run_experiment(data, config, progress=True)
    ctx.log.info("train_analogy: %s", json.dumps(exp.summary()))

    metrics: dict[str, Any] = {
        "model": "analogy",
        "dim": config.dim,
        "best_epoch": exp.result.best_epoch,
        "epochs_run": exp.result.epochs_run,
        "filter_splits": list(config.filter_splits),
        "ties": config.ties,
        "valid": figures(exp.valid),
        "test": figures(exp.test),
    }
    out = ctx.out(OUT)
    half = config.dim // 2
    vectors = EntityVectors(
        list(ds.entities),
        entity_kinds(ctx, list(ds.entities)),
        entity_matrix(exp.result),
        metadata={
            "model": "analogy",
            "input_hash": content_hash(ctx.dep("data/kg")),
            "code_hash": ctx.code_hash,
            "layout": f"[0:{half}] real part, [{half}:{config.dim}] complex part as (re, im) pairs",
            "params": config.to_dict(),
            "metrics": {s: {k: metrics[s].get(k) for k in HEADLINE} for s in ("valid", "test")},
        },
    )
    write_vectors(out / "vectors.parquet", vectors)
    write_json(metrics, out / "summary.json", indent=2, sort_keys=True)
    headline = {"dim": config.dim, "best_epoch": exp.result.best_epoch, "epochs_run": exp.result.epochs_run,
                **{f"{split}_{k}": metrics[split].get(k) for split in ("valid", "test") for k in HEADLINE}}
    write_json(headline, out / "metrics.json", indent=2, sort_keys=True)
    for seed in training_seeds(ctx.params)[1:]:  # the retraining seeds: their vectors only
        seeded = make_config(ctx.param("analogy"), seed=seed)
        run = run_experiment(data, seeded, progress=False)
        path = out / seed_vectors("", seed, config.seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_vectors(path, EntityVectors(
            list(ds.entities), vectors.kinds, entity_matrix(run.result),
            metadata={**vectors.metadata, "params": seeded.to_dict(),
                      "metrics": {s: {k: figures(m).get(k) for k in HEADLINE}
                                  for s, m in (("valid", run.valid), ("test", run.test))}},
        ))
        ctx.log.info("train_analogy: retraining seed %d -> %s (test MRR %.4f)", seed, path, run.test.get("mrr"))
