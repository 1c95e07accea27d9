"""Writing and reading versions of the embedding store (append-only, content-addressed).

A table has the columns ``entity`` (string), ``kind`` (string) and ``vector``
(``fixed_size_list<float32>[dim]``). Its Arrow schema metadata holds, each as a
JSON value under its own key: ``model``, ``version``, ``dim``, ``params``,
``input_hash``, ``code_hash``, ``metrics``, ``alias`` (the name-alias rule or
null), ``source`` and ``format``. No wall-clock time is in the file: the
creation time lives only in the index (:mod:`models.store.index`).

The version id is the first 16 hex digits of the SHA-256 of the table's content
(model, rows, vectors and all metadata but the version itself): the same content
always gets the same version and is stored once; new content gets a new version
next to the old ones, which are never overwritten (written to a temporary folder,
then renamed into place).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from kg.files import sha256_file
from models.store.errors import CorruptTableError, ImmutableVersionError, StoreError, UnknownModelError
from models.store.index import (
    FORMAT,
    INDEX_NAME,
    TABLE_NAME,
    IndexEntry,
    IndexLock,
    index_path,
    read_index,
    resolve_version,
    store_root,
    write_index,
)
from models.store.table import EmbeddingTable, TableMeta

_MODEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_META_KEYS = ("model", "version", "dim", "params", "input_hash", "code_hash", "metrics", "alias", "source", "format")


@dataclass(frozen=True)
class StoredVersion:
    """What :func:`write_version` did: the entry, and whether it added a new version."""

    entry: IndexEntry
    created_new: bool


def _canonical_json(value: Any) -> str:
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError as exc:
        raise StoreError(f"metadata must be finite JSON: {exc}") from None


def _validate_model_name(model: str) -> None:
    if not isinstance(model, str) or not _MODEL_RE.match(model) or model in (".", ".."):
        raise StoreError(
            f"invalid model name {model!r}: use 1-64 letters, digits, '_', '-', '.' (starting with a letter or digit)"
        )


def _check_rows(entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray, where: str) -> None:
    if vectors.ndim != 2:
        raise CorruptTableError(f"{where}: vectors must be a 2-d matrix, got shape {vectors.shape}")
    if len(entities) != vectors.shape[0] or len(kinds) != vectors.shape[0]:
        raise CorruptTableError(
            f"{where}: {len(entities)} entities / {len(kinds)} kinds for {vectors.shape[0]} vectors"
        )
    if vectors.shape[0] == 0 or vectors.shape[1] == 0:
        raise CorruptTableError(f"{where}: empty table (shape {vectors.shape})")
    bad_names = [e for e in entities if not isinstance(e, str) or not e]
    if bad_names:
        raise CorruptTableError(f"{where}: empty or non-string entity names: {bad_names[:5]}")
    if len(set(entities)) != len(entities):
        dup = sorted(e for e, n in Counter(entities).items() if n > 1)
        raise CorruptTableError(f"{where}: duplicate entities {dup[:10]}")
    finite = np.isfinite(vectors).all(axis=1)
    if not finite.all():
        bad = [entities[i] for i in np.flatnonzero(~finite)[:10]]
        raise CorruptTableError(f"{where}: NaN/inf vectors for {bad}")


def content_version(model: str, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                    meta: dict[str, Any]) -> str:
    """The content-derived version id (16 hex digits)."""
    h = hashlib.sha256()
    h.update(FORMAT.encode())
    h.update(b"\0" + model.encode())
    h.update(b"\0" + _canonical_json({k: v for k, v in meta.items() if k not in ("version", "model")}).encode())
    h.update(b"\0" + _canonical_json(list(entities)).encode())
    h.update(b"\0" + _canonical_json(list(kinds)).encode())
    vec = np.ascontiguousarray(vectors, dtype="<f4")
    h.update(b"\0" + str(vec.shape).encode() + b"\0" + vec.tobytes())
    return h.hexdigest()[:16]


def _write_parquet(path: Path, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                   meta: TableMeta) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    dim = int(vectors.shape[1])
    metadata = {k.encode(): _canonical_json(v).encode() for k, v in meta.as_dict().items()}
    schema = pa.schema(
        [("entity", pa.string()), ("kind", pa.string()), ("vector", pa.list_(pa.float32(), dim))],
        metadata=metadata,
    )
    flat = pa.array(np.ascontiguousarray(vectors, dtype=np.float32).reshape(-1), type=pa.float32())
    table = pa.table(
        [pa.array(list(entities), pa.string()), pa.array(list(kinds), pa.string()),
         pa.FixedSizeListArray.from_arrays(flat, dim)],
        schema=schema,
    )
    pq.write_table(table, path, compression="zstd")



def write_version(
    model: str,
    entities: Sequence[str],
    kinds: Sequence[str],
    vectors: np.ndarray,
    *,
    params: dict[str, Any] | None = None,
    input_hash: str | None = None,
    code_hash: str | None = None,
    metrics: dict[str, Any] | None = None,
    alias: dict[str, Any] | None = None,
    source: str = "",
    root: str | os.PathLike[str] | None = None,
    created: datetime | None = None,
) -> StoredVersion:
    """Add one table to the store (or find the identical one already there).

    Raises :class:`StoreError` for bad input (invalid name, NaN/inf vectors,
    duplicate entities, mismatched lengths, non-JSON metadata).
    """
    _validate_model_name(model)
    root_path = store_root(root)
    entities = [str(e) if isinstance(e, np.str_) else e for e in entities]
    kinds = [str(k) if isinstance(k, np.str_) else k for k in kinds]
    vecs = np.asarray(vectors)
    if not np.issubdtype(vecs.dtype, np.number):
        raise StoreError(f"vectors must be numeric, got dtype {vecs.dtype}")
    vecs = np.ascontiguousarray(vecs, dtype=np.float32)
    _check_rows(entities, kinds, vecs, f"model {model!r}")
    if alias is not None and alias.get("rule") != "max":
        raise StoreError(f"unsupported alias rule {alias!r} (supported: rule 'max')")
    meta_fields: dict[str, Any] = {
        "dim": int(vecs.shape[1]), "params": params or {}, "input_hash": input_hash, "code_hash": code_hash,
        "metrics": metrics or {}, "alias": alias, "source": source,
    }
    _canonical_json(meta_fields)  # finite, JSON-able
    version = content_version(model, entities, kinds, vecs, meta_fields)
    meta = TableMeta(model=model, version=version, **meta_fields)

    model_dir = root_path / model
    final_dir = model_dir / version
    rel = f"{model}/{version}/{TABLE_NAME}"
    model_dir.mkdir(parents=True, exist_ok=True)
    with IndexLock(root_path):
        index = read_index(root_path)
        existing = [e for e in index.get(model, []) if e.version == version]
        if final_dir.exists():
            sha = sha256_file(final_dir / TABLE_NAME) if (final_dir / TABLE_NAME).exists() else None
            if existing and sha == existing[0].sha256:
                return StoredVersion(existing[0], created_new=False)
            if sha is None or existing or read_table_file(final_dir / TABLE_NAME).version != version:
                raise ImmutableVersionError(
                    f"{final_dir} exists but does not match the index; the store is never overwritten: "
                    "move the folder away by hand if it is damaged"
                )
            # A complete folder left by a write that stopped before the index update: list it.
        else:
            tmp_dir = Path(tempfile.mkdtemp(prefix=f".tmp-{version}-", dir=model_dir))
            try:
                _write_parquet(tmp_dir / TABLE_NAME, entities, kinds, vecs, meta)
                os.chmod(tmp_dir / TABLE_NAME, 0o444)  # immutable: read-only once stored
                os.chmod(tmp_dir, 0o755)
                os.rename(tmp_dir, final_dir)
            except BaseException:
                shutil.rmtree(tmp_dir, ignore_errors=True)
                raise
            sha = sha256_file(final_dir / TABLE_NAME)
        when = (created or datetime.now(UTC)).astimezone(UTC)
        entry = IndexEntry(
            model=model, version=version, created=when.isoformat(timespec="microseconds").replace("+00:00", "Z"),
            dim=meta.dim, rows=len(entities), sha256=sha, path=rel, source=source,
        )
        index.setdefault(model, []).append(entry)
        write_index(root_path, index)
    return StoredVersion(entry, created_new=True)


# --------------------------------------------------------------------------- read

def read_table_file(path: str | os.PathLike[str]) -> EmbeddingTable:
    """Read and validate one ``embeddings.parquet`` (no index needed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise CorruptTableError(f"{path}: no such embedding table")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise CorruptTableError(f"{path}: not a readable Parquet file (corrupted or truncated?): {exc}") from None
    raw = table.schema.metadata or {}
    try:
        meta_d = {k: json.loads(raw[k.encode()]) for k in _META_KEYS}
    except KeyError as exc:
        raise CorruptTableError(
            f"{path}: schema metadata lacks {exc.args[0]!r}: not an embedding-store table"
        ) from None
    except ValueError as exc:
        raise CorruptTableError(f"{path}: schema metadata is not JSON: {exc}") from None
    for col in ("entity", "kind", "vector"):
        if col not in table.column_names:
            raise CorruptTableError(f"{path}: missing column {col!r} (columns: {table.column_names})")
    vtype = table.schema.field("vector").type
    if not pa.types.is_fixed_size_list(vtype) or not pa.types.is_float32(vtype.value_type):
        raise CorruptTableError(f"{path}: column 'vector' is {vtype}, expected fixed_size_list<float32>")
    dim = vtype.list_size
    if meta_d["dim"] != dim:
        raise CorruptTableError(f"{path}: dim mismatch: metadata says {meta_d['dim']}, vectors have {dim}")
    col = table.column("vector").combine_chunks()
    if col.null_count:
        raise CorruptTableError(f"{path}: {col.null_count} null vectors")
    vectors = col.values.to_numpy(zero_copy_only=False).reshape(-1, dim).astype(np.float32, copy=False)
    entities = table.column("entity").to_pylist()
    kinds = table.column("kind").to_pylist()
    _check_rows(entities, kinds, vectors, str(path))
    meta = TableMeta(**{k: meta_d[k] for k in TableMeta.__dataclass_fields__})
    return EmbeddingTable(meta, entities, kinds, vectors)


def load_embeddings(model: str, version: str = "latest", root: str | os.PathLike[str] | None = None,
                    verify: bool = True) -> EmbeddingTable:
    """Load one version of a model from the store (``latest`` = newest).

    ``verify`` checks the file's SHA-256 against the index, so a file changed or
    damaged after it was stored is an error, never a silently different answer.
    """
    root_path = store_root(root)
    if not index_path(root_path).exists():
        raise UnknownModelError(f"no embedding store at {root_path} ({INDEX_NAME} missing)")
    entry = resolve_version(model, version, root_path)
    path = root_path / entry.path
    if not path.is_file():
        raise CorruptTableError(f"{path}: listed in the index but missing")
    if verify:
        sha = sha256_file(path)
        if sha != entry.sha256:
            raise CorruptTableError(
                f"{path}: content changed since it was stored (sha256 {sha[:12]} != {entry.sha256[:12]})"
            )
    table = read_table_file(path)
    if table.model != model or table.version != entry.version:
        raise CorruptTableError(
            f"{path}: holds {table.model}@{table.version}, the index says {model}@{entry.version}"
        )
    return table
