"""The Parquet encoder of store tables: one fixed schema, written straight from the arrays.

A store table is always ``entity`` string, ``kind`` string, ``vector``
``fixed_size_list<float32>[dim]``, no nulls, no compression. For that one shape
the file is simple enough to write directly: per column one PLAIN data page per row
group (version 1 pages), whose repetition and definition levels are constant runs
(every list has ``dim`` present values), so the float matrix goes to the file as
its own bytes; then the Thrift footer with the Arrow schema (``ARROW:schema``, as
Arrow's own writer stores it, so that readers get ``fixed_size_list`` back). Arrow's
general writer computes those levels value by value, which costs more than the
rest of a save together (it is the difference to gensim's word2vec format).

What readers see is exactly what ``pyarrow.parquet.write_table`` would give for the
same table (tests/test_store_parquet.py checks pyarrow, pandas, polars and duckdb
on it). The same arguments give the same bytes. :func:`read_vectors` is the way
back for files of this writer: the footer and the two string columns through
pyarrow, the floats straight from the file's bytes (no copy) once the bytes before
them are exactly what this writer puts there.

Format references: parquet.thrift (the footer and page headers, Thrift compact
protocol) and the RLE/bit-packing hybrid encoding of levels, in Apache Parquet's
parquet-format repository.
"""
from __future__ import annotations

import base64
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

MAGIC = b"PAR1"
CREATED_BY = "spatial-embeddings store (models.store.parquet)"
#: Rows per row group: keeps a vector page near 64 MiB, far below Parquet's 2 GiB page limit.
PAGE_BYTES = 64 << 20

# Thrift compact protocol field types
_I32, _I64, _BINARY, _LIST, _STRUCT = 5, 6, 8, 9, 12
# parquet.thrift enums
_FLOAT, _BYTE_ARRAY = 4, 6
_REQUIRED, _OPTIONAL, _REPEATED = 0, 1, 2
_UTF8, _LIST_CONVERTED = 0, 3
_PLAIN, _RLE = 0, 3
_UNCOMPRESSED = 0
_DATA_PAGE = 0


class _Thrift:
    """A Thrift compact-protocol writer (only what Parquet's footer needs)."""

    def __init__(self) -> None:
        self.out = bytearray()
        self._last: list[int] = [0]

    def _varint(self, n: int) -> None:
        while True:
            byte = n & 0x7F
            n >>= 7
            if n:
                self.out.append(byte | 0x80)
            else:
                self.out.append(byte)
                return

    def _zigzag(self, n: int) -> None:
        self._varint((n << 1) ^ (n >> 63))

    def _field(self, fid: int, ftype: int) -> None:
        delta = fid - self._last[-1]
        if 0 < delta <= 15:
            self.out.append((delta << 4) | ftype)
        else:
            self.out.append(ftype)
            self._zigzag(fid)
        self._last[-1] = fid

    def i32(self, fid: int, n: int) -> None:
        self._field(fid, _I32)
        self._zigzag(n)

    def i64(self, fid: int, n: int) -> None:
        self._field(fid, _I64)
        self._zigzag(n)

    def binary(self, fid: int, data: bytes) -> None:
        self._field(fid, _BINARY)
        self._varint(len(data))
        self.out += data

    def begin(self, fid: int | None = None) -> None:
        """A struct: as field ``fid`` of the enclosing struct, or as a list element (None)."""
        if fid is not None:
            self._field(fid, _STRUCT)
        self._last.append(0)

    def end(self) -> None:
        self.out.append(0)
        self._last.pop()

    def list_header(self, fid: int, elem_type: int, size: int) -> None:
        self._field(fid, _LIST)
        if size < 15:
            self.out.append((size << 4) | elem_type)
        else:
            self.out.append(0xF0 | elem_type)
            self._varint(size)

    def varint_elem(self, n: int) -> None:
        """An i32 list element."""
        self._zigzag(n)

    def binary_elem(self, data: bytes) -> None:
        self._varint(len(data))
        self.out += data


def _rle_run(count: int, value: int, width_bytes: int) -> bytes:
    """One run of the RLE/bit-packing hybrid: ``count`` times ``value``."""
    t = _Thrift()
    t._varint(count << 1)
    return bytes(t.out) + value.to_bytes(width_bytes, "little")


def _levels(runs: bytes) -> bytes:
    """Levels of a version-1 data page: their byte length, then the runs."""
    return struct.pack("<i", len(runs)) + runs


