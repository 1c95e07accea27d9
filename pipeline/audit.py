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
watched, but a path is judged where it leads: a symlink outside the project that
points into it (``/tmp/link -> project/params.yaml``, or ``/proc/self/cwd/...``,
which the kernel resolves to the working folder) counts as the project file.

What the check cannot see (each a limit of the audit event, not a policy):

- opens by native code without Python (Arrow's Parquet reader, a C library's
  ``fopen``): their paths come from ``ctx.dep()``, which checks them itself;
- child processes (``subprocess``, ``multiprocessing`` workers, Ray tasks): the
  hook lives in this interpreter only; a stage hands them declared paths;
- ``os.open(name, dir_fd=fd)``: the event carries ``name`` without the folder of
  ``fd``, so the name is judged from the working folder;
- a file descriptor passed in (``open(fd)``) or a path bound before the stage began.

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

    #: The same allowances with every symlink resolved (where the paths lead).
    real_root: str = ""
    real_files: frozenset[str] = frozenset()
    real_folders: tuple[str, ...] = ()

    def refuses(self, path: str) -> bool:
        """Whether opening absolute ``path`` breaks the policy: by the path as written
        inside the project, or, for a path outside it, by where its symlinks lead."""
        if path.startswith(self.root):
            return self._refuses(path, self.root, self.files, self.folders)
        if path.startswith(self.python):  # the interpreter's own files: no symlink into a project
            return False
        real = os.path.realpath(path)
        return real.startswith(self.real_root) and self._refuses(real, self.real_root, self.real_files,
                                                                  self.real_folders)

    @property
    def python(self) -> tuple[str, ...]:
        return tuple(f.rstrip(os.sep) + os.sep for f in _python_folders())

    @staticmethod
    def _refuses(path: str, root: str, files: frozenset[str], folders: tuple[str, ...]) -> bool:
        if path in files or path.startswith(folders) or f"{os.sep}__pycache__{os.sep}" in path:
            return False
        return path != root.rstrip(os.sep)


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
        inside = path.startswith(policy.root)
        real = path if inside else os.path.realpath(path)
        rel = os.path.relpath(real, policy.root if inside else policy.real_root)
        via = "" if inside else f" (through {path})"
        raise UndeclaredFileError(
            f"stage {policy.stage!r} opened {rel!r}{via}, which it does not declare: add it to the stage's deps "
            "(an input), outs (written through ctx.out) or data (a file its code reads)"
        )


def _python_folders() -> list[str]:
    return [p for p in {sys.prefix, sys.exec_prefix, sys.base_prefix} if p]


def make_policy(stage: str, root: str, files: Iterable[str], folders: Iterable[str]) -> OpenPolicy:
    base = os.path.abspath(root).rstrip(os.sep) + os.sep
    norm = [os.path.abspath(f) for f in folders] + _python_folders() + [os.path.join(base, ".pipeline")]
    files = frozenset(os.path.abspath(f) for f in files)
    real_base = os.path.realpath(base).rstrip(os.sep) + os.sep
    return OpenPolicy(
        stage=stage,
        root=base,
        files=files,
        folders=tuple(sorted({f.rstrip(os.sep) + os.sep for f in norm})),
        real_root=real_base,
        real_files=frozenset(os.path.realpath(f) for f in files),
        real_folders=tuple(sorted({os.path.realpath(f).rstrip(os.sep) + os.sep for f in norm})),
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
