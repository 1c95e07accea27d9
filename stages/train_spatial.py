"""Stage `train_spatial`: object-type vectors fitted to how far apart the types are.

Reads ``data/scenes/`` (objects, reachable cells, splits) and ``data/kg/`` (the
entities to export and their neighbourhoods). Per scene and pair of object types:
the minimum 3-D box gap (:mod:`models.spatial.stats`) and the minimum geodesic on
the reachable grid (:mod:`nav_eval.core.geodesics`); the model (:mod:`models.spatial.fit`)
is fitted to the means over the **training scenes** (``kg.scene_splits``, the scenes
the KG is built from) and completed for every KG entity
(:mod:`models.spatial.fallback`).

Writes ``artifacts/models/spatial/``: ``vectors.parquet`` (only training data and
params go into it, so adding a held-out scene leaves it byte-identical),
``pairs.parquet`` (the pair statistics of the training and the held-out scenes),
``summary.json`` (every figure of the fit and the check), ``metrics.json`` (its
headline: :func:`headline`, what `dvc metrics show` lists) and ``intrinsic.json``
(the details): the
Spearman correlation between cosine and mean geodesic distance on the held-out
scenes' pairs, for this model, DeepWalk, ANALOGY (their ``vectors.parquet``) and
GloVe 50-d (:mod:`models.store.language`).
"""
from __future__ import annotations

import hashlib
import json
import time
from typing import TYPE_CHECKING, Any

from pipeline.stage import StageContext

if TYPE_CHECKING:
    import pyarrow as pa

    from models.spatial.stats import SceneDistances

OUT = "artifacts/models/spatial/"
#: The other trained models scored by the intrinsic check (each one a declared dep).
COMPARED = ("deepwalk", "analogy")


def _scene_distances(ctx: StageContext, exclude: set[str]) -> list[SceneDistances]:
    import numpy as np
    import pandas as pd

    from kg.errors import InputError
    from models.spatial.stats import SceneDistances, type_box_gaps
    from nav_eval.core.geodesics import type_geodesics

    scenes = pd.read_parquet(ctx.dep("data/scenes/scenes.parquet"), columns=["scene", "split", "grid_size"])
    cols = ["scene", "object_type", "pos_x", "pos_z", "aabb_cx", "aabb_cy", "aabb_cz", "aabb_sx", "aabb_sy", "aabb_sz"]
    objects = pd.read_parquet(ctx.dep("data/scenes/objects.parquet"), columns=cols)
    objects = objects[~objects["object_type"].isin(sorted(exclude))]
    reachable = pd.read_parquet(ctx.dep("data/scenes/reachable.parquet"), columns=["scene", "x", "z"])
    by_scene = {name: g for name, g in objects.groupby("scene", sort=False)}
    cells = {name: g[["x", "z"]].to_numpy() for name, g in reachable.groupby("scene", sort=False)}
    out = []
    for name, split, grid_size in zip(scenes["scene"], scenes["split"], scenes["grid_size"]):
        obj = by_scene.get(name)
        if obj is None or len(obj) == 0:
            continue
        object_types = obj["object_type"].tolist()
        types, gap = type_box_gaps(object_types, obj[["aabb_cx", "aabb_cy", "aabb_cz"]].to_numpy(),
                                   obj[["aabb_sx", "aabb_sy", "aabb_sz"]].to_numpy())
        xz = cells.get(name)
        if xz is None or len(xz) == 0:
            geodesic = np.full(gap.shape, np.inf)
            ctx.log.warning("train_spatial: scene %s has no reachable cell; its geodesics are unknown", name)
        else:
            try:
                geo = type_geodesics(xz, object_types, obj[["pos_x", "pos_z"]].to_numpy(), float(grid_size))
            except InputError as e:
                raise InputError(f"data/scenes/reachable.parquet, scene {name}: {e}") from None
            geodesic = geo.dist
        out.append(SceneDistances(str(name), str(split), types, gap, geodesic))
    return out


def _pairs_table(tables: list[dict[str, list]]) -> pa.Table:
    import pyarrow as pa

    schema = pa.schema([("group", pa.string()), ("type_a", pa.string()), ("type_b", pa.string()),
                        ("scenes", pa.int64()), ("geodesic_scenes", pa.int64()),
                        ("mean_min_geodesic", pa.float64()), ("mean_min_gap", pa.float64())])
    cols = {f.name: [v for t in tables for v in t[f.name]] for f in schema}
    return pa.table(cols, schema=schema)


def _compared(ctx: StageContext, names: list[str]) -> tuple[dict[str, Any], dict[str, str]]:
    """The other models' (entities, vectors), and why any is missing."""
    from models.store.language import LanguageModelUnavailable, embed_glove50
    from models.vectors import read_vectors

    models: dict[str, Any] = {}
    missing: dict[str, str] = {}
    for model in COMPARED:
        path = ctx.dep(f"artifacts/models/{model}/vectors.parquet")
        if path.is_file():
            ev = read_vectors(path)
            models[model] = (ev.entities, ev.vectors)
        else:
            missing[model] = f"{path} not found"
    try:
        glove = embed_glove50(names)
        models["glove50"] = (glove.entities, glove.vectors)
    except LanguageModelUnavailable as e:
        missing["glove50"] = str(e)
    return models, missing


def headline(summary: dict[str, Any]) -> dict[str, Any]:
    """The few figures of metrics.json: what was fitted, how well (the loss), and the
    held-out check (Spearman of cosine and walking distance, per model: negative is good)."""
    fit = summary.get("fit") or {}
    return {"dim": summary["dim"], "distance": summary["distance"], "fit_loss": fit.get("loss"),
            "heldout_spearman": summary["heldout_spearman"]}


