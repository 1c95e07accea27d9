"""How far apart object types are: per-scene type-to-type distances, aggregated over scenes.

Two distances per scene and pair of types (a, b) present in it, each the minimum
over the scene's instance pairs (the nearest a to the nearest b):

- ``gap``: 3-D box-to-box gap of the axis-aligned boxes, metres (0 when they touch
  or overlap), computed here by :func:`type_box_gaps`;
- ``geodesic``: metres walked between the reachable cells nearest the instances,
  computed by the caller on the scene's grid and handed in as a plain matrix
  (``inf`` where no instance pair is connected).

Aggregated over a set of scenes (:func:`aggregate`): the mean of the per-scene
minima, and how many scenes the pair co-occurs in (with a finite distance). A pair
never sharing a scene has no statistics (``nan``). The diagonal (one type with
itself) is not aggregated.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kg.errors import InputError

KINDS = ("geodesic", "gap")


@dataclass(frozen=True)
class SceneDistances:
    """One scene's type-to-type minimum distances (``types`` sorted; matrices (T, T))."""

    scene: str
    split: str
    types: tuple[str, ...]
    gap: np.ndarray
    geodesic: np.ndarray

    def __post_init__(self) -> None:
        t = len(self.types)
        if list(self.types) != sorted(set(self.types)):
            raise InputError(f"scene {self.scene}: types must be sorted and unique")
        for name in KINDS:
            m = np.asarray(getattr(self, name))
            if m.shape != (t, t):
                raise InputError(f"scene {self.scene}: {name} matrix {m.shape} does not match {t} types")


@dataclass(frozen=True)
class PairStats:
    """Distance statistics of every pair of ``types`` over ``scenes``.

    ``cooccur[i, j]``: scenes holding both types; per kind, ``mean[kind][i, j]``: the
    mean over those scenes of the per-scene minimum distance (``nan`` where
    ``count[kind][i, j]`` is 0: the scenes where that distance is finite).
    """

    types: tuple[str, ...]
    scenes: tuple[str, ...]
    type_scenes: np.ndarray  # (T,) int64: scenes holding the type
    cooccur: np.ndarray  # (T, T) int64, zero diagonal
    mean: dict[str, np.ndarray]  # kind -> (T, T) float64
    count: dict[str, np.ndarray]  # kind -> (T, T) int64

    def pairs(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Index arrays (i, j), i < j, of the pairs with a ``kind`` statistic (row-major order)."""
        i, j = np.nonzero(np.triu(self.count[kind] > 0, k=1))
        return i, j


def type_box_gaps(object_types: Sequence[str], centers: np.ndarray, sizes: np.ndarray) -> tuple[tuple[str, ...],
                                                                                                   np.ndarray]:
    """Minimum 3-D gap (metres) between the axis-aligned boxes of every two types.

    Returns the sorted types and a (T, T) matrix; the diagonal is the minimum over
    distinct instances of a type (``inf`` for a single instance).
    """
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    if not (len(c) == len(s) == len(object_types)):
        raise InputError(f"{len(object_types)} object types for {len(c)} box centres and {len(s)} sizes")
    types = tuple(sorted(set(object_types)))
    if not types:
        return types, np.zeros((0, 0))
    code = np.searchsorted(np.asarray(types), np.asarray(object_types))
    order = np.argsort(code, kind="stable")
    c, s, code = c[order], s[order], code[order]
    per_axis = np.maximum(np.abs(c[:, None, :] - c[None, :, :]) - (s[:, None, :] + s[None, :, :]) / 2, 0.0)
    d = np.sqrt((per_axis**2).sum(-1))
    np.fill_diagonal(d, np.inf)
    starts = np.searchsorted(code, np.arange(len(types)))
    m = np.minimum.reduceat(np.minimum.reduceat(d, starts, axis=0), starts, axis=1)
    return types, np.minimum(m, m.T)


def aggregate(scenes: Sequence[SceneDistances]) -> PairStats:
    """Mean of per-scene minima and co-occurrence counts over ``scenes``."""
    types = tuple(sorted({t for s in scenes for t in s.types}))
    n = len(types)
    index = {t: k for k, t in enumerate(types)}
    type_scenes = np.zeros(n, dtype=np.int64)
    cooccur = np.zeros((n, n), dtype=np.int64)
    sums = {k: np.zeros((n, n)) for k in KINDS}
    counts = {k: np.zeros((n, n), dtype=np.int64) for k in KINDS}
    for s in scenes:
        rows = np.asarray([index[t] for t in s.types], dtype=np.int64)
        sub = np.ix_(rows, rows)
        type_scenes[rows] += 1
        off = ~np.eye(len(rows), dtype=bool)
        cooccur[sub] += off
        for kind in KINDS:
            m = np.asarray(getattr(s, kind), dtype=np.float64)
            ok = off & np.isfinite(m)
            sums[kind][sub] += np.where(ok, m, 0.0)
            counts[kind][sub] += ok
    mean = {}
    for kind in KINDS:
        with np.errstate(invalid="ignore", divide="ignore"):
            mean[kind] = np.where(counts[kind] > 0, sums[kind] / np.maximum(counts[kind], 1), np.nan)
    return PairStats(types, tuple(s.scene for s in scenes), type_scenes, cooccur, mean, counts)


def pair_table(stats: PairStats, group: str) -> dict[str, list]:
    """Columns of the pairs that co-occur in some scene (i < j, row-major), for a Parquet table."""
    i, j = np.nonzero(np.triu(stats.cooccur > 0, k=1))

    def col(m: np.ndarray) -> list[float | None]:
        return [None if not np.isfinite(v) else float(v) for v in m[i, j]]

    return {
        "group": [group] * len(i),
        "type_a": [stats.types[k] for k in i],
        "type_b": [stats.types[k] for k in j],
        "scenes": stats.cooccur[i, j].astype(np.int64).tolist(),
        "geodesic_scenes": stats.count["geodesic"][i, j].astype(np.int64).tolist(),
        "mean_min_geodesic": col(stats.mean["geodesic"]),
        "mean_min_gap": col(stats.mean["gap"]),
    }
