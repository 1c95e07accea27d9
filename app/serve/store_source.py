"""The embedding store as the service reads it, always in step with the files.

Every request stats ``index.json`` and the table file it uses (a few microseconds):
an index that changed is read again, so a version exported or imported while the
service runs is served at once (``current`` and ``latest`` move with it), and a table
file that changed since it was loaded is loaded and verified again. A table that fails
its check (:func:`models.store.versions.verified_table`: its size, and its content
hashed against its version id) answers 503 with what is wrong and how to restore it,
for that model only; the failure is remembered until the file changes.

Request words never reach the file system: a model name is a key of the index, a
version is matched against the index's entries of that model, and the file read is
the entry's own path under the store root.
"""
from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.serve.errors import ServiceError, close_matches, not_found
from app.serve.rank import Ranker
from models.store.errors import StoreError, UnknownVersionError
from models.store.index import CURRENT, LATEST, Index, IndexEntry, read_index, resolve_in
from models.store.names import name_key
from models.store.table import EmbeddingTable
from models.store.versions import remedy, verified_table

#: Tables kept decoded at once (versions are immutable: a table is dropped only to bound memory).
MAX_TABLES = 32
#: The version references that move (``current``: the export's pin; ``latest``: the newest).
ALIASES = (CURRENT, LATEST)


@dataclass(frozen=True)
class Stamp:
    """What tells a changed file from the same one: inode, size, modification time."""

    ino: int
    size: int
    mtime_ns: int

    @classmethod
    def of(cls, path: str | Path) -> Stamp | None:
        try:
            st = os.stat(path)
        except OSError:
            return None
        return cls(st.st_ino, st.st_size, st.st_mtime_ns)


