"""The `pipeline` command (console script ``pipeline = pipeline.cli:main``).

The two no-op-critical invocations, ``pipeline [-q|-v|--project DIR] status [STAGE...]``
and ``pipeline [...] run [all|STAGE...]`` without options, are parsed here without
importing click (a third of a no-op's start-up); they call the same functions
(pipeline/actions.py) as the click commands. Everything else goes to the click app
in pipeline/cli_app.py, which also loads the commands the project registers.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

_CLICK_NAMES = ("cli", "PluginGroup", "run_click")


def __getattr__(name: str) -> Any:
    # `from pipeline.cli import cli` keeps working; click is imported only then.
    if name in _CLICK_NAMES:
        from pipeline import cli_app

        return getattr(cli_app, name)
    raise AttributeError(f"module 'pipeline.cli' has no attribute {name!r}")


def _fast_path(args: Sequence[str]) -> int | None:
    """Exit status of a plain `status`/`run` invocation, or None to let click parse it."""
    verbose = quiet = 0
    project: Path | None = None
    i = 0
    while i < len(args):
        arg = args[i]
        if arg in ("-q", "--quiet"):
            quiet += 1
        elif arg in ("-v", "--verbose"):
            verbose += 1
        elif arg == "--project" and i + 1 < len(args) and not args[i + 1].startswith("-"):
            project = Path(args[i + 1])
            i += 1
        elif arg.startswith("--project="):
            project = Path(arg.split("=", 1)[1])
        else:
            break
        i += 1
    if i >= len(args) or args[i] not in ("status", "run"):
        return None
    command, rest = args[i], list(args[i + 1 :])
    if any(a.startswith("-") or not a for a in rest) or (project is not None and not project.is_dir()):
        return None  # options, or a bad --project: click parses and reports them
    from pipeline import actions
    from pipeline.logs import setup_logging

    setup_logging(verbose, quiet)
    try:
        if command == "status":
            return actions.do_status(project, rest)
        from pipeline.engine import RunOptions

        return actions.do_run(project, RunOptions(targets=tuple(rest)), quiet=quiet)
    except KeyboardInterrupt:
        actions.err("interrupted")
        return actions.EXIT_INTERRUPTED


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    code = _fast_path(args)
    if code is None:
        from pipeline.cli_app import run_click

        code = run_click(args)
    sys.stdout.flush()
    sys.exit(code)
