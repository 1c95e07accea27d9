"""The engine's error types. Each message names the file, stage or field at fault."""
from __future__ import annotations


class PipelineError(Exception):
    """A user-facing error of the engine (bad project, bad params, bad lock file)."""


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
