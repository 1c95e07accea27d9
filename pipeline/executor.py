"""Where a stage's independent work items run: the executors behind ``ctx.map``.

A stage that has many independent pieces of work (one per scene) hands them to
``ctx.map(fn, items, shared=...)``: ``fn`` is a pure, module-level function called
as ``fn(item, **shared)`` once per item, ``shared`` holds the inputs every call
reads (the scene tables), and the results come back as a list in the order of
``items``, whichever executor ran them and in whatever order they finished. The
executor never writes an output: the stage assembles the results and writes its
outs through ``ctx.out`` as always, and the engine installs them atomically.

Two executors:

- ``local`` (the default): this process, serially or on ``workers`` threads (the
  kernels the stages call release the GIL); or, when the stage asks for
  ``processes=True`` (pure-Python work, which threads would run one at a time under
  the GIL), on a pool of ``workers`` processes of this machine, each given
  ``shared`` once.
- ``ray``: tasks on a Ray cluster (pipeline/ray_executor.py): an existing one at
  ``--address HOST:PORT``, or a Ray instance started on this machine for the run.

Which executor runs a stage, and on how many local workers, is chosen per run
(``pipeline run --executor``, ``--workers``, ``PIPELINE_EXECUTOR``,
``PIPELINE_RAY_ADDRESS``, ``PIPELINE_WORKERS``), is no param and is not in the lock: it
never changes a result, so it never makes a stage stale.

This module imports nothing beyond the standard library: the no-op run imports it.
"""
from __future__ import annotations

import importlib
import os
import pickle
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from pipeline.errors import PipelineError

if TYPE_CHECKING:
    from concurrent.futures import Future

T = TypeVar("T")
R = TypeVar("R")

#: Wraps the in-order iterator of results (e.g. a progress bar); must yield them all.
Progress = Callable[[Iterable[Any]], Iterable[Any]]

EXECUTOR_ENV = "PIPELINE_EXECUTOR"
ADDRESS_ENV = "PIPELINE_RAY_ADDRESS"
WORKERS_ENV = "PIPELINE_WORKERS"
KINDS = ("local", "ray")
#: the most local workers a run takes (threads or processes of this machine)
MAX_WORKERS = 256
RAY_INSTALL_HINT = "pip install '.[ray]' (or pip install 'ray>=2.40')"


class ExecutorError(PipelineError):
    """The executor cannot run the work: bad choice, Ray missing, the cluster gone."""


class Executor(Protocol):
    """What ``ctx.map`` runs on."""

    name: str

    def map(self, fn: Callable[..., R], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
            progress: Progress | None, processes: bool = False) -> list[R]:
        """``[fn(item, **shared) for item in items]``, computed wherever the executor runs work
        (``processes``: the stage's work holds the GIL, so local workers must be processes)."""
        ...

    def close(self) -> None:
        """Release what the executor holds (threads, a Ray connection or instance)."""
        ...

    def imap(self, fn: Callable[..., R], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
             progress: Progress | None, processes: bool = False, window: int | None = None) -> Iterator[R]:
        """``map`` as a stream: the results one by one in item order, each as soon as it and
        those before it are done, with at most ``window`` items started and not yet yielded
        (default :data:`WINDOW_PER_WORKER` per worker), so the caller can write each away
        and hold a bounded number of them whatever the number of items."""
        ...


@dataclass(frozen=True)
class ExecutorChoice:
    """The executor a run uses: ``local``, or ``ray`` at ``address`` (None: a Ray
    instance started on this machine for the run); ``workers``: the threads or
    processes of the local executor (a cluster schedules by its own CPUs)."""

    kind: str = "local"
    address: str | None = None
    workers: int = 1

    def describe(self) -> str:
        if self.kind != "ray":
            return self.kind
        return f"ray at {self.address}" if self.address else "ray (a local instance for this run)"


def choose_executor(kind: str | None = None, address: str | None = None, workers: int | None = None,
                    environ: Mapping[str, str] | None = None) -> ExecutorChoice:
    """The executor from the command line (``kind``, ``address``, ``workers``; None = not
    given), falling back on ``PIPELINE_EXECUTOR``, ``PIPELINE_RAY_ADDRESS`` and
    ``PIPELINE_WORKERS`` (default: the CPUs this process may use).

    An address given on the command line selects ``ray`` by itself; the address
    from the environment is used only when the executor is ``ray``."""
    env = os.environ if environ is None else environ
    place = _choose_place(kind, address, env)
    return ExecutorChoice(place.kind, place.address, choose_workers(workers, env))


