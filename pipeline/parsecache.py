"""Parsed params.yaml / pipeline.lock / pyproject.toml, remembered as JSON by stat.

Importing PyYAML costs more than the whole rest of a no-op `pipeline status`, so the
no-op path reads the parsed content of these small files from
``.pipeline/parsed.json`` when their (size, mtime_ns, inode) are unchanged, and
imports the YAML/TOML parser only when a file changed. A value is only cached when
JSON reproduces it exactly (no dates, no non-string keys) and the file was not
written within the racy window of :mod:`pipeline.hashing`. Each value is stored with
a digest of its JSON, so that an edited or damaged entry is parsed again, not used.
"""
from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.hashing import RACY_NS, is_stat, load_cache_file, save_cache_file

VERSION = 2


def _digest(value: Any) -> str:
    return hashlib.md5(json.dumps(value, separators=(",", ":")).encode(), usedforsecurity=False).hexdigest()


def _is_entry(value: object) -> bool:
    """A parsed file (its stat, value and the value's digest) or a recorded check (the stat of its files)."""
    if not isinstance(value, dict) or set(value) != {"stat", "data", "sum"}:
        return False
    stat = value["stat"]
    shape_ok = is_stat(stat) or (isinstance(stat, list) and all(is_stat(s) for s in stat))
    try:
        return shape_ok and value["sum"] == _digest(value["data"])
    except (TypeError, ValueError):
        return False


def _same_in_json(value: Any) -> bool:
    try:
        return _strict_equal(json.loads(json.dumps(value)), value)
    except (TypeError, ValueError):
        return False


def _strict_equal(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_strict_equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_strict_equal(x, y) for x, y in zip(a, b))
    return bool(a == b or (a != a and b != b))  # NaN


def _signatures(files: list[Path]) -> list[list[int]] | None:
    try:
        return [[st.st_size, st.st_mtime_ns, st.st_ino] for st in (f.stat() for f in files)]
    except OSError:
        return None


class ParseCache:
    """``load(path, parse)``: ``parse(text)`` of the file, from the cache when unchanged."""

    def __init__(self, file: Path | None):
        self.file = file
        self._entries: dict[str, dict[str, Any]] = {}
        self._dirty = False
        self._entries = load_cache_file(file, VERSION, {"files": _is_entry}).get("files", {})

    def load(self, path: Path, parse: Callable[[str], Any]) -> Any:
        st = path.stat()
        signature = [st.st_size, st.st_mtime_ns, st.st_ino]
        key = str(path)
        entry = self._entries.get(key)
        if entry is not None and entry.get("stat") == signature:
            return entry["data"]
        value = parse(path.read_text(encoding="utf-8"))
        if self.file is not None and time.time_ns() - st.st_mtime_ns >= RACY_NS and _same_in_json(value):
            self._entries[key] = {"stat": signature, "data": value, "sum": _digest(value)}
            self._dirty = True
        return value

    def checked(self, what: str, files: list[Path]) -> bool:
        """Whether ``what`` (e.g. "params valid against the schema") was recorded as
        true for exactly these files' current (size, mtime_ns, inode)."""
        entry = self._entries.get(f"check:{what}")
        return entry is not None and entry.get("stat") == _signatures(files)

    def record_check(self, what: str, files: list[Path]) -> None:
        """Remember that ``what`` holds for these files as they are now (unless one was
        written within the racy window: then it is simply checked again next time)."""
        signatures = _signatures(files)
        now = time.time_ns()
        if self.file is None or signatures is None or any(now - s[1] < RACY_NS for s in signatures):
            return
        self._entries[f"check:{what}"] = {"stat": signatures, "data": None, "sum": _digest(None)}
        self._dirty = True

    def save(self) -> None:
        if not self._dirty or self.file is None:
            return
        self._dirty = False
        save_cache_file(self.file, {"version": VERSION, "files": self._entries})


#: A cache that never stores (the default: in-process use, dry runs).
NO_CACHE = ParseCache(None)
