"""Running stages: selection, staleness, atomic outputs, the lock file.

A stage writes each declared out under ``.pipeline/tmp/<stage>/new/<out>``
(``ctx.out(out)``). Only after ``run(ctx)`` returned and every declared out exists
are they moved into place: a file out by ``os.replace``; a folder out by renaming
the old folder to ``.pipeline/tmp/<stage>/old/`` and the new one into place, then
deleting the old. The stage's lock entry is written after that (temp file +
``os.replace``). So an exception, Ctrl-C or SIGKILL during ``run`` leaves the old
outputs and the lock as they were; leftovers under ``.pipeline/tmp`` are cleaned
(and a half-swapped folder restored) at the start of the next run.

One run at a time per project: ``.pipeline/run.lock`` is held with ``fcntl.flock``.

The run's executor (``RunOptions.executor``; pipeline/executor.py) is where the
stages' ``ctx.map`` work items run: opened before the first stage, closed after the
last. It is no input of any stage: the lock does not record it.
"""
from __future__ import annotations

import fcntl
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline import audit
from pipeline.errors import PipelineError, ProjectError, RunLockedError, is_user_error
from pipeline.executor import Executor, ExecutorChoice, choose_executor
from pipeline.executors import open_executor
from pipeline.faults import fault_point
from pipeline.hashing import HashCache
from pipeline.lock import StageLock, read_lock, write_lock
from pipeline.params import stage_param_values
from pipeline.project import STATE_DIR, Project, import_ref
from pipeline.stage import StageContext, StageSpec
from pipeline.status import current_inputs, current_outs, stage_status

log = logging.getLogger("pipeline")


@dataclass(frozen=True)
class RunOptions:
    #: Stage names; empty (or "all") = every stage.
    targets: tuple[str, ...] = ()
    #: Also select the stages downstream of the targets.
    downstream: bool = False
    #: Rerun the targets (and with ``downstream`` their descendants) even if fresh.
    force: bool = False
    #: Print what would run and why; change nothing.
    dry_run: bool = False
    #: Also select the targets' upstream stages (run when stale).
    upstream: bool = True
    #: Wait for a concurrent run instead of failing.
    wait: bool = False
    #: Where ``ctx.map`` runs work items: "local" or "ray"; None = $PIPELINE_EXECUTOR or local.
    executor: str | None = None
    #: The Ray cluster (HOST:PORT) for the ray executor; None = $PIPELINE_RAY_ADDRESS, or
    #: a Ray instance started on this machine for the run.
    address: str | None = None
    #: The local executor's threads or processes; None = $PIPELINE_WORKERS, or the CPUs
    #: this process may use. Like the executor, never in the lock: it changes no output.
    workers: int | None = None


@dataclass(frozen=True)
class StageResult:
    name: str
    #: ran | fresh | failed | interrupted | not run | would run
    action: str
    seconds: float = 0.0
    reasons: tuple[str, ...] = ()
    error: str | None = None


