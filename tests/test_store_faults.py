"""SIGKILL at each write step of the embedding store (models.store.index.FAULT_POINTS:
temporary folder written, renamed into place, index temp written, index replaced),
during `pipeline embeddings import` (which writes the project's store outside any
stage) and during the `export` stage (which writes its copy of the store): right
after the kill the store is whole, old or new; fsck finds nothing it cannot repair;
the next run recovers to the bytes of an uninterrupted run."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from models.store import load_embeddings
from models.store.index import FAULT_POINTS, read_index
from models.store.integrity import scan_store
from tests.support.store_project import STORE, make_store_project, own_reasons, pipeline, run_export, tree_hashes

PIPELINE_MODELS = ("deepwalk", "analogy", "spatial")


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    project = make_store_project(tmp_path_factory.mktemp("faults") / "base", shared_data)
    run_export(project)
    return project


def _copy(base: Path, dest: Path) -> Path:
    shutil.copytree(base, dest, symlinks=True)
    return dest


def _import(project: Path, shared_data: Path, fault: str | None = None):
    return pipeline(project, "embeddings", "import", "--format", "spatialembeddings-graph",
                    str(shared_data / "spatialembeddings"), "--name", "reference-graph", fault=fault)


def _with_reference(project: Path, shared_data: Path) -> None:
    """Change export's params so that its next run writes new versions (the paper's two)."""
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["export"]["reference_path"] = str(shared_data / "spatialembeddings")
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def produced(project: Path) -> dict[str, str]:
    """What the pipeline makes: its models' version folders, their index entries and pins, the manifest."""
    store = project / STORE
    files = {k: v for k, v in tree_hashes(store).items() if k.split("/")[0] in PIPELINE_MODELS}
    index = json.loads((store / "index.json").read_text())
    files["index: pipeline models"] = json.dumps({m: index["models"].get(m) for m in PIPELINE_MODELS})
    files["index: pipeline pins"] = json.dumps({m: index["current"].get(m) for m in PIPELINE_MODELS})
    files["manifest"] = (project / "artifacts" / "export_manifest.json").read_text()
    return files


def assert_whole(project: Path) -> None:
    """Every listed version loads (content checked); fsck finds only what it repairs itself."""
    store = project / STORE
    for entry in read_index(store).entries():
        assert load_embeddings(entry.model, entry.version, root=store).version == entry.version
    scan = scan_store(store)
    assert all(f.repairable for f in scan.findings), [f.line() for f in scan.findings]
    check = pipeline(project, "embeddings", "fsck")
    assert check.returncode in (0, 1) and "damaged" not in check.stdout and "lost" not in check.stdout, check.stdout


@pytest.fixture(scope="module")
def after_import(base: Path, tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    project = _copy(base, tmp_path_factory.mktemp("reference") / "p")
    assert _import(project, shared_data).returncode == 0
    run_export(project)
    return project


@pytest.mark.slow
@pytest.mark.parametrize("point", FAULT_POINTS)
def test_a_kill_during_an_import_leaves_the_store_whole(base: Path, after_import: Path, tmp_path: Path,
                                                        shared_data: Path, point: str) -> None:
    victim = _copy(base, tmp_path / "victim")
    store = victim / STORE
    old_index = (store / "index.json").read_bytes()
    killed = _import(victim, shared_data, fault=point)
    assert killed.returncode == -9, f"the fault point {point!r} was never reached:\n{killed.stderr}"
    assert (store / "index.json").read_bytes() in (old_index, (after_import / STORE / "index.json").read_bytes())
    assert_whole(victim)
    # The import committed once its folder was renamed into place; the next run lists it.
    committed = point != "store-tmp-written"
    run_export(victim)
    assert produced(victim) == produced(after_import)
    assert ("reference-graph" in read_index(store).models) is committed
    if committed:
        assert {k: v for k, v in tree_hashes(store).items() if k.startswith("reference-graph/")} == {
            k: v for k, v in tree_hashes(after_import / STORE).items() if k.startswith("reference-graph/")}
    assert scan_store(store).clean and not list(store.rglob(".tmp-*"))
    assert own_reasons(victim, "export") == []


@pytest.fixture(scope="module")
def after_export(base: Path, tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    project = _copy(base, tmp_path_factory.mktemp("reference") / "e")
    _with_reference(project, shared_data)
    run_export(project)
    return project


@pytest.mark.slow
@pytest.mark.parametrize("point", FAULT_POINTS)
def test_a_kill_during_the_export_leaves_the_installed_store_as_it_was(base: Path, after_export: Path,
                                                                      tmp_path: Path, shared_data: Path,
                                                                      point: str) -> None:
    victim = _copy(base, tmp_path / "victim")
    before = tree_hashes(victim / STORE)
    _with_reference(victim, shared_data)
    killed = pipeline(victim, "run", "export", "--no-upstream", fault=point)
    assert killed.returncode == -9, f"the fault point {point!r} was never reached:\n{killed.stderr}"
    assert tree_hashes(victim / STORE) == before  # the stage wrote its copy; the engine installs it on success
    assert_whole(victim)
    run_export(victim)
    assert tree_hashes(victim / STORE) == tree_hashes(after_export / STORE)
    assert own_reasons(victim, "export") == []
