"""Params keys declared on the config dataclasses: each field of a config is one key
of params.yaml, with its default, its range or choices and one doc line in the field's
metadata. ``stages/params_schema.py`` derives the schema the engine checks, params.yaml
and its default copy from these declarations, so a key is written in one place.

Pure and standard library only: every library may declare its config with it.
"""
from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from typing import Any

from kg.errors import InputError

#: The default of the top-level ``seed`` (the paper's "Random Seed: 33"), which each
#: section's config carries as its derived ``seed``.
SEED = 33


def setting(default: Any, doc: str, **rules: Any) -> Any:
    """A params key with ``default`` (a list default is given as a tuple), a doc line for
    params.yaml (``\\n`` starts a new comment line) and the schema's ``rules``: ``min``,
    ``max``, ``min_open``, ``choices``, ``nullable``, ``min_len``, ``unique``, ``item`` (the
    rules of a list's items), ``any`` (any value)."""
    metadata = {"doc": doc, **rules}
    if isinstance(default, dict):
        return dataclasses.field(default_factory=lambda: dict(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def section(kind: type, doc: str) -> Any:
    """A nested section: the config dataclass ``kind`` with its defaults."""
    return dataclasses.field(default_factory=kind, metadata={"doc": doc})


def derived(default: Any) -> Any:
    """A field that is no key of the section (the top-level ``seed``, a fixed setting)."""
    return dataclasses.field(default=default, metadata={"param": False})


def default_of(kind: type, name: str) -> Any:
    """The default of the field ``name`` of the config dataclass ``kind``: a config built
    from another's keys takes its defaults from here, so each default is written once."""
    found = {f.name: f for f in dataclasses.fields(kind)}[name]
    if found.default_factory is not dataclasses.MISSING:
        return found.default_factory()
    return found.default


def is_param(f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get("param", True))


def param_fields(kind: type) -> list[dataclasses.Field[Any]]:
    """The fields of a config dataclass that are params keys, in declaration order."""
    return [f for f in dataclasses.fields(kind) if is_param(f)]


def field_types(kind: type) -> dict[str, Any]:
    """The resolved annotation of every field of ``kind``."""
    return typing.get_type_hints(kind)


def from_section(kind: type, values: Mapping[str, Any], where: str, **extra: Any) -> Any:
    """``kind`` built from a params section (``where``: its dotted name, for errors), each
    absent key at its default, lists as tuples, nested sections built alike; ``extra``
    sets the derived fields (e.g. ``seed``)."""
    types = field_types(kind)
    known = {f.name: f for f in param_fields(kind)}
    unknown = sorted(str(k) for k in values if k not in known)
    if unknown:
        raise InputError(f"params {where}: unknown key(s) {unknown}; known: {sorted(known)}")
    kw: dict[str, Any] = {}
    for name, value in values.items():
        kind_of = types[name]
        if dataclasses.is_dataclass(kind_of) and isinstance(kind_of, type):
            value = from_section(kind_of, value or {}, f"{where}.{name}")
        elif _is_tuple(kind_of) and isinstance(value, (list, tuple)):
            value = tuple(value)
        kw[name] = value
    return kind(**kw, **extra)


def as_params(config: Any) -> dict[str, Any]:
    """A config's params section as params.yaml holds it (tuples as lists, sections nested)."""
    return {f.name: plain_value(getattr(config, f.name)) for f in param_fields(type(config))}


def plain_value(value: Any) -> Any:
    """A config value as YAML holds it: tuples as lists, sections as mappings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return as_params(value)
    if isinstance(value, tuple):
        return [plain_value(v) for v in value]
    if isinstance(value, Mapping):
        return {k: plain_value(v) for k, v in value.items()}
    return value


def _is_tuple(annotation: Any) -> bool:
    if typing.get_origin(annotation) is tuple:
        return True
    return any(typing.get_origin(a) is tuple for a in typing.get_args(annotation))