@dataclass
class RunReport:
    results: list[StageResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return all(r.action in ("ran", "fresh", "would run") for r in self.results)

    @property
    def interrupted(self) -> bool:
        return any(r.action == "interrupted" for r in self.results)


class StageFailed(PipelineError):
    pass


class ReadOnlyProjectError(PipelineError):
    """The project's state folder cannot be written (a read-only checkout, no permission)."""


@dataclass
class EngineContext(StageContext):
    """The context the engine hands a stage: stricter than a hand-built one.

    ``dep()`` only accepts declared deps (or paths inside a declared folder dep),
    ``out()`` only declared outs (or paths inside a declared folder out), and
    ``param()`` only keys inside the stage's declared params, so that every input
    that can change a result is tracked by the lock file.
    """

    stage: StageSpec = field(default_factory=lambda: StageSpec(name="?", entry="?:?"))

    def dep(self, rel: str) -> Path:
        wanted = rel.rstrip("/")
        declared = any(
            wanted == d.rstrip("/") or (d.endswith("/") and wanted.startswith(d)) for d in self.stage.deps
        )
        if not declared:
            raise KeyError(
                f"stage {self.stage.name!r} reads {rel!r}, which is not among its declared deps "
                f"{list(self.stage.deps)} (declare it in the stage list)"
            )
        return super().dep(rel)

    def out(self, rel: str) -> Path:
        if rel not in self.out_paths and rel + "/" in self.out_paths:
            rel += "/"  # a folder out named without its trailing slash
        if rel not in self.out_paths and self._inside_folder_out(rel) is None:
            raise KeyError(
                f"stage {self.stage.name!r} writes {rel!r}, which is not among its declared outs "
                f"{list(self.stage.outs)} (declare it in the stage list)"
            )
        return super().out(rel)

    def param(self, dotted: str) -> Any:
        if not any(dotted == k or dotted.startswith(k + ".") for k in self.stage.params):
            raise KeyError(
                f"stage {self.stage.name!r} reads param {dotted!r}, which it does not declare "
                f"(its params: {list(self.stage.params)}; declare it in the stage list)"
            )
        return super().param(dotted)


def _named_targets(options: RunOptions) -> list[str]:
    """The named stages; empty when the selection is every stage ("all" or nothing)."""
    return [] if "all" in options.targets else list(options.targets)


def select_stages(project: Project, options: RunOptions) -> list[str]:
    targets = _named_targets(options)
    if not targets:
        return list(project.dag.order)
    for t in targets:
        project.stage(t)  # a clear error for an unknown name
    chosen = set(targets)
    if options.upstream:
        chosen |= project.dag.ancestors(targets)
    if options.downstream:
        chosen |= project.dag.descendants(targets)
    return project.dag.sort(chosen)


def forced_stages(project: Project, options: RunOptions) -> set[str]:
    if not options.force:
        return set()
    targets = _named_targets(options)
    if not targets:
        return set(project.dag.order)
    forced = set(targets)
    if options.downstream:
        forced |= project.dag.descendants(targets)
    return forced


# --------------------------------------------------------------------------- temp dirs

def tmp_root(project: Project) -> Path:
    return project.state_dir / "tmp"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        import shutil  # (not at the top: the no-op run never removes anything)

        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _require_folder(path: Path) -> None:
    """Refuse to run when one of the engine's own folders is something else (a file, a
    dangling link): the engine never removes what it did not create."""
    if (path.exists() or path.is_symlink()) and not path.is_dir():
        raise ProjectError(f"{path} is not a folder: the engine keeps its run state there; move it away and rerun")


def clean_tmp(project: Project) -> None:
    """Remove leftovers of interrupted runs (temporary outputs, half-written lock or
    cache files); restore an out whose swap was cut short."""
    for leftover in [*project.root.glob(f".{project.lock_path.name}.*.tmp"), *project.state_dir.glob("*.tmp")]:
        _remove(leftover)
    base = tmp_root(project)
    if not base.is_dir():
        return
    by_name = {s.name: s for s in project.stages}
    for stage_dir in sorted(base.iterdir()):
        if stage_dir.name in by_name:
            _restore_parked(project, by_name[stage_dir.name], stage_dir / "old")
        _remove(stage_dir)


def _restore_parked(project: Project, spec: StageSpec, old_dir: Path) -> None:
    if not old_dir.is_dir():
        return
    for out in spec.outs:
        saved, final = old_dir / out.rstrip("/"), project.root / out.rstrip("/")
        if (saved.exists() or saved.is_symlink()) and not (final.exists() or final.is_symlink()):
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(saved, final)
            log.warning("restored %s from an interrupted run", out)


def seed_persisted(current: Path, temp: Path) -> None:
    """Fill a persisted out's temporary copy with its current content: read-only files
    as hard links (no bytes copied; they are never written in place), others copied."""
    import shutil

    if not (current.exists() or current.is_symlink()):
        return
    if current.is_file():
        shutil.copy2(current, temp)
        return
    for folder, dirs, files in os.walk(current):
        rel = Path(folder).relative_to(current)
        (temp / rel).mkdir(parents=True, exist_ok=True)
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in files:
            src, dst = Path(folder) / name, temp / rel / name
            if src.is_symlink():
                os.symlink(os.readlink(src), dst)
                continue
            if not src.stat().st_mode & 0o222:
                try:
                    os.link(src, dst)
                    continue
                except OSError:
                    pass  # another file system or no hard links: copy
            shutil.copy2(src, dst)


def _install_outs(project: Project, spec: StageSpec, new_dir: Path, old_dir: Path) -> None:
    for out in spec.outs:
        rel = out.rstrip("/")
        src, dst = new_dir / rel, project.root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if out.endswith("/"):
            if dst.exists() or dst.is_symlink():
                parked = old_dir / rel
                parked.parent.mkdir(parents=True, exist_ok=True)
                os.replace(dst, parked)
                fault_point("out-parked")
            os.replace(src, dst)
        else:
            if dst.is_dir() and not dst.is_symlink():
                parked = old_dir / rel
                parked.parent.mkdir(parents=True, exist_ok=True)
                os.replace(dst, parked)
                fault_point("out-parked")
            os.replace(src, dst)  # atomic for a file
        fault_point("out-installed")
    _remove(old_dir)


# --------------------------------------------------------------------------- run lock

@contextmanager
def run_lock(project: Project, wait: bool = False) -> Iterator[None]:
    with root_lock(project.root, wait) as held:
        yield held


@contextmanager
def root_lock(root: Path, wait: bool = False, what: str = "`pipeline run`") -> Iterator[None]:
    """Hold the project's run lock (``.pipeline/run.lock``): one writer at a time, be
    it a run or a command that changes an output (``ctx.obj["run_lock"]()``)."""
    state_dir = root / STATE_DIR
    path = state_dir / "run.lock"
    _require_folder(state_dir)
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ReadOnlyProjectError(f"{path}: cannot take the run lock ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            if not wait:
                raise RunLockedError(
                    f"another `pipeline run` is already running in {root} ({holder}); "
                    "wait for it to finish, or pass --wait to queue behind it"
                ) from None
            log.warning("waiting for the other `pipeline run` (%s) to finish...", holder)
            fcntl.flock(fd, fcntl.LOCK_EX)
        try:  # who holds it, for the message a second run prints: a nicety
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()}: {what}".encode(), 0)
        except OSError:
            pass
        yield
    finally:
        os.close(fd)  # closing releases the flock


# --------------------------------------------------------------------------- running

def _entry_function(project: Project, spec: StageSpec) -> Callable[[StageContext], object]:
    fn = import_ref(spec.entry, project.root, f"stage {spec.name!r} entry")
    if not callable(fn):
        raise StageFailed(f"stage {spec.name!r}: entry {spec.entry!r} is not callable")
    return fn  # type: ignore[no-any-return]


def open_policy(project: Project, spec: StageSpec, stage_tmp: Path) -> audit.OpenPolicy:
    """The files a running stage may open in the project (see pipeline/audit.py)."""
    root = project.root
    declared = [root / d for d in spec.deps] + [root / c for c in spec.code]
    declared += [project.code.data_file(d) for d in spec.data]
    for value in stage_param_values(project.params, spec.path_params, spec.name).values():
        if value not in (None, ""):
            declared.append(Path(os.path.normpath(os.path.join(root, os.path.expanduser(str(value))))))
    code = [path for _, path in project.code.closure(spec.entry.partition(":")[0]).files]
    files = [str(p) for p in declared if not p.is_dir()] + code
    folders = [str(p) for p in declared if p.is_dir()] + [str(stage_tmp)]
    return audit.make_policy(spec.name, str(root), files, folders)


def execute_stage(
    project: Project, spec: StageSpec, cache: HashCache, lock: dict[str, StageLock],
    executor: Executor | None = None, workers: int = 1,
) -> StageLock:
    """Run one stage atomically; on success update ``lock`` (in memory and on disk)."""
    inputs = current_inputs(project, spec, cache)  # recorded as what the stage saw
    missing = [d for d, h in inputs.deps.items() if h is None]
    if missing:
        raise StageFailed(f"stage {spec.name!r}: input {', '.join(missing)} does not exist")
    stage_tmp = tmp_root(project) / spec.name
    _remove(stage_tmp)
    new_dir, old_dir = stage_tmp / "new", stage_tmp / "old"
    out_paths: dict[str, Path] = {}
    for out in spec.outs:
        path = new_dir / out.rstrip("/")
        (path if out.endswith("/") else path.parent).mkdir(parents=True, exist_ok=True)
        out_paths[out] = path
    for out in spec.persist:
        seed_persisted(project.root / out.rstrip("/"), out_paths[out])
        fault_point("persist-seeded")
    ctx = EngineContext(
        root=project.root,
        params=project.params,
        out_paths=out_paths,
        log=logging.getLogger(f"pipeline.stage.{spec.name}"),
        code_hash=inputs.code_hash(),
        executor=executor,
        workers=workers,
        stage=spec,
    )
    try:
        with audit.watching(open_policy(project, spec, stage_tmp)):
            _entry_function(project, spec)(ctx)
        fault_point("stage-done")
        for out, path in out_paths.items():
            ok = path.is_dir() if out.endswith("/") else path.is_file()
            if not ok:
                raise StageFailed(
                    f"stage {spec.name!r} finished without writing its declared output {out!r} "
                    f"(write it to ctx.out({out!r}))"
                )
        _install_outs(project, spec, new_dir, old_dir)
    except BaseException:
        # Put back any old output already parked by a half-done swap, then drop the temp.
        _restore_parked(project, spec, old_dir)
        _remove(stage_tmp)
        raise
    _remove(stage_tmp)
    for out in spec.outs:
        cache.forget(out)
    entry = StageLock(code=inputs.code, packages=inputs.packages, params=inputs.params, deps=inputs.deps,
                      outs=current_outs(spec, cache))
    lock[spec.name] = entry
    known = set(project.dag.order)
    write_lock(project.lock_path, {k: v for k, v in lock.items() if k in known}, project.dag.order)
    return entry


def _own_reasons(project: Project, spec: StageSpec, cache: HashCache, lock: Mapping[str, StageLock]) -> tuple[str, ...]:
    return stage_status(project, spec, cache, lock.get(spec.name)).reasons


def dry_run(project: Project, options: RunOptions) -> RunReport:
    """What ``run`` would do: nothing is written, not even the hash cache."""
    cache = HashCache(project.root, project.state_dir / "state.json")
    lock = read_lock(project.lock_path)  # no parse cache: nothing may be written
    selected = select_stages(project, options)
    forced = forced_stages(project, options)
    would: set[str] = set()
    report = RunReport()
    for name in selected:
        spec = project.stage(name)
        reasons = list(_own_reasons(project, spec, cache, lock))
        reasons += [f"upstream {u} will run" for u in project.dag.upstream[name] if u in would]
        if name in forced and not reasons:
            reasons = ["forced (--force)"]
        if reasons:
            would.add(name)
            report.results.append(StageResult(name, "would run", reasons=tuple(reasons)))
        else:
            report.results.append(StageResult(name, "fresh"))
    return report


def run(project: Project, options: RunOptions = RunOptions()) -> RunReport:
    """Run the selected stale (or forced) stages in DAG order.

    A failed stage skips the stages downstream of it; independent ones still run.
    Ctrl-C stops the run after cleaning up the interrupted stage.

    Raises RunLockedError when another run holds the project; returns a report
    otherwise (a failed or interrupted stage is recorded in it, not raised).
    """
    choice = choose_executor(options.executor, options.address, options.workers)
    if options.dry_run:
        return dry_run(project, options)
    started = time.perf_counter()
    held = ExitStack()
    try:
        held.enter_context(run_lock(project, wait=options.wait))
    except ReadOnlyProjectError as exc:
        return _read_only_run(project, options, exc, started)
    with held:
        report = _run_stages(project, options, choice)
    report.seconds = time.perf_counter() - started
    return report


def _read_only_run(project: Project, options: RunOptions, exc: ReadOnlyProjectError, started: float) -> RunReport:
    """Nothing can be written; when nothing needs to be, a run is just a status."""
    plan = dry_run(project, options)
    stale = [r.name for r in plan.results if r.action == "would run"]
    if stale:
        raise ReadOnlyProjectError(
            f"{exc}: the project is read-only, and {', '.join(stale)} would need to run"
        ) from None
    plan.seconds = time.perf_counter() - started
    return plan


def _run_stages(project: Project, options: RunOptions, choice: ExecutorChoice) -> RunReport:
    """The selected stages in DAG order, each run when stale or forced, under the run lock."""
    report = RunReport()
    _require_folder(tmp_root(project))
    executor = open_executor(choice, project.root)
    clean_tmp(project)
    cache = HashCache(project.root, project.state_dir / "state.json")
    lock = read_lock(project.lock_path, project.parse_cache)
    selected = select_stages(project, options)
    forced = forced_stages(project, options)
    stopped = False  # Ctrl-C: nothing more runs
    failed: set[str] = set()  # a failure skips only what depends on it
    try:
        for name in selected:
            blocked = [u for u in project.dag.ancestors([name]) if u in failed]
            if stopped or blocked:
                why = ("interrupted",) if stopped else tuple(
                    f"upstream {u} failed" for u in project.dag.sort(blocked)
                )
                report.results.append(StageResult(name, "not run", reasons=why))
                continue
            spec = project.stage(name)
            reasons = _own_reasons(project, spec, cache, lock)
            if not reasons and name not in forced:
                log.debug("%s: fresh", name)
                report.results.append(StageResult(name, "fresh"))
                continue
            result = _run_one(project, spec, cache, lock, (executor, choice.workers), reasons or ("forced (--force)",))
            report.results.append(result)
            stopped = result.action == "interrupted"
            if result.action == "failed":
                failed.add(name)
    finally:
        executor.close()
        cache.save()
        project.save_caches()
    return report


def _run_one(project: Project, spec: StageSpec, cache: HashCache, lock: dict[str, StageLock],
             where: tuple[Executor, int], reasons: tuple[str, ...]) -> StageResult:
    """One stale stage run (on ``where``: the executor and its workers) and what became of it."""
    name = spec.name
    log.info("running %s (%s)", name, "; ".join(reasons))
    t0 = time.perf_counter()
    try:
        execute_stage(project, spec, cache, lock, *where)
    except KeyboardInterrupt:
        log.error("%s: interrupted; its old outputs and lock entry are unchanged", name)
        return StageResult(name, "interrupted", time.perf_counter() - t0, reasons, "interrupted (Ctrl-C)")
    except Exception as exc:
        return StageResult(name, "failed", time.perf_counter() - t0, reasons, _failure(name, exc))
    seconds = time.perf_counter() - t0
    log.info("%s: done in %.2f s", name, seconds)
    cache.save()
    return StageResult(name, "ran", seconds, reasons)


def _failure(name: str, exc: Exception) -> str:
    """The error line of a failed stage, logged: a traceback only for the stage's own bug."""
    if isinstance(exc, PipelineError):
        error = str(exc)
    elif (resource := _resource_error(exc)) is not None:  # the machine's limit, not a bug: no traceback
        error = resource
    elif is_user_error(exc):  # bad input, named by the message: no traceback
        error = str(exc)
    else:  # the stage's own bug: show where
        import traceback

        error = f"{type(exc).__name__}: {exc}"
        log.error("%s failed:\n%s", name, traceback.format_exc().rstrip())
        return error
    log.error("%s: %s", name, error)
    return error


def _resource_error(exc: BaseException) -> str | None:
    """The one line for a stage that ran out of memory or disk (not a bug: the
    machine's limit), or None for any other error."""
    import errno

    kept = "its old outputs and lock entry are unchanged"
    if isinstance(exc, MemoryError):
        return (f"ran out of memory ({type(exc).__name__}{': ' + str(exc) if str(exc) else ''}); {kept}. "
                "Lower the params that size the work (walk counts, batch sizes, samples) or free memory")
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        where = f" writing {exc.filename}" if exc.filename else ""
        return f"no space left on the device{where} ({exc.strerror}); {kept}. Free some space and rerun"
    return None


def timing_table(report: RunReport) -> str:
    timed = ("ran", "failed", "interrupted")
    rows = [(r.name, r.action, f"{r.seconds:.2f}" if r.action in timed else "-") for r in report.results]
    rows.append(("total", "", f"{report.seconds:.2f}"))
    widths = [max(len(row[i]) for row in rows + [("stage", "result", "seconds")]) for i in range(3)]
    lines = [f"{'stage':<{widths[0]}}  {'result':<{widths[1]}}  {'seconds':>{widths[2]}}"]
    lines.append("  ".join("-" * w for w in widths))
    lines += [f"{a:<{widths[0]}}  {b:<{widths[1]}}  {c:>{widths[2]}}" for a, b, c in rows]
    return "\n".join(lines)
