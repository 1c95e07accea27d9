"""Hostile input to the embedding store: names with a final newline, bytes that are not
UTF-8, repeated words, decompression bombs, a full disk. Each is one line naming the
file (and line), exit status 2, no traceback, and nothing left in the store.

Files are real (the paper's vectors, gensim's own writers, pyarrow's Parquet writer);
the full disk is a real one: a tmpfs mounted for the test (skipped where mounting is
not allowed).
"""
from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from app.cli.embeddings import embeddings
from models.store import StoreError, list_versions
from models.store.index import VERSION_RE, IndexEntry, validate_model_name
from models.store.versions import DECODED_FLOOR


def cli(root: Path, *args: object) -> Result:
    return CliRunner().invoke(embeddings, ["--root", str(root), *map(str, args)], catch_exceptions=False)


def assert_one_line_error(r: Result, *parts: str) -> None:
    assert r.exit_code == 2, r.output
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in r.output, r.output
    for part in parts:
        assert part in errors[0], (part, r.output)


@pytest.mark.parametrize("name", ["nl\n", "deepwalk\n", "a\nb", "x\r", "\nx"])
def test_a_name_with_a_newline_is_refused(name: str, tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(StoreError, match="invalid model name"):
        validate_model_name(name)
    root = tmp_path / "store"
    r = cli(root, "import", "--format", "spatialembeddings-graph", shared_data / "spatialembeddings", "--name", name)
    assert_one_line_error(r, "invalid model name", repr(name))
    assert not root.exists()


def test_a_version_with_a_final_newline_is_no_version() -> None:
    assert VERSION_RE.fullmatch("0123456789abcdef")
    assert not VERSION_RE.fullmatch("0123456789abcdef\n")
    record = {"model": "m", "version": "0123456789abcdef\n", "seq": 0, "dim": 1, "rows": 1, "bytes": 1}
    with pytest.raises(StoreError, match="16 hex digits"):
        IndexEntry.from_record(record, "entry.json")


def test_a_folder_named_with_a_newline_is_stray_for_fsck(tmp_path: Path, shared_data: Path) -> None:
    root = tmp_path / "store"
    assert cli(root, "import", "--format", "spatialembeddings-graph", shared_data / "spatialembeddings",
               "--name", "g").exit_code == 0
    shutil.copytree(root / "g", root / "g\n")
    r = cli(root, "fsck")  # not a model folder: named as stray, never called whole
    assert r.exit_code == 1 and "stray    g\n/: invalid model name 'g\\n'" in r.output, r.output


@pytest.fixture()
def graph_copy(tmp_path: Path, shared_data: Path) -> Path:
    folder = tmp_path / "graph"
    folder.mkdir()
    for name in ("graph_vectors.tsv", "graph_columns.tsv"):
        shutil.copy(shared_data / "spatialembeddings" / name, folder / name)
    return folder


def _spoil_line(path: Path, line: int, column: int) -> None:
    """Replace the byte at (line, column), both 1-based, with 0xff (not UTF-8)."""
    lines = path.read_bytes().split(b"\n")
    lines[line - 1] = lines[line - 1][:column - 1] + b"\xff" + lines[line - 1][column:]
    path.write_bytes(b"\n".join(lines))


@pytest.mark.parametrize("file", ["graph_columns.tsv", "graph_vectors.tsv"])
def test_a_byte_that_is_not_utf8_names_the_file_and_line(graph_copy: Path, tmp_path: Path, file: str) -> None:
    _spoil_line(graph_copy / file, 5, 2)
    r = cli(tmp_path / "store", "import", "--format", "spatialembeddings-graph", graph_copy, "--name", "g")
    assert_one_line_error(r, f"{graph_copy / file}:5: not UTF-8 text (byte 0xff at column 2)")
    assert not (tmp_path / "store").exists()


def test_openke_names_and_names_files_that_are_not_utf8(tmp_path: Path, shared_data: Path) -> None:
    folder = tmp_path / "robocse"
    shutil.copytree(shared_data / "spatialembeddings", folder)
    _spoil_line(folder / "entity2id.txt", 3, 1)
    r = cli(tmp_path / "store", "import", "--format", "spatialembeddings-robocse", folder / "robocse_vectors.npy",
            "--name", "r")
    assert_one_line_error(r, f"{folder / 'entity2id.txt'}:3: not UTF-8 text")
    w2v = tmp_path / "w.txt"
    w2v.write_text("2 2\napple 0.1 0.2\npear 0.3 0.4\n")
    names = tmp_path / "names.txt"
    names.write_bytes(b"Apple\nPe\xe9r\n")
    r = cli(tmp_path / "store", "import", "--format", "word2vec", w2v, "--name", "w", "--names", names)
    assert_one_line_error(r, f"{names}:2: not UTF-8 text (byte 0xe9 at column 3)")
    w2v.write_bytes(b"2 2\napple 0.1 0.2\np\xffar 0.3 0.4\n")
    r = cli(tmp_path / "store", "import", "--format", "word2vec", w2v, "--name", "w")
    assert_one_line_error(r, f"{w2v}:3: not UTF-8 text")
    assert not (tmp_path / "store").exists()


def test_a_repeated_word_names_the_file_the_line_and_the_word(tmp_path: Path) -> None:
    from gensim.models import KeyedVectors

    text = tmp_path / "dup.txt"
    text.write_text("3 2\napple 0.1 0.2\npear 0.3 0.4\napple 0.5 0.6\n")
    r = cli(tmp_path / "store", "import", "--format", "word2vec", text, "--name", "w")
    assert_one_line_error(r, str(text), "line 4: the word 'apple' is given twice (first at line 2)")
    binary = tmp_path / "dup.bin"
    kv = KeyedVectors(vector_size=2)
    kv.add_vectors(["apple", "pear", "plum"], np.arange(6, dtype=np.float32).reshape(3, 2))
    kv.save_word2vec_format(str(binary), binary=True)
    binary.write_bytes(binary.read_bytes().replace(b"plum ", b"pear "))
    r = cli(tmp_path / "store", "import", "--format", "word2vec", binary, "--name", "w")
    assert_one_line_error(r, str(binary), "record 3: the word 'pear' is given twice (first at record 2)")
    assert not (tmp_path / "store").exists()


def _parquet_table(entities: list[str], kinds: list[str], vectors: np.ndarray) -> pa.Table:
    meta = {"model": "bomb", "version": "0" * 16, "dim": int(vectors.shape[1]), "params": {}, "input_hash": None,
            "code_hash": None, "metrics": {}, "alias": None, "source": "", "format": "spatial-embeddings/1"}
    column = pa.FixedSizeListArray.from_arrays(pa.array(vectors.ravel()), vectors.shape[1])
    table = pa.table({"entity": entities, "kind": kinds, "vector": column})
    return table.replace_schema_metadata({k: json.dumps(v) for k, v in meta.items()})


def test_a_zero_vector_bomb_is_refused_from_its_footer(tmp_path: Path) -> None:
    rows, dim = 17_000, 1024  # 70 MB of floats (past the floor of the cap) in a gzip file of ~70 kB
    assert rows * dim * 4 > DECODED_FLOOR
    folder = tmp_path / "bomb"
    folder.mkdir()
    table = _parquet_table([f"e{i}" for i in range(rows)], ["object"] * rows, np.zeros((rows, dim), np.float32))
    pq.write_table(table, folder / "embeddings.parquet", compression="gzip")
    assert (folder / "embeddings.parquet").stat().st_size < 200_000
    r = cli(tmp_path / "store", "import", "--format", "store-parquet", folder, "--name", "b")
    assert_one_line_error(r, str(folder / "embeddings.parquet"), "decompression bomb", "footer says")
    assert not (tmp_path / "store").exists()


def test_a_string_bomb_is_refused_while_it_is_decoded(tmp_path: Path) -> None:
    """A dictionary-encoded column: the footer's page sizes are small, the decoded column is not."""
    rows = 70_000
    kind = "k" * 1000  # 70 MB once decoded, a few kB in the file
    folder = tmp_path / "bomb"
    folder.mkdir()
    table = _parquet_table([f"e{i}" for i in range(rows)], [kind] * rows, np.zeros((rows, 1), np.float32))
    pq.write_table(table, folder / "embeddings.parquet", compression="gzip", use_dictionary=True)
    r = cli(tmp_path / "store", "import", "--format", "store-parquet", folder, "--name", "b")
    assert_one_line_error(r, str(folder / "embeddings.parquet"), "decompression bomb", "pages decode to")
    assert not (tmp_path / "store").exists()


@pytest.fixture()
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 2 MiB tmpfs, mounted for the test and unmounted after it."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {mounted.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def _fill(disk: Path) -> Path:
    """Fill ``disk`` to the last byte (the filler file written anew); returns the filler file."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError:
            pass
    return filler


def _tree(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def test_a_full_disk_is_one_line_and_leaves_nothing_behind(small_disk: Path, shared_data: Path) -> None:
    root = small_disk / "store"
    graph = shared_data / "spatialembeddings"
    filler = _fill(small_disk)
    r = cli(root, "import", "--format", "spatialembeddings-graph", graph, "--name", "reference-graph")
    assert_one_line_error(r, str(root), "No space left on device", "nothing was stored")
    assert not root.exists()
    # A store with one version, then a second import and a repair on the full disk.
    filler.unlink()
    assert cli(root, "import", "--format", "spatialembeddings-graph", graph, "--name", "reference-graph").exit_code == 0
    before = _tree(root)
    _fill(small_disk)
    r = cli(root, "import", "--format", "spatialembeddings-robocse", graph / "robocse_vectors.npy",
            "--name", "reference-robocse")
    assert_one_line_error(r, "No space left on device", "nothing was stored")
    assert _tree(root) == before
    (root / "index.json").unlink()  # the repair must rewrite it, which the full disk refuses
    _fill(small_disk)
    r = cli(root, "fsck", "--repair")
    assert_one_line_error(r, "cannot repair the store", "No space left on device")
    assert _tree(root) == [p for p in before if p != "index.json"]
    filler.unlink()
    r = cli(root, "fsck", "--repair")
    assert r.exit_code == 0, r.output
    assert _tree(root) == before and [e.model for e in list_versions("reference-graph", root)] == ["reference-graph"]
