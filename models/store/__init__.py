"""The versioned, append-only embedding store and its consumer API.

Consumers::

    from models.store import load_embeddings, list_models
    table = load_embeddings("deepwalk")            # latest version
    table.similarity("Apple", "credit card")       # cosine; names resolve loosely
    table.most_similar("Fridge", k=5)              # [(name, cosine), ...]
    table.similarity_to_many("Apple", ["Bowl", "NoSuchThing"])  # NaN for missing

Errors are :class:`StoreError` and its subclasses (bad input, named in the message).
The store's layout and index: :mod:`models.store.index`; writing and reading
versions: :mod:`models.store.versions`; the table and its name rules:
:mod:`models.store.table`; outside vector files: :mod:`models.store.formats`.
"""
from models.store.errors import (
    CorruptTableError,
    ImmutableVersionError,
    StoreError,
    UnknownModelError,
    UnknownVersionError,
)
from models.store.index import list_models, list_versions
from models.store.table import EmbeddingTable
from models.store.versions import load_embeddings

__all__ = [
    "CorruptTableError",
    "EmbeddingTable",
    "ImmutableVersionError",
    "StoreError",
    "UnknownModelError",
    "UnknownVersionError",
    "list_models",
    "list_versions",
    "load_embeddings",
]
