"""One immutable embedding table and its query API (the store's consumer side).

Name resolution (:meth:`EmbeddingTable.has`, ``vector``, ``similarity``, ...): the
exact entity name first, then the case/separator-insensitive key
(``CreditCard`` = ``credit card`` = ``creditcard``). Unknown names raise KeyError.

Alias rule (RoboCSE-style tables such as ``reference-robocse``): rows named
``bed.o`` (object) and ``bed.l`` (location) are one name ``Bed`` (mapped to the
AI2-THOR type list); ``similarity("Bed", x)`` is the max over the pairs of rows,
as in the paper. The raw row names (``bed.l``) still resolve to their one row.

Scores: :meth:`EmbeddingTable.neighbours` gives each neighbour's rank, cosine and
z-score, ``(cosine - mean) / sd`` over the query's cosines to every other name (of
the kind asked for). Some tables put every name in a narrow cone (DeepWalk's
cosines lie between 0.98 and 0.995): the z-score says how far a neighbour stands
out from the rest, which the cosine alone does not.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from models.store.index import FORMAT, suggest
from models.store.names import name_key, split_suffix, thor_name

if TYPE_CHECKING:
    import pandas as pd
    from gensim.models import KeyedVectors

#: The RoboCSE rule of the paper: ``x.o`` / ``x.l`` (and the room ``x.r``) are one name, scored by max.
ROBOCSE_ALIAS: dict[str, Any] = {"rule": "max", "suffixes": ["o", "l", "r"], "map": "thor"}


@dataclass(frozen=True)
class TableMeta:
    model: str
    version: str
    dim: int
    params: dict[str, Any] = field(default_factory=dict)
    input_hash: str | None = None
    code_hash: str | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    alias: dict[str, Any] | None = None
    source: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "model": self.model, "version": self.version, "dim": self.dim, "params": self.params,
            "input_hash": self.input_hash, "code_hash": self.code_hash, "metrics": self.metrics,
            "alias": self.alias, "source": self.source, "format": FORMAT,
        }


@dataclass(frozen=True)
class Neighbour:
    """One answer of :meth:`EmbeddingTable.neighbours`."""

    rank: int
    name: str
    cosine: float
    #: (cosine - mean) / sd over the query's cosines to all candidates (0 when they are all equal).
    z: float


@dataclass(frozen=True)
class _Groups:
    """The resolvable names of a table and their rows."""

    names: tuple[str, ...]
    rows: list[np.ndarray]  # per group: its row indices
    of_name: dict[str, int]  # name -> group
    of_row: np.ndarray  # row -> group
    keys: dict[str, list[int]]  # name_key -> groups


class EmbeddingTable:
    """One immutable embedding table with name resolution and cosine similarity.

    Name resolution (:meth:`has`, :meth:`vector`, :meth:`similarity`, ...): the
    exact entity name first, then the case/separator-insensitive key
    (``CreditCard`` = ``credit card`` = ``creditcard``). Unknown names raise KeyError.
    """

    def __init__(self, meta: TableMeta, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                 *, copy: bool = True):
        """``copy=False`` keeps ``vectors`` itself (the loader's read-only view of the decoded file);
        by default the table holds its own read-only copy, so no caller's array can change it."""
        self.meta = meta
        self._entities = tuple(entities)
        self._kinds = tuple(kinds)
        vec = np.array(vectors, dtype=np.float32, copy=copy)
        if vec.ndim != 2 or vec.shape[0] != len(self._entities):
            raise ValueError(f"vectors of shape {vec.shape} for {len(self._entities)} entities")
        vec.setflags(write=False)
        self._vectors = vec
        self._unit_rows: np.ndarray | None = None
        self._rows: dict[str, int] | None = None
        self._grouping: _Groups | None = None

    # -- identity
    @property
    def model(self) -> str:
        return self.meta.model

    @property
    def version(self) -> str:
        return self.meta.version

    @property
    def dim(self) -> int:
        return self.meta.dim

    @property
    def entities(self) -> list[str]:
        """The raw entity names (the ``entity`` column), in table order."""
        return list(self._entities)

    @property
    def kinds(self) -> list[str]:
        return list(self._kinds)

    @property
    def vectors(self) -> np.ndarray:
        """The (n, dim) float32 matrix, rows in :attr:`entities` order: a read-only array.

        It is the decoded table itself (no copy at load), so writing to it raises.
        Take a copy to change it or to hand it to a library that wants a writable
        array: ``np.array(table.vectors)``, ``torch.tensor(table.vectors)``
        (``torch.from_numpy`` warns on a read-only array).
        """
        return self._vectors

    @property
    def _unit(self) -> np.ndarray:
        """Unit-length rows (zero rows stay zero), computed on the first similarity query."""
        if self._unit_rows is None:
            vec = self._vectors
            norms = np.sqrt(np.einsum("ij,ij->i", vec, vec, dtype=np.float64))
            with np.errstate(divide="ignore", invalid="ignore"):
                unit = np.where(norms[:, None] > 0, vec / norms[:, None], 0.0).astype(np.float32)
            unit.setflags(write=False)
            self._unit_rows = unit
        return self._unit_rows

    @property
    def _row(self) -> dict[str, int]:
        if self._rows is None:
            self._rows = {e: i for i, e in enumerate(self._entities)}
        return self._rows

    @property
    def alias(self) -> dict[str, Any] | None:
        return self.meta.alias

    def __len__(self) -> int:
        return len(self._entities)

    def __repr__(self) -> str:
        return f"EmbeddingTable({self.model}@{self.version}, {len(self)} x {self.dim})"

    # -- names and groups
    def _groups(self) -> _Groups:
        """Rows grouped under resolvable names (one row per group unless the alias rule merges), built once."""
        if self._grouping is None:
            self._grouping = self._build_groups()
        return self._grouping

    def _build_groups(self) -> _Groups:
        alias = self.meta.alias
        suffixes = set(alias.get("suffixes", [])) if alias else set()
        group_rows: dict[str, list[int]] = {}
        for i, ent in enumerate(self._entities):
            name = ent
            if alias:
                base, suffix = split_suffix(ent)
                if suffix is not None and suffix in suffixes:
                    mapped = thor_name(base) if alias.get("map") == "thor" else None
                    name = mapped or base
            group_rows.setdefault(name, []).append(i)
        gnames = tuple(group_rows)
        rows = [np.asarray(r, dtype=np.intp) for r in group_rows.values()]
        keys: dict[str, list[int]] = {}
        for g, name in enumerate(gnames):
            keys.setdefault(name_key(name), []).append(g)
        row_group = np.empty(len(self._entities), dtype=np.intp)
        for g, r in enumerate(rows):
            row_group[r] = g
        return _Groups(gnames, rows, {n: g for g, n in enumerate(gnames)}, row_group, keys)

    @property
    def names(self) -> list[str]:
        """Resolvable names, one per group: for alias tables ``Bed`` for (``bed.o``, ``bed.l``), else the entities."""
        return list(self._groups().names)

    def _lookup(self, name: str) -> np.ndarray | None:
        """Row indices of a name (several for an alias group); None when it is not in
        the table or is ambiguous. Cheap: the hot path of scoring many names."""
        if not isinstance(name, str):
            return None
        groups = self._groups()
        g = groups.of_name.get(name)
        if g is not None:
            return groups.rows[g]
        i = self._row.get(name)
        if i is not None:
            return np.array([i], dtype=np.intp)
        hits = groups.keys.get(name_key(name), [])
        return groups.rows[hits[0]] if len(hits) == 1 else None

    def _resolve(self, name: str) -> np.ndarray:
        """Row indices of a name; KeyError saying why (with a did-you-mean) when none."""
        rows = self._lookup(name)
        if rows is not None:
            return rows
        if not isinstance(name, str):
            raise KeyError(f"entity name must be a string, got {name!r}")
        groups = self._groups()
        hits = groups.keys.get(name_key(name), [])
        if len(hits) > 1:
            raise KeyError(f"{name!r} is ambiguous in {self.model}@{self.version}: {[groups.names[h] for h in hits]}")
        hint = suggest(name, list(groups.names), key=name_key)
        raise KeyError(f"{name!r} is not in {self.model}@{self.version} ({len(self)} entities){hint}")

    def resolve(self, name: str) -> list[str]:
        """The raw entity names a name stands for (``Bed`` -> ``['bed.l', 'bed.o']`` in a RoboCSE table)."""
        return [self._entities[i] for i in self._resolve(name)]

    def has(self, name: str) -> bool:
        return self._lookup(name) is not None

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self.has(name)

    def vector(self, name: str) -> np.ndarray:
        """The vector of a name (a copy). For an alias group, the row of the first suffix of the rule (``.o``)."""
        rows = self._resolve(name)
        row = int(rows[0])
        if len(rows) > 1 and self.meta.alias:
            order = {s: k for k, s in enumerate(self.meta.alias.get("suffixes", []))}
            row = int(min(rows, key=lambda i: order.get(split_suffix(self._entities[i])[1], len(order))))
        vector: np.ndarray = self._vectors[row].copy()
        return vector

    # -- similarity
    def similarity(self, a: str, b: str) -> float:
        """Cosine similarity; for alias groups the max over their rows (the paper's RoboCSE rule)."""
        ra, rb = self._resolve(a), self._resolve(b)
        sims = self._unit[ra] @ self._unit[rb].T
        return float(sims.max())

    def similarity_to_many(self, query: str, candidates: Iterable[str]) -> np.ndarray:
        """Cosine similarity of ``query`` to each candidate, as a float64 array.

        A candidate missing from the table gets NaN (so one call scores every
        object type in a scene; test with ``np.isnan``). A missing *query* raises
        KeyError: check :meth:`has` first.
        """
        q = self._resolve(query)
        qu = self._unit[q]
        cands = list(candidates)
        out = np.full(len(cands), np.nan, dtype=np.float64)
        for j, c in enumerate(cands):
            rows = self._lookup(c)
            if rows is not None:
                out[j] = float((self._unit[rows] @ qu.T).max())
        return out

    def _group_similarities(self, name: str, kind: str | None) -> np.ndarray:
        """Cosine of ``name`` to every group (max over rows; only rows of ``kind`` when
        given), float64; -inf for the query's own groups and for groups without such rows."""
        q = self._resolve(name)
        groups = self._groups()
        if len(q) == 1:
            row_sims = (self._unit @ self._unit[q[0]]).astype(np.float64)
        else:
            row_sims = (self._unit @ self._unit[q].T).max(axis=1).astype(np.float64)
        if kind is not None:
            if kind not in set(self._kinds):
                known = sorted(set(self._kinds))
                raise KeyError(f"{self.model}@{self.version} has no entity of kind {kind!r} "
                               f"(kinds: {', '.join(known)}){suggest(kind, known)}")
            row_sims[np.asarray(self._kinds) != kind] = -np.inf
        if len(groups.names) == len(self._entities):  # no merged rows: group g is row g
            group_sims = row_sims
        else:
            group_sims = np.array([row_sims[r].max() for r in groups.rows])
        group_sims[np.unique(groups.of_row[q])] = -np.inf
        return group_sims

    def _top(self, group_sims: np.ndarray, k: int) -> list[int]:
        """The ``k`` best groups (finite scores only), ties broken by name."""
        if not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        gnames = self._groups().names
        k = min(int(k), int(np.isfinite(group_sims).sum()))
        if k <= 0:
            return []
        top = np.argpartition(-group_sims, k - 1)[:k] if k < len(group_sims) else np.arange(len(group_sims))
        # Exact ties at the cut are broken by name: widen to all groups scoring >= the k-th.
        kth = np.sort(group_sims[top])[::-1][k - 1]
        cand = np.flatnonzero(group_sims >= kth)
        return sorted(cand.tolist(), key=lambda g: (-group_sims[g], gnames[g]))[:k]

    def most_similar(self, name: str, k: int = 10, kind: str | None = None) -> list[tuple[str, float]]:
        """The ``k`` names (see :attr:`names`) most similar to ``name``, itself excluded; ties by name.

        ``kind`` (``object``, ``room``, ``location``, ...: see :attr:`kinds`) keeps only
        rows of that kind as candidates.
        """
        sims = self._group_similarities(name, kind)
        gnames = self._groups().names
        return [(gnames[g], float(sims[g])) for g in self._top(sims, k)]

    def neighbours(self, name: str, k: int = 10, kind: str | None = None) -> list[Neighbour]:
        """:meth:`most_similar` with each answer's rank and z-score: ``(cosine - mean) / sd``
        over the query's cosines to every candidate (all names, or those of ``kind``)."""
        sims = self._group_similarities(name, kind)
        finite = sims[np.isfinite(sims)]
        mean = float(finite.mean()) if finite.size else 0.0
        sd = float(finite.std()) if finite.size > 1 else 0.0
        gnames = self._groups().names
        return [Neighbour(rank, gnames[g], float(sims[g]), (float(sims[g]) - mean) / sd if sd > 0 else 0.0)
                for rank, g in enumerate(self._top(sims, k), 1)]

    # -- conversions
    def to_pandas(self) -> pd.DataFrame:
        """DataFrame with columns entity, kind, vector (one float32 array per row)."""
        import pandas as pd

        return pd.DataFrame({"entity": list(self._entities), "kind": list(self._kinds), "vector": list(self._vectors)})

    def to_keyed_vectors(self) -> KeyedVectors:
        """gensim KeyedVectors of the raw entity names."""
        from gensim.models import KeyedVectors

        kv = KeyedVectors(vector_size=self.dim, count=0, dtype=np.float32)
        kv.add_vectors(list(self._entities), np.array(self._vectors))
        return kv


def describe(table: EmbeddingTable) -> dict[str, Any]:
    """JSON-able summary of a table (for `pipeline embeddings show`)."""
    kinds: dict[str, int] = {}
    for k in table.kinds:
        kinds[k] = kinds.get(k, 0) + 1
    d = table.meta.as_dict()
    d.update({"rows": len(table), "names": len(table.names), "kinds": dict(sorted(kinds.items()))})
    return d

