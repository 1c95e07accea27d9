"""Content hashes of files and folders, with a stat-keyed cache (like DVC's state db).

A file's hash is the md5 of its bytes. A folder's hash is the md5 over its sorted
``relative/path<TAB>file-md5`` lines, suffixed ``.dir`` (Python bytecode caches are
skipped: importing a package must not change its hash).

The cache (``.pipeline/state.json``) maps a path to (size, mtime_ns, inode, md5) so
that an unchanged file is not re-read. An entry is only trusted when the file's
mtime was at least :data:`RACY_NS` older than the moment it was hashed: a file
rewritten within one timestamp tick of being hashed (same size, same mtime) would
otherwise keep a stale hash ("racy git").
"""
from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeGuard

from pipeline.faults import fault_point

#: A cache entry is trusted only if the file was this much older than its hashing.
RACY_NS = 2_000_000_000
_CHUNK = 1 << 20
#: Re-hashing a folder with more than this many uncached bytes shows a progress bar.
PROGRESS_BYTES = 512 << 20
_SKIP_DIRS = {"__pycache__"}
_SKIP_SUFFIXES = (".pyc",)
STATE_VERSION = 1


def md5_file(path: Path | str) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def iter_files(folder: Path | str) -> Iterator[tuple[str, os.stat_result, str]]:
    """(posix relative path, stat, absolute path) of every file under ``folder``, sorted."""
    entries: list[tuple[str, os.stat_result, str]] = []

    def walk(current: Path | str, prefix: str) -> None:
        with os.scandir(current) as it:
            for entry in it:
                if entry.is_dir():
                    if entry.name not in _SKIP_DIRS:
                        walk(entry.path, prefix + entry.name + "/")
                elif not entry.name.endswith(_SKIP_SUFFIXES):
                    try:
                        st = entry.stat()
                    except FileNotFoundError:  # a dangling link
                        continue
                    entries.append((prefix + entry.name, st, entry.path))

    walk(folder, "")
    entries.sort(key=lambda e: e[0])
    return iter(entries)


@contextmanager
def _progress(
    label: str, files: list[tuple[str, os.stat_result]], is_cached: Callable[[str, os.stat_result], bool]
) -> Iterator[Callable[[int], object]]:
    """A tqdm bar (bytes) when a folder needs more than PROGRESS_BYTES re-read, else nothing."""
    todo = sum(st.st_size for rel, st in files if not is_cached(rel, st))
    if todo < PROGRESS_BYTES:
        yield lambda _n: None
        return
    from tqdm import tqdm  # only for big re-hashes: the no-op path never gets here

    with tqdm(total=sum(st.st_size for _, st in files), unit="B", unit_scale=True, desc=f"hashing {label}",
              leave=False) as bar:
        yield bar.update


