"""The ``ray`` executor: the items of ``ctx.map`` as tasks on a Ray cluster.

Connected lazily, on the first ``map`` of a run, to the cluster at ``address``
(``ray start --head`` on one machine, ``ray start --address HEAD:PORT`` on the
others), or, without an address, to a Ray instance it starts on this machine for
the run and stops at its end.

Data movement: every value of ``shared`` is put in the object store once per map
(``ray.put``), so each node fetches it once, however many of its tasks read it;
a worker process deserializes it once (Arrow tables and numpy arrays are read in
place from the node's shared memory). A task gets its item and the references,
imports ``fn`` by name with the project root first on ``sys.path``, and returns
``fn``'s result (Arrow tables, numpy arrays, small records) to the driver, which
hands the results to the stage in item order.

Faults: a task whose worker process dies (killed, out of memory) or whose node
goes away is retried by Ray (``MAX_RETRIES``); ``fn`` is pure, so the retry gives
the same bytes. An exception raised by ``fn`` is not retried (it would raise
again): an input error reaches the engine as itself, a bug with the remote
traceback. When the head (the GCS at ``address``) stops answering for
``lost_after_s`` seconds mid-stage, or Ray gives up on a task, the stage fails
with an :class:`~pipeline.executor.ExecutorError` naming the address; the engine
then replaces no output and leaves the lock as it was.
"""
from __future__ import annotations

import importlib
import logging
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import is_user_error
from pipeline.executor import RAY_INSTALL_HINT, ExecutorError, Progress, function_ref, stream_window

log = logging.getLogger("pipeline.executor")

#: Retries of a task whose worker process or node died (not of exceptions fn raises).
MAX_RETRIES = 3
#: How long the head may be unreachable mid-stage before the stage fails (seconds).
LOST_AFTER_ENV = "PIPELINE_RAY_LOST_AFTER_S"
LOST_AFTER_S = 15.0
#: How often the driver looks at its tasks and, while none finishes, at the head.
POLL_S = 0.5
#: How long the head may take to answer before a run gives up connecting (seconds).
CONNECT_S = 5.0


class ClusterLostError(ExecutorError):
    """The Ray cluster went away while a stage ran on it."""


@dataclass(frozen=True)
class MapStats:
    """What one ``map`` cost on the cluster (for the log and benchmarks/scale_ray.py)."""

    tasks: int
    cpus: float
    wall_s: float
    #: Seconds inside ``fn``, summed over the tasks.
    work_s: float
    #: Seconds the workers spent fetching and deserializing the shared inputs.
    fetch_s: float
    #: Seconds to put the shared inputs in the object store.
    put_s: float

    @property
    def overhead_ms_per_task(self) -> float:
        """CPU time per task not spent in ``fn``: scheduling, transfers, (de)serializing, idle tail."""
        return 1000.0 * max(self.wall_s * self.cpus - self.work_s, 0.0) / max(self.tasks, 1)


# --------------------------------------------------------------------------- worker side

_shared_cache: dict[str, Any] = {}


def _shared_values(refs: Sequence[tuple[str, Any]]) -> tuple[dict[str, Any], float]:
    """The shared inputs of a map, fetched once per worker process (and so once per
    node from the object store); the last map's stay cached for its other tasks."""
    key = tuple(ref.hex() for _, ref in refs)
    if _shared_cache.get("key") != key:
        import ray

        t0 = time.perf_counter()
        values = ray.get([ref for _, ref in refs]) if refs else []
        _shared_cache.clear()
        _shared_cache.update(key=key, values={name: v for (name, _), v in zip(refs, values)})
        return _shared_cache["values"], time.perf_counter() - t0
    return _shared_cache["values"], 0.0


def run_item(module: str, qualname: str, root: str, item: Any,
             shared: Sequence[tuple[str, Any]]) -> tuple[Any, float, float]:
    """One task: ``fn(item, **shared)`` with ``fn`` imported by name from the project
    (its root first on sys.path, as in the driver); returns (result, work s, fetch s)."""
    if root not in sys.path:
        sys.path.insert(0, root)
    target: Any = importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part)
    values, fetch_s = _shared_values(shared)
    t0 = time.perf_counter()
    result = target(item, **values)
    return result, time.perf_counter() - t0, fetch_s


