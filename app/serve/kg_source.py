"""The knowledge graph as the service reads it: ``data/kg/`` (``nodes.parquet``,
``triples.parquet``, loaded with :func:`kg.graph.io.load_kg`), reloaded when either
file changes, and the two questions asked of it.

- :meth:`ServedKG.entity_view`: an entity's kind and its outgoing and incoming
  triples grouped by relation, heaviest first ("what usually sits on a DiningTable?"
  is its incoming ``on``).
- :meth:`ServedKG.triples`: the triples matching exact filters, in the table's row
  order, a page at a time. The cursor names the KG it was issued for (a content
  hash of its two files) and the row to go on from; a cursor of a KG that has since
  been rebuilt is refused (410) rather than silently skipping or repeating rows.
"""
from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.serve.errors import ServiceError, not_found
from app.serve.store_source import Stamp, without_folder
from kg.files import content_hash
from kg.graph.io import load_kg
from kg.graph.model import KnowledgeGraph
from models.store.names import name_key

FILES = ("nodes.parquet", "triples.parquet")
#: Triples per page: the default and the most one request may ask for.
DEFAULT_LIMIT, MAX_LIMIT = 100, 1000


@dataclass
class ServedKG:
    kg: KnowledgeGraph
    #: First 16 hex digits of the content hash of nodes.parquet and triples.parquet.
    kg_id: str
    _keys: dict[str, list[int]] = field(default_factory=dict, repr=False)
    _codes: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for i, name in enumerate(self.kg.entities):
            self._keys.setdefault(name_key(name), []).append(i)
        trip = self.kg.triples
        self._codes = {"head": trip[:, 0], "relation": trip[:, 1], "tail": trip[:, 2]}
        self.degree = self.kg.degrees()
        splits = sorted(set(self.kg.split.tolist()))
        self.splits = tuple(splits)
        self._codes["split"] = np.searchsorted(np.asarray(splits, dtype=object), self.kg.split) if splits \
            else np.zeros(0, np.int64)

    # -- names
    def entity_index(self, name: str) -> int:
        """The entity ``name`` names: exact, else its case/separator-insensitive key; else 404."""
        exact = self.kg.entity_index.get(name)
        if exact is not None:
            return exact
        hits = self._keys.get(name_key(name), [])
        if len(hits) == 1:
            return hits[0]
        if hits:
            names = [self.kg.entities[h] for h in hits]
            raise ServiceError(404, "ambiguous_entity", f"{name!r} is ambiguous in the KG: {names}", names)
        raise not_found("unknown_entity", "entity", name, self.kg.entities, key=name_key, where="the KG")

    def relation_index(self, relation: str) -> int:
        if relation in self.kg.relations:
            return self.kg.relations.index(relation)
        raise not_found("unknown_relation", "relation", relation, self.kg.relations, listing=20, where="the KG")

    def split_index(self, split: str) -> int:
        if split in self.splits:
            return self.splits.index(split)
        raise not_found("unknown_split", "link-prediction split", split, self.splits, listing=10, where="the KG")

    # -- one entity
    def _row(self, i: int, other: str) -> dict[str, Any]:
        h, _, t = self.kg.triples[i]
        return {other: self.kg.entities[int(t if other == "tail" else h)], "weight": float(self.kg.weight[i]),
                "support": int(self.kg.support[i]), "p_tail": float(self.kg.p_tail[i]), "split": str(self.kg.split[i])}

    def _grouped(self, rows: np.ndarray, other: str) -> dict[str, list[dict[str, Any]]]:
        out: dict[str, list[dict[str, Any]]] = {}
        ends = self.kg.triples[:, 2 if other == "tail" else 0]
        order = sorted(rows.tolist(), key=lambda i: (-self.kg.weight[i], -self.kg.support[i],
                                                      self.kg.entities[int(ends[i])]))
        for i in order:
            out.setdefault(self.kg.relations[int(self.kg.triples[i, 1])], []).append(self._row(i, other))
        return dict(sorted(out.items()))

    def entity_view(self, name: str) -> dict[str, Any]:
        i = self.entity_index(name)
        trip = self.kg.triples
        return {
            "entity": self.kg.entities[i], "kind": self.kg.kinds[i], "degree": int(self.degree[i]), "kg": self.kg_id,
            "outgoing": self._grouped(np.flatnonzero(trip[:, 0] == i), "tail"),
            "incoming": self._grouped(np.flatnonzero(trip[:, 2] == i), "head"),
        }

    # -- the triple table
    def cursor(self, row: int) -> str:
        return base64.urlsafe_b64encode(f"{self.kg_id}:{row}".encode()).decode().rstrip("=")

    def _start(self, cursor: str | None) -> int:
        if not cursor:
            return 0
        try:
            text = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode("ascii")
            kg_id, _, row_text = text.partition(":")
            row = int(row_text)
        except (ValueError, binascii.Error, UnicodeDecodeError):
            raise ServiceError(422, "invalid_cursor", "cursor is not one this service issued") from None
        if kg_id != self.kg_id:
            raise ServiceError(410, "stale_cursor", f"the cursor is for KG {kg_id}, which has since been rebuilt "
                                                    f"(now {self.kg_id}): start again without a cursor")
        if not 0 <= row <= len(self.kg.triples):
            raise ServiceError(422, "invalid_cursor", "cursor is not one this service issued")
        return row

    def triples(self, head: str | None = None, relation: str | None = None, tail: str | None = None,
                split: str | None = None, limit: int = DEFAULT_LIMIT, cursor: str | None = None) -> dict[str, Any]:
        start = self._start(cursor)
        n = len(self.kg.triples)
        mask = np.ones(n - start, dtype=bool)
        wanted: dict[str, str] = {}
        for column, value, index_of in (("head", head, self.entity_index), ("relation", relation, self.relation_index),
                                        ("tail", tail, self.entity_index), ("split", split, self.split_index)):
            if value is None:
                continue
            code = index_of(value)
            mask &= self._codes[column][start:] == code
            wanted[column] = self.kg.entities[code] if column in ("head", "tail") else value
        rows = np.flatnonzero(mask)[: limit + 1] + start
        page, more = rows[:limit], len(rows) > limit
        ents, rels = self.kg.entities, self.kg.relations
        items = [{"head": ents[int(self.kg.triples[i, 0])], "relation": rels[int(self.kg.triples[i, 1])],
                  "tail": ents[int(self.kg.triples[i, 2])], "weight": float(self.kg.weight[i]),
                  "support": int(self.kg.support[i]), "p_tail": float(self.kg.p_tail[i]),
                  "split": str(self.kg.split[i])} for i in page.tolist()]
        return {"kg": self.kg_id, "filters": wanted, "triples": items,
                "next_cursor": self.cursor(int(page[-1]) + 1) if more else None}


