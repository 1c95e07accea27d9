"""The store's integrity: what a scan finds, what a repair fixes, what the export does
with damage in its copy of the store. Real tables: the
paper's released vectors (../shared/data/spatialembeddings)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from models.store import CorruptTableError, DamagedStoreError, StoreError, load_embeddings
from models.store.formats import import_vectors, read_spatialembeddings_graph
from models.store.index import FORMAT, read_index
from models.store.integrity import repair_store, scan_store
from models.store.versions import write_version
from pipeline.stage import StageContext
from stages.export import run as run_export
from tests.support.store_project import thor_rows, tree_hashes, write_trained

GRAPH = "spatialembeddings-graph"


@pytest.fixture()
def store(tmp_path: Path, shared_data: Path) -> Path:
    """Three versions of two models: an import and two exported tables."""
    root = tmp_path / "store"
    folder = shared_data / "spatialembeddings"
    import_vectors(GRAPH, folder, "reference-graph", root=root,
                   origin={"by": "import", "format": GRAPH, "path": str(folder), "names": None})
    imp = read_spatialembeddings_graph(folder)
    names, vecs = thor_rows(imp.entities, imp.vectors)
    for scale in (1, 2):
        write_version("deepwalk", names, ["object"] * len(names), vecs * scale, source="train:deepwalk",
                      origin={"by": "export"}, root=root)
    return root


def kinds(scan) -> list[tuple[str, str]]:
    return [(f.kind, f.path) for f in scan.findings]


def test_a_whole_store_scans_clean_and_repair_changes_nothing(store: Path) -> None:
    before = tree_hashes(store)
    scan = scan_store(store)
    assert scan.clean and sum(len(v) for v in scan.index.models.values()) == 3
    assert repair_store(store).repaired == [] and tree_hashes(store) == before


@pytest.mark.parametrize("damage", ["truncate", "delete", "garbage"])
def test_the_index_is_rebuilt_from_the_version_folders(store: Path, damage: str) -> None:
    index = store / "index.json"
    original = index.read_bytes()
    current = read_index(store).current
    if damage == "truncate":
        index.write_bytes(original[: len(original) // 2])
    elif damage == "delete":
        index.unlink()
    else:
        index.write_text('{"format": "spatial-embeddings-index/2", "models": 5}')
    with pytest.raises(StoreError, match="fsck --repair"):  # readers say how to fix it; they never write
        load_embeddings("deepwalk", root=store)
    assert [f.kind for f in scan_store(store).findings] == ["index"]
    scan = repair_store(store, current=current)  # the pins come back from what the export made
    assert scan.clean and scan.repaired == ["rewrote index.json from the version folders"]
    assert index.read_bytes() == original


def test_a_corrupt_table_is_named_with_its_remedy_and_rewritten_by_the_same_content(store: Path) -> None:
    entry = read_index(store).models["reference-graph"][0]
    path = store / entry.path
    data = path.read_bytes()
    path.chmod(0o644)
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x40  # one bit inside the floats: still a readable Parquet file
    path.write_bytes(bytes(flipped))
    with pytest.raises(CorruptTableError, match="content changed since it was stored.*re-import it: "
                                                "`pipeline embeddings import --format spatialembeddings-graph"):
        load_embeddings("reference-graph", root=store)
    scan = repair_store(store)
    assert kinds(scan) == [("damaged", entry.path.rsplit("/", 1)[0])]
    assert "pipeline embeddings import --format spatialembeddings-graph" in scan.findings[0].line()
    assert read_index(store).find("reference-graph", entry.version) == entry  # still listed, not hidden
    folder = Path(json.loads(json.dumps(entry.origin))["path"])
    again = import_vectors(GRAPH, folder, "reference-graph", root=store)
    assert again.repaired and again.entry == entry and path.read_bytes() == data
    assert scan_store(store).clean


def test_an_unrecorded_folder_is_adopted_and_leftovers_are_removed(store: Path, tmp_path: Path,
                                                                   shared_data: Path) -> None:
    other = tmp_path / "other"
    imp = read_spatialembeddings_graph(shared_data / "spatialembeddings")
    sv = write_version("glove50", imp.entities[:40], ["object"] * 40, imp.vectors[:40], source="language:glove50",
                       root=other)
    shutil.copytree(other / "glove50", store / "glove50")  # a folder copied in by hand
    (store / "glove50" / sv.entry.version / "entry.json").unlink()
    (store / "deepwalk" / ".tmp-deepwalk-x1").mkdir()  # an interrupted write
    (store / ".tmp-index.json.123").write_text("{")
    scan = scan_store(store)
    assert sorted(kinds(scan)) == [("index", "index.json"), ("leftover", ".tmp-index.json.123"),
                                   ("leftover", "deepwalk/.tmp-deepwalk-x1"),
                                   ("orphan", f"glove50/{sv.entry.version}")]
    scan = repair_store(store)
    assert scan.clean and not list(store.rglob(".tmp-*"))
    adopted = read_index(store).find("glove50", sv.entry.version)
    assert adopted is not None and adopted.seq == 3 and adopted.origin == {"by": "export"}
    assert load_embeddings("glove50", root=store).version == sv.entry.version


def test_a_lost_version_stays_listed_until_forgotten(store: Path) -> None:
    entry = read_index(store).models["reference-graph"][0]
    shutil.rmtree(store / entry.path.rsplit("/", 1)[0])
    with pytest.raises(CorruptTableError, match="listed in the index but missing; re-import it"):
        load_embeddings("reference-graph", root=store)
    assert kinds(repair_store(store)) == [("lost", entry.path)]  # kept: the error keeps saying what to do
    assert read_index(store).find("reference-graph", entry.version) is not None
    scan = repair_store(store, forget_lost=True)
    assert scan.clean and "forgot reference-graph@" in scan.repaired[0] and "re-import it" in scan.repaired[0]
    assert "reference-graph" not in read_index(store).models


def test_an_index_json_folder_is_refused_by_name_and_reported(tmp_path: Path, store: Path) -> None:
    with pytest.raises(StoreError, match="reserved"):
        write_version("index.json", ["a"], ["object"], np.ones((1, 2)), root=tmp_path / "fresh")
    assert not (tmp_path / "fresh").exists()
    # A store made before the name was refused: the folder is reported, never deleted.
    (store / "index.json").unlink()
    (store / "index.json" / "0123456789abcdef").mkdir(parents=True)
    with pytest.raises(DamagedStoreError, match="index.json is a folder.*move it out of the store"):
        repair_store(store)
    assert (store / "index.json" / "0123456789abcdef").is_dir()


def _write_first_format(root: Path, shared_data: Path) -> list[str]:
    """A store as the first format wrote it: zstd tables, an index with creation times and checksums."""
    imp = read_spatialembeddings_graph(shared_data / "spatialembeddings")
    names, vecs = thor_rows(imp.entities, imp.vectors)
    made: list[tuple[str, str, str]] = []
    for scale, created in ((1, "2026-01-02T00:00:00.000001Z"), (3, "2026-01-01T00:00:00.000001Z")):
        sv = write_version("deepwalk", names, ["object"] * len(names), vecs * scale, source="train:deepwalk",
                           root=root / "scratch")
        table = pq.read_table(root / "scratch" / sv.entry.path)
        folder = root / "store" / "deepwalk" / sv.entry.version
        folder.mkdir(parents=True)
        pq.write_table(table, folder / "embeddings.parquet", compression="zstd")
        made.append((created, sv.entry.version, f"deepwalk/{sv.entry.version}/embeddings.parquet"))
    index = {"format": FORMAT, "models": {"deepwalk": [
        {"version": v, "created": c, "dim": 25, "rows": len(names), "sha256": "0" * 64, "path": p, "source": "train"}
        for c, v, p in made]}}
    (root / "store" / "index.json").write_text(json.dumps(index))
    (root / "store" / ".index.lock").write_text("")
    return [v for _, v, _ in sorted(made)]


def test_a_store_of_the_first_format_is_adopted_in_its_creation_order(tmp_path: Path, shared_data: Path) -> None:
    by_time = _write_first_format(tmp_path, shared_data)
    store = tmp_path / "store"
    with pytest.raises(StoreError, match="not a valid embedding-store index.*fsck --repair"):
        load_embeddings("deepwalk", root=store)
    scan = repair_store(store)
    assert [f.kind for f in scan.findings] == ["stray"]  # the old lock file: reported, left alone
    assert [e.version for e in read_index(store).models["deepwalk"]] == by_time
    assert load_embeddings("deepwalk", "latest", root=store).version == by_time[-1]
    assert all(e.origin == {"by": "export"} for e in read_index(store).entries())


# --------------------------------------------------------------------------- the export stage


@pytest.fixture()
def project(tmp_path: Path, shared_data: Path) -> Path:
    write_trained(tmp_path, shared_data)
    return tmp_path


def export(project: Path) -> dict:
    run_export(StageContext(root=project, params={"export": {"language_baselines": [], "reference_path": None}}))
    return json.loads((project / "artifacts" / "export_manifest.json").read_text())


def test_export_keeps_imports_and_a_rerun_writes_the_same_bytes(project: Path, shared_data: Path) -> None:
    store = project / "artifacts" / "embeddings"
    export(project)
    import_vectors(GRAPH, shared_data / "spatialembeddings", "reference-graph", root=store)
    after_import = tree_hashes(store)
    export(project)
    assert tree_hashes(store) == after_import  # the import survives; nothing rewritten
    assert set(read_index(store).models) == {"analogy", "deepwalk", "reference-graph", "spatial"}


def test_export_repairs_what_it_made(project: Path) -> None:
    store = project / "artifacts" / "embeddings"
    manifest = export(project)
    whole = tree_hashes(store)
    deepwalk = next(v for v in manifest["versions"] if v["model"] == "deepwalk")
    table = store / deepwalk["path"]
    table.chmod(0o644)
    table.write_bytes(table.read_bytes()[:1000])  # truncated
    (store / "index.json").write_text("{")  # and the index damaged
    (store / "analogy" / ".tmp-analogy-zz").mkdir()  # and a leftover
    assert export(project) == manifest
    assert tree_hashes(store) == whole


def test_export_drops_damaged_tables_it_no_longer_makes(project: Path, caplog: pytest.LogCaptureFixture) -> None:
    store = project / "artifacts" / "embeddings"
    export(project)
    entities = load_embeddings("deepwalk", root=store)
    old = write_version("deepwalk", entities.entities, entities.kinds, np.array(entities.vectors) * 2,
                        source="train:deepwalk", origin={"by": "export"}, root=store, make_current=False).entry
    (store / old.path).chmod(0o644)
    (store / old.path).write_bytes(b"PAR1")
    export(project)
    assert read_index(store).find("deepwalk", old.version) is None and not (store / old.path).exists()
    assert "removed deepwalk@" in caplog.text


def test_export_stops_at_a_damaged_import_and_says_how_to_restore_it(project: Path, shared_data: Path) -> None:
    store = project / "artifacts" / "embeddings"
    export(project)
    folder = shared_data / "spatialembeddings"
    entry = import_vectors(GRAPH, folder, "reference-graph", root=store,
                           origin={"by": "import", "format": GRAPH, "path": str(folder), "names": None}).entry
    (store / entry.path).chmod(0o644)
    (store / entry.path).write_bytes(b"not parquet at all")
    before = tree_hashes(store)
    with pytest.raises(DamagedStoreError, match=f"reference-graph@{entry.version}.*`pipeline embeddings import "
                                                f"--format {GRAPH} {folder} --name reference-graph`"):
        export(project)
    assert tree_hashes(store) == before  # (the engine would also leave the installed store as it was)
    import_vectors(GRAPH, folder, "reference-graph", root=store)  # the command it names
    export(project)
    assert scan_store(store).clean


def test_table_files_hold_the_documented_schema(store: Path) -> None:
    entry = read_index(store).models["deepwalk"][0]
    t = pq.read_table(store / entry.path)
    assert t.schema.field("vector").type == pa.list_(pa.float32(), 25)
    assert [f.name for f in t.schema] == ["entity", "kind", "vector"]
    assert json.loads(t.schema.metadata[b"version"]) == entry.version
