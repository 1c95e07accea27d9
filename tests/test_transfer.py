"""The `store-parquet` import format: a trained table carried from one project's store into another's."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from models.store import load_embeddings, table_path
from models.store.cli import embeddings
from models.store.formats import ImportFormatError, import_vectors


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

