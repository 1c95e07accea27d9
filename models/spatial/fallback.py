"""Vectors for every KG entity: the fitted ones, then the KG neighbourhood, then a seeded draw.

The model exports one vector per node of the knowledge graph (like DeepWalk and
ANALOGY), but only object types measured in the training scenes are fitted. The
others (room types, the types left out of the statistics such as ``Floor``, types
whose every pair is unmeasured) are filled in rounds: an entity with fitted or
already-filled KG neighbours (any relation, either direction) takes the mean of
their vectors weighted by the summed triple weight, renormalised to the fitted
vectors' median norm; each round uses only the previous rounds' vectors, so the
result does not depend on any iteration order. A ``Kitchen`` thus sits among the
types found in kitchens. An entity the KG does not connect to any fitted one gets
a Gaussian direction seeded by the global seed and its name, at the same norm: no
vector is left at zero. A KG node named with a RoboCSE suffix (``Apple.o``) is
matched to the scene type by its stem, case-insensitively.
"""
from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Ways an entity got its vector.
FITTED, KG, RANDOM = "fitted", "kg_neighbourhood", "seeded_random"


@dataclass(frozen=True)
class CompletedVectors:
    entities: list[str]
    vectors: np.ndarray  # (N, dim) float64, no zero row
    source: list[str]  # per entity: FITTED | KG | RANDOM

    def counts(self) -> dict[str, int]:
        return {s: self.source.count(s) for s in (FITTED, KG, RANDOM)}

    def not_fitted(self) -> dict[str, list[str]]:
        return {s: [e for e, x in zip(self.entities, self.source) if x == s] for s in (KG, RANDOM)}


def match_fitted(entities: Sequence[str], fitted_types: Sequence[str]) -> list[int | None]:
    """Per entity, the row of its fitted type: the exact name, else its stem (before a
    RoboCSE ``.x`` suffix) case-insensitively; None when there is none."""
    exact = {t: k for k, t in enumerate(fitted_types)}
    lower = {t.lower(): k for k, t in enumerate(fitted_types)}
    out: list[int | None] = []
    for e in entities:
        if e in exact:
            out.append(exact[e])
            continue
        stem = e.rsplit(".", 1)[0] if "." in e else e
        out.append(lower.get(stem.lower()))
    return out


def _seeded_direction(name: str, dim: int, seed: int) -> np.ndarray:
    key = int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")
    v = np.random.default_rng([int(seed), key]).standard_normal(dim)
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def complete(
    entities: Sequence[str],
    fitted_types: Sequence[str],
    fitted: np.ndarray,
    edges: Sequence[tuple[str, str, float]],
    seed: int,
) -> CompletedVectors:
    """One vector per entity (see the module docstring); ``edges`` are (head, tail, weight) of the KG."""
    ents = list(entities)
    fitted = np.asarray(fitted, dtype=np.float64)
    dim = int(fitted.shape[1])
    norm = float(np.median(np.linalg.norm(fitted, axis=1))) if len(fitted) else 1.0
    index = {e: k for k, e in enumerate(ents)}
    n = len(ents)
    vec = np.zeros((n, dim))
    source: list[str | None] = [None] * n
    for k, row in enumerate(match_fitted(ents, fitted_types)):
        if row is not None:
            vec[k] = fitted[row]
            source[k] = FITTED
    adj = np.zeros((n, n))
    for h, t, w in edges:
        i, j = index.get(h), index.get(t)
        if i is None or j is None or i == j:
            continue
        adj[i, j] += float(w)
        adj[j, i] += float(w)
    while True:
        known = np.asarray([s is not None for s in source])
        todo = np.nonzero(~known & ((adj[:, known] > 0).any(axis=1) if known.any() else False))[0]
        if len(todo) == 0:
            break
        mean = adj[np.ix_(todo, np.nonzero(known)[0])] @ vec[known]
        lengths = np.linalg.norm(mean, axis=1)
        ok = lengths > 1e-12
        if not ok.any():
            break
        for k, m, length in zip(todo[ok], mean[ok], lengths[ok]):
            vec[k] = m / length * norm
            source[k] = KG
    for k in range(n):
        if source[k] is None:
            vec[k] = _seeded_direction(ents[k], dim, seed) * norm
            source[k] = RANDOM
    return CompletedVectors(ents, vec, [str(s) for s in source])
