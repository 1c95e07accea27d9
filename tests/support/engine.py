"""What the engine's tests share: an environment without the test switches, and the
`pipeline` command as a whole process."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: Environment variables that change how a run behaves (the toy stages' misbehaviour
#: switches, fault injection, the open check, the executor and its workers): a test sets
#: them explicitly or not at all.
SWITCHES = ("TOY_", "PIPELINE_FAULT", "PIPELINE_OPEN_CHECK", "PIPELINE_EXECUTOR", "PIPELINE_RAY_",
            "PIPELINE_WORKERS")


def clean_env(**extra: str) -> dict[str, str]:
    """os.environ without the switches, with the checkout importable, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(SWITCHES)}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env.update(extra)
    return env


def pipeline_process(project: Path, *args: str, env: dict[str, str] | None = None,
                     timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``python -m pipeline --project PROJECT ARGS`` as its own process."""
    return subprocess.run([sys.executable, "-m", "pipeline", "--project", str(project), *args],
                          env=env if env is not None else clean_env(), cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)