@dataclass(frozen=True)
class _Chunk:
    """One column chunk: where it starts and how big it is (headers included)."""

    path: tuple[str, ...]
    ptype: int
    values: int
    offset: int
    size: int


def _page_header(size: int, values: int) -> bytes:
    t = _Thrift()
    t.i32(1, _DATA_PAGE)
    t.i32(2, size)  # uncompressed
    t.i32(3, size)  # compressed (no compression)
    t.begin(5)  # DataPageHeader
    t.i32(1, values)
    t.i32(2, _PLAIN)
    t.i32(3, _RLE)
    t.i32(4, _RLE)
    t.end()
    t.out.append(0)  # end of PageHeader
    return bytes(t.out)


def _strings(values: Sequence[str]) -> bytes:
    """PLAIN BYTE_ARRAY values: each a 4-byte little-endian length, then its UTF-8 bytes."""
    import pyarrow as pa

    arr = pa.array(values, pa.string())
    offsets = np.frombuffer(arr.buffers()[1], dtype="<i4", count=len(arr) + 1, offset=arr.offset * 4)
    data = np.frombuffer(arr.buffers()[2], dtype=np.uint8)[offsets[0]:offsets[-1]]
    lengths = np.diff(offsets).astype("<u4")
    n = len(lengths)
    out = np.empty(4 * n + data.size, dtype=np.uint8)
    starts = (offsets[:-1] - offsets[0]) + 4 * np.arange(n)  # where each length prefix goes
    out[starts[:, None] + np.arange(4)] = lengths.view(np.uint8).reshape(n, 4)
    owner = np.repeat(np.arange(n), lengths)  # the string each data byte belongs to
    out[np.arange(data.size) + 4 * (owner + 1)] = data
    return out.tobytes()


def vector_page_prefix(rows: int, dim: int) -> bytes:
    """What precedes the floats in the vector page of a row group of ``rows`` rows: the
    page header and the levels of ``optional group vector (LIST) { repeated group list
    { optional float element } }`` (repetition 0 then dim-1 times 1 in every row;
    definition 3, all present, everywhere). A function of the shape alone, so a reader
    can check it byte for byte and take the floats that follow as they are."""
    one_row = _rle_run(1, 0, 1) + (_rle_run(dim - 1, 1, 1) if dim > 1 else b"")
    levels = _levels(one_row * rows) + _levels(_rle_run(rows * dim, 3, 1))
    return _page_header(len(levels) + 4 * rows * dim, rows * dim) + levels


