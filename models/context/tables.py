"""What the contextual scorer knows of object types, from the training scenes only:

- each embedding's cosine similarity between every two types of the universe
  (``nan`` for a type the embedding lacks);
- per query type its ``related_k`` most similar other types under the first
  embedding (the geometric features measure the distance to them);
- room evidence: per room type, the training scenes' frequency of each type
  (Laplace-smoothed), so that the types seen give a room-type posterior (naive Bayes
  on presence; a type not seen says nothing, since unseen is not absent).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kg.errors import InputError


@dataclass(frozen=True, eq=False)
class TypeTables:
    types: tuple[str, ...]
    embeddings: tuple[str, ...]
    #: (E, T, T) float64 cosine similarities
    sims: np.ndarray
    #: (T, K) int64 most related types per query (-1: none)
    related: np.ndarray
    rooms: tuple[str, ...]
    #: (R,) log prior of each room among the training scenes
    log_prior: np.ndarray
    #: (R, T) P(type present | room), Laplace-smoothed
    presence: np.ndarray
    #: the seen-type bag's types (indices): the largest spread of ``presence`` over rooms first
    bag: tuple[int, ...] = ()
    _index: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._index.update({t: i for i, t in enumerate(self.types)})

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Type index of each name (-1 for a name outside the universe)."""
        get = self._index.get
        return np.asarray([get(n, -1) for n in names], dtype=np.int64)

    def to_dict(self) -> dict[str, Any]:
        return {"types": list(self.types), "embeddings": list(self.embeddings),
                "sims": [[[_num(v) for v in row] for row in m] for m in self.sims],
                "related": self.related.tolist(), "rooms": list(self.rooms),
                "log_prior": [float(v) for v in self.log_prior],
                "presence": [[float(v) for v in row] for row in self.presence], "bag": list(self.bag)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TypeTables:
        sims = np.asarray([[[np.nan if v is None else v for v in row] for row in m] for m in d["sims"]],
                          dtype=np.float64).reshape(len(d["embeddings"]), len(d["types"]), len(d["types"]))
        return cls(tuple(d["types"]), tuple(d["embeddings"]), sims,
                   np.asarray(d["related"], dtype=np.int64).reshape(len(d["types"]), -1), tuple(d["rooms"]),
                   np.asarray(d["log_prior"], dtype=np.float64), np.asarray(d["presence"], dtype=np.float64),
                   tuple(int(b) for b in d["bag"]))


#: the pseudo-embedding of the training scenes' measured type-to-type walking distances
TRAIN_GEODESIC = "train-geodesic"
#: the pseudo-embedding of the training scenes' mean walk from an instance of a type to the
#: nearest instance of the query (the label's mean per type pair)
TRAIN_INSTANCE = "train-instance"
#: the similarities computed from the training scenes, not read from vectors
MEASURED = (TRAIN_GEODESIC, TRAIN_INSTANCE)


@dataclass(frozen=True)
class InstanceMeans:
    """Per scene and (query, type) the mean over the type's instances of the walk to the
    nearest query instance; :meth:`table` is the mean over scenes, :meth:`without` the
    mean over the other scenes (a training scene's features must not hold its own labels)."""

    scenes: tuple[str, ...]
    per_scene: np.ndarray  # (S, T, T) metres, nan where unmeasured

    @property
    def _sum_count(self) -> tuple[np.ndarray, np.ndarray]:
        ok = np.isfinite(self.per_scene)
        return np.where(ok, self.per_scene, 0.0).sum(axis=0), ok.sum(axis=0)

    def table(self) -> np.ndarray:
        total, count = self._sum_count
        with np.errstate(invalid="ignore"):
            return np.where(count > 0, total / np.maximum(count, 1), np.nan)

    def without(self, scene: str) -> np.ndarray:
        total, count = self._sum_count
        if scene in self.scenes:
            own = self.per_scene[self.scenes.index(scene)]
            ok = np.isfinite(own)
            total, count = total - np.where(ok, own, 0.0), count - ok
        with np.errstate(invalid="ignore"):
            return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def instance_means(types: Sequence[str], scenes: Sequence[tuple[str, Sequence[str], Mapping[str, np.ndarray]]],
                   ) -> InstanceMeans:
    """From per scene (name, object types, query -> (M,) walk of each object to the
    nearest instance of the query)."""
    index = {t: i for i, t in enumerate(types)}
    out = np.full((len(scenes), len(types), len(types)), np.nan)
    for s, (_, names, dist) in enumerate(scenes):
        col = np.asarray([index.get(t, -1) for t in names], dtype=np.int64)
        keep = col >= 0
        for q, d in dist.items():
            qi = index.get(q)
            if qi is None:
                continue
            d = np.asarray(d, dtype=np.float64)
            ok = keep & np.isfinite(d)
            total = np.bincount(col[ok], weights=d[ok], minlength=len(types))
            count = np.bincount(col[ok], minlength=len(types))
            with np.errstate(invalid="ignore"):
                out[s, qi] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return InstanceMeans(tuple(n for n, _, _ in scenes), out)


def mean_geodesics(types: Sequence[str], scenes: Sequence[tuple[Sequence[str], np.ndarray]]) -> np.ndarray:
    """(T, T) mean over scenes of the per-scene minimum geodesic (finite values only; nan: never)."""
    index = {t: i for i, t in enumerate(types)}
    total = np.zeros((len(types), len(types)))
    count = np.zeros((len(types), len(types)))
    for names, dist in scenes:
        rows = np.asarray([index.get(t, -1) for t in names], dtype=np.int64)
        keep = rows >= 0
        sub = np.ix_(rows[keep], rows[keep])
        d = np.asarray(dist, dtype=np.float64)[np.ix_(keep, keep)]
        ok = np.isfinite(d)
        total[sub] += np.where(ok, d, 0.0)
        count[sub] += ok
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _num(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def cosine_table(types: Sequence[str], entities: Sequence[str], vectors: np.ndarray) -> np.ndarray:
    """(T, T) cosine similarity of the types' vectors (``nan`` where one is missing)."""
    row = {e: i for i, e in enumerate(entities)}
    v = np.asarray(vectors, dtype=np.float64)
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    unit = v / np.where(norms > 0, norms, 1.0)
    have = np.asarray([t in row for t in types])
    u = np.zeros((len(types), v.shape[1] if v.ndim == 2 else 0))
    if have.any():
        u[have] = unit[[row[t] for t in types if t in row]]
    out = u @ u.T
    out[~have, :] = np.nan
    out[:, ~have] = np.nan
    return out


def type_tables(types: Sequence[str], embeddings: Mapping[str, tuple[Sequence[str], np.ndarray]],
                order: Sequence[str], scenes: Sequence[tuple[str, Sequence[str]]], related_k: int,
                bag_size: int, scenes_geodesics: Sequence[tuple[Sequence[str], np.ndarray]] = (),
                instances: np.ndarray | None = None) -> TypeTables:
    """The tables from each embedding's (entities, vectors) (used in ``order``) and the
    training scenes' (room type, types present); :data:`TRAIN_GEODESIC` in ``order`` is
    minus the training scenes' mean per-scene minimum geodesic (``scenes_geodesics``:
    per scene its sorted types and their (T, T) metres), :data:`TRAIN_INSTANCE` minus
    ``instances`` ((T, T) metres, :meth:`InstanceMeans.table`)."""
    missing = [e for e in order if e not in embeddings and e not in MEASURED]
    if TRAIN_INSTANCE in order and instances is None:
        raise InputError(f"context.embeddings: {TRAIN_INSTANCE} needs the training scenes' instance walks")
    if missing:
        raise InputError(f"context.embeddings: no vectors of {missing}")
    if not scenes:
        raise InputError("train_context: no training scene")
    types = tuple(types)
    def table(e: str) -> np.ndarray:
        if e == TRAIN_GEODESIC:
            return -mean_geodesics(types, scenes_geodesics)
        if e == TRAIN_INSTANCE:
            return -np.asarray(instances, dtype=np.float64)
        return cosine_table(types, *embeddings[e])

    sims = np.stack([table(e) for e in order])
    first = sims[0].copy()
    np.fill_diagonal(first, -np.inf)
    first = np.where(np.isnan(first), -np.inf, first)
    related = np.full((len(types), related_k), -1, dtype=np.int64)
    for q in range(len(types)):
        # most similar first, ties by type order; unknown types never related
        cand = [j for j in np.lexsort((np.arange(len(types)), -first[q])) if np.isfinite(first[q, j])]
        related[q, : min(related_k, len(cand))] = cand[:related_k]
    rooms = tuple(sorted({r for r, _ in scenes}))
    index = {t: i for i, t in enumerate(types)}
    count = np.zeros((len(rooms), len(types)))
    per_room = np.zeros(len(rooms))
    for room, present in scenes:
        r = rooms.index(room)
        per_room[r] += 1
        for t in set(present):
            if t in index:
                count[r, index[t]] += 1
    presence = (count + 1.0) / (per_room[:, None] + 2.0)
    log_prior = np.log((per_room + 1.0) / (per_room.sum() + len(rooms)))
    spread = presence.max(axis=0) - presence.min(axis=0)
    bag = tuple(int(j) for j in np.lexsort((np.arange(len(types)), -spread))[:bag_size])
    return TypeTables(types, tuple(order), sims, related, rooms, log_prior, presence, bag)
