"""Stage `train_context`: the contextual sub-goal prior (:mod:`models.context`).

Reads ``data/scenes/`` (objects with their parents, boxes and heights; reachable
cells; splits), the visibility table and the trained embeddings' vectors named in
``context.embeddings``. On the **training scenes** only (``kg.scene_splits``) it
plays Algorithm 1 with a seeded random chooser from seeded start cells
(:func:`nav_eval.evaluation.context_agent.decision_points`, the objectnav task of ``nav``),
turns every decision's candidates into features (:mod:`models.context.features`)
and fits the boosted trees (:func:`models.context.model.fit_forest`).

Writes ``artifacts/models/context/``: ``model.json`` (config, feature spec, type
tables, forest, provenance: params, code hash, training scenes, input hash),
``spec.json`` (the feature columns by group) and ``metrics.json`` (rows, decisions,
fit figures, times). Only training scenes and params go into it, so adding an
evaluation scene leaves it byte-identical.
"""
from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from pipeline.stage import StageContext
from stages.trained import NATIVE

if TYPE_CHECKING:
    from models.context.model import ContextModel
    from models.context.spec import ContextConfig

OUT = "artifacts/models/context/"
#: the versioned scorer store (models.store.scorers), a persisted out
STORE = "artifacts/scorers/"
#: the trained models whose vectors may be features (each one a declared dep)
TRAINED = NATIVE
#: the nav params the decision points are played with
NAV_KEYS = ("visible_area_threshold", "step_multiple", "move_mode", "max_path_factor", "success_distance",
            "objectnav_auto_stop")
SIGHT = "data/visibility/visibility.parquet"


@dataclass(frozen=True)
class Trained:
    model: ContextModel
    metrics: dict[str, Any]


def nav_settings(nav: Mapping[str, Any]) -> dict[str, Any]:
    return {k: nav[k] for k in NAV_KEYS if k in nav}


def train(config: ContextConfig, nav: Mapping[str, Any], scenes: Any, objects: Any, reachable: Any, sight: Any,
          vectors: Mapping[str, tuple[Sequence[str], Any]], train_splits: Sequence[str],
          code_hash: str | None = None) -> Trained:
    """The model from the tables (Arrow: scenes.parquet, objects.parquet with the layout
    columns, reachable.parquet, the visibility table) and each embedding's (entities,
    vectors); only the scenes of ``train_splits`` are read past their names."""
    import numpy as np

    from kg import vocabulary
    from kg.errors import InputError
    from models.context.features import SceneFeatures
    from models.context.layout import scene_layouts
    from models.context.model import ContextModel, fit_forest, training_set
    from models.context.tables import TRAIN_INSTANCE, instance_means, type_tables
    from nav_eval.config import NavConfig
    from nav_eval.core.env import nav_tables
    from nav_eval.core.geodesics import type_geodesics
    from nav_eval.evaluation.context_agent import decision_points, instance_distances

    t0 = time.perf_counter()
    navc = NavConfig.from_params(nav_settings(nav), config.seed)
    names = [str(n) for n, s in zip(scenes.column("scene").to_pylist(), scenes.column("split").to_pylist())
             if s in train_splits]
    if not names:
        raise InputError(f"train_context: no scene of kg.scene_splits {list(train_splits)} in "
                         "data/scenes/scenes.parquet")
    queries = vocabulary.query_types()
    tables = nav_tables(scenes, objects, reachable, sight, queries, navc.visible_area_threshold, scene_names=names)
    meta = tables.scenes
    rows = {c: objects.column(c).to_pylist() for c in objects.column_names}
    layouts = scene_layouts(meta, rows, queries)
    universe = tuple(sorted(queries))
    envs = [tables.env(name) for name, _, _ in meta]
    geodesics = [type_geodesics(env.cells, env.objects.types, env.objects.xz, env.cell_size) for env in envs]
    task = navc.task("objectnav")
    policy = navc.policy()
    instances = None
    if TRAIN_INSTANCE in config.embeddings:
        instances = instance_means(universe, [(env.scene, env.objects.types,
                                               instance_distances(env, queries, config.seed, task, policy))
                                              for env in envs])
    types = type_tables(universe, vectors, config.embeddings, [(room, layouts[n].types) for n, room, _ in meta
                                                               if n in layouts], config.related_k, config.bag_size,
                        [(g.types, g.dist) for g in geodesics], None if instances is None else instances.table())
    spec = config.spec([universe[j] for j in types.bag], types.rooms)
    t1 = time.perf_counter()
    points = []
    features = {}
    strata = navc.strata()
    for env in envs:
        points += decision_points(env, queries, config.starts_per_pair, config.seed, task, policy,
                                  config.max_decisions, config.oracle_share, config.hard_starts_per_pair, strata)
        own = types
        if instances is not None:
            # a training scene's rows see the instance walks of the other training scenes only
            sims = types.sims.copy()
            sims[types.embeddings.index(TRAIN_INSTANCE)] = -instances.without(env.scene)
            own = replace(types, sims=sims, _index={})
        features[env.scene] = SceneFeatures(layouts[env.scene].aligned(env.objects.ids), own, spec)
    t2 = time.perf_counter()
    data = training_set(points, features, config.target)
    t3 = time.perf_counter()
    forest = fit_forest(data, config)
    t4 = time.perf_counter()
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(data.x).tobytes())
    digest.update(np.ascontiguousarray(data.y).tobytes())
    provenance = {"params": {"context": config.to_dict(), "nav": nav_settings(nav),
                             "train_splits": list(train_splits)},
                  "code_hash": code_hash, "training_scenes": [n for n, _, _ in meta],
                  "input_hash": digest.hexdigest()}
    model = ContextModel(config, spec, types, forest, provenance)
    pred = forest.predict(data.x)
    metrics = {"model": "context", "training_scenes": len(meta), "decisions": len(points),
               "rows": int(len(data.y)), "features": len(spec.names), "trees": len(forest.roots),
               "fit_rmse": float(np.sqrt(np.mean((pred - data.y) ** 2))),
               "fit_best_pick_regret_m": _regret(pred, data.distance, data.decision),
               "seconds": {"envs_and_tables": round(t1 - t0, 3), "decisions": round(t2 - t1, 3),
                           "features": round(t3 - t2, 3), "fit": round(t4 - t3, 3)}}
    return Trained(model, metrics)


