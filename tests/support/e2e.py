"""The small end-to-end project: a copy of this checkout on a real iTHOR subset (two
scenes per room type: one train, one test), run with the real `pipeline` console script.

`warm_run` runs it from scratch once per test session (once across pytest-xdist
workers too: the first worker builds it under a file lock, the others wait and read
it); tests copy the finished tree with `copy_warm` and change their copy only.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml
from filelock import FileLock

from tests.support.project import copy_checkout

PIPELINE = Path(sys.executable).with_name("pipeline")
SUBSET = ["FloorPlan1", "FloorPlan26", "FloorPlan201", "FloorPlan227",
          "FloorPlan301", "FloorPlan328", "FloorPlan401", "FloorPlan429"]


def make_project(dest: Path, wheelhouse: Path) -> Path:
    project = copy_checkout(dest)
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["data"]["scenes"] = SUBSET
    params["data"]["wheelhouse"] = str(wheelhouse)
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return project


def run_pipeline(project: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, XDG_CACHE_HOME=str(project.parent / f"{project.name}-cache"))
    proc = subprocess.run([str(PIPELINE), "--project", str(project), *args], env=env, text=True, capture_output=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"pipeline {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


def stages_ran_in(log: str) -> set[str]:
    return set(re.findall(r"^running (\w+)", log, re.M))


def stages_ran(proc: subprocess.CompletedProcess) -> set[str]:
    return stages_ran_in(proc.stdout + proc.stderr)


def artifact_hashes(project: Path) -> dict[str, str]:
    out = {}
    for top in ("data", "artifacts", "reports"):
        for path in sorted((project / top).rglob("*")):
            if path.is_file():
                out[str(path.relative_to(project))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def differing(a: dict[str, str], b: dict[str, str]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


@dataclass(frozen=True)
class WarmRun:
    """A finished `pipeline run all` of the small project: never change `project`, copy it."""

    project: Path
    log: str  # the first run's stdout + stderr
    hashes: dict[str, str]


def session_root(basetemp: Path) -> Path:
    """The folder every xdist worker of this session shares (the base temp itself without xdist)."""
    return basetemp.parent if os.environ.get("PYTEST_XDIST_WORKER") else basetemp


def warm_run(root: Path, wheelhouse: Path) -> WarmRun:
    """The small project run once under `root` (built by whichever caller comes first)."""
    home = root / "e2e-warm"
    project, log, done = home / "project", home / "run_all.log", home / "done"
    home.mkdir(parents=True, exist_ok=True)
    with FileLock(str(home / "lock")):
        if not done.exists():
            if project.exists():  # a build that failed before: start again
                shutil.rmtree(project)
            make_project(project, wheelhouse)
            first = run_pipeline(project, "run", "all")
            log.write_text(first.stdout + first.stderr)
            done.touch()
    return WarmRun(project=project, log=log.read_text(), hashes=artifact_hashes(project))


def copy_warm(warm: WarmRun, dest: Path) -> Path:
    """A private copy of the finished tree (outputs, pipeline.lock and all)."""
    shutil.copytree(warm.project, dest, symlinks=True)
    return dest