class KGSource:
    """The KG folder ``folder`` (``data/kg``); None when the service runs without one."""

    def __init__(self, folder: Path | None):
        self.folder = Path(folder) if folder is not None else None
        self._served: ServedKG | None = None
        self._error: ServiceError | None = None
        self._stamps: tuple[Stamp | None, ...] | None = None

    def graph(self) -> ServedKG:
        if self.folder is None:
            raise ServiceError(503, "kg_unavailable", "this service was started without a knowledge graph")
        stamps = tuple(Stamp.of(self.folder / f) for f in FILES)
        if stamps == self._stamps:
            if self._error is not None:
                raise self._error
            assert self._served is not None
            return self._served
        self._stamps = stamps
        try:
            self._served, self._error = self._load(), None
        except ServiceError as exc:
            self._served, self._error = None, exc
            raise
        return self._served

    def _load(self) -> ServedKG:
        import pyarrow as pa

        from kg.errors import InputError

        assert self.folder is not None
        try:
            kg = load_kg(self.folder)
            kg_id = content_hash(*(self.folder / f for f in FILES))[:16]
        except (InputError, OSError, ValueError, pa.ArrowException) as exc:
            message = without_folder(str(exc), self.folder, "the KG folder")
            raise ServiceError(503, "kg_unavailable", f"the knowledge graph cannot be served: {message}; "
                                                      "`pipeline run build_kg` writes it again") from None
        return ServedKG(kg, kg_id)