# --------------------------------------------------------------------------- driver side

def _lost_after_s() -> float:
    try:
        return float(os.environ.get(LOST_AFTER_ENV, "") or LOST_AFTER_S)
    except ValueError:
        raise ExecutorError(f"{LOST_AFTER_ENV}={os.environ[LOST_AFTER_ENV]!r} is not a number of seconds") from None


def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def connect_error(where: str, exc: BaseException) -> str:
    """The one line for a failed ``ray.init``. Ray's version check says which Ray and
    Python the cluster and this process run over several lines: both pairs are kept."""
    import re

    text = str(exc).strip()
    versions = re.findall(r"Ray: (\S+)\s+Python: (\S+)", text)
    if text.startswith("Version mismatch") and len(versions) == 2:
        (ray_there, py_there), (ray_here, py_here) = versions
        return (f"cannot connect to the Ray cluster at {where}: version mismatch: the cluster runs Ray {ray_there} "
                f"on Python {py_there}, this process Ray {ray_here} on Python {py_here} (install the cluster's "
                f"versions here, pip install 'ray=={ray_there}', or start the cluster with this environment's)")
    first = text.splitlines()[0] if text else ""
    return (f"cannot connect to the Ray cluster at {where}: {type(exc).__name__}: {first} "
            "(is `ray start --head` running there, and is this machine given the cluster's token?)")


