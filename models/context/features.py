"""The features of one decision's candidates (the columns of :class:`FeatureSpec`).

A decision is what the agent has at a scan: the query type, the candidates (object
indices of the scene's layout), the mask of every object seen so far in the episode
(this scan included). Nothing else of
the scene is read: an object outside the mask enters no feature, except a candidate
itself (it is seen).

A decision's columns are filled by one compiled loop (numba, :func:`_fill`); the room
posterior, which depends only on the distinct types seen, is computed with numpy and
kept per scene for each set of types seen (the same floats as numpy throughout: the
tests compare the bytes with a plain numpy computation).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from kg.errors import InputError
from models.context.layout import SceneLayout
from models.context.spec import FeatureSpec
from models.context.tables import TypeTables


@dataclass(frozen=True, eq=False)
class SceneFeatures:
    """A scene's layout bound to the tables and the spec: :meth:`of` a decision."""

    layout: SceneLayout
    tables: TypeTables
    spec: FeatureSpec
    tix: np.ndarray = field(init=False)  # (M,) type index
    obj_sims: np.ndarray = field(init=False)  # (E, T, M) similarity of each query type to each object
    obj_logp: np.ndarray = field(init=False)  # (M, R) log P(object's type present | room)
    obj_bag: np.ndarray = field(init=False)  # (M,) bag column of each object (-1: none)
    obj_static: np.ndarray = field(init=False)  # (M, 4) bottom, top, largest side, log volume
    groups: frozenset[str] = field(init=False)
    width: int = field(init=False)
    _queries: dict[str, int] = field(init=False, default_factory=dict)
    _rooms: dict[tuple[int, bytes], np.ndarray] = field(init=False, default_factory=dict)
    _no_rooms: np.ndarray = field(init=False, default_factory=lambda: np.zeros(0))
    _no_related: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        tables, spec = self.tables, self.spec
        bag_names = tuple(tables.types[j] for j in tables.bag)
        if "seen" in spec.groups and bag_names != spec.types:
            raise InputError("context model: the spec's bag types are not the tables'")
        tix = tables.index(self.layout.types)
        emb = [tables.embeddings.index(e) for e in spec.embeddings]
        sims = tables.sims[emb]  # (E, T, T)
        # per embedding and query type, each object's similarity (nan outside the universe)
        obj_sims = np.where(tix[None, None, :] >= 0, sims[:, :, np.maximum(tix, 0)], np.nan)
        logp = np.log(tables.presence)[:, np.maximum(tix, 0)].T  # (M, R)
        bag_col = np.full(len(tables.types) + 1, -1, dtype=np.int64)
        bag_col[list(tables.bag)] = np.arange(len(tables.bag))
        sets = object.__setattr__
        sets(self, "tix", tix)
        sets(self, "obj_sims", obj_sims)
        sets(self, "obj_logp", np.where(tix[:, None] >= 0, logp, 0.0))
        sets(self, "obj_bag", bag_col[tix])  # -1 outside the bag (tix -1 reads the last, -1)
        sets(self, "groups", frozenset(spec.groups))
        sets(self, "width", len(spec.columns()))
        sets(self, "_no_related", np.full(spec.related_k, -1, dtype=np.int64))
        size = self.layout.size
        sets(self, "obj_static", np.column_stack([self.layout.bottom, self.layout.top, size.max(axis=1) if len(size)
                                                  else np.zeros(0), np.log(np.maximum(size.prod(axis=1), 1e-9))]))

    def query_index(self, query: str) -> int:
        """The query's type index (-1: outside the universe)."""
        q = self._queries.get(query)
        if q is None:
            q = self._queries[query] = int(self.tables.index([query])[0])
        return q

    def rooms_of(self, q: int, seen_idx: np.ndarray) -> np.ndarray:
        """(R + 1,) the room posterior of the distinct types seen (naive Bayes) and the
        query's presence under it; the same for every seen set of the same types."""
        present = np.zeros(len(self.tables.types) + 1, dtype=bool)
        present[self.tix[seen_idx]] = True  # -1 (outside the universe) marks the last
        key = (q, present.tobytes())
        got = self._rooms.get(key)
        if got is None:
            stix = self.tix[seen_idx]
            first = np.unique(stix, return_index=True)[1] if len(stix) else np.zeros(0, np.int64)
            rooms = self.tables.log_prior + self.obj_logp[seen_idx[first]].sum(axis=0)
            post = np.exp(rooms - rooms.max())
            post /= post.sum()
            got = self._rooms[key] = np.append(post, float(post @ self.tables.presence[:, q]) if q >= 0 else np.nan)
        return got

    def of(self, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
        """(C, F) float64 features of the candidates (``seen``: (M,) bool)."""
        cand = np.asarray(candidates, dtype=np.int64)
        out = np.empty((len(cand), self.width))
        if len(cand) == 0:
            return out
        q = self.query_index(query)
        seen = np.asarray(seen, dtype=np.bool_)
        seen_idx = np.flatnonzero(seen)
        lay, groups = self.layout, self.groups
        rooms = self.rooms_of(q, seen_idx) if "seen" in groups else self._no_rooms
        related = self.tables.related[q, : self.spec.related_k] if q >= 0 else self._no_related
        _fill(out, q, cand, seen, seen_idx, self.obj_sims, lay.parent, lay.on_floor, self.obj_static, self.obj_bag,
              self.tix, len(self.spec.types), len(self.tables.types), rooms, related, lay.xz, "embedding" in groups,
              "object" in groups, "seen" in groups, "geometry" in groups)
        return out


@nb.njit(cache=True, nogil=True)
def _max_or_nan(best: float) -> float:
    return best if np.isfinite(best) else np.nan


@nb.njit(cache=True, nogil=True)
def _fill(out: np.ndarray, q: int, cand: np.ndarray, seen: np.ndarray, seen_idx: np.ndarray,
          obj_sims: np.ndarray, parent: np.ndarray, on_floor: np.ndarray, obj_static: np.ndarray,
          obj_bag: np.ndarray, tix: np.ndarray, n_bag: int, n_types_all: int, rooms: np.ndarray,
          related: np.ndarray, xz: np.ndarray, embedding: bool, objects: bool, seen_group: bool,
          geometry: bool) -> None:
    """The columns of :meth:`SceneFeatures.of` in the spec's order (``rooms``: the
    posterior and the query's presence, computed outside)."""
    c = cand.shape[0]
    n_emb = obj_sims.shape[0]
    for i in range(c):
        out[i, 0] = c
    k = 1
    if embedding:
        for e in range(n_emb):
            best = -np.inf
            finite = False
            for i in range(c):
                v = obj_sims[e, q, cand[i]] if q >= 0 else np.nan
                if np.isfinite(v):
                    finite = True
                    if v > best:
                        best = v
            if not finite:
                best = np.nan
            for i in range(c):
                v = obj_sims[e, q, cand[i]] if q >= 0 else np.nan
                out[i, k] = v
                out[i, k + 1] = v - best
            k += 2
    if objects:
        for i in range(c):
            par = parent[cand[i]]
            par_seen = par >= 0 and seen[par]
            held = 0
            for s in seen_idx:
                if parent[s] == cand[i]:
                    held += 1
            out[i, k] = 1.0 if par_seen else 0.0
            out[i, k + 1] = 1.0 if on_floor[cand[i]] else 0.0
            out[i, k + 2] = held
            kk = k + 3
            for e in range(n_emb):
                out[i, kk] = obj_sims[e, q, par] if par_seen and q >= 0 else np.nan
                # the max over the held (nan if one is nan, as numpy's max)
                hs = -np.inf
                for s in seen_idx:
                    if parent[s] == cand[i]:
                        v = obj_sims[e, q, s] if q >= 0 else np.nan
                        if np.isnan(v) or np.isnan(hs):
                            hs = np.nan
                        elif v > hs:
                            hs = v
                out[i, kk + 1] = _max_or_nan(hs) if held else np.nan
                kk += 2
            for j in range(4):
                out[i, kk + j] = obj_static[cand[i], j]
        k += 3 + 2 * n_emb + 4
    if seen_group:
        for i in range(c):
            for j in range(n_bag):
                out[i, k + j] = 0.0
        n_types = 0
        mark = np.zeros(n_types_all, dtype=np.bool_)
        for s in seen_idx:
            col = obj_bag[s]
            if col >= 0:
                for i in range(c):
                    out[i, k + col] = 1.0
            t = tix[s]
            if t >= 0 and not mark[t]:
                mark[t] = True
                n_types += 1
        k += n_bag
        for i in range(c):
            out[i, k] = n_types
            for j in range(rooms.shape[0]):
                out[i, k + 1 + j] = rooms[j]
        k += 1 + rooms.shape[0]
    if geometry:
        best_any = np.full(c, np.inf)
        for t in related:
            any_pick = False
            for i in range(c):
                d = np.inf
                for s in seen_idx:
                    if t < 0 or tix[s] != t:
                        continue
                    any_pick = True
                    if s != cand[i]:
                        dx = xz[cand[i], 0] - xz[s, 0]
                        dz = xz[cand[i], 1] - xz[s, 1]
                        d = min(d, np.sqrt(dx * dx + dz * dz))
                out[i, k] = _max_or_nan(d)
                if any_pick:
                    best_any[i] = min(best_any[i], d)
            if not any_pick:
                for i in range(c):
                    out[i, k] = np.nan
            k += 1
        for i in range(c):
            out[i, k] = _max_or_nan(best_any[i])
