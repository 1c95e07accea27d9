"""The transfer table: the `store-parquet` import format that carries a
trained table from one project's store into another's, and benchmarks/transfer.py end
to end on a few real ProcTHOR houses and the e2e iTHOR subset."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from app.cli.embeddings import embeddings
from models.store import load_embeddings, table_path
from models.store.formats import ImportFormatError, import_vectors
from stages.trained import NATIVE
from tests.conftest import ROOT

#: tests/test_e2e.py's iTHOR subset: one train and one test scene per room type
SUBSET = ["FloorPlan1", "FloorPlan26", "FloorPlan201", "FloorPlan227",
          "FloorPlan301", "FloorPlan328", "FloorPlan401", "FloorPlan429"]
TRAINED = NATIVE
EPISODE = ["scene", "query", "start", "draw", "episode_set"]


def cli(root: Path, *args: object) -> Result:
    return CliRunner().invoke(embeddings, ["--root", str(root), *map(str, args)], catch_exceptions=False)


@pytest.fixture()
def robocse_store(tmp_path: Path, shared_data: Path) -> Path:
    """A store holding the paper's RoboCSE vectors (real, with the alias rule)."""
    root = tmp_path / "a"
    import_vectors("spatialembeddings-robocse", shared_data / "spatialembeddings", "reference-robocse", root=root)
    return root


def test_store_parquet_import_is_the_stored_table(tmp_path: Path, robocse_store: Path) -> None:
    source = load_embeddings("reference-robocse", root=robocse_store)
    path = table_path("reference-robocse", root=robocse_store)
    other = tmp_path / "b"
    r = cli(other, "import", "--format", "store-parquet", path, "--name", "robocse-from-a")
    assert r.exit_code == 0, r.output
    assert "new version; now robocse-from-a@current" in r.output
    copy = load_embeddings("robocse-from-a", root=other)
    assert copy.entities == source.entities and copy.kinds == source.kinds
    assert np.array_equal(copy.vectors, source.vectors) and copy.alias == source.alias
    assert copy.similarity("Bed", "Pillow") == source.similarity("Bed", "Pillow")  # the alias rule (max) kept
    assert copy.meta.source == "import:store-parquet"
    came_from = copy.meta.params["from"]
    assert (came_from["model"], came_from["version"]) == ("reference-robocse", source.version)
    assert came_from["params"] == source.meta.params and came_from["metrics"] == source.meta.metrics
    # the version folder names the same table: nothing new
    again = cli(other, "import", "--format", "store-parquet", path.parent, "--name", "robocse-from-a")
    assert again.exit_code == 0 and "already stored (identical content)" in again.output


def test_store_parquet_refuses_changed_and_foreign_tables(tmp_path: Path, robocse_store: Path) -> None:
    path = table_path("reference-robocse", root=robocse_store)
    other = tmp_path / "b"
    # one component changed, the store's metadata (and its version id) kept
    table = pq.read_table(path)
    vectors = np.array(load_embeddings("reference-robocse", root=robocse_store).vectors)
    vectors[3, 1] += 0.5
    dim = vectors.shape[1]
    changed = pa.table({"entity": table.column("entity"), "kind": table.column("kind"),
                        "vector": pa.FixedSizeListArray.from_arrays(pa.array(vectors.reshape(-1), pa.float32()), dim)},
                       schema=table.schema)
    pq.write_table(changed, tmp_path / "changed.parquet")
    with pytest.raises(ImportFormatError, match="content changed since it was stored as reference-robocse@"):
        import_vectors("store-parquet", tmp_path / "changed.parquet", "x", root=other)
    # a Parquet file that is no store table
    pq.write_table(pa.table({"entity": ["Apple"], "vector": [[1.0, 2.0]]}), tmp_path / "plain.parquet")
    r = cli(other, "import", "--format", "store-parquet", tmp_path / "plain.parquet", "--name", "x")
    assert r.exit_code == 2 and "not an embedding-store table" in r.output and "Traceback" not in r.output
    r = cli(other, "import", "--format", "store-parquet", path, "--name", "x", "--names", "thor")
    assert r.exit_code == 2 and "--names applies to word2vec and fasttext imports only" in r.output
    assert not (other / "x").exists()


