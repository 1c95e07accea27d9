"""Stage `train_kge`: the models of ``kge.models`` on the KG's link-prediction split.

Reads ``data/kg/openke/`` and ``data/kg/nodes.parquet`` (as train_analogy does) and,
with ``kge.backend: pykeen``, builds every listed PyKEEN model first (a bad keyword
value fails before any training), then trains each one and writes
``artifacts/models/kge/<name>/``: ``vectors.parquet`` (its entity rows, the layout in
the metadata), ``summary.json`` (filtered valid/test MRR and Hits@k by our evaluator,
PyKEEN's own RankBasedEvaluator figures beside them and their largest difference)
and ``metrics.json``. No wall-clock time is written (the outputs are the same bytes
run after run); benchmarks/model_zoo.py times the training. With ``kge.models: []``
(the default) the folder stays empty.
"""
from __future__ import annotations

from typing import Any

from pipeline.stage import StageContext
from stages.trained import KGE_FOLDER, seed_vectors, trained_models, training_seeds

#: Our evaluator and PyKEEN's must agree this closely on the same model, else the stage fails.
AGREEMENT = 1e-6
HEADLINE = ("mrr", "hits@1", "hits@3", "hits@10")


def run(ctx: StageContext) -> None:
    from kg.errors import InputError
    from kg.files import content_hash, write_json
    from kg.openke import read_openke
    from models.kge.data import TripleSplits
    from models.kge.zoo import kge_spec
    from models.vectors import EntityVectors, write_vectors
    from stages.train_analogy import entity_kinds, figures

    spec = kge_spec(ctx.param("kge"))
    try:
        folders = trained_models(ctx.params)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    ctx.out(KGE_FOLDER)  # the folder, empty when there is nothing to train
    if not spec.models:
        ctx.log.info("train_kge: kge.models is empty; nothing to train")
        return
    from models.kge import pykeen_backend as pk

    seeds = training_seeds(ctx.params)
    ds = read_openke(ctx.dep("data/kg/openke"))
    data = TripleSplits.from_openke(ds)
    factory = pk.triples_factory(data)
    kinds = entity_kinds(ctx, list(ds.entities), "train_kge")
    input_hash = content_hash(ctx.dep("data/kg"))
    version = pk.pykeen_version()
    # the global seed's tables and figures first; a retraining seed's vectors under seeds/<seed>/
    for seed, run_ in ((seed, pk.build_model(name, spec.pykeen, factory, seed))
                       for seed in seeds for name in spec.models):
        name = run_.name
        pk.train_model(run_, factory, spec.pykeen, seed)
        ours = {s: pk.ours(run_.model, data, s) for s in ("valid", "test") if len(data.splits.get(s, ())) > 0}
        theirs = {s: pk.theirs(run_.model, data, s) for s in ours}
        gap = max((pk.agreement(ours[s], theirs[s]) for s in ours), default=0.0)
        if gap > AGREEMENT:
            raise RuntimeError(f"train_kge: {name}: our evaluator and PyKEEN's differ by {gap:.3g} (> {AGREEMENT})")
        ctx.log.info("train_kge: %s trained in %.1f s; test MRR %.4f (PyKEEN's evaluator: %.4f)", name,
                     run_.train_seconds, ours.get("test", {}).get("mrr", float("nan")),
                     theirs.get("test", {}).get("mrr", float("nan")))
        matrix, layout = pk.entity_vectors(run_.model)
        params = {"backend": "pykeen", "pykeen_version": version, "class": type(run_.model).__name__,
                  "kwargs": {k: _jsonable(v) for k, v in sorted(run_.kwargs.items())},
                  "training": spec.pykeen.to_dict(), "seed": seed}
        summary: dict[str, Any] = {
            "model": name, **params, "dim": int(matrix.shape[1]), "layout": layout,
            "filter_splits": list(pk.EVAL.filter_splits), "ties": pk.EVAL.ties,
            "final_loss": run_.losses[-1] if run_.losses else None,
            **{s: figures(m) for s, m in ours.items()},
            "pykeen_evaluator": theirs, "evaluator_max_difference": gap,
        }
        folder = ctx.out(folders[name].folder)
        vectors = EntityVectors(
            list(ds.entities), kinds, matrix,
            metadata={"model": name, "input_hash": input_hash, "code_hash": ctx.code_hash, "layout": layout,
                      "params": params,
                      "metrics": {s: {k: summary[s].get(k) for k in HEADLINE} for s in ours}},
        )
        if seed != seeds[0]:
            path = folder / seed_vectors("", seed, seeds[0])
            path.parent.mkdir(parents=True, exist_ok=True)
            write_vectors(path, vectors)
            continue
        write_vectors(folder / "vectors.parquet", vectors)
        write_json(summary, folder / "summary.json", indent=2, sort_keys=True)
        headline = {"dim": int(matrix.shape[1]), **{f"{s}_{k}": summary[s].get(k) for s in ours for k in HEADLINE}}
        write_json(headline, folder / "metrics.json", indent=2, sort_keys=True)


def _jsonable(value: Any) -> Any:
    return value if isinstance(value, (str, int, float, bool, type(None), list, dict)) else repr(value)
