"""SIGKILL at every write point of the engine (pipeline/faults.py), then a normal run:
the outputs must equal an uninterrupted run's, byte for byte, with nothing left over."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from pipeline.faults import POINTS
from pipeline.testing import write_toy_project
from tests.support.engine import clean_env, pipeline_process
from tests.test_engine_persist import write_project as write_persist_project

ROOT = Path(__file__).resolve().parents[1]


def pipeline(project: Path, *args: str, fault: str | None = None) -> subprocess.CompletedProcess:
    return pipeline_process(project, *args, env=clean_env(**({"PIPELINE_FAULT": fault} if fault else {})))


def outputs(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] in ("data", "reports", "summary.txt", "store")}


def leftovers(root: Path) -> list[str]:
    tmp = root / ".pipeline" / "tmp"
    found = [str(p) for p in tmp.rglob("*")] if tmp.exists() else []
    return found + [str(p) for p in [*root.glob(".*.tmp"), *(root / ".pipeline").glob("*.tmp")]]


def _age(root: Path) -> None:
    old = os.stat(root).st_mtime - 30
    for path in root.rglob("*"):
        os.utime(path, (old, old), follow_symlinks=False)


def change_inputs(project: Path) -> None:
    if (project / "raw" / "input.txt").exists():
        (project / "raw" / "input.txt").write_text("4\n5\n6\n7\n")
    (project / "params.yaml").write_text((project / "params.yaml").read_text().replace("tag: a", "tag: b"))


CASES = [(point, "toy") for point in POINTS if point != "persist-seeded"] + [
    (point, "persist") for point in ("persist-seeded", "stage-done", "out-parked", "out-installed", "lock-written")]


@pytest.mark.parametrize("point, kind", CASES)
@pytest.mark.slow
def test_a_kill_at_each_write_point_recovers_to_the_uninterrupted_bytes(tmp_path: Path, point: str, kind: str):
    make = write_toy_project if kind == "toy" else write_persist_project
    reference, victim = make(tmp_path / "reference"), make(tmp_path / "victim")
    for project in (reference, victim):
        assert pipeline(project, "run").returncode == 0
        change_inputs(project)
    assert pipeline(reference, "run").returncode == 0
    _age(victim)  # past the caches' racy window, so that the run saves them (the last write point)
    before = outputs(victim)
    killed = pipeline(victim, "run", fault=point)
    assert killed.returncode == -9, f"the fault point {point!r} was never reached:\n{killed.stderr}"
    # Right after the kill every output is whole: the old bytes or the new ones.
    expected = outputs(reference)
    for rel, data in outputs(victim).items():
        assert data in (before.get(rel), expected.get(rel)), rel
    resumed = pipeline(victim, "run")
    assert resumed.returncode == 0, resumed.stderr
    assert outputs(victim) == expected
    assert pipeline(victim, "status").returncode == 0
    assert leftovers(victim) == []
