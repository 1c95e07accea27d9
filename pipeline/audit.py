"""While a stage runs, every file it opens inside the project must be declared.

The lock can only track what the stage list declares, so an undeclared read is a
silent staleness bug and an undeclared write bypasses the atomic swap. The engine
therefore watches the ``open`` audit event (:pep:`578`; raised by ``open()``,
``io.open_code()`` for imports, ``os.open``) for the duration of a stage body and
refuses an open of a project file that is none of: a declared dep (or inside a
declared folder dep), a declared data file, a file of the stage's code closure,
the stage's temporary outputs, a file named by one of its path params, the engine's
own state folder, a ``__pycache__`` folder, or the Python installation (a virtual
environment may live inside the project). Files outside the project are not
watched. Native code that opens files without Python (Arrow's Parquet reader) is
not seen: its paths come from ``ctx.dep()``, which checks them itself.

An audit hook cannot be removed, so one hook is installed once per process and
consults the policy of the stage that is running (none outside a stage). The
refused open raises :class:`UndeclaredFileError` inside the stage, which then
fails with the file named.
"""
from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from pipeline.errors import PipelineError

#: PIPELINE_OPEN_CHECK=off disables the check (e.g. to debug a stage by hand).
ENV = "PIPELINE_OPEN_CHECK"


class UndeclaredFileError(PipelineError, PermissionError):
    """A stage opened a project file its declaration does not cover."""


@dataclass(frozen=True)
class OpenPolicy:
    stage: str
    root: str
    #: Absolute files the stage may open.
    files: frozenset[str]
    #: Absolute folders (with a trailing separator) whose content it may open.
    folders: tuple[str, ...]

    def refuses(self, path: str) -> bool:
        if not path.startswith(self.root):
            return False
        if path in self.files or path.startswith(self.folders) or f"{os.sep}__pycache__{os.sep}" in path:
            return False
        return path != self.root.rstrip(os.sep)


_lock = threading.Lock()
_active: OpenPolicy | None = None
_installed = False
_inside = threading.local()


def _hook(event: str, args: tuple[object, ...]) -> None:
    if event != "open" or _active is None or getattr(_inside, "busy", False):
        return
    target = args[0] if args else None
    if isinstance(target, int) or target is None:
        return
    policy = _active
    _inside.busy = True  # os.path calls below must not re-enter the check
    try:
        path = os.path.abspath(os.fsdecode(target))  # type: ignore[arg-type]
        refused = policy.refuses(path)
    finally:
        _inside.busy = False
    if refused:
        rel = os.path.relpath(path, policy.root)
        raise UndeclaredFileError(
            f"stage {policy.stage!r} opened {rel!r}, which it does not declare: add it to the stage's deps "
            "(an input), outs (written through ctx.out) or data (a file its code reads)"
        )


def _python_folders() -> list[str]:
    return [p for p in {sys.prefix, sys.exec_prefix, sys.base_prefix} if p]


def make_policy(stage: str, root: str, files: Iterable[str], folders: Iterable[str]) -> OpenPolicy:
    base = os.path.abspath(root).rstrip(os.sep) + os.sep
    norm = [os.path.abspath(f) for f in folders] + _python_folders() + [os.path.join(base, ".pipeline")]
    return OpenPolicy(
        stage=stage,
        root=base,
        files=frozenset(os.path.abspath(f) for f in files),
        folders=tuple(sorted({f.rstrip(os.sep) + os.sep for f in norm})),
    )


@contextmanager
def watching(policy: OpenPolicy) -> Iterator[None]:
    """Check every open against ``policy`` until the block ends."""
    global _active, _installed
    if os.environ.get(ENV, "").lower() in ("off", "0", "no"):
        yield
        return
    with _lock:
        if not _installed:
            sys.addaudithook(_hook)
            _installed = True
        previous, _active = _active, policy
    try:
        yield
    finally:
        _active = previous
