"""Fitting the contextual scorer, its model file, and the scorer nav_eval plays.

Training rows are the candidates of decision points played on the training scenes
(:func:`nav_eval.evaluation.context_agent.decision_points`); the label of a candidate is the
walk (metres) from its sub-goal cell to the nearest instance of the query type:
``distance`` regresses it, ``relative`` regresses it less the decision's best
candidate's (a ranking objective: only the order within a decision matters).
The score of a candidate is minus the prediction.

The model file (``model.json``) holds the config, the feature spec, the type tables,
the forest and the provenance; written with sorted keys and exact floats, the same
inputs give the same bytes.
"""
from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from kg.errors import InputError
from models.context.features import SceneFeatures
from models.context.layout import SceneLayout
from models.context.spec import MODEL_FILE, ContextConfig, FeatureSpec
from models.context.tables import TypeTables
from models.context.trees import Forest, forest_of

FORMAT = "context-hgb/1"


class DecisionLike(Protocol):
    """A decision point: what the agent had, and each candidate's label."""

    @property
    def scene(self) -> str: ...
    @property
    def query(self) -> str: ...
    @property
    def candidates(self) -> tuple[int, ...]: ...
    @property
    def seen(self) -> tuple[int, ...]: ...
    @property
    def labels(self) -> tuple[float, ...]: ...


@dataclass(frozen=True)
class TrainingSet:
    x: np.ndarray  # (rows, F)
    y: np.ndarray  # (rows,) the target
    distance: np.ndarray  # (rows,) the walk label, metres
    decision: np.ndarray  # (rows,) int64 decision index


def training_set(points: Sequence[DecisionLike], features: Mapping[str, SceneFeatures], target: str) -> TrainingSet:
    """The rows of every decision point (candidates with a finite label only)."""
    xs, ys, ds, ids = [], [], [], []
    for k, p in enumerate(points):
        lab = np.asarray(p.labels, dtype=np.float64)
        ok = np.isfinite(lab)
        if not ok.any():
            continue
        f = features[p.scene]
        seen = np.zeros(len(f.layout.ids), dtype=bool)
        seen[list(p.seen)] = True
        x = f.of(p.query, p.candidates, seen)[ok]
        xs.append(x)
        ds.append(lab[ok])
        ys.append(lab[ok] - lab[ok].min() if target == "relative" else lab[ok])
        ids.append(np.full(int(ok.sum()), k, dtype=np.int64))
    if not xs:
        raise InputError("train_context: no decision point with a reachable target on the training scenes")
    return TrainingSet(np.concatenate(xs), np.concatenate(ys), np.concatenate(ds), np.concatenate(ids))


def fit_forest(data: TrainingSet, config: ContextConfig) -> Forest:
    """A seeded HistGradientBoosting fit (no early stopping, no subsampling: deterministic)."""
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

    model = HistGradientBoostingRegressor(
        loss="squared_error", learning_rate=config.learning_rate, max_iter=config.max_iter,
        max_leaf_nodes=config.max_leaf_nodes, min_samples_leaf=config.min_samples_leaf,
        l2_regularization=config.l2_regularization, early_stopping=False, random_state=config.seed)
    with threadpool_limits(limits=config.threads):
        model.fit(data.x, data.y)
    return forest_of(model, data.x.shape[1])


@dataclass(frozen=True, eq=False)
class ContextModel:
    config: ContextConfig
    spec: FeatureSpec
    tables: TypeTables
    forest: Forest
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps({"format": FORMAT, "config": self.config.to_dict(), "spec": self.spec.to_dict(),
                           "tables": self.tables.to_dict(), "forest": self.forest.to_dict(),
                           "provenance": dict(self.provenance)}, sort_keys=True, separators=(",", ":")) + "\n"

    def write(self, folder: Path) -> Path:
        path = Path(folder) / MODEL_FILE
        path.write_text(self.to_json(), encoding="utf-8")
        return path

    def features(self, layout: SceneLayout) -> SceneFeatures:
        return SceneFeatures(layout, self.tables, self.spec)


def read_model(path: Path) -> ContextModel:
    """The model of a ``model.json`` (or of the folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no context model (run `pipeline run train_context`)") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not a context model file ({e.msg})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise InputError(f"{path}: not a context model file of format {FORMAT}")
    cfg = dict(d["config"])
    seed = cfg.pop("seed")
    return ContextModel(ContextConfig.from_params(cfg, seed), FeatureSpec.from_dict(d["spec"]),
                        TypeTables.from_dict(d["tables"]), Forest.from_dict(d["forest"]), d.get("provenance", {}))


@dataclass(frozen=True, eq=False)
class BoundScorer:
    """The scorer of one scene: higher is a better sub-goal."""

    features: SceneFeatures
    forest: Forest

    def scores(self, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
        return -self.forest.predict(self.features.of(query, candidates, seen))


@dataclass(frozen=True, eq=False)
class ContextScorer:
    """The model with the layouts of the scenes it will score (by scene name)."""

    model: ContextModel
    layouts: Mapping[str, SceneLayout]

    @property
    def commit_margin(self) -> float:
        return float(self.model.config.commit_margin)

    def bind(self, scene: str, object_ids: Sequence[str]) -> BoundScorer:
        layout = self.layouts.get(scene)
        if layout is None:
            raise InputError(f"context: no object layout of scene {scene!r}")
        return BoundScorer(self.model.features(layout.aligned(object_ids)), self.model.forest)
