"""Fit vectors to how close object types are: weighted least squares on log-closeness.

The data, per pair of types (a, b) seen in the training scenes: the mean distance
d_ab (metres; geodesic or box gap, :mod:`models.spatial.stats`) and the number of
scenes n_ab they co-occur in. Closeness is c_ab = offset / (offset + d_ab), so
l_ab = log c_ab = -log(1 + d_ab / offset) <= 0 is 0 for touching types and falls
with distance, slowly once the types are rooms apart. Each pair weighs
w_ab = min(1, n_ab / x_max) ** alpha (GloVe's weighting: a pair seen in one scene is
noisy, one seen in many is not allowed to dominate). Pairs of fitted types that never
share a training scene count with weight ``unseen_weight`` (default 0: left free) at
``far_distance``: navigation only ever compares types seen in one scene, and on the
validation scenes pushing unmeasured pairs apart lowers the intrinsic figure.

Two objectives (``spatial.method``):

- ``cosine`` (default): unit vectors u_a minimising
  sum_ab w_ab (cos(u_a, u_b) - t_ab)^2 with t_ab = 1 - 2 l_ab / l_far, clipped at -1:
  cosine 1 for touching types, -1 at ``far_distance`` (l_far its log-closeness), the
  log-closeness scale in between. Cosine is what the navigation policy consumes
  (Algorithm 1 ranks visible objects by cosine to the query), so it is fitted
  directly, to a fixed decreasing function of distance: the fitted cosine is
  monotone in expected closeness wherever the fit is good. A learnt calibration
  instead (t = alpha + beta l) is ill-posed: beta -> 0 puts every vector on one
  direction with zero loss; regressing l on cosine the other way round, beta grows
  without bound and the vectors shrink into a narrow cone (a Euclidean fit in
  disguise) without ever converging.
- ``glove``: GloVe's model u_a . u_b + b_a + b_b = l_ab (Pennington et al. 2014, with
  closeness in place of co-occurrence counts and one vector per type, the matrix being
  symmetric); the vectors u are exported without the biases, so their cosine is only
  loosely tied to closeness (on the validation scenes its Spearman figure is a third
  of the cosine method's). Kept for comparison.

Both are solved by L-BFGS (scipy) in float64 from a seeded Gaussian start: the
problem is small (about 120 types, 7,000 pairs), full-batch and deterministic (no
sampling, no threads), so the same inputs and seed give the same bytes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from kg.errors import InputError
from models.spatial.config import SpatialConfig
from models.spatial.stats import PairStats

#: Weight of the penalty (|u|^2 - 1)^2 that keeps the cosine method's raw rows near unit
#: length (the objective itself ignores their norm; this keeps the gradient well scaled).
NORM_PENALTY = 1e-2


@dataclass(frozen=True)
class FitResult:
    types: tuple[str, ...]  # the fitted types (every one with a measured pair)
    vectors: np.ndarray  # (T, dim) float64
    loss: float
    iterations: int
    converged: bool

    def summary(self) -> dict[str, Any]:
        return {"types": len(self.types), "loss": round(self.loss, 8), "iterations": self.iterations,
                "converged": self.converged}


@dataclass(frozen=True)
class Targets:
    types: tuple[str, ...]
    log_closeness: np.ndarray  # (T, T), 0 on the diagonal
    weight: np.ndarray  # (T, T), 0 on the diagonal
    measured: np.ndarray  # (T, T) bool: pair with a measured distance


def targets(stats: PairStats, cfg: SpatialConfig) -> Targets:
    """The types to fit (those with at least one measured pair) and their pair targets."""
    count = stats.count[cfg.distance]
    keep = np.nonzero((count > 0).any(axis=1))[0]
    count = count[np.ix_(keep, keep)]
    dist = stats.mean[cfg.distance][np.ix_(keep, keep)]
    measured = count > 0
    np.fill_diagonal(measured, False)
    unseen = ~measured
    np.fill_diagonal(unseen, False)
    log_c = np.where(measured, -np.log1p(np.where(measured, dist, 0.0) / cfg.offset),
                     -np.log1p(cfg.far_distance / cfg.offset))
    np.fill_diagonal(log_c, 0.0)
    w = np.where(measured, np.minimum(1.0, count / cfg.x_max) ** cfg.alpha, 0.0)
    w = np.where(unseen, cfg.unseen_weight, w)
    return Targets(tuple(stats.types[k] for k in keep), log_c, w, measured)


def cosine_targets(log_closeness: np.ndarray, cfg: SpatialConfig) -> np.ndarray:
    """The cosine a pair is fitted to: 1 - 2 l / l_far, in [-1, 1] (l_far at ``far_distance``)."""
    far = -np.log1p(cfg.far_distance / cfg.offset)
    out: np.ndarray = np.clip(1.0 - 2.0 * log_closeness / far, -1.0, 1.0)
    return out


def _cosine_objective(theta: np.ndarray, n: int, d: int, target: np.ndarray,
                      w: np.ndarray) -> tuple[float, np.ndarray]:
    u = theta.reshape(n, d)
    sq = (u * u).sum(axis=1)
    r = np.sqrt(sq)
    unit = u / r[:, None]
    res = unit @ unit.T - target
    gw = w * res
    loss = 0.5 * float((gw * res).sum()) + 0.25 * NORM_PENALTY * float(((sq - 1.0) ** 2).sum())
    d_unit = 2.0 * gw @ unit
    d_u = (d_unit - unit * (d_unit * unit).sum(axis=1, keepdims=True)) / r[:, None]
    d_u += NORM_PENALTY * (sq - 1.0)[:, None] * u
    return loss, d_u.ravel()


def _glove_objective(theta: np.ndarray, n: int, d: int, target: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
    u = theta[: n * d].reshape(n, d)
    b = theta[n * d:]
    res = u @ u.T + b[:, None] + b[None, :] - target
    gw = w * res
    loss = 0.5 * float((gw * res).sum())
    grad = np.concatenate([(2.0 * gw @ u).ravel(), 2.0 * gw.sum(axis=1)])
    return loss, grad


def fit(stats: PairStats, cfg: SpatialConfig) -> FitResult:
    """Fit ``cfg.dim``-dimensional vectors of the types of ``stats`` (see the module docstring)."""
    from scipy.optimize import minimize

    t = targets(stats, cfg)
    n, d = len(t.types), int(cfg.dim)
    if n < 2:
        raise InputError(f"spatial: {n} object type(s) with a measured {cfg.distance} distance in the training "
                         "scenes; at least 2 are needed to fit vectors")
    total = float(t.weight.sum())
    if total <= 0:
        raise InputError("spatial: every pair weight is 0 (check spatial.x_max / spatial.unseen_weight)")
    w = t.weight / total  # losses comparable across data sizes
    rng = np.random.default_rng(cfg.seed)
    u0 = rng.standard_normal((n, d))
    if cfg.method == "cosine":
        theta0 = (u0 / np.linalg.norm(u0, axis=1, keepdims=True)).ravel()
        objective, goal = _cosine_objective, cosine_targets(t.log_closeness, cfg)
    else:
        theta0 = np.concatenate([0.1 * u0.ravel(), np.zeros(n)])
        objective, goal = _glove_objective, t.log_closeness
    res = minimize(objective, theta0, args=(n, d, goal, w), jac=True, method="L-BFGS-B",
                   options={"maxiter": int(cfg.max_iter), "ftol": 1e-13, "gtol": 1e-9})
    u = res.x[: n * d].reshape(n, d)
    if cfg.method == "cosine":
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return FitResult(t.types, u, float(res.fun), int(res.nit), bool(res.success))
