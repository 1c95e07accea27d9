"""Boosted regression trees as plain arrays: the model file's form and its predictor.

A fitted scikit-learn ``HistGradientBoostingRegressor`` (numeric features, squared
error) is its baseline plus the sum of its trees' leaf values; each tree sends a
row left when its feature is ``<=`` the node's threshold, and a missing value (nan)
the way the node learned. Stored as flat arrays (every tree's nodes one after the
other), the forest has stable bytes (JSON of exact floats) and predicts a decision's
few rows in a compiled loop (numba) in tens of microseconds.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from kg.errors import InputError


@nb.njit(cache=True, nogil=True)
def _predict(x: np.ndarray, roots: np.ndarray, feature: np.ndarray, threshold: np.ndarray, missing_left: np.ndarray,
             left: np.ndarray, right: np.ndarray, leaf: np.ndarray, value: np.ndarray) -> np.ndarray:
    out = np.zeros(x.shape[0])
    for r in range(x.shape[0]):
        total = 0.0
        for t in range(roots.shape[0]):
            n = roots[t]
            while not leaf[n]:
                v = x[r, feature[n]]
                if np.isnan(v):
                    n = left[n] if missing_left[n] else right[n]
                elif v <= threshold[n]:
                    n = left[n]
                else:
                    n = right[n]
            total += value[n]
        out[r] = total
    return out


@dataclass(frozen=True, eq=False)
class Forest:
    baseline: float
    roots: np.ndarray  # (T,) int64
    feature: np.ndarray  # (N,) int64 (0 at leaves)
    threshold: np.ndarray  # (N,) float64
    missing_left: np.ndarray  # (N,) bool
    left: np.ndarray  # (N,) int64 global node index (itself at leaves)
    right: np.ndarray  # (N,) int64
    leaf: np.ndarray  # (N,) bool
    value: np.ndarray  # (N,) float64 (0 off the leaves)
    depth: int
    n_features: int

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(rows,) predictions of the (rows, n_features) float64 matrix."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_features:
            raise ValueError(f"expected (rows, {self.n_features}) features, got {x.shape}")
        # one compiled walk per row and tree (trees summed in order)
        return self.baseline + _predict(np.ascontiguousarray(x), self.roots, self.feature, self.threshold,
                                        self.missing_left, self.left, self.right, self.leaf, self.value)

    def to_dict(self) -> dict[str, Any]:
        return {"baseline": float(self.baseline), "depth": int(self.depth), "n_features": int(self.n_features),
                "roots": self.roots.tolist(), "feature": self.feature.tolist(),
                "threshold": [float(v) if np.isfinite(v) else None for v in self.threshold],
                "missing_left": self.missing_left.astype(int).tolist(), "left": self.left.tolist(),
                "right": self.right.tolist(), "leaf": self.leaf.astype(int).tolist(),
                "value": [float(v) for v in self.value]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Forest:
        try:
            thr = np.asarray([np.inf if v is None else v for v in d["threshold"]], dtype=np.float64)
            f = cls(float(d["baseline"]), np.asarray(d["roots"], np.int64), np.asarray(d["feature"], np.int64), thr,
                    np.asarray(d["missing_left"], bool), np.asarray(d["left"], np.int64),
                    np.asarray(d["right"], np.int64), np.asarray(d["leaf"], bool), np.asarray(d["value"], np.float64),
                    int(d["depth"]), int(d["n_features"]))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"context model: malformed forest ({e})") from None
        n = len(f.feature)
        if not all(len(a) == n for a in (f.threshold, f.missing_left, f.left, f.right, f.leaf, f.value)):
            raise InputError("context model: forest arrays of different lengths")
        return f


def forest_of(model: Any, n_features: int) -> Forest:
    """The arrays of a fitted ``HistGradientBoostingRegressor`` (no categorical features)."""
    trees = [p[0].nodes for p in model._predictors]
    offsets = np.cumsum([0] + [len(t) for t in trees[:-1]]).astype(np.int64)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("feature", "threshold", "missing_left", "left", "right",
                                                         "leaf", "value")}
    depth = 0
    for off, t in zip(offsets, trees):
        if t["is_categorical"].any():
            raise ValueError("categorical splits are not supported")
        leaf = t["is_leaf"].astype(bool)
        own = np.arange(len(t), dtype=np.int64) + off
        parts["feature"].append(np.where(leaf, 0, t["feature_idx"]).astype(np.int64))
        parts["threshold"].append(np.where(leaf, np.inf, t["num_threshold"]).astype(np.float64))
        parts["missing_left"].append(t["missing_go_to_left"].astype(bool))
        parts["left"].append(np.where(leaf, own, t["left"].astype(np.int64) + off))
        parts["right"].append(np.where(leaf, own, t["right"].astype(np.int64) + off))
        parts["leaf"].append(leaf)
        parts["value"].append(np.where(leaf, t["value"], 0.0).astype(np.float64))
        depth = max(depth, int(t["depth"].max()))
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
    return Forest(float(np.asarray(model._baseline_prediction).reshape(-1)[0]), offsets,
                  cat["feature"].astype(np.int64), cat["threshold"], cat["missing_left"].astype(bool),
                  cat["left"].astype(np.int64), cat["right"].astype(np.int64), cat["leaf"].astype(bool),
                  cat["value"], depth, n_features)