def choose_workers(given: int | None, env: Mapping[str, str]) -> int:
    """The run's local workers: ``given`` (``--workers``), else ``PIPELINE_WORKERS``, else
    the CPUs this process may use (at most :data:`MAX_WORKERS`)."""
    if given is None:
        text = env.get(WORKERS_ENV, "").strip()
        if not text:
            return max(1, min(_usable_cpus(), MAX_WORKERS))
        if not text.isdigit():
            raise ExecutorError(f"{WORKERS_ENV}: {text!r} is not a number of workers (1 to {MAX_WORKERS})")
        given, where = int(text), WORKERS_ENV
    else:
        where = "--workers"
    if not 1 <= given <= MAX_WORKERS:
        raise ExecutorError(f"{where}: {given} workers: expected 1 to {MAX_WORKERS}")
    return given


def _usable_cpus() -> int:
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def _choose_place(kind: str | None, address: str | None, env: Mapping[str, str]) -> ExecutorChoice:
    if kind is None and address is not None:
        kind = "ray"
    where = "--executor"
    if kind is None:
        kind, where = env.get(EXECUTOR_ENV) or "local", EXECUTOR_ENV
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise ExecutorError(f"{where}: unknown executor {kind!r} (choose one of: {', '.join(KINDS)})")
    if kind == "local":
        if address is not None:
            raise ExecutorError(f"--address {address} is for the ray executor, not {where}=local")
        return ExecutorChoice("local")
    if address is None:
        address = env.get(ADDRESS_ENV) or None
        where = ADDRESS_ENV
    else:
        where = "--address"
    if address is not None:
        address = check_address(address, where)
    return ExecutorChoice("ray", address)


def check_address(address: str, where: str = "--address") -> str:
    """``HOST:PORT`` of a Ray cluster's head (its GCS), as ``ray start --head`` prints it."""
    address = address.strip()
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or "/" in address:
        raise ExecutorError(f"{where}: {address!r} is not a Ray cluster address HOST:PORT (e.g. 10.0.0.5:6379)")
    return address


def function_ref(fn: Callable[..., Any]) -> tuple[str, str]:
    """(module, qualified name) of a module-level function, the way another process
    imports it; an error naming the function for a lambda, a closure or a method of
    an instance (an executor on other machines cannot ship those by name)."""
    module, qualname = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
    if not module or not qualname or "<" in qualname:
        raise ExecutorError(
            f"ctx.map needs a module-level function, not {fn!r}: define it at the top of a module "
            "and pass the inputs it needs as shared= and items"
        )
    target: Any = importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part, None)
    if target is not fn:
        raise ExecutorError(f"ctx.map: {module}.{qualname} does not name {fn!r}; pass a module-level function")
    return module, qualname


class LocalExecutor:
    """This process: serially, or on ``workers`` threads; with ``processes=True`` on a
    pool of ``workers`` processes (:func:`map_processes`). Results in item order."""

    name = "local"

    def map(self, fn: Callable[..., R], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
            progress: Progress | None, processes: bool = False) -> list[R]:
        module, qualname = function_ref(fn)  # the same rule as on a cluster, so a stage that runs here runs there
        kwargs = dict(shared)
        if workers > 1 and len(items) > 1:
            if processes:
                return map_processes(module, qualname, items, kwargs, workers, progress)
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=workers) as pool:
                in_order = pool.map(lambda item: fn(item, **kwargs), items)
                return list(progress(in_order) if progress else in_order)
        return [fn(item, **kwargs) for item in (progress(items) if progress else items)]

    def close(self) -> None:
        pass

    def imap(self, fn: Callable[..., R], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
             progress: Progress | None, processes: bool = False, window: int | None = None) -> Iterator[R]:
        module, qualname = function_ref(fn)
        kwargs = dict(shared)
        ahead = stream_window(workers, window)
        stream: Iterator[R]
        if workers > 1 and len(items) > 1:
            if processes:
                stream = imap_processes(module, qualname, items, kwargs, workers, ahead)
            else:
                stream = imap_threads(fn, items, kwargs, workers, ahead)
        else:
            stream = (fn(item, **kwargs) for item in items)
        return iter(progress(stream)) if progress else stream


# --------------------------------------------------------------------------- ordered streams

#: Items a stream keeps started ahead of the result it yields next, per worker: the
#: workers stay busy while the caller writes a result away, and the reorder buffer
#: (results done but waiting for an earlier one) never holds more than this many.
WINDOW_PER_WORKER = 2


def stream_window(workers: int, window: int | None = None) -> int:
    """The reorder window of a stream on ``workers`` workers (``window``: the caller's own)."""
    if window is not None:
        if int(window) < 1:
            raise ExecutorError(f"ctx.imap: window must be at least 1, not {window!r}")
        return int(window)
    return WINDOW_PER_WORKER * max(int(workers), 1)


