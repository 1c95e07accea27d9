"""The features of one decision's candidates (the columns of :class:`FeatureSpec`).

A decision is what the agent has at a scan: the query type, the candidates (object
indices of the scene's layout), the mask of every object seen so far in the episode
(this scan included). Nothing else of
the scene is read: an object outside the mask enters no feature, except a candidate
itself (it is seen).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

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
        size = self.layout.size
        sets(self, "obj_static", np.column_stack([self.layout.bottom, self.layout.top, size.max(axis=1) if len(size)
                                                  else np.zeros(0), np.log(np.maximum(size.prod(axis=1), 1e-9))]))

    def of(self, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
        """(C, F) float64 features of the candidates (``seen``: (M,) bool)."""
        lay = self.layout
        cand = np.asarray(candidates, dtype=np.int64)
        c = len(cand)
        out = np.empty((c, self.width))
        if c == 0:
            return out
        q = int(self.tables.index([query])[0])
        out[:, 0] = c
        k = 1
        groups = self.groups
        n_emb = len(self.spec.embeddings)
        qsims = self.obj_sims[:, q, :] if q >= 0 else np.full((n_emb, len(lay.ids)), np.nan)
        if "embedding" in groups:
            own = qsims[:, cand]  # (E, C)
            fin = np.isfinite(own)
            best = np.where(fin.any(axis=1), np.where(fin, own, -np.inf).max(axis=1), np.nan)
            for e in range(n_emb):
                out[:, k] = own[e]
                out[:, k + 1] = own[e] - best[e]
                k += 2
        seen_idx = np.flatnonzero(seen)
        if "object" in groups:
            par = lay.parent[cand]
            par_seen = (par >= 0) & seen[np.maximum(par, 0)]
            held = lay.parent[seen_idx][None, :] == cand[:, None]  # (C, S)
            out[:, k] = par_seen
            out[:, k + 1] = lay.on_floor[cand]
            out[:, k + 2] = held.sum(axis=1)
            k += 3
            any_held = held.any(axis=1)
            for e in range(n_emb):
                s = qsims[e]
                out[:, k] = np.where(par_seen, s[np.maximum(par, 0)], np.nan)
                if any_held.any():
                    hs = np.where(held, s[seen_idx][None, :], -np.inf).max(axis=1)
                    out[:, k + 1] = np.where(np.isfinite(hs), hs, np.nan)
                else:
                    out[:, k + 1] = np.nan
                k += 2
            out[:, k : k + 4] = self.obj_static[cand]
            k += 4
        if "seen" in groups:
            n_bag = len(self.spec.types)
            cols = self.obj_bag[seen_idx]
            bag = np.zeros(n_bag)
            bag[cols[cols >= 0]] = 1.0
            out[:, k : k + n_bag] = bag
            k += n_bag
            stix = self.tix[seen_idx]
            distinct = np.unique(stix[stix >= 0])
            out[:, k] = len(distinct)
            k += 1
            # naive Bayes on the distinct types seen
            first = np.unique(stix, return_index=True)[1] if len(stix) else np.zeros(0, np.int64)
            rooms = self.tables.log_prior + self.obj_logp[seen_idx[first]].sum(axis=0)
            post = np.exp(rooms - rooms.max())
            post /= post.sum()
            n_rooms = len(post)
            out[:, k : k + n_rooms] = post
            k += n_rooms
            out[:, k] = float(post @ self.tables.presence[:, q]) if q >= 0 else np.nan
            k += 1
        if "geometry" in groups:
            kk = self.spec.related_k
            related = self.tables.related[q, :kk] if q >= 0 else np.full(kk, -1)
            stix = self.tix[seen_idx]
            cxz = lay.xz[cand]
            best_any = np.full(c, np.inf)
            for t in related:
                pick = seen_idx[stix == t] if t >= 0 else seen_idx[:0]
                if len(pick) == 0:
                    out[:, k] = np.nan
                else:
                    d = np.sqrt(((cxz[:, None, :] - lay.xz[pick][None, :, :]) ** 2).sum(-1))
                    d = np.where(cand[:, None] == pick[None, :], np.inf, d).min(axis=1)
                    out[:, k] = np.where(np.isfinite(d), d, np.nan)
                    best_any = np.minimum(best_any, d)
                k += 1
            out[:, k] = np.where(np.isfinite(best_any), best_any, np.nan)
            k += 1
        return out
