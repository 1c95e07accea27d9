"""The multi-relational knowledge graph: unique typed triples over named entities."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from kg.vocabulary import LP_SPLITS

if TYPE_CHECKING:
    import networkx as nx
    import pandas as pd


@dataclass(frozen=True, eq=False)
class KnowledgeGraph:
    """Unique typed triples over named entities; ids index ``entities`` / ``relations``.

    ``triples`` is an int64 (n, 3) array of (head, relation, tail) ids; ``weight``
    (instances), ``support`` (scenes), ``p_tail`` (P(tail | head, relation)) and
    ``split`` (link-prediction split) are aligned with its rows.
    """

    entities: tuple[str, ...]
    kinds: tuple[str, ...]
    relations: tuple[str, ...]
    triples: np.ndarray
    weight: np.ndarray
    support: np.ndarray
    p_tail: np.ndarray
    split: np.ndarray
    source: str = "relations"
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.triples)
        if len(self.kinds) != len(self.entities):
            raise ValueError(f"{len(self.entities)} entities but {len(self.kinds)} kinds")
        if len(set(self.entities)) != len(self.entities):
            raise ValueError("duplicate entity names")
        if np.asarray(self.triples).shape != (n, 3):
            raise ValueError(f"triples must be (n, 3), got {np.asarray(self.triples).shape}")
        for name in ("weight", "support", "p_tail", "split"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, triples {n}")
        if n:
            if self.triples[:, [0, 2]].min() < 0 or self.triples[:, [0, 2]].max() >= len(self.entities):
                raise ValueError("entity id out of range")
            if self.triples[:, 1].min() < 0 or self.triples[:, 1].max() >= len(self.relations):
                raise ValueError("relation id out of range")
        bad = set(np.unique(self.split).tolist()) - set(LP_SPLITS)
        if bad:
            raise ValueError(f"unknown link-prediction splits {sorted(bad)}")

    @property
    def num_entities(self) -> int:
        return len(self.entities)

    @cached_property
    def entity_index(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.entities)}

    def split_triples(self, name: str) -> np.ndarray:
        """(head, relation, tail) ids of one link-prediction split."""
        if name not in LP_SPLITS:
            raise KeyError(f"unknown split {name!r}; have {list(LP_SPLITS)}")
        rows: np.ndarray = self.triples[self.split == name]
        return rows

    @cached_property
    def graph(self) -> nx.MultiDiGraph:
        """networkx MultiDiGraph: node attr ``kind``; one edge per triple, key = relation."""
        import networkx as nx

        g = nx.MultiDiGraph()
        for e, k in zip(self.entities, self.kinds):
            g.add_node(e, kind=k)
        columns = (self.weight, self.support, self.p_tail, self.split)
        for (h, r, t), w, s, p, sp in zip(self.triples.tolist(), *(c.tolist() for c in columns)):
            rel = self.relations[r]
            g.add_edge(self.entities[h], self.entities[t], key=rel, relation=rel, weight=float(w),
                       support=int(s), p_tail=float(p), split=sp)
        return g

    def degrees(self) -> np.ndarray:
        """Typed-edge degree (in + out, self-loops twice) of every entity, int64."""
        n = len(self.entities)
        out = np.bincount(self.triples[:, 0], minlength=n) + np.bincount(self.triples[:, 2], minlength=n)
        return out.astype(np.int64)

    def to_frame(self) -> pd.DataFrame:
        """One row per triple: head, relation, tail (names), weight, support, p_tail, split."""
        import pandas as pd

        ents = np.asarray(self.entities, dtype=object)
        rels = np.asarray(self.relations, dtype=object)
        empty = np.array([], dtype=object)
        has = len(self.triples) > 0
        return pd.DataFrame({
            "head": ents[self.triples[:, 0]] if has else empty,
            "relation": rels[self.triples[:, 1]] if has else empty,
            "tail": ents[self.triples[:, 2]] if has else empty,
            "weight": self.weight.astype(np.float64),
            "support": self.support.astype(np.int64),
            "p_tail": self.p_tail.astype(np.float64),
            "split": self.split.astype(object),
        })
