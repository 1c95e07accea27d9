"""Entity-name normalisation shared by the embedding store and the language baselines.

AI2-THOR names are CamelCase type names (``CreditCard``, ``TVStand``) and room
types (``LivingRoom``). Users type them many ways (``credit card``,
``creditcard``, ``Credit_Card``); RoboCSE-style tables name them ``creditcard.o``
(object) / ``bed.l`` (location) / ``kitchen.r`` (room). Everything here is pure.

- :func:`split_words`: ``CreditCard`` -> ``["credit", "card"]``, ``TVStand`` ->
  ``["tv", "stand"]``, ``living_room`` -> ``["living", "room"]``.
- :func:`name_key`: the case- and separator-insensitive lookup key
  (``"creditcard"`` for all spellings above).
- :func:`split_suffix`: ``"bed.l"`` -> ``("bed", "l")``.
- :func:`thor_name`: key -> the canonical AI2-THOR name (``"apple"`` -> ``"Apple"``,
  ``"living_room"`` -> ``"LivingRoom"``) through the type list in
  ``kg/data/thor_types.txt`` (:mod:`kg.vocabulary`) (the 118 iTHOR object types) plus the room types.
"""
from __future__ import annotations

import re
from functools import lru_cache

from kg.vocabulary import ROOM_TYPES, SUFFIX_KINDS, thor_types

# An upper-case run followed by a capitalised word (TV|Stand), a capitalised or
# lower-case word, a lone upper-case run (CD), or digits.
_WORD = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|[0-9]+")


def split_words(name: str) -> list[str]:
    """Lower-case words of a CamelCase / spaced / snake_case name."""
    if not isinstance(name, str):
        raise TypeError(f"entity name must be a string, got {type(name).__name__}")
    return [w.lower() for w in _WORD.findall(name)]


def name_key(name: str) -> str:
    """Case- and separator-insensitive key: ``CreditCard``/``credit card``/``creditcard`` -> ``creditcard``.

    Letters and digits are kept (any alphabet), everything else is dropped.
    """
    if not isinstance(name, str):
        raise TypeError(f"entity name must be a string, got {type(name).__name__}")
    return "".join(ch for ch in name.casefold() if ch.isalnum())


def split_suffix(name: str) -> tuple[str, str | None]:
    """``"bed.l"`` -> ``("bed", "l")``; a name without a one-letter RoboCSE suffix -> ``(name, None)``."""
    base, dot, suffix = name.rpartition(".")
    if dot and base and suffix in SUFFIX_KINDS and "." not in base:
        return base, suffix
    return name, None


@lru_cache(maxsize=1)
def _thor_keys() -> dict[str, str]:
    keys: dict[str, str] = {}
    for name in thor_types() + ROOM_TYPES:
        key = name_key(name)
        if key in keys:
            raise ValueError(f"type names {keys[key]!r} and {name!r} share the key {key!r}")
        keys[key] = name
    return keys


def thor_name(name: str) -> str | None:
    """The canonical AI2-THOR object or room type for any spelling, or None if it is none."""
    return _thor_keys().get(name_key(name))


def is_room(name: str) -> bool:
    return thor_name(name) in ROOM_TYPES


def kind_of(name: str) -> str:
    """``room`` for room types, ``object`` otherwise (the store's `kind` for THOR names)."""
    return "room" if is_room(name) else "object"
