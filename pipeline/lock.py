"""pipeline.lock: what each stage last ran with (like dvc.lock).

```yaml
schema: 1
stages:
  extract:
    code: {stages/extract.py: <md5>, kg/relations.py: <md5>}   # derived from the imports
    packages: {pyarrow: 26.0.1}                                # third-party code it imports
    params: {extract: {near_gap: 0.25, ...}}
    deps: {data/scenes/: <md5>.dir}
    outs: {data/relations/: <md5>.dir}
```

Written atomically (temp file + os.replace), stages in registry order, so the file
is deterministic and a crash leaves either the old or the new lock, never half.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.errors import LockFileError
from pipeline.faults import fault_point
from pipeline.parsecache import NO_CACHE, ParseCache

SCHEMA = 1
_FIELDS = ("code", "packages", "params", "deps", "outs")


@dataclass(frozen=True)
class StageLock:
    #: code or data file (package-relative path) -> md5, or None for a declared file that was missing.
    code: dict[str, str | None] = field(default_factory=dict)
    #: third-party distribution the code imports -> installed version.
    packages: dict[str, str] = field(default_factory=dict)
    #: declared params key -> value.
    params: dict[str, Any] = field(default_factory=dict)
    #: dep -> hash (None when missing).
    deps: dict[str, str | None] = field(default_factory=dict)
    #: out -> hash.
    outs: dict[str, str | None] = field(default_factory=dict)

    def to_yaml_obj(self) -> dict[str, Any]:
        return {"code": dict(self.code), "packages": dict(self.packages), "params": dict(self.params),
                "deps": dict(self.deps), "outs": dict(self.outs)}

    def code_hash(self) -> str:
        """One hash of the stage's code: its files' hashes and its packages' versions."""
        return code_hash(self.code, self.packages)


def code_hash(code: Mapping[str, str | None], packages: Mapping[str, str]) -> str:
    import hashlib

    lines = [f"code\t{k}\t{code[k]}\n" for k in sorted(code)]
    lines += [f"package\t{k}\t{packages[k]}\n" for k in sorted(packages)]
    return hashlib.md5("".join(lines).encode(), usedforsecurity=False).hexdigest()


def _parse(path: Path, text: str) -> Any:
    import yaml  # only when the lock changed since it was last parsed (see parsecache)

    try:
        return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise LockFileError(f"{path}: invalid YAML ({exc}); delete it to rerun every stage") from exc


def read_lock(path: Path, cache: ParseCache = NO_CACHE) -> dict[str, StageLock]:
    if not path.exists():
        return {}
    try:
        data = cache.load(path, lambda text: _parse(path, text))
    except UnicodeDecodeError as exc:
        raise LockFileError(
            f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); delete it to rerun every stage"
        ) from None
    except OSError as exc:
        raise LockFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict) or not isinstance(data.get("stages", {}), dict):
        raise LockFileError(f"{path}: expected a mapping with a 'stages' mapping; delete it to rerun every stage")
    if data.get("schema", SCHEMA) != SCHEMA:
        raise LockFileError(f"{path}: schema {data.get('schema')!r} is not the supported {SCHEMA}")
    entries: dict[str, StageLock] = {}
    for name, entry in (data.get("stages") or {}).items():
        if not isinstance(entry, dict):
            raise LockFileError(f"{path}: stages.{name} must be a mapping")
        parts: dict[str, dict[str, Any]] = {}
        for key in _FIELDS:
            value = entry.get(key) or {}
            if not isinstance(value, dict):
                raise LockFileError(f"{path}: stages.{name}.{key} must be a mapping")
            parts[key] = value
        entries[str(name)] = StageLock(**parts)
    return entries


def render_lock(entries: Mapping[str, StageLock], order: Sequence[str]) -> str:
    import yaml

    rank = {n: i for i, n in enumerate(order)}
    names = sorted(entries, key=lambda n: (rank.get(n, len(rank)), n))
    body = {"schema": SCHEMA, "stages": {n: entries[n].to_yaml_obj() for n in names}}
    return yaml.dump(body, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False, width=120)


def write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    fault_point("lock-temp-written")
    os.replace(tmp, path)
    fault_point("lock-written")


def write_lock(path: Path, entries: Mapping[str, StageLock], order: Sequence[str]) -> None:
    write_text_atomic(path, render_lock(entries, order))
