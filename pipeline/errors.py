"""The engine's error types. Each message names the file, stage or field at fault.

A user error is any exception whose class sets ``user_error = True``: the engine's
own (:class:`PipelineError`) and the application's input errors, which cannot
derive from an engine class (the application imports nothing of the engine). Such an
error is printed as its message alone; anything else is a bug and gets a traceback.
"""
from __future__ import annotations


def is_user_error(exc: BaseException) -> bool:
    return bool(getattr(type(exc), "user_error", False))


class PipelineError(Exception):
    """A user-facing error of the engine (bad project, bad params, bad lock file)."""

    user_error = True


class ProjectError(PipelineError):
    """The project cannot be loaded: no root, bad pyproject.toml, bad stage list."""


class DagError(ProjectError):
    """The stage graph is invalid: a cycle, two stages writing one output, bad names."""


class ParamsError(PipelineError):
    """params.yaml or a -P override is invalid."""


class LockFileError(PipelineError):
    """pipeline.lock cannot be read."""


class RunLockedError(PipelineError):
    """Another `pipeline run` holds the project's run lock."""
