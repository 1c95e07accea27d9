"""The contract between the engine and the stages.

A stage is declared by a :class:`StageSpec` (pure data, cheap to import: the
no-op path of the engine reads only these) and implemented by a function
``run(ctx: StageContext) -> None`` named by ``StageSpec.entry``, imported only
when the stage actually runs.

The engine hands the stage a :class:`StageContext`: the effective params, the
project root, and ``ctx.out(path)``, the *temporary* place where a declared
output must be written. The engine moves the temporary outputs into place only
after ``run`` returned, so a crash never replaces a good output. Independent work
items (one per scene) go through ``ctx.map(fn, items, shared=...)``, which runs them
on the run's executor (pipeline/executor.py) and returns the results in item order.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from pipeline.executor import Executor

R = TypeVar("R")


@dataclass(frozen=True)
class Plot:
    """A plot among a stage's outputs, with how DVC draws it when it is a data table
    (CSV/JSON): the columns on the x and y axes and a DVC template (``linear``,
    ``scatter``, ``bar_horizontal``, ...). An image plot needs only its path."""

    path: str
    x: str | None = None
    y: str | None = None
    template: str | None = None

    def dvc_options(self) -> dict[str, str]:
        return {k: v for k, v in (("x", self.x), ("y", self.y), ("template", self.template)) if v is not None}


@dataclass(frozen=True)
class StageSpec:
    name: str
    #: "module:function" of the stage body, imported lazily.
    entry: str
    #: Files or folders (relative to the project root) the stage reads.
    deps: tuple[str, ...] = ()
    #: Files or folders the stage writes; each must be written through ctx.out().
    #: A folder is declared with a trailing "/" ("data/kg/").
    outs: tuple[str, ...] = ()
    #: Dotted keys of params.yaml whose values the stage depends on ("extract.near_gap").
    params: tuple[str, ...] = ()
    #: Dotted params keys whose value names an input file or folder (relative to the
    #: project root, or absolute; null = none): hashed like deps, so editing the
    #: files a param points at makes the stage stale, not only changing the path.
    path_params: tuple[str, ...] = ()
    #: Extra source files or folders whose content is the stage's code. The engine
    #: derives the Python closure of ``entry`` from its imports by itself; list here
    #: only what no import reaches.
    code: tuple[str, ...] = ()
    #: Non-Python project files the stage's code reads (type lists, templates):
    #: hashed like code, and the only project files besides code, deps and outs that
    #: a stage may open.
    data: tuple[str, ...] = ()
    #: Outs that carry their content over from run to run (an append-only store, like
    #: DVC's ``persist``): before the stage runs, the engine fills the temporary copy
    #: with the current content (read-only files as hard links, others as copies), so
    #: the stage adds to it; the swap and the lock stay atomic. Such a stage must be
    #: idempotent (run again on its own output with the same inputs, it adds nothing:
    #: a run killed after the swap but before the lock is simply redone), and must
    #: replace a read-only file of the out, never write into it (it is shared with the
    #: current output until the swap).
    persist: tuple[str, ...] = ()
    #: Outputs (among outs, or inside an out folder) that are metrics JSON files.
    metrics: tuple[str, ...] = ()
    #: Outputs that are plots (for dvc.yaml): a path, or a :class:`Plot` naming its axes.
    plots: tuple[str | Plot, ...] = ()
    #: One line for `pipeline dag` / docs.
    description: str = ""

    @property
    def plot_entries(self) -> tuple[Plot, ...]:
        return tuple(p if isinstance(p, Plot) else Plot(p) for p in self.plots)


@dataclass
class StageContext:
    """What a stage body gets. Build one by hand in tests: ``StageContext(root, params, {})``."""

    root: Path
    #: The full effective params (params.yaml + -P overrides), nested dicts.
    params: Mapping[str, Any]
    #: declared out (relative path) -> temporary absolute path to write it to.
    out_paths: dict[str, Path] = field(default_factory=dict)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("pipeline.stage"))
    #: The hash of the stage's code (closure of its entry module, declared data, the
    #: versions of the third-party packages it imports): the one the lock holds, for
    #: provenance records. None on a hand-built context.
    code_hash: str | None = None
    #: Where ``map`` runs work items: the run's executor under the engine (local
    #: threads, or a Ray cluster); None on a hand-built context (this process).
    executor: Executor | None = None
    #: The local executor's threads or processes: the run's choice (``pipeline run
    #: --workers``, ``PIPELINE_WORKERS``), no param; 1 on a hand-built context.
    workers: int = 1

    def map(self, fn: Callable[..., R], items: Iterable[Any], *, shared: Mapping[str, Any] | None = None,
            workers: int | None = None, progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
            processes: bool = False) -> list[R]:
        """``[fn(item, **shared) for item in items]``, run on the run's executor.

        ``fn`` is a pure module-level function (an executor may run it in other
        processes or on other machines, importing it by name); ``items`` are the
        independent work items (one per scene), ``shared`` the inputs every call
        reads (sent once per machine, not once per item). The results are in the
        order of ``items`` whatever the executor; it writes nothing: the stage
        assembles the results and writes its outs through ``out()``. The local
        executor runs them on the run's :attr:`workers` threads (``workers``: another
        count; a cluster schedules by its own CPUs), or processes with
        ``processes=True`` (for pure-Python work, which threads would run one at a
        time under the GIL; ``shared`` is then sent once per process);
        ``progress`` wraps the in-order iterator of results (a progress bar).
        """
        from pipeline.executor import LocalExecutor

        executor = self.executor if self.executor is not None else LocalExecutor()
        return executor.map(fn, list(items), dict(shared or {}), self._workers(workers), progress,
                            processes=processes)

    def imap(self, fn: Callable[..., R], items: Iterable[Any], *, shared: Mapping[str, Any] | None = None,
             workers: int | None = None, progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
             processes: bool = False, window: int | None = None) -> Iterator[R]:
        """``map`` as a stream: an iterator of the results in the order of ``items``, each
        yielded as soon as it and those before it are done, with at most ``window`` items
        started and not yet yielded (default: two per worker, or per CPU of a cluster).
        A stage that writes each result away as it comes (one scene's rows into a Parquet
        file) holds a bounded number of them, however many items there are. The
        arguments are those of :meth:`map`; reading the iterator to its end runs them all,
        and dropping it early cancels the items not started."""
        from pipeline.executor import LocalExecutor

        executor = self.executor if self.executor is not None else LocalExecutor()
        return executor.imap(fn, list(items), dict(shared or {}), self._workers(workers), progress,
                             processes=processes, window=window)

    def _workers(self, workers: int | None) -> int:
        return max(int(self.workers if workers is None else workers), 1)

    def dep(self, rel: str) -> Path:
        """Absolute path of an input (deps are read in place)."""
        return self.root / rel

    def out(self, rel: str) -> Path:
        """Absolute temporary path for the declared output ``rel``.

        Without the engine (tests, library use) it is the final path itself.
        The parent folder exists; for a folder output the folder itself exists.
        A file inside a declared folder out ("data/kg/metrics.json" under
        "data/kg/") maps to the same place inside that folder's temporary copy.
        """
        path = self.out_paths.get(rel)
        if path is None:
            path = self._inside_folder_out(rel)
        if path is None:
            path = self.root / rel
        if rel.endswith("/"):
            path.mkdir(parents=True, exist_ok=True)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _inside_folder_out(self, rel: str) -> Path | None:
        for declared, temp in self.out_paths.items():
            if declared.endswith("/") and rel.startswith(declared):
                return temp / rel[len(declared):]
        return None

    def param(self, dotted: str) -> Any:
        """The value of the params key ``dotted`` (a section is a mapping). No default:
        each key's default is params.yaml's, which the engine checked before the run."""
        node: Any = self.params
        for key in dotted.split("."):
            if not isinstance(node, Mapping) or key not in node:
                raise KeyError(f"params.yaml has no key {dotted!r}")
            node = node[key]
        return node
