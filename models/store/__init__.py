"""The versioned, append-only embedding store and its consumer API.

Consumers::

    from models.store import load_embeddings, list_models, table_path
    table = load_embeddings("deepwalk")            # the version the current export made
    table.similarity("Apple", "credit card")       # cosine; names resolve loosely
    table.most_similar("Fridge", k=5)              # [(name, cosine), ...]
    table.neighbours("Fridge", k=5, kind="object") # rank, cosine and z-score of each
    table.similarity_to_many("Apple", ["Bowl", "NoSuchThing"])  # NaN for missing
    table_path("deepwalk")                         # the Parquet file, for pandas/polars/duckdb
    model = load_scorer("context")                 # the contextual prior (models.store.scorers)

Versions: ``load_embeddings(model, "current")`` (the default), ``"latest"`` (the
newest stored), or a version id / unique prefix. Errors are :class:`StoreError` and
its subclasses (bad input, named in the message). The store's layout and index:
:mod:`models.store.index`; writing and reading versions: :mod:`models.store.versions`;
checks and repairs: :mod:`models.store.integrity`; the table and its name rules:
:mod:`models.store.table`; outside vector files: :mod:`models.store.formats`.

The names below are imported on first use, so that importing a submodule (the
``pipeline embeddings`` command) loads neither numpy nor pyarrow.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from models.store.errors import (
        CorruptTableError,
        DamagedStoreError,
        StoreError,
        UnknownModelError,
        UnknownVersionError,
    )
    from models.store.index import list_models, list_versions
    from models.store.table import EmbeddingTable, Neighbour
    from models.store.versions import load_embeddings, table_path

_HOMES = {
    "CorruptTableError": "models.store.errors",
    "DamagedStoreError": "models.store.errors",
    "StoreError": "models.store.errors",
    "UnknownModelError": "models.store.errors",
    "UnknownVersionError": "models.store.errors",
    "list_models": "models.store.index",
    "list_versions": "models.store.index",
    "EmbeddingTable": "models.store.table",
    "Neighbour": "models.store.table",
    "load_embeddings": "models.store.versions",
    "load_scorer": "models.store.scorers",
    "scorer_file": "models.store.scorers",
    "table_path": "models.store.versions",
}

__all__ = [
    "CorruptTableError",
    "DamagedStoreError",
    "EmbeddingTable",
    "Neighbour",
    "StoreError",
    "UnknownModelError",
    "UnknownVersionError",
    "list_models",
    "list_versions",
    "load_embeddings",
    "load_scorer",
    "scorer_file",
    "table_path",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'models.store' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value
