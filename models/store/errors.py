"""The embedding store's errors: each is bad input (a name, a version, a file), never a bug.

All derive from :class:`kg.errors.InputError`, so the engine and the CLI print the
message, which names the model, version or file at fault, without a traceback.
"""
from __future__ import annotations

from kg.errors import InputError


class StoreError(InputError):
    """Base of every error of the embedding store."""


class UnknownModelError(StoreError, LookupError):
    """No such model in the store (or no store at all)."""


class UnknownVersionError(StoreError, LookupError):
    """The model has no such version, or a version prefix matches several."""


class CorruptTableError(StoreError):
    """The file is not a valid embedding table (truncated, wrong schema, NaN, duplicates, ...)."""


class DamagedStoreError(StoreError):
    """The store holds damage it cannot repair by itself (the message names each version
    and the command that restores it)."""