@dataclass
class ServedTable:
    """One loaded, verified table and what the endpoints compute from it once."""

    entry: IndexEntry
    table: EmbeddingTable
    stamp: Stamp
    path: Path
    _kinds: dict[str, str] | None = field(default=None, repr=False)
    _name_rows: list[np.ndarray] | None = field(default=None, repr=False)
    _unit: np.ndarray | None = field(default=None, repr=False)
    _ranker: Ranker | None = field(default=None, repr=False)

    @property
    def version(self) -> str:
        return self.entry.version

    def kind_of(self, raw: str) -> str:
        if self._kinds is None:
            self._kinds = dict(zip(self.table.entities, self.table.kinds))
        return self._kinds[raw]

    @property
    def name_rows(self) -> list[np.ndarray]:
        """Per resolvable name (:attr:`EmbeddingTable.names`), its raw rows."""
        if self._name_rows is None:
            row = {e: i for i, e in enumerate(self.table.entities)}
            self._name_rows = [np.asarray([row[r] for r in self.table.resolve(n)], dtype=np.intp)
                               for n in self.table.names]
        return self._name_rows

    @property
    def unit(self) -> np.ndarray:
        """Unit-length rows, float64 (zero rows stay zero)."""
        if self._unit is None:
            vec = self.table.vectors.astype(np.float64)
            norms = np.linalg.norm(vec, axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                self._unit = np.where(norms[:, None] > 0, vec / norms[:, None], 0.0)
        return self._unit

    @property
    def ranker(self) -> Ranker:
        if self._ranker is None:
            self._ranker = Ranker(self.table)
        return self._ranker

    def resolve(self, name: str) -> list[str]:
        """The raw rows of a name, or a 404 naming the closest names."""
        try:
            return self.table.resolve(name)
        except KeyError as exc:
            hits = [n for n in self.table.names if name_key(n) == name_key(name)]
            if len(hits) > 1:
                raise ServiceError(404, "ambiguous_entity", str(exc.args[0]), hits) from None
            raise not_found("unknown_entity", "entity", name, self.table.names, key=name_key,
                            where=self.entry.ref) from None


@dataclass
class _Failed:
    entry: IndexEntry
    stamp: Stamp | None
    path: Path
    error: ServiceError


class StoreSource:
    """The store at ``root``: its index and its tables, reloaded when their files change."""

    def __init__(self, root: Path, max_tables: int = MAX_TABLES):
        self.root = Path(root)
        self.max_tables = max_tables
        self._index: Index | None = None
        self._index_stamp: Stamp | None = None
        self._index_error: ServiceError | None = None
        self._tables: OrderedDict[tuple[str, str], ServedTable | _Failed] = OrderedDict()
        self._provenance: dict[tuple[str, str, Stamp | None], dict[str, Any]] = {}
        self._index_file = str(self.root / "index.json")

    # -- the index
    def index(self) -> Index:
        """The index as it is on disk now (503 when it cannot be read)."""
        stamp = Stamp.of(self._index_file)
        if self._index is not None or self._index_error is not None:
            if stamp == self._index_stamp:
                if self._index_error is not None:
                    raise self._index_error
                assert self._index is not None
                return self._index
        self._index_stamp = stamp
        try:
            self._index, self._index_error = read_index(self.root), None
        except StoreError as exc:
            self._index, self._index_error = None, ServiceError(503, "store_unavailable", self.relative(str(exc)))
            raise self._index_error from None
        return self._index

    def resolve(self, model: str, version: str = CURRENT) -> IndexEntry:
        """The entry ``model@version`` names (``current``, ``latest``, an id or a unique prefix), or a 404."""
        index = self.index()
        if model not in index.models:
            if not index.models:
                raise ServiceError(404, "unknown_model", f"no model {model!r}: the embedding store is empty")
            raise not_found("unknown_model", "model", model, index.models, listing=20)
        try:
            return resolve_in(index, model, version, self.root)
        except UnknownVersionError as exc:
            known = [e.version for e in index.models[model]] + list(ALIASES)
            hints = close_matches(version or "", known)
            hint = f"; did you mean {' or '.join(repr(h) for h in hints)}?" if hints else ""
            raise ServiceError(404, "unknown_version", f"{exc}{hint}", hints) from None

    # -- tables
    def table(self, model: str, version: str = CURRENT) -> ServedTable:
        """The verified table of ``model@version`` (503 naming the problem when its file fails the check)."""
        return self.load(self.resolve(model, version))

    def load(self, entry: IndexEntry) -> ServedTable:
        key = (entry.model, entry.version)
        got = self._tables.get(key)
        path = self.root / entry.path if got is None else got.path
        stamp = Stamp.of(path)
        if got is not None and got.entry == entry and got.stamp == stamp:
            self._tables.move_to_end(key)
            if isinstance(got, _Failed):
                raise got.error
            return got
        try:
            served: ServedTable | _Failed = self._read(entry, path, stamp)
        except ServiceError as error:
            served = _Failed(entry, stamp, path, error)
        self._tables[key] = served
        self._tables.move_to_end(key)
        while len(self._tables) > self.max_tables:
            self._tables.popitem(last=False)
        if isinstance(served, _Failed):
            raise served.error
        return served

    def _read(self, entry: IndexEntry, path: Path, stamp: Stamp | None) -> ServedTable:
        def unavailable(problem: str) -> ServiceError:
            return ServiceError(503, "model_unavailable",
                                f"{entry.ref} cannot be served: {self.relative(problem)}; {remedy(entry)}; "
                                f"the other models are served as usual")

        if stamp is None:
            raise unavailable(f"{entry.path}: listed in the index but missing")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise unavailable(f"{entry.path}: cannot be read ({exc.strerror or exc})") from None
        try:
            table = verified_table(data, entry, entry.path)
        except StoreError as exc:
            raise unavailable(str(exc)) from None
        return ServedTable(entry, table, stamp, path)

    # -- what /v1/models lists
    def provenance(self, entry: IndexEntry) -> dict[str, Any]:
        """The table's recorded hashes and params (from its Parquet footer), or its problem."""
        path = self.root / entry.path
        stamp = Stamp.of(path)
        key = (entry.model, entry.version, stamp)
        got = self._provenance.get(key)
        if got is None:
            got = self._read_provenance(entry, path, stamp)
            if len(self._provenance) > 4 * self.max_tables:
                self._provenance.clear()
            self._provenance[key] = got
        return got

    def _read_provenance(self, entry: IndexEntry, path: Path, stamp: Stamp | None) -> dict[str, Any]:
        import json

        import pyarrow as pa
        import pyarrow.parquet as pq

        if stamp is None:
            return {"problem": f"{entry.path}: listed in the index but missing"}
        try:
            raw = pq.read_schema(path).metadata or {}
            meta = {k: json.loads(raw[k.encode()]) for k in ("input_hash", "code_hash", "params", "alias")}
        except (OSError, pa.ArrowException, KeyError, ValueError) as exc:
            return {"problem": f"{entry.path}: not a readable embedding table ({exc})"}
        return meta

    def relative(self, message: str) -> str:
        """``message`` with the store's location left out: paths relative to the store root,
        the root itself named "the store folder"."""
        return without_folder(message, self.root, "the store folder")


def without_folder(message: str, folder: Path, name: str) -> str:
    """``message`` with every absolute spelling of ``folder`` left out: a path under it made
    relative to it, the folder itself called ``name``."""
    spellings = {str(folder.resolve()), str(folder.absolute())} | ({str(folder)} if folder.is_absolute() else set())
    for spelling in sorted(spellings, key=len, reverse=True):
        message = message.replace(f"{spelling}/", "").replace(spelling, name)
    return message

