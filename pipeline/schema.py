"""A small schema language for params.yaml, checked before any stage runs.

A project names its schema in ``[tool.pipeline] params-schema = "module:attribute"``:
a :class:`Section` of fields, one per params.yaml key::

    SCHEMA = Section({
        "seed": Int(),
        "deepwalk": Section({"dim": Int(min=1), "weighted": Bool(), "splits": List(Choice("train", "valid"))}),
    })

Every error names the dotted key, what was expected and what was found. Without a
schema the engine still checks each ``-P`` override against the type of the value
it replaces (an integer stays an integer), so a typo fails before any stage runs.
Pure: no I/O, standard library only (the no-op path may import it).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


class Field:
    """One params value. ``nullable``: null is allowed (and means "none" / "default")."""

    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        raise NotImplementedError

    def check(self, value: Any, key: str) -> list[str]:
        if value is None:
            return [] if self.nullable else [f"{key}: expected {self.describe()}, got null"]
        return self._check(value, key)

    def _check(self, value: Any, key: str) -> list[str]:
        raise NotImplementedError


def _got(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        return f"{_got_int(value)} (int)"
    text = repr(value)
    return f"{text if len(text) <= 60 else text[:57] + '...'} ({type(value).__name__})"


def _range(low: float | None, high: float | None) -> str:
    if low is not None and high is not None:
        return f" in [{low}, {high}]"
    if low is not None:
        return f" >= {low}"
    if high is not None:
        return f" <= {high}"
    return ""


@dataclass(frozen=True)
class Int(Field):
    min: int | None = None
    max: int | None = None
    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        return f"an integer{_range(self.min, self.max)}" + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        if isinstance(value, bool) or not isinstance(value, int):
            return [f"{key}: expected {self.describe()}, got {_got(value)}"]
        if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
            return [f"{key}: expected {self.describe()}, got {_got_int(value)}"]
        if not -INT64 <= value < INT64:  # no library a stage calls takes more (numpy, torch: int64)
            return [f"{key}: expected a 64-bit integer, got {_got_int(value)}"]
        return []


#: 2**63: where a 64-bit signed integer ends.
INT64 = 1 << 63


def _got_int(value: int) -> str:
    # (str() of an integer past 4300 digits raises: describe it by its size)
    if value.bit_length() <= 100:
        return str(value)
    return f"an integer of about {round(value.bit_length() * math.log10(2))} digits"


@dataclass(frozen=True)
class Float(Field):
    min: float | None = None
    max: float | None = None
    #: The bounds themselves are excluded (``min_open``: value > min).
    min_open: bool = False
    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        if self.min_open and self.min is not None:
            text = f"a number > {self.min}" + (f" and <= {self.max}" if self.max is not None else "")
        else:
            text = f"a number{_range(self.min, self.max)}"
        return text + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return [f"{key}: expected {self.describe()}, got {_got(value)}"]
        low_bad = self.min is not None and (value <= self.min if self.min_open else value < self.min)
        if low_bad or (self.max is not None and value > self.max):
            return [f"{key}: expected {self.describe()}, got {value}"]
        return []


@dataclass(frozen=True)
class Bool(Field):
    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        return "true or false" + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        return [] if isinstance(value, bool) else [f"{key}: expected {self.describe()}, got {_got(value)}"]


@dataclass(frozen=True)
class Str(Field):
    nullable: bool = False
    #: At least one character.
    nonempty: bool = True
    doc: str = ""

    def describe(self) -> str:
        return "a string" + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        if not isinstance(value, str) or (self.nonempty and not value):
            return [f"{key}: expected {'a non-empty' if self.nonempty else 'a'} string, got {_got(value)}"]
        return []


class Choice(Field):
    """One of the listed values (compared with ``==`` and the same type)."""

    def __init__(self, *choices: Any, nullable: bool = False, doc: str = ""):
        self.choices = tuple(choices)
        self.nullable = nullable
        self.doc = doc

    def describe(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices) + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        if any(type(value) is type(c) and value == c for c in self.choices):
            return []
        hint = ""
        if isinstance(value, bool) and "on" in self.choices:
            hint = " (YAML reads a bare on/off/yes/no as a boolean: quote it)"
        return [f"{key}: expected {self.describe()}, got {_got(value)}{hint}"]


@dataclass(frozen=True)
class List(Field):
    item: Field = field(default_factory=lambda: Any_())
    min_len: int = 0
    unique: bool = False
    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        size = f" (at least {self.min_len} item{'s' if self.min_len > 1 else ''})" if self.min_len else ""
        return f"a list{size} of {self.item.describe()}" + (" or null" if self.nullable else "")

    def _check(self, value: Any, key: str) -> list[str]:
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
            return [f"{key}: expected {self.describe()}, got {_got(value)} (write a list: [a, b])"]
        errors = [e for i, v in enumerate(value) for e in self.item.check(v, f"{key}[{i}]")]
        if len(value) < self.min_len:
            errors.append(f"{key}: expected at least {self.min_len} item(s), got {len(value)}")
        if self.unique and len({repr(v) for v in value}) != len(value):
            errors.append(f"{key}: items must be distinct, got {list(value)!r}")
        return errors


class Any_(Field):
    """Anything YAML can hold (documents a key without constraining it)."""

    def __init__(self, nullable: bool = True, doc: str = ""):
        self.nullable = nullable
        self.doc = doc

    def describe(self) -> str:
        return "any value"

    def _check(self, _value: Any, _key: str) -> list[str]:
        return []


class OneOf(Field):
    """Any of several field types (e.g. ``all`` or a list of names)."""

    def __init__(self, *options: Field, nullable: bool = False, doc: str = ""):
        self.options = options
        self.nullable = nullable
        self.doc = doc

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def _check(self, value: Any, key: str) -> list[str]:
        if any(not o.check(value, key) for o in self.options):
            return []
        return [f"{key}: expected {self.describe()}, got {_got(value)}"]


@dataclass(frozen=True)
class Section(Field):
    """A mapping with exactly these keys (each key required unless ``optional``)."""

    fields: Mapping[str, Field] = field(default_factory=dict)
    optional: frozenset[str] = frozenset()
    nullable: bool = False
    doc: str = ""

    def describe(self) -> str:
        return "a section (mapping) with keys " + ", ".join(self.fields)

    def _check(self, value: Any, key: str) -> list[str]:
        if not isinstance(value, Mapping):
            return [f"{key or 'params'}: expected {self.describe()}, got {_got(value)}"]
        errors: list[str] = []
        for name, sub in self.fields.items():
            dotted = f"{key}.{name}" if key else name
            if name not in value:
                if name not in self.optional:
                    errors.append(f"{dotted}: missing (expected {sub.describe()})")
                continue
            errors.extend(sub.check(value[name], dotted))
        for name in value:
            if name not in self.fields:
                dotted = f"{key}.{name}" if key else str(name)
                close = _close_matches(str(name), list(self.fields))
                errors.append(f"{dotted}: unknown key" + (f" (did you mean {close}?)" if close else ""))
        return errors


def _close_matches(name: str, choices: list[str]) -> str:
    import difflib

    return " or ".join(repr(c) for c in difflib.get_close_matches(name, choices, n=2, cutoff=0.6))


def validate(params: Mapping[str, Any], schema: Section) -> list[str]:
    """Every violation of ``schema`` by ``params``, one message each (empty: valid)."""
    return schema.check(params, "")


def same_kind(before: Any, after: Any) -> bool:
    """Whether an override keeps the kind of the value it replaces (no schema)."""
    if before is None or after is None:
        return True
    if isinstance(before, bool) or isinstance(after, bool):
        return isinstance(before, bool) and isinstance(after, bool)
    if isinstance(before, (int, float)) and isinstance(after, (int, float)):
        return isinstance(after, float) <= isinstance(before, float) or float(after).is_integer()
    if isinstance(before, Mapping) or isinstance(after, Mapping):
        return isinstance(before, Mapping) and isinstance(after, Mapping)
    if isinstance(before, list) or isinstance(after, list):
        return isinstance(before, list) and isinstance(after, list)
    return type(before) is type(after)
