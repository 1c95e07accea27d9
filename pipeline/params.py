"""params.yaml, -P overrides, and the slice of params each stage depends on.

Pure functions over nested dicts; only :func:`load_params` touches the disk.
"""
from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.errors import ParamsError
from pipeline.parsecache import NO_CACHE, ParseCache

if TYPE_CHECKING:
    from pipeline.schema import Section

_MISSING = object()


_LOADER: Any = None


def yaml12_loader() -> Any:
    """PyYAML's safe loader (the C one when built) with YAML 1.2 booleans: only
    true/false are booleans, so ``on``, ``off``, ``yes``, ``no`` stay strings. Tools
    that rewrite params.yaml as YAML 1.2 (``dvc exp run -S`` writes a bare ``- on``)
    then round-trip; YAML 1.1 would read that ``on`` as true."""
    global _LOADER
    if _LOADER is None:
        import re

        import yaml  # imported only when a file must really be parsed (see parsecache)

        base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # the C loader is ~10x faster
        bool_tag = "tag:yaml.org,2002:bool"

        class Yaml12Loader(base):  # type: ignore[valid-type, misc]
            yaml_implicit_resolvers = {
                first: [(tag, rx) for tag, rx in resolvers if tag != bool_tag]
                for first, resolvers in base.yaml_implicit_resolvers.items()
            }

            def construct_document(self, node: Any) -> Any:
                _refuse_duplicate_keys(node, "")
                return super().construct_document(node)

        bools = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)\Z")
        Yaml12Loader.add_implicit_resolver(bool_tag, bools, list("tTfF"))
        _LOADER = Yaml12Loader
    return _LOADER


class _DuplicateKey(Exception):
    def __init__(self, key: str, first: int, again: int):
        super().__init__(key, first, again)
        self.key, self.first, self.again = key, first, again


def _refuse_duplicate_keys(node: Any, path: str) -> None:
    """YAML keeps the last of two equal keys in a mapping without a word: refuse them
    (a second ``seed:`` appended to params.yaml would silently win)."""
    import yaml

    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = f"{path}.{key_node.value}" if path else str(key_node.value)
                line = key_node.start_mark.line + 1
                if key in seen:
                    raise _DuplicateKey(key, seen[key], line)
                seen[key] = line
                _refuse_duplicate_keys(value_node, key)
            else:
                _refuse_duplicate_keys(value_node, path)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicate_keys(item, f"{path}[{i}]")


def load_yaml_text(text: str, source: str) -> Any:
    import yaml

    try:
        return yaml.load(text, Loader=yaml12_loader())
    except _DuplicateKey as dup:
        raise ParamsError(f"{source}: duplicate key {dup.key!r} on line {dup.first} and line {dup.again} "
                          "(a key may appear once: remove one)") from None
    except yaml.YAMLError as exc:
        raise ParamsError(f"{source}: invalid YAML: {exc}") from exc
    except ValueError as exc:  # a scalar YAML accepts but Python cannot hold (an integer of 5000 digits)
        raise ParamsError(f"{source}: a value cannot be read: {str(exc).split(':')[0]}") from None


def load_params(path: Path, cache: ParseCache = NO_CACHE) -> dict[str, Any]:
    """The params file as nested dicts; a missing file is an empty mapping."""
    if not path.exists():
        return {}
    try:
        data = cache.load(path, lambda text: load_yaml_text(text, str(path)))
    except UnicodeDecodeError as exc:
        raise ParamsError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """``"deepwalk.dim=32"`` -> ``("deepwalk.dim", 32)``; the value is parsed as YAML."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:  # the command line held bytes that are not UTF-8 (kept as surrogates)
        byte = ord(text[exc.start]) - 0xDC00 if "\udc80" <= text[exc.start] <= "\udcff" else None
        what = f"byte 0x{byte:02x}" if byte is not None else f"character {text[exc.start]!r}"
        raise ParamsError(f"-P {ascii(text)}: not UTF-8 text ({what} at position {exc.start})") from None
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ParamsError(f"-P {text!r}: expected KEY=VALUE, e.g. -P deepwalk.dim=32")
    if any(part == "" for part in key.split(".")):
        raise ParamsError(f"-P {text!r}: {key!r} is not a dotted key")
    return key, load_yaml_text(raw, f"-P {_shown(text)}") if raw.strip() else None


def _cut(text: str, limit: int = 80) -> str:
    """An override as a message quotes it (a 5000-digit value is cut)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _shown(text: str) -> str:
    return repr(_cut(text))