class RayExecutor:
    """``map`` as Ray tasks; see the module docstring."""

    name = "ray"

    def __init__(self, address: str | None, root: Path) -> None:
        self.address = address
        self.root = Path(root)
        self.lost_after_s = _lost_after_s()
        self.last_map: MapStats | None = None
        self._ray: Any = None
        self._task: Any = None
        self._gcs: tuple[str, int] | None = None
        self._broken: ExecutorError | None = None
        self._guard: Any = None

    @property
    def where(self) -> str:
        if self.address:
            return self.address
        return f"{self._gcs[0]}:{self._gcs[1]} (the local instance)" if self._gcs else "the local instance"

    def _connect(self) -> Any:
        if self._broken is not None:
            raise self._broken
        if self._ray is not None:
            return self._ray
        try:
            ray: Any = importlib.import_module("ray")
        except ImportError as exc:
            raise ExecutorError(f"--executor ray needs Ray ({exc}): {RAY_INSTALL_HINT}") from None
        # No usage report leaves the machine unless the user asked for it.
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        options: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.WARNING}
        t0 = time.perf_counter()
        if self.address:
            # ray.init retries an address where nothing answers for minutes: look first.
            host, _, port = self.address.rpartition(":")
            while not _reachable(host.strip("[]"), int(port)):
                if time.perf_counter() - t0 > CONNECT_S:
                    self._broken = ExecutorError(
                        f"cannot reach the Ray cluster at {self.address}: nothing answers there (start it with "
                        f"`ray start --head --port={port}` on {host}, or pass the address it printed)"
                    )
                    raise self._broken
                time.sleep(0.5)
        try:
            if self.address:
                ray.init(address=self.address, **options)
            else:
                ray.init(address="local", include_dashboard=False, **options)
        except Exception as exc:
            self._broken = ExecutorError(connect_error(self.address or "a new local instance", exc))
            raise self._broken from None
        self._ray = ray
        self._start_guard()
        if self.address:
            host, _, port = self.address.rpartition(":")
        else:
            host, _, port = str(ray.get_runtime_context().gcs_address).rpartition(":")
        self._gcs = (host.strip("[]"), int(port))
        self._task = ray.remote(run_item).options(max_retries=MAX_RETRIES, retry_exceptions=False, num_cpus=1)
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        log.info("executor: ray at %s, %d node(s), %g CPUs (connected in %.1f s)", self.where, len(nodes),
                 ray.cluster_resources().get("CPU", 0), time.perf_counter() - t0)
        return ray

    def map(self, fn: Callable[..., Any], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
            progress: Progress | None, processes: bool = False) -> list[Any]:
        module, qualname = function_ref(fn)
        del workers, processes  # the cluster schedules by its own CPUs; every task runs in a worker process
        ray = self._connect()
        if not items:
            return []
        t0 = time.perf_counter()
        try:
            shared_refs = [(name, ray.put(value)) for name, value in shared.items()]
        except Exception as exc:
            raise self._failure(f"could not store the shared inputs ({', '.join(shared)})", exc) from None
        put_s = time.perf_counter() - t0
        root = str(self.root)
        refs = [self._task.remote(module, qualname, root, item, shared_refs) for item in items]
        stats = {"work": 0.0, "fetch": 0.0}
        try:
            in_order = self._in_order(refs, items, f"{module}.{qualname}", stats)
            results = list(progress(in_order) if progress else in_order)
        except BaseException:
            self._cancel(refs)
            raise
        cpus = float(ray.cluster_resources().get("CPU", 1.0)) if self._broken is None else 1.0
        self.last_map = MapStats(tasks=len(items), cpus=cpus, wall_s=time.perf_counter() - t0,
                                 work_s=stats["work"], fetch_s=stats["fetch"], put_s=put_s)
        s = self.last_map
        log.info("ray: %d tasks of %s in %.2f s on %g CPUs (work %.2f s, shared inputs put %.2f s, fetched %.2f s); "
                 "overhead %.1f ms/task", s.tasks, qualname, s.wall_s, s.cpus, s.work_s, s.put_s, s.fetch_s,
                 s.overhead_ms_per_task)
        return results

    def _in_order(self, refs: list[Any], items: Sequence[Any], what: str,
                  stats: dict[str, float]) -> Iterator[Any]:
        """The results in item order, as soon as each and those before it are done;
        while none finishes, check that the head still answers. A result's reference
        is dropped once fetched, so the cluster's object stores do not keep them all."""
        ray = self._ray
        position = {ref: i for i, ref in enumerate(refs)}
        done = [False] * len(refs)
        pending = list(refs)
        down_since: float | None = None
        nxt = 0
        while nxt < len(refs):
            ready: list[Any] = []
            if pending:
                try:
                    ready, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_S, fetch_local=False)
                except Exception as exc:
                    raise self._failure(f"lost track of its tasks running {what}", exc) from None
            for ref in ready:
                done[position.pop(ref)] = True
            progressed = False
            while nxt < len(refs) and done[nxt]:
                value, work_s, fetch_s = self._fetch(refs[nxt], items[nxt], what)
                refs[nxt] = None
                stats["work"] += work_s
                stats["fetch"] += fetch_s
                nxt += 1
                progressed = True
                yield value
            if ready or progressed:
                down_since = None
                continue
            down_since = self._check_head(down_since, what)

    def _fetch(self, ref: Any, item: Any, what: str) -> tuple[Any, float, float]:
        ray = self._ray
        exceptions = ray.exceptions
        down_since: float | None = None
        while True:
            try:
                result: tuple[Any, float, float] = ray.get(ref, timeout=max(POLL_S, 5.0))
                return result
            except exceptions.GetTimeoutError:
                down_since = self._check_head(down_since, what)
            except exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, Exception) and is_user_error(cause):
                    raise cause from None  # the stage's own input error, as a local run raises it
                raise  # a bug in fn: its type, message and remote traceback
            except exceptions.RayError as exc:
                raise self._failure(f"gave up on {what}({item!r})", exc) from None

    def _check_head(self, down_since: float | None, what: str) -> float | None:
        assert self._gcs is not None
        if _reachable(*self._gcs):
            return None
        now = time.monotonic()
        if down_since is None:
            log.warning("ray: the head at %s does not answer; waiting up to %g s", self.where, self.lost_after_s)
            return now
        if now - down_since < self.lost_after_s:
            return down_since
        self._broken = ClusterLostError(
            f"the Ray cluster at {self.where} went away while running {what}: its head has not answered for "
            f"{self.lost_after_s:g} s; the stage failed and none of its outputs was replaced"
        )
        self._disconnect()
        raise self._broken

    def _failure(self, doing: str, exc: BaseException) -> ExecutorError:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return ExecutorError(f"the Ray cluster at {self.where} {doing}: {type(exc).__name__}: {first}")

    def _cancel(self, refs: list[Any]) -> None:
        """Stop the tasks still to run. Only those not finished: Ray 2.61 can crash the
        driver when a cancel races with a task's completion (its RAY_CHECK "Tried to
        complete task that was not pending", ray-project/ray#54846), which a finished
        task's cancel invites."""
        if self._ray is None or self._broken is not None:
            return
        left = [ref for ref in refs if ref is not None]  # None: fetched already
        try:
            _, left = self._ray.wait(left, num_returns=len(left), timeout=0, fetch_local=False) if left else ([], [])
        except Exception:  # the cluster is going: nothing to stop
            return
        for ref in left:
            try:
                self._ray.cancel(ref)
            except Exception:  # finished meanwhile, or the cluster is going: nothing to stop
                pass

    def _start_guard(self) -> None:
        """The process that speaks and cleans up if Ray ends this one (pipeline/ray_guard.py)."""
        import subprocess

        engine_base = str(Path(__file__).resolve().parents[1])  # the guard imports this copy of the engine
        path = os.pathsep.join(p for p in (engine_base, os.environ.get("PYTHONPATH", "")) if p)
        try:
            self._guard = subprocess.Popen(
                [sys.executable, "-m", "pipeline.ray_guard", str(os.getpid()), str(self.root), self.address or
                 "the local instance"], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                env={**os.environ, "PYTHONPATH": path})
        except OSError as exc:  # a guard is a courtesy: the run itself is unaffected
            log.debug("ray guard not started: %s", exc)

    def _stop_guard(self) -> None:
        guard, self._guard = self._guard, None
        if guard is None or guard.stdin is None:
            return
        try:
            guard.stdin.write(b"done")
            guard.stdin.close()
            guard.wait(timeout=10)
        except Exception:  # gone already, or slow to go: it has seen the end of its input either way
            pass

    def _disconnect(self) -> None:
        self._stop_guard()
        ray, self._ray = self._ray, None
        if ray is None:
            return
        try:
            ray.shutdown()
        except Exception as exc:  # a cluster that is gone may not say goodbye
            log.debug("ray.shutdown: %s", exc)

    def close(self) -> None:
        self._disconnect()

    def imap(self, fn: Callable[..., Any], items: Sequence[Any], shared: Mapping[str, Any], workers: int,
             progress: Progress | None, processes: bool = False, window: int | None = None) -> Iterator[Any]:
        """``map`` as a stream in item order: at most ``window`` tasks (default two per CPU
        of the cluster) are submitted and not yet fetched, so neither the driver nor the
        object stores hold more results than that, however many items there are. Faults
        are those of ``map``: the head's loss, a task Ray gave up on, fn's own error."""
        module, qualname = function_ref(fn)
        del workers, processes  # the cluster schedules by its own CPUs; every task runs in a worker process
        ray = self._connect()
        if not items:
            return iter(())
        t0 = time.perf_counter()
        try:
            shared_refs = [(name, ray.put(value)) for name, value in shared.items()]
        except Exception as exc:
            raise self._failure(f"could not store the shared inputs ({', '.join(shared)})", exc) from None
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        stream = self._stream(module, qualname, items, shared_refs, stream_window(int(cpus), window),
                              t0, time.perf_counter() - t0, cpus)
        return iter(progress(stream)) if progress else stream

    def _stream(self, module: str, qualname: str, items: Sequence[Any], shared_refs: list[tuple[str, Any]],
                window: int, t0: float, put_s: float, cpus: float) -> Iterator[Any]:
        from collections import deque

        what, root = f"{module}.{qualname}", str(self.root)
        pending: deque[Any] = deque()
        started = 0
        work_s = fetch_s = 0.0
        try:
            for item in items:
                while started < len(items) and len(pending) < window:
                    pending.append(self._task.remote(module, qualname, root, items[started], shared_refs))
                    started += 1
                value, work, fetch = self._fetch(pending.popleft(), item, what)
                work_s, fetch_s = work_s + work, fetch_s + fetch
                yield value
        except BaseException:
            self._cancel(list(pending))
            raise
        self.last_map = MapStats(tasks=len(items), cpus=cpus, wall_s=time.perf_counter() - t0,
                                 work_s=work_s, fetch_s=fetch_s, put_s=put_s)
        s = self.last_map
        log.info("ray: %d tasks of %s in %.2f s on %g CPUs (work %.2f s, shared inputs put %.2f s, fetched %.2f s); "
                 "overhead %.1f ms/task; streamed, window %d", s.tasks, qualname, s.wall_s, s.cpus, s.work_s, s.put_s,
                 s.fetch_s, s.overhead_ms_per_task, window)
