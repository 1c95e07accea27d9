"""The hand-off format of trained vectors: entity names, kinds and a float32 matrix.

A training stage writes ``vectors.parquet`` with :func:`write_vectors` (its
provenance, ``input_hash`` and ``code_hash``, goes in the metadata); the `export`
stage turns it into a versioned table of the embedding store. Same
content -> byte-identical file (no timestamps, explicit schema).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class EntityVectors:
    entities: list[str]
    kinds: list[str]
    vectors: np.ndarray  # (n, dim) float32
    #: Free-form JSON-able metadata (model, params, metrics...).
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        vecs = np.asarray(self.vectors)
        if vecs.ndim != 2 or vecs.shape[0] != len(self.entities) or len(self.kinds) != len(self.entities):
            raise ValueError(
                f"vectors {vecs.shape} do not match {len(self.entities)} entities / {len(self.kinds)} kinds"
            )
        if len(set(self.entities)) != len(self.entities):
            dup = sorted({e for e in self.entities if self.entities.count(e) > 1})
            raise ValueError(f"duplicate entities: {dup[:10]}")
        if not np.isfinite(vecs).all():
            bad = [self.entities[i] for i in np.where(~np.isfinite(vecs).all(axis=1))[0][:10]]
            raise ValueError(f"non-finite vectors for: {bad}")

    @property
    def dim(self) -> int:
        return int(np.asarray(self.vectors).shape[1])


def write_vectors(path: Path, ev: EntityVectors) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    dim = ev.dim
    flat = pa.array(np.ascontiguousarray(ev.vectors, dtype=np.float32).reshape(-1), type=pa.float32())
    schema = pa.schema(
        [("entity", pa.string()), ("kind", pa.string()), ("vector", pa.list_(pa.float32(), dim))],
        metadata={b"metadata": json.dumps(ev.metadata, sort_keys=True).encode()},
    )
    table = pa.table(
        [pa.array(ev.entities, pa.string()), pa.array(ev.kinds, pa.string()),
         pa.FixedSizeListArray.from_arrays(flat, dim)],
        schema=schema,
    )
    pq.write_table(table, path, compression="zstd")


def read_vectors(path: Path) -> EntityVectors:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(b"metadata", b"{}"))
    vec_col = table.column("vector").combine_chunks()
    dim = vec_col.type.list_size
    vectors = vec_col.values.to_numpy(zero_copy_only=False).reshape(-1, dim).astype(np.float32)
    return EntityVectors(
        table.column("entity").to_pylist(), table.column("kind").to_pylist(), vectors, meta
    )
