"""The run's executor, opened from its choice: the local one (pipeline/executor.py), or a
Ray cluster (pipeline/ray_executor.py, imported only when chosen). Apart from both, so
that the ray executor builds on the executor module and not the other way round.
"""
from __future__ import annotations

from pathlib import Path

from pipeline.executor import RAY_INSTALL_HINT, Executor, ExecutorChoice, ExecutorError, LocalExecutor


def open_executor(choice: ExecutorChoice, root: Path) -> Executor:
    """The executor for ``choice``. Ray is imported and connected only when the first
    stage maps work, so a run with nothing to map never starts it; but a ray choice
    without Ray installed fails here, before any stage runs."""
    if choice.kind == "local":
        return LocalExecutor()
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise ExecutorError(f"--executor ray needs Ray, which is not installed: {RAY_INSTALL_HINT}")
    from pipeline.ray_executor import RayExecutor

    return RayExecutor(choice.address, root)
