"""Triples for knowledge-graph embedding: id arrays, the filter index, negative sampling.

Triples are int64 arrays of shape (n, 3) in (head, relation, tail) order, the
order of :class:`kg.openke.OpenKEDataset`. Pure functions and small frozen
dataclasses; no training logic here.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from kg.errors import InputError


@dataclass(frozen=True)
class TripleSplits:
    """The splits of one KG: ``splits["train"]`` etc. are (n, 3) int64 (head, relation, tail)."""

    num_entities: int
    num_relations: int
    splits: Mapping[str, np.ndarray]
    entities: tuple[str, ...] = ()
    relations: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name, arr in self.splits.items():
            arr = np.asarray(arr)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise InputError(f"split {name!r}: expected an (n, 3) array of (head, relation, tail), got {arr.shape}")
            if len(arr) and (arr[:, [0, 2]].min() < 0 or arr[:, [0, 2]].max() >= self.num_entities):
                raise InputError(f"split {name!r}: entity id out of range 0..{self.num_entities - 1}")
            if len(arr) and (arr[:, 1].min() < 0 or arr[:, 1].max() >= self.num_relations):
                raise InputError(f"split {name!r}: relation id out of range 0..{self.num_relations - 1}")
        if "train" not in self.splits or len(self.splits["train"]) == 0:
            raise InputError("no training triples (split 'train' missing or empty)")

    @classmethod
    def from_openke(cls, ds: Any) -> TripleSplits:
        """From a :class:`kg.openke.OpenKEDataset` (or anything with its ``num_entities``,
        ``num_relations``, ``triples``, ``entities`` and ``relations``)."""
        return cls(ds.num_entities, ds.num_relations, dict(ds.triples), tuple(ds.entities), tuple(ds.relations))

    def get(self, name: str) -> np.ndarray:
        if name not in self.splits:
            raise KeyError(f"no split {name!r} (have {sorted(self.splits)})")
        return np.asarray(self.splits[name], dtype=np.int64)

    def union(self, names: Iterable[str]) -> np.ndarray:
        arrays = [self.get(n) for n in names]
        if not arrays:
            return np.empty((0, 3), dtype=np.int64)
        return np.unique(np.concatenate(arrays), axis=0)


def with_reciprocals(triples: np.ndarray, num_relations: int) -> np.ndarray:
    """Append (t, r + R, h) for every (h, r, t): reciprocal relations (Lacroix et al. 2018)."""
    triples = np.asarray(triples, dtype=np.int64)
    inverse = np.stack([triples[:, 2], triples[:, 1] + num_relations, triples[:, 0]], axis=1)
    return np.concatenate([triples, inverse])


@dataclass(frozen=True)
class FilterIndex:
    """Known true triples, indexed for building filtered-ranking masks in bulk.

    ``tails_of`` keys are ``head * R + relation`` (sorted), ``heads_of`` keys
    ``tail * R + relation``; masks are built with ``searchsorted``, no Python loop.
    """

    num_entities: int
    num_relations: int
    _tail_keys: np.ndarray = field(repr=False)
    _tail_vals: np.ndarray = field(repr=False)
    _head_keys: np.ndarray = field(repr=False)
    _head_vals: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, triples: np.ndarray, num_entities: int, num_relations: int) -> FilterIndex:
        t = np.unique(np.asarray(triples, dtype=np.int64).reshape(-1, 3), axis=0)
        R = num_relations
        tk = t[:, 0] * R + t[:, 1]
        o = np.argsort(tk, kind="stable")
        hk = t[:, 2] * R + t[:, 1]
        p = np.argsort(hk, kind="stable")
        return cls(num_entities, R, tk[o], t[o, 2], hk[p], t[p, 0])

    @staticmethod
    def _mask(keys: np.ndarray, vals: np.ndarray, query: np.ndarray, n: int) -> torch.Tensor:
        lo = np.searchsorted(keys, query, side="left")
        hi = np.searchsorted(keys, query, side="right")
        counts = hi - lo
        rows = np.repeat(np.arange(len(query)), counts)
        starts = np.repeat(lo - np.cumsum(counts) + counts, counts)
        cols = vals[starts + np.arange(counts.sum())]
        mask = torch.zeros(len(query), n, dtype=torch.bool)
        mask[torch.from_numpy(rows), torch.from_numpy(cols)] = True
        return mask

    def tail_mask(self, heads: np.ndarray, rels: np.ndarray) -> torch.Tensor:
        """(B, num_entities) bool: True where (head, rel, entity) is a known triple."""
        query = np.asarray(heads) * self.num_relations + np.asarray(rels)
        return self._mask(self._tail_keys, self._tail_vals, query, self.num_entities)

    def head_mask(self, rels: np.ndarray, tails: np.ndarray) -> torch.Tensor:
        """(B, num_entities) bool: True where (entity, rel, tail) is a known triple."""
        query = np.asarray(tails) * self.num_relations + np.asarray(rels)
        return self._mask(self._head_keys, self._head_vals, query, self.num_entities)


def sample_negatives(batch_size: int, negatives: int, num_entities: int, generator: torch.Generator, *,
                     tails_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Uniform corruption entities (B, negatives) and whether each replaces the head (B, negatives) bool.

    Head or tail with p = 1/2 each; with ``tails_only`` (reciprocal training, where
    heads are predicted as tails of inverse relations) always the tail.
    """
    ents = torch.randint(num_entities, (batch_size, negatives), generator=generator)
    if tails_only:
        head = torch.zeros(batch_size, negatives, dtype=torch.bool)
    else:
        head = torch.rand(batch_size, negatives, generator=generator) < 0.5
    return ents, head
