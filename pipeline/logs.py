"""How the `pipeline` command logs: one stderr handler, stage names as prefixes, the
project's own INFO lines shown and third-party ones only with -v, progress bars only
on a terminal."""
from __future__ import annotations

import logging
import os
import sys


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        name = record.name
        prefix = f"[{name.removeprefix('pipeline.stage.')}] " if name.startswith("pipeline.stage.") else ""
        if record.levelno >= logging.ERROR:
            prefix = "error: " + prefix
        elif record.levelno >= logging.WARNING:
            prefix = "warning: " + prefix
        text = prefix + record.getMessage()
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


#: Loggers whose INFO lines a plain run shows: the engine's and the project's own
#: packages' ([tool.pipeline] packages, added when the project loads). Third-party
#: libraries (gensim's per-epoch lines...) speak at WARNING unless -v is given.
SHOWN_LOGGERS: set[str] = {"pipeline"}


class _OwnInfoFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING or record.name.split(".", 1)[0] in SHOWN_LOGGERS


def setup_logging(verbose: int, quiet: int) -> None:
    """Root logging to stderr: INFO by default, each -v one level more, each -q one less.

    Progress bars (tqdm) show only on a terminal and never under -q: the engine sets
    ``TQDM_DISABLE=1`` otherwise, which tqdm honours for every bar created without an
    explicit ``disable=`` (stages and libraries leave it to this policy).
    """
    level = logging.INFO - 10 * verbose + 10 * quiet
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    if verbose == 0:
        handler.addFilter(_OwnInfoFilter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(max(logging.DEBUG, min(level, logging.CRITICAL)))
    if quiet or not sys.stderr.isatty():
        os.environ.setdefault("TQDM_DISABLE", "1")