def run(ctx: StageContext) -> None:
    import numpy as np
    import pyarrow.parquet as pq

    from kg.errors import InputError
    from kg.files import content_hash, write_json
    from models.spatial.config import SpatialConfig
    from models.spatial.fallback import complete
    from models.spatial.fit import fit
    from models.spatial.intrinsic import measured_pairs, spearman_check
    from models.spatial.stats import aggregate, pair_table
    from models.vectors import EntityVectors, write_vectors
    from stages.trained import seed_vectors, training_seeds

    cfg = SpatialConfig.from_params(dict(ctx.param("spatial")), seed=ctx.param("seed"))
    train_splits = sorted(ctx.param("kg.scene_splits"))
    t0 = time.perf_counter()
    per_scene = _scene_distances(ctx, set(cfg.exclude_types))
    train_scenes = [s for s in per_scene if s.split in train_splits]
    if not train_scenes:
        raise InputError(f"train_spatial: no scene of kg.scene_splits {train_splits} in data/scenes/scenes.parquet")
    train = aggregate(train_scenes)
    heldout = aggregate([s for s in per_scene if s.split not in train_splits])
    t1 = time.perf_counter()
    result = fit(train, cfg)
    t2 = time.perf_counter()

    kg = ctx.dep("data/kg")
    nodes = pq.read_table(kg / "nodes.parquet", columns=["entity", "kind"])
    triples = pq.read_table(kg / "triples.parquet", columns=["head", "tail", "weight"])
    edges = list(zip(triples.column("head").to_pylist(), triples.column("tail").to_pylist(),
                     triples.column("weight").to_pylist()))
    entities = nodes.column("entity").to_pylist()
    filled = complete(entities, result.types, result.vectors, edges, cfg.seed)

    own = spearman_check({"spatial": (filled.entities, filled.vectors)}, measured_pairs(train, cfg.distance))
    train_figures = {"scenes": len(train.scenes), "types": len(train.types),
                     "pairs_measured": own["measured_pairs"], "fit_spearman": own["models"]["spatial"]["own"]}
    train_rows = pair_table(train, "train")
    input_hash = hashlib.sha256(json.dumps(
        {"pairs": train_rows, "scenes": list(train.scenes), "kg": content_hash(kg)}, sort_keys=True
    ).encode()).hexdigest()
    trained_metrics = {"train": train_figures, "fit": result.summary(), "vectors": filled.counts()}
    out = ctx.out(OUT)
    write_vectors(out / "vectors.parquet", EntityVectors(
        filled.entities, nodes.column("kind").to_pylist(), filled.vectors.astype(np.float32),
        metadata={"model": "spatial", "params": {**cfg.to_dict(), "train_splits": train_splits},
                  "metrics": trained_metrics, "input_hash": input_hash, "code_hash": ctx.code_hash},
    ))
    pq.write_table(_pairs_table([train_rows, pair_table(heldout, "heldout")]), out / "pairs.parquet",
                   compression="zstd")

    held = measured_pairs(heldout, "geodesic")
    others, missing = _compared(ctx, sorted(set(held.type_a) | set(held.type_b)))
    check = spearman_check({"spatial": (filled.entities, filled.vectors), **others}, held)
    t3 = time.perf_counter()
    metrics: dict[str, Any] = {
        "model": "spatial", "dim": cfg.dim, "method": cfg.method, "distance": cfg.distance,
        **trained_metrics,
        "heldout": {"scenes": len(heldout.scenes), "pairs_measured": check["measured_pairs"],
                    "common_pairs": check["common_pairs"]},
        # Spearman(cosine, held-out mean geodesic) on the pairs all models cover: negative is good.
        "heldout_spearman": {m: f["common"]["spearman"] for m, f in check["models"].items()},
        "heldout_per_query_spearman": {m: f["common"]["per_query_spearman"] for m, f in check["models"].items()},
    }
    details = {"heldout_geodesic": check, f"train_{cfg.distance}": own, "missing_models": missing,
               "not_fitted": filled.not_fitted(), "train_splits": train_splits,
               "heldout_splits": sorted({s.split for s in per_scene} - set(train_splits))}
    write_json(metrics, out / "summary.json", indent=2, sort_keys=True)
    write_json(headline(metrics), out / "metrics.json", indent=2, sort_keys=True)
    write_json(details, out / "intrinsic.json", indent=2, sort_keys=True)
    for seed in training_seeds(ctx.params)[1:]:  # the retraining seeds: their vectors only
        seeded = SpatialConfig.from_params(dict(ctx.param("spatial")), seed=seed)
        fitted = fit(train, seeded)
        refit = complete(entities, fitted.types, fitted.vectors, edges, seeded.seed)
        path = out / seed_vectors("", seed, cfg.seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_vectors(path, EntityVectors(
            refit.entities, nodes.column("kind").to_pylist(), refit.vectors.astype(np.float32),
            metadata={"model": "spatial", "params": {**seeded.to_dict(), "train_splits": train_splits},
                      "metrics": {}, "input_hash": input_hash, "code_hash": ctx.code_hash},
        ))
        ctx.log.info("train_spatial: retraining seed %d -> %s", seed, path)
    ctx.log.info("train_spatial: statistics of %d scenes %.2f s, fit of %d types %.2f s (%d iterations), "
                 "intrinsic check %.2f s", len(per_scene), t1 - t0, len(result.types), t2 - t1,
                 result.iterations, t3 - t2)
    ctx.log.info("train_spatial: held-out Spearman(cos, geodesic) on %d common pairs: %s",
                 check["common_pairs"], json.dumps(metrics["heldout_spearman"], sort_keys=True))
