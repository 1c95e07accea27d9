"""The embedding store through a real DVC remote round trip: it is the
export stage's declared out, so `dvc push` sends it, a fresh clone's `dvc pull`
brings it back whole, and both engines call the stage fresh there."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from models.store import load_embeddings
from models.store.integrity import scan_store
from tests.support.store_project import STORE, make_store_project, own_reasons, pipeline, tree_hashes, write_trained

BIN = Path(sys.executable).parent
DVC = shutil.which("dvc", path=str(BIN)) or shutil.which("dvc")

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")]


def sh(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", DVC_NO_ANALYTICS="1")
    env.pop("SPATIAL_EMBEDDINGS_ROOT", None)
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def test_push_clone_pull_gives_the_store_back_and_a_fresh_stage(tmp_path: Path, shared_data: Path) -> None:
    repo = make_store_project(tmp_path / "repo", shared_data)
    remote = tmp_path / "remote"
    sh(["git", "init", "-q"], repo)
    sh(["git", "config", "user.email", "t@example.com"], repo)
    sh(["git", "config", "user.name", "t"], repo)
    sh([DVC, "init", "-q"], repo)
    sh([DVC, "remote", "add", "-d", "local", str(remote)], repo)
    sh([DVC, "repro", "--single-item", "export"], repo)
    imported = pipeline(repo, "embeddings", "import", "--format", "spatialembeddings-graph",
                        str(shared_data / "spatialembeddings"), "--name", "reference-graph")
    assert imported.returncode == 0, imported.stderr
    sh([DVC, "repro", "--single-item", "export"], repo)  # the store changed: both engines rerun export
    assert own_reasons(repo, "export") == []
    store = tree_hashes(repo / STORE)
    assert any(k.startswith("reference-graph/") for k in store)  # the import survived the re-export
    sh([DVC, "push"], repo)
    sh(["git", "add", "-A"], repo)
    sh(["git", "add", "-f", "pipeline.lock"], repo)  # committed beside dvc.lock, as a DVC user does
    sh(["git", "commit", "-qm", "export"], repo)

    clone = tmp_path / "clone"
    sh(["git", "clone", "-q", str(repo), str(clone)], tmp_path)
    write_trained(clone, shared_data)  # export's inputs (train_* outputs, not pushed in this test)
    sh([DVC, "pull", "export"], clone)
    assert tree_hashes(clone / STORE) == store
    assert scan_store(clone / STORE).clean
    assert load_embeddings("reference-graph", root=clone / STORE).version == \
        load_embeddings("reference-graph", root=repo / STORE).version
    assert "up to date" in sh([DVC, "status", "export"], clone).stdout
    assert "didn't change" in sh([DVC, "repro", "--single-item", "export"], clone).stdout
    assert own_reasons(clone, "export") == []
