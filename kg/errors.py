"""The one base class of the application's input errors.

Every error that means "your input is wrong" (a scene file, a relation table, an
OpenKE folder, an embedding file, a store entry) derives from :class:`InputError`
and names the file, scene, object, field or key at fault. The engine prints such an
error as its message alone, without a traceback: it recognises the class attribute
``user_error = True`` (the engine imports nothing of the application, so the marker,
not the class, is the contract; docs/CONTRACTS.md). Anything else escaping a stage is
a bug and is printed with its traceback.
"""
from __future__ import annotations


class InputError(ValueError):
    """Bad input, reported with where it is; never a bug of the code."""

    #: The engine's marker for "print the message, not a traceback".
    user_error = True