def lookup(params: Mapping[str, Any], dotted: str, default: Any = _MISSING) -> Any:
    node: Any = params
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            if default is _MISSING:
                raise KeyError(dotted)
            return default
        node = node[part]
    return node


def apply_overrides(
    params: Mapping[str, Any], overrides: Iterable[str | tuple[str, Any]], source: str = "params.yaml",
    check_kinds: bool = True,
) -> dict[str, Any]:
    """A deep copy of ``params`` with each override set.

    An override must name an existing key: a typo (``deepwalk.dimm``) is an error
    rather than a silently ignored setting. With ``check_kinds`` (projects without a
    schema) it must also keep the kind of the value it replaces (a section stays a
    section, a list a list, a number a number); a project's schema checks more
    precisely (:func:`check_params`).
    """
    result: dict[str, Any] = copy.deepcopy(dict(params))
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        parts = key.split(".")
        node: Any = result
        for i, part in enumerate(parts[:-1]):
            child = node.get(part, _MISSING) if isinstance(node, dict) else _MISSING
            if not isinstance(child, dict):
                raise ParamsError(f"-P {key}: {source} has no section {'.'.join(parts[: i + 1])!r}")
            node = child
        if parts[-1] not in node:
            import difflib  # only for the error message

            close = difflib.get_close_matches(parts[-1], [str(k) for k in node], n=2, cutoff=0.6)
            hint = f" (did you mean {' or '.join(repr('.'.join([*parts[:-1], c])) for c in close)}?)" if close else ""
            raise ParamsError(f"-P {key}: {source} has no key {key!r}{hint}")
        from pipeline.schema import same_kind  # (here: a no-op run without overrides never needs it)

        if check_kinds and not same_kind(node[parts[-1]], value):
            raise ParamsError(
                f"-P {key}={format_value(value)}: {source} has {format_value(node[parts[-1]])} there; "
                f"the override must be of the same kind ({kind_name(node[parts[-1]])})"
            )
        node[parts[-1]] = value
    return result


def stage_param_values(
    params: Mapping[str, Any], keys: Sequence[str], stage: str, source: str = "params.yaml"
) -> dict[str, Any]:
    """The values of a stage's declared params (dotted keys or whole sections)."""
    values: dict[str, Any] = {}
    for key in keys:
        try:
            value = lookup(params, key)
        except KeyError:
            raise ParamsError(f"stage {stage!r} declares param {key!r}, which {source} does not have") from None
        values[key] = copy.deepcopy(value)
    return values


def diff_values(old: Any, new: Any, prefix: str) -> list[tuple[str, Any, Any]]:
    """The leaf keys whose values differ, as (dotted key, old, new); missing = ``_MISSING``."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        changes: list[tuple[str, Any, Any]] = []
        for key in list(old) + [k for k in new if k not in old]:
            changes.extend(
                diff_values(old.get(key, MISSING), new.get(key, MISSING), f"{prefix}.{key}")
            )
        return changes
    if old == new and type(old) is type(new):
        return []
    return [(prefix, old, new)]


class _Missing:
    def __repr__(self) -> str:
        return "<absent>"


#: Marks a key absent on one side of :func:`diff_values`.
MISSING: Any = _Missing()


def format_value(value: Any) -> str:
    if value is MISSING:
        return "<absent>"
    import yaml

    text = yaml.dump(value, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), default_flow_style=True, width=10**6)
    text = text.strip()
    if text.endswith("\n...") or text.endswith("..."):
        text = text[: text.rfind("...")].strip()
    return text


def kind_name(value: Any) -> str:
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, Mapping):
        return "a section"
    if isinstance(value, list):
        return "a list"
    return type(value).__name__


def check_params(
    params: Mapping[str, Any], schema: Section, overrides: Sequence[str] = (), source: str = "params.yaml"
) -> None:
    """Raise one ParamsError listing every violation of ``schema``, each attributed to
    the ``-P`` override that set it or to the params file."""
    from pipeline.schema import validate

    errors = validate(params, schema)
    if not errors:
        return
    keys = [o.partition("=")[0].strip() for o in overrides]
    lines = []
    for message in errors:
        dotted = message.split(":", 1)[0].split("[", 1)[0]
        given = [o for o, k in zip(overrides, keys, strict=True) if dotted == k or dotted.startswith(k + ".")]
        lines.append(f"-P {_cut(given[-1])}: {message}" if given else f"{source}: {message}")
    raise ParamsError("invalid params:\n  " + "\n  ".join(lines) if len(lines) > 1 else lines[0])