def _row_groups(rows: int, dim: int) -> Iterator[tuple[int, int]]:
    per_group = max(1, PAGE_BYTES // (4 * dim))
    for start in range(0, rows, per_group):
        yield start, min(rows, start + per_group)


def write_table(fh: IO[bytes], entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                footer: Callable[[], tuple[dict[str, str], Any]]) -> int:
    """Write the Parquet file of one store table to ``fh``; the number of bytes written.

    ``vectors`` is an (n, dim) C-contiguous little-endian float32 array, written as it
    is. ``footer()``, called once the rows are written (so that the caller may finish
    meanwhile what only the footer holds), gives the schema metadata (key -> UTF-8
    string) and the pyarrow schema the file stands for (stored for readers, as
    Arrow's writer does).
    """
    rows, dim = vectors.shape
    if vectors.dtype != np.dtype("<f4") or not vectors.flags.c_contiguous:
        raise ValueError("vectors must be a C-contiguous little-endian float32 matrix")
    written = 0

    def put(data: Any) -> None:
        nonlocal written
        fh.write(data)
        written += memoryview(data).nbytes

    put(MAGIC)
    groups: list[tuple[int, list[_Chunk]]] = []
    for start, stop in _row_groups(rows, dim):
        n = stop - start
        chunks: list[_Chunk] = []
        for name, column in (("entity", entities), ("kind", kinds)):
            body = _levels(_rle_run(n, 1, 1)) + _strings(column[start:stop])
            header = _page_header(len(body), n)
            chunks.append(_Chunk((name,), _BYTE_ARRAY, n, written, len(header) + len(body)))
            put(header)
            put(body)
        prefix = vector_page_prefix(n, dim)
        data = memoryview(vectors[start:stop]).cast("B")  # type: ignore[arg-type]  # an ndarray is a buffer
        chunks.append(_Chunk(("vector", "list", "element"), _FLOAT, n * dim, written, len(prefix) + data.nbytes))
        put(prefix)
        put(data)
        groups.append((n, chunks))
    metadata, arrow_schema = footer()
    tail = _footer(rows, groups, metadata, arrow_schema)
    put(tail)
    put(struct.pack("<i", len(tail)))
    put(MAGIC)
    return written


def _footer(rows: int, groups: list[tuple[int, list[_Chunk]]], metadata: dict[str, str], arrow_schema: Any) -> bytes:
    t = _Thrift()
    t.begin()  # FileMetaData
    t.i32(1, 2)  # version
    schema: list[tuple[str, int | None, int, int | None, int | None]] = [
        # name, type, repetition, children, converted type
        ("schema", None, _REQUIRED, 3, None),
        ("entity", _BYTE_ARRAY, _OPTIONAL, None, _UTF8),
        ("kind", _BYTE_ARRAY, _OPTIONAL, None, _UTF8),
        ("vector", None, _OPTIONAL, 1, _LIST_CONVERTED),
        ("list", None, _REPEATED, 1, None),
        ("element", _FLOAT, _OPTIONAL, None, None),
    ]
    t.list_header(2, _STRUCT, len(schema))
    for i, (name, ptype, repetition, children, converted) in enumerate(schema):
        t.begin()
        if ptype is not None:
            t.i32(1, ptype)
        if i > 0:
            t.i32(3, repetition)
        t.binary(4, name.encode())
        if children is not None:
            t.i32(5, children)
        if converted is not None:
            t.i32(6, converted)
            t.begin(10)  # LogicalType union: STRING (1) or LIST (3), each an empty struct
            t.begin(1 if converted == _UTF8 else 3)
            t.end()
            t.end()
        t.end()
    t.i64(3, rows)
    t.list_header(4, _STRUCT, len(groups))
    for n, chunks in groups:
        t.begin()  # RowGroup
        t.list_header(1, _STRUCT, len(chunks))
        for c in chunks:
            t.begin()  # ColumnChunk
            t.i64(2, c.offset)
            t.begin(3)  # ColumnMetaData
            t.i32(1, c.ptype)
            t.list_header(2, _I32, 2)
            t.varint_elem(_PLAIN)
            t.varint_elem(_RLE)
            t.list_header(3, _BINARY, len(c.path))
            for part in c.path:
                t.binary_elem(part.encode())
            t.i32(4, _UNCOMPRESSED)
            t.i64(5, c.values)
            t.i64(6, c.size)
            t.i64(7, c.size)
            t.i64(9, c.offset)
            t.end()
            t.end()
        size = sum(c.size for c in chunks)
        t.i64(2, size)
        t.i64(3, n)
        t.i64(5, chunks[0].offset)
        t.i64(6, size)
        t.end()
    pairs = [(k, v) for k, v in metadata.items()]
    pairs.append(("ARROW:schema", base64.b64encode(arrow_schema.serialize().to_pybytes()).decode()))
    t.list_header(5, _STRUCT, len(pairs))
    for key, value in pairs:
        t.begin()
        t.binary(1, key.encode())
        t.binary(2, value.encode())
        t.end()
    t.binary(6, CREATED_BY.encode())
    t.end()
    return bytes(t.out)


def read_vectors(data: Any, parquet_file: Any, dim: int) -> np.ndarray | None:
    """The (n, dim) float32 matrix of a file this module wrote, as a read-only view of
    ``data`` (one row group) or a copy (several); None when the file is not laid out
    as this writer lays it out (then read it with pyarrow). ``parquet_file`` is the
    ``pyarrow.parquet.ParquetFile`` of ``data``."""
    meta = parquet_file.metadata
    if meta.created_by != CREATED_BY or meta.num_columns != 3:
        return None
    view = memoryview(data)
    parts = []
    for g in range(meta.num_row_groups):
        group = meta.row_group(g)
        column = group.column(2)
        rows = group.num_rows
        prefix = vector_page_prefix(rows, dim)
        start = column.data_page_offset
        end = start + len(prefix) + 4 * rows * dim
        if column.total_compressed_size != end - start or end > len(view) or view[start:start + len(prefix)] != prefix:
            return None
        parts.append(np.frombuffer(view[start + len(prefix):end], dtype="<f4").reshape(rows, dim))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else np.concatenate(parts)