class HashCache:
    """Hashes paths relative to ``root``, remembering them by stat in ``state_file``."""

    def __init__(self, root: Path, state_file: Path | None = None):
        self.root = root
        self.state_file = state_file
        self._entries: dict[str, list[Any]] = {}
        self._dirty = False
        self._entries = load_cache_file(state_file, STATE_VERSION, {"files": _is_hash_entry}).get("files", {})

    def _is_cached(self, rel: str, st: os.stat_result) -> bool:
        cached = self._entries.get(rel)
        return cached is not None and tuple(cached[:3]) == (st.st_size, st.st_mtime_ns, st.st_ino)

    def _file_hash(self, rel: str, path: Path | str, st: os.stat_result) -> str:
        key = (st.st_size, st.st_mtime_ns, st.st_ino)
        cached = self._entries.get(rel)
        if cached is not None and tuple(cached[:3]) == key:
            return str(cached[3])
        now = time.time_ns()
        digest = md5_file(path)
        if now - st.st_mtime_ns >= RACY_NS:
            self._entries[rel] = [*key, digest]
            self._dirty = True
        elif rel in self._entries:
            del self._entries[rel]
            self._dirty = True
        return digest

    def hash_path(self, rel: str) -> str | None:
        """The hash of file or folder ``rel`` (folders end with "/"); None if missing."""
        path = self.root / rel
        try:
            st = path.stat()
        except FileNotFoundError:
            return None
        except NotADirectoryError:
            return None
        if os.path.isdir(path):
            if not rel.endswith("/"):
                rel += "/"
            files = list(iter_files(path))
            with _progress(rel, [(rel + sub, s) for sub, s, _ in files], self._is_cached) as advance:
                lines = []
                for sub, s, p in files:
                    lines.append(f"{sub}\t{self._file_hash(rel + sub, p, s)}\n")
                    advance(s.st_size)
            return hashlib.md5("".join(lines).encode(), usedforsecurity=False).hexdigest() + ".dir"
        if rel.endswith("/"):
            return None  # declared a folder, found a file: treated as missing
        return self._file_hash(rel, path, st)

    def hash_file(self, key: str, path: str) -> str | None:
        """The hash of one regular file at absolute ``path``, cached under ``key``; None
        when it is missing or not a file. (The code path of `status`: one stat.)"""
        try:
            st = os.stat(path)
        except OSError:
            return None
        if not stat.S_ISREG(st.st_mode):
            return None
        return self._file_hash(key, path, st)

    def hash_tree(self, rel: str) -> dict[str, str | None]:
        """Per-file hashes of ``rel``: ``{rel: md5}`` for a file, one entry per file
        inside a folder, ``{rel: None}`` when missing (so that creating it is a change)."""
        path = self.root / rel
        if path.is_dir():
            prefix = rel if rel.endswith("/") else rel + "/"
            return {prefix + sub: self._file_hash(prefix + sub, p, s) for sub, s, p in iter_files(path)}
        if path.is_file() and not rel.endswith("/"):
            return {rel: self._file_hash(rel, path, path.stat())}
        return {rel: None}

    def forget(self, prefix: str) -> None:
        """Drop cached entries at or under ``prefix`` (after moving new outputs in)."""
        for key in [k for k in self._entries if k == prefix.rstrip("/") or k.startswith(prefix.rstrip("/") + "/")]:
            del self._entries[key]
            self._dirty = True

    def save(self) -> None:
        if not self._dirty or self.state_file is None:
            return
        # Forget files that are gone (old outputs), so the state cannot grow forever.
        self._entries = {k: v for k, v in self._entries.items() if (self.root / k).exists()}
        self._dirty = False
        save_cache_file(self.state_file, {"version": STATE_VERSION, "files": self._entries})


_warned: set[str] = set()


def load_cache_file(path: Path | None, version: int, sections: dict[str, Callable[[Any], bool]] | None = None,
                    **match: object) -> dict[str, Any]:
    """One of the engine's JSON caches, or {} when it is absent, unreadable, of another
    version, or does not match ``match`` (e.g. the environment it was made in): a bad
    cache only makes a run slower. Each of ``sections`` (``files`` by default) comes
    back as a mapping holding only the entries its check accepts (a string key, a value
    of the shape the cache writes): a wrong entry is dropped, so it is recomputed."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("version") != version:
        return {}
    if any(data.get(k) != v for k, v in match.items()):
        return {}
    for name, check in (sections or {"files": lambda _v: True}).items():
        section = data.get(name, {})
        data[name] = ({k: v for k, v in section.items() if isinstance(k, str) and check(v)}
                      if isinstance(section, dict) else {})
    return data


def is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def is_stat(value: object) -> bool:
    """A cached (size, mtime_ns, inode)."""
    return isinstance(value, list) and len(value) == 3 and all(is_int(v) for v in value)


def is_strings(value: object) -> TypeGuard[list[str]]:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _is_hash_entry(value: object) -> bool:
    return isinstance(value, list) and len(value) == 4 and is_stat(value[:3]) and isinstance(value[3], str)


def save_cache_file(path: Path, data: object) -> bool:
    """Write one of the engine's caches atomically. The caches only save time, so a
    read-only or full file system skips the save (said once per process) and leaves
    no temporary file behind; False then."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(data, separators=(",", ":")))
        fault_point("cache-temp-written")
        os.replace(tmp, path)
        return True
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        if "caches" not in _warned:
            _warned.add("caches")
            import logging

            logging.getLogger("pipeline").warning(
                "could not save the engine's cache %s (%s): the next run re-reads what it would have remembered",
                path, exc.strerror or exc)
        return False