@pytest.mark.slow
def test_transfer_recipe_end_to_end(tmp_path: Path, shared_data: Path) -> None:
    if not (shared_data / "procthor_1k").is_dir():
        pytest.skip(f"{shared_data / 'procthor_1k'} not found")
    before = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout
    work, out = tmp_path / "work", tmp_path / "transfer.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "transfer.py"), "--houses", "8", "--ithor-scenes", ",".join(SUBSET),
         "--work", str(work), "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    result = json.loads(out.read_text())
    assert result["houses"] == {"total": 8, "train": 7, "val": 1}
    assert set(result["sets"]) == {"ithor-unseen", "procthor-unseen", "procthor-all"}
    # the whole-project sets are nav_eval's own numbers
    assert result["sets"]["ithor-unseen"]["matches_nav_eval_summary"] is True
    assert result["sets"]["procthor-all"]["matches_nav_eval_summary"] is True
    assert result["sets"]["procthor-unseen"]["scenes"] == 1 and result["sets"]["procthor-all"]["scenes"] == 8
    assert result["sets"]["ithor-unseen"]["scenes"] == 4  # the subset's test scenes

    for name, s in result["sets"].items():
        rows = [r for r in result["rows"] if r["set"] == name]
        assert s["episodes"] > 0
        for model in (*TRAINED, "context"):
            inside = [r for r in rows if r["model"] == model and r["role"] == "in-domain"]
            moved = [r for r in rows if r["model"] == model and r["role"] == "transferred"]
            assert len(inside) == len(moved) == 1, (name, model)
            assert inside[0]["trained_on"] != moved[0]["trained_on"]
            assert inside[0]["episode_ids_sha256"] == moved[0]["episode_ids_sha256"] == s["episode_ids_sha256"]
            assert inside[0]["episodes"] == moved[0]["episodes"] == s["episodes"]
            assert 0.0 <= inside[0]["SPL"] <= 1.0 and 0.0 <= moved[0]["SPL"] <= 1.0
            pair = [p for p in result["pairs"] if p["set"] == name and p["model"] == model]
            assert len(pair) == 1 and pair[0]["SPL_diff"] == pytest.approx(moved[0]["SPL"] - inside[0]["SPL"])
        cov = {c["agent"]: c for c in result["coverage"] if c["set"] == name}
        for c in cov.values():
            assert 0 <= c["query_types_missing"] <= c["query_types_played"] == cov["deepwalk"]["query_types_played"]
            assert len(c["missing"]) == c["query_types_missing"]
            assert 0 <= c["hard_episodes_missing_query"] <= c["hard_episodes"]
    # iTHOR has bathrooms, ProcTHOR houses none: the ProcTHOR-trained tables lack query types played in iTHOR
    ithor_cov = {c["agent"]: c for c in result["coverage"] if c["set"] == "ithor-unseen"}
    assert ithor_cov["spatial-procthor"]["query_types_missing"] > ithor_cov["spatial"]["query_types_missing"]

    # independently of the script: the episodes.parquet of each project, hard/objectnav
    for key, other in (("ithor", "procthor"), ("procthor", "ithor")):
        project = work / key
        df = pd.read_parquet(project / "artifacts/nav_eval/episodes.parquet")
        hard = df[(df["protocol"] == "objectnav") & (df["stratum"] == "hard")]
        for model in TRAINED:
            a = hard[hard["embedding"] == model][EPISODE].sort_values(EPISODE).reset_index(drop=True)
            b = hard[hard["embedding"] == f"{model}-{other}"][EPISODE].sort_values(EPISODE).reset_index(drop=True)
            assert len(a) > 0 and a.equals(b), (key, model)
            # the transferred table is the other project's trained table itself
            src = load_embeddings(model, root=work / other / "artifacts/embeddings")
            moved_table = load_embeddings(f"{model}-{other}", root=project / "artifacts/embeddings")
            assert moved_table.entities == src.entities and np.array_equal(moved_table.vectors, src.vectors)
            assert moved_table.meta.params["from"]["version"] == src.version
    # the repository's own files are untouched
    assert subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout == before
