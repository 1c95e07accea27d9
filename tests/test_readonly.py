"""Read-only commands on a read-only or full file system (tmpfs mounts the test makes):
`pipeline status` and a no-op `run all` answer as usual, the stat caches are skipped
(said once), and no temporary file is left behind."""
from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from pipeline.testing import write_toy_project
from tests.support.engine import pipeline_process

ROOT = Path(__file__).resolve().parents[1]


def _sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=60)


@contextmanager
def tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir(parents=True)
    if _sh("mount", "-t", "tmpfs", "-o", f"size={size}", f"pipeline-test-{uuid.uuid4().hex[:8]}",
           str(path)).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield path
    finally:
        _sh("umount", "-l", str(path))


pipeline = pipeline_process


def _fresh_toy(base: Path) -> Path:
    toy = write_toy_project(base / "toy")
    assert pipeline(toy, "run").returncode == 0
    # Drop the caches and age every file past the caches' racy window, so that the
    # next command has something to save.
    shutil.rmtree(toy / ".pipeline")
    old = os.stat(toy).st_mtime - 30
    for path in [toy, *toy.rglob("*")]:
        os.utime(path, (old, old))
    return toy


@pytest.mark.slow
def test_status_and_a_no_op_run_on_a_read_only_checkout(tmp_path: Path):
    with tmpfs(tmp_path / "mnt", "16m") as mnt:
        toy = _fresh_toy(mnt)
        assert _sh("mount", "-o", "remount,ro", str(mnt)).returncode == 0
        status = pipeline(toy, "status")
        assert status.returncode == 0, status.stderr
        assert "everything is fresh" in status.stdout and "Traceback" not in status.stderr
        assert status.stderr.count("could not save the engine's cache") == 1
        noop = pipeline(toy, "run", "all")
        assert noop.returncode == 0 and "nothing to run" in noop.stderr, noop.stderr
        assert "Traceback" not in noop.stderr
    with tmpfs(tmp_path / "mnt2", "16m") as mnt:
        toy = _fresh_toy(mnt)
        (toy / "raw" / "input.txt").write_text("9\n")
        assert _sh("mount", "-o", "remount,ro", str(mnt)).returncode == 0
        stale = pipeline(toy, "run", "all")
        assert stale.returncode == 2 and "Traceback" not in stale.stderr
        assert "read-only" in stale.stderr and "prepare" in stale.stderr


def test_status_on_a_full_disk_leaves_no_temporary_file(tmp_path: Path):
    with tmpfs(tmp_path / "mnt", "4m") as mnt:
        toy = _fresh_toy(mnt)
        filler = mnt / "filler"
        with open(filler, "wb") as fh:
            try:
                while True:
                    fh.write(b"\0" * 65536)
            except OSError:
                pass
        status = pipeline(toy, "status")
        assert status.returncode == 0 and "Traceback" not in status.stderr, status.stderr
        noop = pipeline(toy, "run", "all")
        assert noop.returncode == 0 and "nothing to run" in noop.stderr, noop.stderr
        assert list(toy.rglob("*.tmp")) == []