def ordered_window(submit: Callable[[Any], Future[R]], items: Sequence[Any], window: int) -> Iterator[R]:
    """``submit(item).result()`` for every item, in item order, with at most ``window``
    items submitted and not yet yielded; the ones still pending are cancelled when the
    stream fails or its caller stops reading."""
    from collections import deque

    pending: deque[Future[R]] = deque()
    started = 0
    try:
        for _ in range(len(items)):
            while started < len(items) and len(pending) < window:
                pending.append(submit(items[started]))
                started += 1
            yield pending.popleft().result()
    finally:
        for future in pending:
            future.cancel()


def imap_threads(fn: Callable[..., R], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
                 window: int) -> Iterator[R]:
    """``fn(item, **shared)`` on ``workers`` threads of this process, streamed in item order."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=min(workers, len(items)))
    try:
        yield from ordered_window(lambda item: pool.submit(fn, item, **shared), items, window)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def imap_processes(module: str, qualname: str, items: Sequence[Any], shared: Mapping[str, Any], workers: int,
                   window: int) -> Iterator[Any]:
    """:func:`map_processes` as a stream in item order (``window``: :func:`ordered_window`).
    The shared inputs are pickled here, before the first item runs, so inputs that cannot
    travel fail the call itself."""
    try:
        payload = pickle.dumps(dict(shared), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:
        raise ExecutorError(f"ctx.imap(processes=True) of {module}.{qualname}: the shared inputs cannot be sent to "
                            f"other processes: {type(exc).__name__}: {exc}") from None
    return _stream_processes(module, qualname, items, payload, workers, window)


def _stream_processes(module: str, qualname: str, items: Sequence[Any], payload: bytes, workers: int,
                      window: int) -> Iterator[Any]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=min(workers, len(items)),
                               mp_context=multiprocessing.get_context(start_method()),
                               initializer=_start_worker,
                               initargs=(os.getpid(), list(sys.path), module, qualname, payload))
    try:
        yield from ordered_window(lambda item: pool.submit(_run_in_worker, item), items, window)
    except BrokenProcessPool as exc:
        pool.shutdown(wait=True, cancel_futures=True)
        raise ExecutorError(f"a process of the local pool died (or could not start) while running "
                            f"{module}.{qualname} ({exc}); "
                            "the stage failed and none of its outputs was replaced") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- the local process pool

def start_method() -> str:
    """How the pool starts its processes: a fresh interpreter each (forked from a clean
    server process where the platform has one), never a fork of the driver, whose
    threads (Arrow's pools, a progress bar, the engine's watchers) a fork would copy
    mid-flight."""
    import multiprocessing

    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


#: The pool process's function and shared inputs, set once by :func:`_start_worker`.
_worker: dict[str, Any] = {}


def _start_worker(driver: int, path: list[str], module: str, qualname: str, shared: bytes) -> None:
    """A pool process's start: a watch that ends it with the driver (a killed driver
    cleans up nothing), the driver's import path first (so it imports the same code),
    the function by name, and the shared inputs unpickled once for all its items."""
    from pipeline.deathwatch import exit_with

    exit_with(driver)
    sys.path[:] = path + [p for p in sys.path if p not in path]
    target: Any = importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part)
    _worker["fn"] = target
    _worker["shared"] = pickle.loads(shared)


def _run_in_worker(item: Any) -> Any:
    return _worker["fn"](item, **_worker["shared"])


def map_processes(module: str, qualname: str, items: Sequence[Any], shared: Mapping[str, Any], workers: int,
                  progress: Progress | None) -> list[Any]:
    """``module.qualname(item, **shared)`` for every item on ``workers`` processes of this
    machine, results in item order.

    ``shared`` is pickled once here and sent once to each process (its initializer
    unpickles it), not once per item; an item and its result travel per task. The
    function is pure, so where an item ran never changes its result. An exception
    raised by the function reaches the caller as itself; a process that dies (killed,
    out of memory) fails the map with an :class:`ExecutorError`, and the items not
    started are cancelled."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    try:
        payload = pickle.dumps(dict(shared), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:
        raise ExecutorError(f"ctx.map(processes=True) of {module}.{qualname}: the shared inputs cannot be sent to "
                            f"other processes: {type(exc).__name__}: {exc}") from None
    # Each worker ends with this process (the forkserver ends once its workers have).
    pool = ProcessPoolExecutor(max_workers=min(workers, len(items)),
                               mp_context=multiprocessing.get_context(start_method()),
                               initializer=_start_worker,
                               initargs=(os.getpid(), list(sys.path), module, qualname, payload))
    try:
        in_order = pool.map(_run_in_worker, items)
        results = list(progress(in_order) if progress else in_order)
    except BrokenProcessPool as exc:
        pool.shutdown(wait=True, cancel_futures=True)
        raise ExecutorError(f"a process of the local pool died (or could not start) while running "
                            f"{module}.{qualname} ({exc}); "
                            "the stage failed and none of its outputs was replaced") from None
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results
