"""Intrinsic check of any embedding: does cosine similarity follow measured closeness?

On a set of measured pairs (the held-out scenes' mean geodesic distances, from
:mod:`models.spatial.stats`), the Spearman correlation between each model's cosine
similarity and the distance. Closer pairs should be more similar, so a good model
has a clearly *negative* correlation; 0 is no relation. Two figures per model:

- ``pairs``: one correlation over all pairs the model covers;
- ``per_query``: the mean over types with at least ``min_partners`` partners of the
  correlation of their own partners' cosines and distances (what Algorithm 1 uses:
  for one query, which visible object to walk to).

Both are also given on the pairs that *every* compared model covers (``common``),
the like-for-like comparison. A model covers a pair when it has both names (exact,
else case-insensitive, else RoboCSE ``name.o`` / ``name.l``).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.spatial.stats import PairStats


@dataclass(frozen=True)
class MeasuredPairs:
    type_a: list[str]
    type_b: list[str]
    distance: np.ndarray  # (P,) float64, finite
    scenes: np.ndarray  # (P,) int64 scenes measured

    def __len__(self) -> int:
        return len(self.type_a)


def measured_pairs(stats: PairStats, kind: str = "geodesic") -> MeasuredPairs:
    """The pairs of ``stats`` with a ``kind`` distance (i < j, row-major order)."""
    i, j = stats.pairs(kind)
    return MeasuredPairs([stats.types[k] for k in i], [stats.types[k] for k in j],
                         stats.mean[kind][i, j].astype(np.float64), stats.count[kind][i, j].astype(np.int64))


def _rows(entities: Sequence[str], names: Sequence[str]) -> np.ndarray:
    exact = {e: k for k, e in enumerate(entities)}
    lower = {e.lower(): k for k, e in enumerate(entities)}
    out = []
    for name in names:
        k = exact.get(name)
        if k is None:
            k = lower.get(name.lower())
        for suf in (".o", ".l"):
            if k is None:
                k = lower.get(f"{name.lower()}{suf}")
        out.append(-1 if k is None else k)
    return np.asarray(out, dtype=np.int64)


def cosines(entities: Sequence[str], vectors: np.ndarray, pairs: MeasuredPairs) -> np.ndarray:
    """Cosine of each pair under the model (``nan`` where it lacks a name)."""
    v = np.asarray(vectors, dtype=np.float64)
    unit = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    ia, ib = _rows(entities, pairs.type_a), _rows(entities, pairs.type_b)
    ok = (ia >= 0) & (ib >= 0)
    out = np.full(len(pairs), np.nan)
    out[ok] = (unit[ia[ok]] * unit[ib[ok]]).sum(axis=1)
    return out


def _spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    from scipy.stats import spearmanr

    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


def _figures(cos: np.ndarray, pairs: MeasuredPairs, mask: np.ndarray, min_partners: int) -> dict[str, Any]:
    d = pairs.distance
    per_type: dict[str, list[int]] = {}
    for k in np.nonzero(mask)[0]:
        per_type.setdefault(pairs.type_a[k], []).append(int(k))
        per_type.setdefault(pairs.type_b[k], []).append(int(k))
    rhos = []
    for name in sorted(per_type):
        ks = per_type[name]
        if len(ks) >= min_partners:
            rho = _spearman(cos[ks], d[ks])
            if rho is not None:
                rhos.append(rho)
    pairs_rho = _spearman(cos[mask], d[mask])
    return {
        "pairs": int(mask.sum()),
        "spearman": None if pairs_rho is None else round(pairs_rho, 6),
        "per_query_spearman": round(float(np.mean(rhos)), 6) if rhos else None,
        "queries": len(rhos),
    }


def spearman_check(models: Mapping[str, tuple[Sequence[str], np.ndarray]], pairs: MeasuredPairs,
                   min_partners: int = 5) -> dict[str, Any]:
    """Per model, its own coverage and the common pairs' figures (see the module docstring)."""
    cos = {name: cosines(ents, vecs, pairs) for name, (ents, vecs) in sorted(models.items())}
    common = np.ones(len(pairs), dtype=bool)
    for c in cos.values():
        common &= np.isfinite(c)
    return {
        "measured_pairs": len(pairs),
        "common_pairs": int(common.sum()),
        "min_partners": min_partners,
        "models": {
            name: {"own": _figures(c, pairs, np.isfinite(c), min_partners),
                   "common": _figures(c, pairs, common, min_partners)}
            for name, c in cos.items()
        },
    }
