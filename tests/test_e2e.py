"""End to end, as a user would, on a small real subset of the iTHOR scenes.

A copy of this checkout (tracked and untracked-but-not-ignored files: what a clone
holds) is run with the real `pipeline` console script in subprocesses. The subset
(two scenes per room type: one train, one test) keeps a full run near a minute; the
full 120-scene figures come from benchmarks/e2e.py.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.support.e2e import (  # noqa: F401  (make_project, SUBSET: test_ray_executor's too)
    PIPELINE,
    SUBSET,
    artifact_hashes,
    copy_warm,
    differing,
    make_project,
    run_pipeline,
    stages_ran,
    stages_ran_in,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def done_project(e2e_warm, tmp_path_factory) -> tuple[Path, dict[str, str], str]:
    """This module's own copy of the session's warm run: the tests below change it in turn."""
    project = copy_warm(e2e_warm, tmp_path_factory.mktemp("e2e") / "a")
    return project, e2e_warm.hashes, e2e_warm.log


def test_full_run_produces_every_artifact(done_project):
    project, hashes, first = done_project
    assert stages_ran_in(first) == {"acquire", "extract", "build_kg", "train_deepwalk", "train_analogy", "train_kge",
                                 "train_spatial", "export", "visibility", "train_context", "nav_eval", "report"}
    for rel in ("reports/nav_eval.md", "reports/index.html", "artifacts/nav_eval/episodes.parquet",
                "artifacts/export_manifest.json", "data/visibility/visibility.parquet"):
        assert rel in hashes, rel
    summary = (project / "reports/nav_eval.md").read_text()
    assert "deepwalk" in summary and "analogy" in summary and "spatial" in summary
    manifest = json.loads((project / "artifacts/export_manifest.json").read_text())
    assert {"deepwalk", "analogy", "spatial"} <= {v["model"] for v in manifest["versions"]}
    # Not a terminal: no progress bar ("\r" redraws) and no third-party INFO lines in the log.
    assert "\r" not in first and "epoch/s" not in first and "gensim" not in first.lower(), first[:2000]


def test_second_run_does_nothing_and_status_is_clean(done_project):
    project, hashes, _ = done_project
    again = run_pipeline(project, "run", "all")
    assert stages_ran(again) == set()
    assert "nothing to run" in (again.stdout + again.stderr).lower()
    assert run_pipeline(project, "status", check=False).returncode == 0
    assert differing(hashes, artifact_hashes(project)) == []


def test_param_changes_rerun_only_what_reads_them(done_project):
    project, hashes, _ = done_project
    # train_context records its training decisions under the policy's own moves.
    nav = run_pipeline(project, "run", "all", "-P", "nav.step_multiple=4")
    assert stages_ran(nav) == {"train_context", "nav_eval", "report"}
    walk = run_pipeline(project, "run", "all", "-P", "deepwalk.window=2")
    # nav.step_multiple is back to its params.yaml value, so nav_eval reruns anyway;
    # train_spatial scores DeepWalk's vectors in its intrinsic check, and DeepWalk's
    # similarities are features of the contextual prior.
    assert stages_ran(walk) == {"train_deepwalk", "train_spatial", "export", "train_context", "nav_eval", "report"}
    assert "train_analogy" not in stages_ran(walk) and "visibility" not in stages_ran(walk)
    back = run_pipeline(project, "run", "all")
    assert stages_ran(back) == {"train_deepwalk", "train_spatial", "export", "train_context", "nav_eval", "report"}
    # Same params again -> the same artifacts, byte for byte (the store keeps the
    # window=2 versions too, new files its index lists: the store is append-only).
    now = artifact_hashes(project)
    extra = [k for k in now if k not in hashes]
    # (and the scorer store keeps the contextual priors trained under step_multiple=4 and
    # beside the window=2 vectors)
    assert extra and all(k.startswith(("artifacts/embeddings/deepwalk/", "artifacts/embeddings/spatial/",
                                       "artifacts/scorers/context/")) for k in extra)
    assert [k for k in differing(hashes, now) if k not in extra] == ["artifacts/embeddings/index.json",
                                                                     "artifacts/scorers/index.json"]
    scorers = json.loads((project / "artifacts/scorers/index.json").read_text())
    assert len(scorers["scorers"]["context"]["versions"]) == 3
    index = json.loads((project / "artifacts/embeddings/index.json").read_text())
    manifest = json.loads((project / "artifacts/export_manifest.json").read_text())
    assert len(index["models"]["deepwalk"]) == 2
    assert {v["model"]: v["version"] for v in manifest["versions"]} == index["current"]


def test_truncated_output_is_detected_and_rebuilt(done_project):
    project, hashes, _ = done_project
    victim = project / "data/visibility/visibility.parquet"
    victim.chmod(0o644)
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    status = run_pipeline(project, "status", check=False)
    assert status.returncode == 1
    assert "visibility" in status.stdout and "data/visibility" in status.stdout
    rerun = run_pipeline(project, "run", "all")
    assert "visibility" in stages_ran(rerun)
    sight = "data/visibility/visibility.parquet"
    assert artifact_hashes(project)[sight] == hashes[sight]


def test_bad_scene_file_fails_clearly_and_loses_nothing(done_project, tmp_path):
    project, _, _ = done_project
    before = artifact_hashes(project)
    lock_before = (project / "pipeline.lock").read_bytes()
    dumps = tmp_path / "dumps"
    dumps.mkdir()
    bad_object = {
        "objectId": "Apple|1|2|3", "objectType": "Apple", "name": "Apple_1",
        "position": {"x": float("nan"), "y": 0.9, "z": 1.0}, "rotation": {"x": 0, "y": 0, "z": 0},
        "axisAlignedBoundingBox": {"center": {"x": 0, "y": 0.9, "z": 1.0}, "size": {"x": 0.1, "y": 0.1, "z": 0.1}},
        "parentReceptacles": None, "receptacleObjectIds": None,
        "openable": False, "isOpen": False, "pickupable": True, "receptacle": False,
    }
    (dumps / "FloorPlan5.json").write_text(json.dumps({"sceneName": "FloorPlan5", "objects": [bad_object]}))
    failed = run_pipeline(project, "run", "acquire", "-P", "data.source=metadata_dir", "-P", f"data.path={dumps}",
                          "-P", "data.scenes=null", check=False)
    assert failed.returncode != 0
    message = failed.stdout + failed.stderr
    assert "FloorPlan5" in message and "Apple|1|2|3" in message and "position" in message
    assert artifact_hashes(project) == before
    assert (project / "pipeline.lock").read_bytes() == lock_before


def test_sigkill_mid_stage_then_rerun_equals_an_uninterrupted_run(done_project, tmp_path, wheelhouse):
    """Also the determinism check: a second project from scratch gives the same bytes."""
    _, expected, _ = done_project
    project = make_project(tmp_path / "b", wheelhouse)
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    proc = subprocess.Popen([str(PIPELINE), "--project", str(project), "run", "all"], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    killed = False
    for line in proc.stdout:
        if line.startswith("running visibility"):
            time.sleep(2.0)
            os.killpg(proc.pid, signal.SIGKILL)
            killed = True
            break
    proc.wait()
    assert killed, "visibility never started"
    assert not (project / "data/visibility").exists()
    status = run_pipeline(project, "status", check=False)
    assert status.returncode == 1 and "visibility: stale" in status.stdout
    resumed = run_pipeline(project, "run", "all")
    assert "acquire" not in stages_ran(resumed) and "visibility" in stages_ran(resumed)
    assert differing(expected, artifact_hashes(project)) == []


def test_an_import_reruns_export_nav_eval_and_report_and_is_scored(done_project, tmp_path, shared_data):
    project = tmp_path / "imported"
    shutil.copytree(done_project[0], project, symlinks=True)
    store = project / "artifacts/embeddings"
    exported = {k: v for k, v in artifact_hashes(project).items() if k.startswith("artifacts/embeddings/")}
    imported = run_pipeline(project, "embeddings", "import", "--format", "spatialembeddings-graph",
                            str(shared_data / "spatialembeddings"), "--name", "reference-graph")
    assert "reference-graph@" in imported.stdout and "now reference-graph@current" in imported.stdout
    status = run_pipeline(project, "status", check=False)
    assert status.returncode == 1 and "out artifacts/embeddings/ changed" in status.stdout
    # export: its output, the store, changed (it checks the store and adds nothing); nav_eval:
    # its input, the store, changed; report: nav_eval's output changed.
    again = run_pipeline(project, "run", "all")
    assert stages_ran(again) == {"export", "nav_eval", "report"}
    now = artifact_hashes(project)
    assert {k: now[k] for k in exported if k != "artifacts/embeddings/index.json"} == {
        k: v for k, v in exported.items() if k != "artifacts/embeddings/index.json"}
    summary = json.loads((project / "artifacts/nav_eval/summary.json").read_text())
    version = json.loads((store / "index.json").read_text())["current"]["reference-graph"]
    assert summary["embedding_versions"]["reference-graph"] == version
    assert "reference-graph" in summary["protocols"]["seed"]["agents"]
    assert stages_ran(run_pipeline(project, "run", "all")) == set()


def test_a_damaged_store_table_is_detected_and_exported_again(done_project, tmp_path):
    project = tmp_path / "damaged"
    shutil.copytree(done_project[0], project, symlinks=True)
    before = artifact_hashes(project)
    manifest = json.loads((project / "artifacts/export_manifest.json").read_text())
    table = project / "artifacts/embeddings" / manifest["versions"][0]["path"]
    table.chmod(0o644)
    table.write_bytes(table.read_bytes()[:-100])
    (project / "artifacts/embeddings/index.json").unlink()
    status = run_pipeline(project, "status", check=False)
    assert status.returncode == 1 and "export: stale" in status.stdout and "out artifacts/embeddings/ changed" in \
        status.stdout
    repaired = run_pipeline(project, "run", "all")
    # The same bytes again, so nothing that reads the store is stale.
    assert stages_ran(repaired) == {"export"}
    assert differing(before, artifact_hashes(project)) == []


def test_readme_consumer_example_runs(done_project):
    project, _, _ = done_project
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Consuming the embeddings", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    env = dict(os.environ, SPATIAL_EMBEDDINGS_ROOT=str(project / "artifacts/embeddings"))
    proc = subprocess.run([sys.executable, "-c", code], env=env, text=True, capture_output=True, cwd=project)
    assert proc.returncode == 0, proc.stderr
    assert "deepwalk" in proc.stdout
