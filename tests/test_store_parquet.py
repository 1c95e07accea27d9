"""The store's own Parquet writer (models.store.parquet): every reader sees what
pyarrow's writer would give for the same table; the fast way back equals pyarrow's."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import models.store.parquet as store_parquet
from models.store.table import TableMeta
from models.store.versions import read_table_bytes, table_schema


def _table(rows: int, dim: int) -> tuple[list[str], list[str], np.ndarray, TableMeta]:
    rng = np.random.default_rng(rows * 1000 + dim)
    entities = [f"Entité{i}" if i % 7 else f"Name {i} ✓" for i in range(rows)]
    kinds = ["object" if i % 3 else "room" for i in range(rows)]
    vectors = rng.standard_normal((rows, dim), dtype=np.float32)
    meta = TableMeta(model="m", version="0123456789abcdef", dim=dim, params={"a": [1, 2.5]}, source="test")
    return entities, kinds, vectors, meta


def _ours(entities: list[str], kinds: list[str], vectors: np.ndarray, meta: TableMeta) -> bytes:
    out = io.BytesIO()
    store_parquet.write_table(out, entities, kinds, vectors, lambda: table_schema(vectors.shape[1], meta))
    return out.getvalue()


def _pyarrows(entities: list[str], kinds: list[str], vectors: np.ndarray, meta: TableMeta) -> pa.Table:
    _, schema = table_schema(vectors.shape[1], meta)
    flat = pa.array(vectors.reshape(-1), pa.float32())
    return pa.table([pa.array(entities), pa.array(kinds), pa.FixedSizeListArray.from_arrays(flat, vectors.shape[1])],
                    schema=schema)


@pytest.mark.parametrize("rows, dim, page_bytes", [(1, 1, 64 << 20), (120, 25, 64 << 20), (10, 7, 4 * 7 * 3)])
def test_readers_get_what_pyarrow_would_have_written(tmp_path: Path, rows: int, dim: int, page_bytes: int,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import duckdb
    import pandas as pd
    import polars as pl

    monkeypatch.setattr(store_parquet, "PAGE_BYTES", page_bytes)  # several row groups in the last case
    entities, kinds, vectors, meta = _table(rows, dim)
    data = _ours(entities, kinds, vectors, meta)
    path = tmp_path / "t.parquet"
    path.write_bytes(data)
    sink = pa.BufferOutputStream()
    pq.write_table(_pyarrows(entities, kinds, vectors, meta), sink)
    expected = pq.read_table(pa.BufferReader(sink.getvalue()))  # what pyarrow's own file reads back as
    got = pq.read_table(path)
    assert got.equals(expected, check_metadata=True) and got.schema == expected.schema
    assert pq.read_metadata(path).num_row_groups == -(-rows // max(1, page_bytes // (4 * dim)))
    assert data == _ours(entities, kinds, vectors, meta)  # deterministic
    df = pd.read_parquet(path)
    assert df["entity"].tolist() == entities and np.stack(df["vector"].to_numpy()).tolist() == vectors.tolist()
    frame = pl.read_parquet(path)
    assert frame.schema["vector"] == pl.Array(pl.Float32, dim) and frame["kind"].to_list() == kinds
    np.testing.assert_array_equal(frame["vector"].to_numpy(), vectors)
    [last] = duckdb.sql(f"SELECT entity, vector FROM '{path}' ORDER BY entity DESC LIMIT 1").fetchall()
    i = entities.index(max(entities))
    assert last[0] == entities[i] and last[1] == pytest.approx(vectors[i].tolist())


def test_the_fast_way_back_equals_pyarrows_and_other_files_take_pyarrows(monkeypatch: pytest.MonkeyPatch) -> None:
    for page_bytes in (64 << 20, 4 * 7 * 3):
        monkeypatch.setattr(store_parquet, "PAGE_BYTES", page_bytes)
        entities, kinds, vectors, meta = _table(10, 7)
        data = _ours(entities, kinds, vectors, meta)
        fast = read_table_bytes(data, "ours")
        parquet_file = pq.ParquetFile(pa.BufferReader(data))
        assert store_parquet.read_vectors(data, parquet_file, 7) is not None
        assert fast.entities == entities and fast.kinds == kinds and fast.meta == meta
        np.testing.assert_array_equal(fast.vectors, vectors)
        assert not fast.vectors.flags.writeable
    # A file pyarrow wrote (say, a store of the first format): read by pyarrow, same table.
    sink = pa.BufferOutputStream()
    pq.write_table(_pyarrows(entities, kinds, vectors, meta), sink, compression="zstd")
    theirs = sink.getvalue().to_pybytes()
    assert store_parquet.read_vectors(theirs, pq.ParquetFile(pa.BufferReader(theirs)), 7) is None
    slow = read_table_bytes(theirs, "theirs")
    assert slow.entities == entities and slow.meta == meta
    np.testing.assert_array_equal(slow.vectors, vectors)


def test_bytes_before_the_floats_that_are_not_the_writers_are_not_taken_as_floats() -> None:
    entities, kinds, vectors, meta = _table(10, 7)
    data = bytearray(_ours(entities, kinds, vectors, meta))
    parquet_file = pq.ParquetFile(pa.BufferReader(bytes(data)))
    start = parquet_file.metadata.row_group(0).column(2).data_page_offset
    data[start + 3] ^= 0x01  # inside the vector page's header
    damaged = bytes(data)
    assert store_parquet.read_vectors(damaged, pq.ParquetFile(pa.BufferReader(damaged)), 7) is None