def _regret(pred: Any, distance: Any, decision: Any) -> float:
    """Mean over decisions of the label of the predicted best candidate less the best label (metres)."""
    import numpy as np

    order = np.lexsort((pred, decision))
    d, dist = decision[order], distance[order]
    first = np.flatnonzero(np.r_[True, d[1:] != d[:-1]])
    best = np.minimum.reduceat(dist, first)
    return float(np.mean(dist[first] - best))


def read_inputs(ctx: StageContext, config: ContextConfig) -> dict[str, Any]:
    import pyarrow.parquet as pq

    from kg.errors import InputError
    from models.context.layout import LAYOUT_COLUMNS
    from models.context.tables import MEASURED
    from models.vectors import read_vectors
    from nav_eval.core.env import NAV_CELL_COLUMNS, NAV_SIGHT_COLUMNS

    unknown = [e for e in config.embeddings if e not in TRAINED and e not in MEASURED]
    if unknown:
        raise InputError(f"context.embeddings: {unknown} are not trained models of this pipeline; known: {TRAINED}")
    cols = sorted({"scene", "pos_x", "pos_z", *LAYOUT_COLUMNS})
    vectors = {}
    for e in (e for e in config.embeddings if e not in MEASURED):
        ev = read_vectors(ctx.dep(f"artifacts/models/{e}/vectors.parquet"))
        vectors[e] = (ev.entities, ev.vectors)
    return {"scenes": pq.read_table(ctx.dep("data/scenes/scenes.parquet"),
                                    columns=["scene", "room_type", "split", "grid_size"]),
            "objects": pq.read_table(ctx.dep("data/scenes/objects.parquet"), columns=cols),
            "reachable": pq.read_table(ctx.dep("data/scenes/reachable.parquet"), columns=["scene", *NAV_CELL_COLUMNS]),
            "sight": pq.read_table(ctx.dep(SIGHT), columns=["scene", *NAV_SIGHT_COLUMNS]),
            "vectors": vectors}


def run(ctx: StageContext) -> None:
    from models.context.spec import ContextConfig

    config = ContextConfig.from_params(dict(ctx.param("context")), seed=ctx.param("seed"))
    inputs = read_inputs(ctx, config)
    nav = {k: ctx.param(f"nav.{k}") for k in NAV_KEYS}
    trained = train(config, nav, inputs["scenes"], inputs["objects"], inputs["reachable"], inputs["sight"],
                    inputs["vectors"], sorted(ctx.param("kg.scene_splits")), ctx.code_hash)
    from kg.files import write_json
    from models.context.spec import MODEL_FILE, SPEC_FILE
    from models.store.scorers import store_scorer

    out = ctx.out(OUT)
    files = {MODEL_FILE: trained.model.to_json().encode("utf-8"),
             SPEC_FILE: (json.dumps(trained.model.spec.to_dict(), indent=1, sort_keys=True) + "\n").encode("utf-8")}
    for name, data in files.items():
        (out / name).write_bytes(data)
    entry, new = store_scorer(ctx.out(STORE), "context", files, trained.model.provenance)
    ctx.log.info("train_context: %s %s", entry.ref, "stored" if new else "already stored (identical model)")
    # times vary run to run: they go to the log, the metrics file holds the reproducible figures
    seconds = trained.metrics.pop("seconds")
    write_json(trained.metrics, out / "metrics.json", indent=2, sort_keys=True)
    ctx.log.info("train_context: %d decisions, %d rows, %d features; %s", trained.metrics["decisions"],
                 trained.metrics["rows"], trained.metrics["features"], json.dumps(seconds, sort_keys=True))
