"""The bodies of `pipeline status` and `pipeline run`, free of click.

Both the click commands (pipeline/cli_app.py) and the no-click fast path of
pipeline/cli.py call these, so the two ways in behave identically. Each returns
the process exit status.
"""
from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipeline.engine import RunOptions

EXIT_OK = 0
EXIT_STALE_OR_FAILED = 1
EXIT_USAGE = 2
EXIT_LOCKED = 3
EXIT_INTERRUPTED = 130



def out(text: str) -> None:
    sys.stdout.write(text + "\n")


def err(text: str) -> None:
    sys.stderr.write(text + "\n")


def fail(exc: Exception) -> int:
    from pipeline.errors import RunLockedError

    err(f"error: {exc}")
    return EXIT_LOCKED if isinstance(exc, RunLockedError) else EXIT_USAGE


def do_status(project_dir: Path | None, stages: Sequence[str] = (), overrides: Sequence[str] = (),
              as_json: bool = False) -> int:
    """Print every (or the named) stage's status and why; 0 when all fresh, 1 otherwise."""
    from pipeline.errors import PipelineError
    from pipeline.hashing import HashCache
    from pipeline.lock import read_lock
    from pipeline.project import load_project
    from pipeline.status import compute_status

    try:
        project = load_project(project_dir, overrides, use_parse_cache=True)
        for name in stages:
            project.stage(name)
        cache = HashCache(project.root, project.state_dir / "state.json")
        result = compute_status(project, cache, read_lock(project.lock_path, project.parse_cache))
        cache.save()
        project.save_caches()
    except PipelineError as exc:
        return fail(exc)
    shown = [result[n] for n in project.dag.order if not stages or n in stages]
    if as_json:
        import json

        out(json.dumps({s.name: {"fresh": s.fresh, "reasons": list(s.reasons)} for s in shown}, indent=2))
    else:
        for s in shown:
            out(f"{s.name}: {'fresh' if s.fresh else 'stale'}")
            for reason in s.reasons:
                out(f"    {reason}")
        stale = sum(not s.fresh for s in shown)
        out("everything is fresh" if not stale else f"{stale} of {len(shown)} stages stale")
    return EXIT_STALE_OR_FAILED if any(not s.fresh for s in shown) else EXIT_OK


def do_run(project_dir: Path | None, options: RunOptions, overrides: Sequence[str] = (), quiet: int = 0) -> int:
    """Run the selected stale stages; print the timing table (unless quiet) or the dry-run plan."""
    import signal

    from pipeline.engine import run as run_engine
    from pipeline.engine import timing_table
    from pipeline.errors import PipelineError
    from pipeline.project import load_project

    def _terminate(_signum: int, _frame: Any) -> None:
        # SIGTERM as Ctrl-C: the running stage's temp outputs are cleaned, the report printed.
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        project = load_project(project_dir, overrides, use_parse_cache=not options.dry_run)
        report = run_engine(project, options)
    except PipelineError as exc:
        return fail(exc)
    if options.dry_run:
        for r in report.results:
            out(f"would run {r.name}: " + "; ".join(r.reasons) if r.action == "would run" else f"fresh     {r.name}")
        out("(dry run: nothing was changed)")
        return EXIT_OK
    if quiet == 0:
        if all(r.action == "fresh" for r in report.results):
            logging.getLogger("pipeline").info("nothing to run: every selected stage is fresh")
        out(timing_table(report))
    if report.interrupted:
        return EXIT_INTERRUPTED
    if not report.ok:
        for r in report.results:
            if r.action == "failed":
                err(f"error: stage {r.name} failed: {r.error}")
        return EXIT_STALE_OR_FAILED
    return EXIT_OK
