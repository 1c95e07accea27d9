"""File helpers shared by the libraries: content hashes, deterministic JSON, fault points.

One definition each, so that every checksum the project records (a wheel's
sha256, a stored table's checksum, a training input's provenance) is computed the
same way. The engine hashes with its own code (pipeline/hashing.py): it imports
nothing of the application.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
from pathlib import Path
from typing import Any

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of one file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def content_hash(*paths: str | Path) -> str:
    """Hex SHA-256 over the content of files and folders, independent of where they
    lie: each file contributes its name (a folder's files: their path relative to the
    folder, in sorted order) and its bytes."""
    digest = hashlib.sha256()
    for path in map(Path, paths):
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for f in files:
            rel = f.relative_to(path) if path.is_dir() else Path(f.name)
            digest.update(str(rel).encode() + b"\0")
            with open(f, "rb") as fh:
                while chunk := fh.read(_CHUNK):
                    digest.update(chunk)
            digest.update(b"\0")
    return digest.hexdigest()


def write_json(obj: Any, path: str | Path, *, indent: int | None = 2, sort_keys: bool = False) -> None:
    """``obj`` as indented JSON (``indent=None``: one line) with a final newline: the one
    writer of the project's JSON files (keys in the order given, or sorted with ``sort_keys``)."""
    Path(path).write_text(json.dumps(obj, indent=indent, sort_keys=sort_keys) + "\n", encoding="utf-8")


#: The environment variable that names a fault point (the engine reads the same one).
FAULT_ENV = "PIPELINE_FAULT"


def fault_point(name: str) -> None:
    """Crash here, as a power cut would, when ``$PIPELINE_FAULT`` names this point.

    The libraries' write steps are named like the engine's (pipeline/faults.py), so that
    one test harness can SIGKILL a process between any two writes and check what is left.
    A no-op otherwise (one environment lookup).
    """
    if os.environ.get(FAULT_ENV) == name:
        os.kill(os.getpid(), signal.SIGKILL)
