"""Writing and reading versions of the embedding store (append-only, content-addressed).

A table has the columns ``entity`` (string), ``kind`` (string) and ``vector``
(``fixed_size_list<float32>[dim]``), Parquet without compression (vectors hardly
compress, and plain pages decode fastest), written by :mod:`models.store.parquet`.
Its Arrow schema metadata holds, each as a JSON value under its own key: ``model``,
``version``, ``dim``, ``params``, ``input_hash``, ``code_hash``, ``metrics``,
``alias`` (the name-alias rule or null), ``source`` and ``format``. No wall-clock
time is in the file or beside it.

The version id is the first 16 hex digits of the SHA-256 of the table's content
(model, rows, vectors and all metadata but the version itself): the same content
always gets the same version and is stored once; new content gets a new version
next to the old ones. A version is written to a temporary folder (the table, then
its ``entry.json``: creation order, shape, file size, origin), renamed into place,
and only then listed in the index (:mod:`models.store.index`).

Integrity at load: the file is read once; its size is checked against the record,
and the content decoded from those very bytes must hash to the version id it is
stored under (:func:`verified_table`). So any change that alters what a reader would
get is an error naming the file and how to restore it, never a silently different
answer; the check costs one SHA-256 pass over the vectors, about what a CRC-32 of
the file would cost. A damaged version folder met by a writer with the same content
is rewritten (its creation order kept), never left half-true.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from kg.files import fault_point, write_json
from models.store.errors import CorruptTableError, StoreError, UnknownModelError
from models.store.index import (
    CURRENT,
    ENTRY_NAME,
    FORMAT,
    INDEX_NAME,
    TABLE_NAME,
    TMP_PREFIX,
    Index,
    IndexEntry,
    read_index,
    resolve_in,
    store_lock,
    store_root,
    validate_model_name,
    write_index,
)
from models.store.table import EmbeddingTable, TableMeta

if TYPE_CHECKING:
    import pyarrow as pa

log = logging.getLogger(__name__)

_META_KEYS = ("model", "version", "dim", "params", "input_hash", "code_hash", "metrics", "alias", "source", "format")


@dataclass(frozen=True)
class StoredVersion:
    """What :func:`write_version` did: the entry; whether it added a new version; whether
    it rewrote a damaged folder of that version."""

    entry: IndexEntry
    created_new: bool
    repaired: bool = False


def _canonical_json(value: Any) -> str:
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError as exc:
        raise StoreError(f"metadata must be finite JSON: {exc}") from None


def _check_rows(entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray, where: str) -> None:
    if vectors.ndim != 2:
        raise CorruptTableError(f"{where}: vectors must be a 2-d matrix, got shape {vectors.shape}")
    if len(entities) != vectors.shape[0] or len(kinds) != vectors.shape[0]:
        raise CorruptTableError(
            f"{where}: {len(entities)} entities / {len(kinds)} kinds for {vectors.shape[0]} vectors"
        )
    if vectors.shape[0] == 0 or vectors.shape[1] == 0:
        raise CorruptTableError(f"{where}: empty table (shape {vectors.shape})")
    if not all(type(e) is str and e for e in entities):
        bad_names = [e for e in entities if not isinstance(e, str) or not e]
        raise CorruptTableError(f"{where}: empty or non-string entity names: {bad_names[:5]}")
    if not all(type(k) is str for k in kinds):
        raise CorruptTableError(f"{where}: non-string kinds: {[k for k in kinds if not isinstance(k, str)][:5]}")
    if len(set(entities)) != len(entities):
        dup = sorted(e for e, n in Counter(entities).items() if n > 1)
        raise CorruptTableError(f"{where}: duplicate entities {dup[:10]}")
    # min and max are NaN or infinite exactly when some value is (two passes, no temporary array).
    if not (np.isfinite(vectors.min()) and np.isfinite(vectors.max())):
        bad = [entities[i] for i in np.flatnonzero(~np.isfinite(vectors).all(axis=1))[:10]]
        raise CorruptTableError(f"{where}: NaN/inf vectors for {bad}")


def _plain_strings(values: Sequence[str]) -> list[str]:
    """``values`` as a list, numpy strings made plain ones."""
    values = list(values)
    if all(type(v) is str for v in values):
        return values
    return [str(v) if isinstance(v, np.str_) else v for v in values]


def _content_digest(model: str, entities: Sequence[str], kinds: Sequence[str], shape: tuple[int, ...],
                    meta: dict[str, Any]) -> Any:
    """The SHA-256 of a table's content but its vectors, which are hashed last."""
    h = hashlib.sha256()
    h.update(FORMAT.encode())
    h.update(b"\0" + model.encode())
    h.update(b"\0" + _canonical_json({k: v for k, v in meta.items() if k not in ("version", "model")}).encode())
    h.update(b"\0" + _canonical_json(list(entities)).encode())
    h.update(b"\0" + _canonical_json(list(kinds)).encode())
    h.update(b"\0" + str(shape).encode() + b"\0")
    return h


def content_version(model: str, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                    meta: dict[str, Any]) -> str:
    """The content-derived version id (16 hex digits)."""
    vec = np.ascontiguousarray(vectors, dtype="<f4")
    h = _content_digest(model, entities, kinds, vec.shape, meta)
    h.update(memoryview(vec).cast("B"))  # type: ignore[arg-type]  # an ndarray is a buffer
    return str(h.hexdigest()[:16])


class _VersionId:
    """A table's version id, its vectors hashed on a second thread when asked to
    (:meth:`start`: SHA-256 and file writes release the GIL, so the hash of a new
    table costs no time beside writing its file), else when first needed."""

    def __init__(self, model: str, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                 meta: dict[str, Any]):
        self._digest = _content_digest(model, entities, kinds, vectors.shape, meta)
        self._vectors = vectors
        self._thread: threading.Thread | None = None
        self._value: str | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._hash, name="store-version-hash", daemon=True)
        self._thread.start()

    def _hash(self) -> None:
        self._digest.update(memoryview(self._vectors).cast("B"))  # type: ignore[arg-type]  # an ndarray is a buffer

    def value(self) -> str:
        if self._value is None:
            if self._thread is None:
                self._hash()
            else:
                self._thread.join()
            self._value = str(self._digest.hexdigest()[:16])
        return self._value

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()


def table_schema(dim: int, meta: TableMeta) -> tuple[dict[str, str], pa.Schema]:
    """The schema metadata (key -> JSON text) and the Arrow schema of a table."""
    import pyarrow as pa

    metadata = {k: _canonical_json(v) for k, v in meta.as_dict().items()}
    schema = pa.schema(
        [("entity", pa.string()), ("kind", pa.string()), ("vector", pa.list_(pa.float32(), dim))],
        metadata=metadata,
    )
    return metadata, schema


def write_table_file(path: Path, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                     meta_of: Callable[[], TableMeta]) -> int:
    """Write one table's Parquet file (:mod:`models.store.parquet`); its size in bytes.
    ``meta_of()`` is called once the rows are written, for the footer."""
    from models.store.parquet import write_table

    vectors = np.ascontiguousarray(vectors, dtype="<f4")
    with open(path, "wb") as fh:
        return write_table(fh, entities, kinds, vectors,
                           lambda: table_schema(int(vectors.shape[1]), meta_of()))


def write_entry(folder: Path, entry: IndexEntry) -> None:
    """``entry.json`` of a version folder (read-only once written)."""
    path = folder / ENTRY_NAME
    tmp = folder / f"{TMP_PREFIX}{ENTRY_NAME}.{os.getpid()}"
    try:  # a temporary file renamed over the old record: a failed write leaves the old one
        write_json(entry.record(), tmp, indent=2, sort_keys=True)
        os.chmod(tmp, 0o444)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_entry(folder: Path) -> IndexEntry:
    """The record of a version folder; StoreError when it is missing or not valid."""
    path = folder / ENTRY_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StoreError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise StoreError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise StoreError(f"{path}: not a JSON object")
    entry = IndexEntry.from_record(data, str(path))
    if (entry.model, entry.version) != (folder.parent.name, folder.name):
        raise StoreError(f"{path}: records {entry.ref}, but lies in {folder.parent.name}/{folder.name}")
    return entry


def verified_table(data: Any, entry: IndexEntry, where: str) -> EmbeddingTable:
    """Decode a table's bytes and check them against its record: the size, then the
    content itself (its version id recomputed from the decoded table, so any change
    that alters what a reader gets is caught). CorruptTableError naming ``where``."""
    size = memoryview(data).nbytes
    if size != entry.bytes:
        raise CorruptTableError(f"{where}: content changed since it was stored (size {size} bytes, "
                                f"stored {entry.bytes})")
    table = read_table_bytes(data, where)
    actual = table_version(table)
    if (table.model, table.version, actual) != (entry.model, entry.version, entry.version):
        raise CorruptTableError(
            f"{where}: content changed since it was stored (holds {table.model}@{table.version} with content "
            f"{actual}, stored {entry.ref})"
        )
    return table


def table_version(table: EmbeddingTable) -> str:
    """The version id of a decoded table's content."""
    meta = {k: v for k, v in table.meta.as_dict().items() if k not in ("model", "version", "format")}
    return content_version(table.model, table.entities, table.kinds, table.vectors, meta)


def table_problem(root: Path, entry: IndexEntry) -> str | None:
    """What is wrong with the stored table of ``entry`` (None: whole)."""
    path = root / entry.path
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return "table file missing"
    except OSError as exc:
        return f"table file unreadable ({exc.strerror or exc})"
    try:
        verified_table(data, entry, str(path))
    except StoreError as exc:
        return str(exc).removeprefix(f"{path}: ")
    return None


def check_table_file(path: Path, model: str, version: str) -> tuple[EmbeddingTable | None, str | None]:
    """Decode a table file without a record: (the table, None) when its content is
    exactly ``model@version``, else (None, what is wrong)."""
    try:
        table = read_table_file(path)
    except StoreError as exc:
        return None, str(exc).removeprefix(f"{path}: ")
    actual = table_version(table)
    if (table.model, table.version, actual) != (model, version, version):
        return None, f"holds {table.model}@{table.version} with content {actual}, expected {model}@{version}"
    return table, None


def _entry_of_folder(root: Path, model: str, version: str) -> tuple[IndexEntry | None, str | None]:
    """A version folder's record and what is wrong with it or its table (None: whole)."""
    folder = root / model / version
    try:
        entry = read_entry(folder)
    except StoreError as exc:
        return None, str(exc)
    return entry, table_problem(root, entry)


def _write_table_tmp(model_dir: Path, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray,
                     meta_of: Callable[[], TableMeta]) -> tuple[Path, int]:
    """A temporary version folder holding the table (read-only); (the folder, the table's size)."""
    tmp_dir = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{model_dir.name}-", dir=model_dir))
    try:
        size = write_table_file(tmp_dir / TABLE_NAME, entities, kinds, vectors, meta_of)
        os.chmod(tmp_dir / TABLE_NAME, 0o444)  # immutable: read-only once stored
        os.chmod(tmp_dir, 0o755)
    except BaseException:
        _rmtree(tmp_dir)
        raise
    return tmp_dir, size


def _rmtree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


def remove_version_folder(folder: Path) -> None:
    """Take a version folder out of the store: renamed aside first (one atomic step),
    then deleted (its read-only files may be links shared with another copy of the
    store, so each is unlinked, never written)."""
    parked = folder.with_name(f"{TMP_PREFIX}removed-{folder.name}-{os.getpid()}")
    os.rename(folder, parked)
    _rmtree(parked)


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
    origin: dict[str, Any] | None = None,
    root: str | os.PathLike[str] | None = None,
    make_current: bool = True,
) -> StoredVersion:
    """Add one table to the store (or find the identical one already there), and,
    with ``make_current``, pin it as the model's ``current`` version.

    ``origin`` says who made it, for ``entry.json``: ``{"by": "export"}`` or
    ``{"by": "import", "format", "path", "names"}`` (what re-imports it). A folder of
    this version that is damaged (its table or record changed) is rewritten with the
    same creation order. Raises :class:`StoreError` for bad input (invalid or reserved
    name, NaN/inf vectors, duplicate entities, mismatched lengths, non-JSON metadata).
    """
    validate_model_name(model)
    root_path = store_root(root)
    entities, kinds = _plain_strings(entities), _plain_strings(kinds)
    vecs = np.asarray(vectors)
    if not np.issubdtype(vecs.dtype, np.number):
        raise StoreError(f"vectors must be numeric, got dtype {vecs.dtype}")
    vecs = np.ascontiguousarray(vecs, dtype="<f4")
    _check_rows(entities, kinds, vecs, f"model {model!r}")
    if alias is not None and alias.get("rule") != "max":
        raise StoreError(f"unsupported alias rule {alias!r} (supported: rule 'max')")
    meta_fields: dict[str, Any] = {
        "dim": int(vecs.shape[1]), "params": params or {}, "input_hash": input_hash, "code_hash": code_hash,
        "metrics": metrics or {}, "alias": alias, "source": source,
    }
    _canonical_json(meta_fields)  # finite, JSON-able
    version_id = _VersionId(model, entities, kinds, vecs, meta_fields)

    def meta_of() -> TableMeta:
        return TableMeta(model=model, version=version_id.value(), **meta_fields)

    model_dir = root_path / model
    tmp_dir: Path | None = None
    installed: Path | None = None  # a new version folder renamed into place, until the index lists it
    made = [d for d in (root_path, model_dir) if not d.exists()]  # removed again if the write fails
    try:
        with store_lock(root_path):
            index = load_index_for_write(root_path)
            stored = index.models.get(model, [])
            if all((e.rows, e.dim) != vecs.shape for e in stored):
                # No stored version of this model has this shape, so this content is new
                # (or only in an unlisted folder): write it while its id is computed.
                version_id.start()
                model_dir.mkdir(parents=True, exist_ok=True)
                tmp_dir, size = _write_table_tmp(model_dir, entities, kinds, vecs, meta_of)
            version = version_id.value()
            final_dir = model_dir / version
            listed = index.find(model, version)
            found, problem = _entry_of_folder(root_path, model, version) if final_dir.exists() else (None, None)
            if found is not None and problem is None:
                if tmp_dir is not None:
                    _rmtree(tmp_dir)
                result = StoredVersion(found, created_new=False)
            else:
                if tmp_dir is None:
                    model_dir.mkdir(parents=True, exist_ok=True)
                    tmp_dir, size = _write_table_tmp(model_dir, entities, kinds, vecs, meta_of)
                known = found or listed
                entry = IndexEntry(
                    model=model, version=version, seq=known.seq if known else index.next_seq(), dim=int(vecs.shape[1]),
                    rows=len(entities), bytes=size, source=source,
                    origin=known.origin if known and known.origin is not None else origin,
                )
                result = _install(tmp_dir, final_dir, entry, problem, listed is not None)
                tmp_dir = None
                installed = final_dir if result.created_new else None
            before = index.to_json()
            index.put(result.entry)
            if make_current:
                index.current[model] = version
            if index.to_json() != before or not (root_path / INDEX_NAME).is_file():
                write_index(root_path, index)
    except OSError as exc:  # a full disk, a read-only store: one line, and nothing left behind
        _undo_write(tmp_dir, installed, made)
        raise StoreError(f"{root_path}: cannot store {model}: {exc.strerror or exc}"
                         f"{f' ({exc.filename})' if exc.filename else ''}; nothing was stored") from None
    except BaseException:
        _undo_write(tmp_dir, installed, made)
        raise
    finally:
        version_id.join()
    return result


def _undo_write(tmp_dir: Path | None, installed: Path | None, made: list[Path]) -> None:
    """Take back what a failed :func:`write_version` wrote: its temporary folder, a new
    version folder the index does not list yet, and the (then empty) folders it created."""
    if tmp_dir is not None:
        _rmtree(tmp_dir)
    if installed is not None and installed.exists():
        remove_version_folder(installed)
    for folder in reversed(made):
        try:
            folder.rmdir()
        except OSError:
            pass  # not empty (another writer's), or already gone


def _install(tmp_dir: Path, final_dir: Path, entry: IndexEntry, problem: str | None, listed: bool) -> StoredVersion:
    """Record ``entry`` in the temporary folder and rename it into place (replacing a
    damaged folder of the same version)."""
    try:
        write_entry(tmp_dir, entry)
    except BaseException:
        _rmtree(tmp_dir)
        raise
    fault_point("store-tmp-written")
    existed = final_dir.exists()
    if existed:
        log.warning("%s: damaged (%s): rewritten", entry.ref, problem)
        remove_version_folder(final_dir)
    elif listed:
        log.warning("%s: listed in the index but its folder was gone: written again", entry.ref)
    os.rename(tmp_dir, final_dir)
    fault_point("store-renamed")
    restored = existed or listed
    return StoredVersion(entry, created_new=not restored, repaired=restored)


def load_index_for_write(root: Path) -> Index:
    """The index a writer starts from: the current one, or, when it is missing or
    damaged, the one rebuilt from the version folders (:mod:`models.store.integrity`)."""
    try:
        return read_index(root)
    except StoreError:
        from models.store.integrity import rebuild_index

        log.warning("%s: index missing or damaged: rebuilt from the version folders", root / INDEX_NAME)
        return rebuild_index(root)


# --------------------------------------------------------------------------- read

#: A table may decode to at most this many times its file's size, or this many bytes,
#: whichever is more. The store writes no compression and vectors hardly compress, so a
#: file that decodes to more is a decompression bomb. It is refused from its footer when
#: that says so (rows x dim floats, the string columns' page sizes), else while its
#: columns are decoded, batch by batch, before they could take all memory.
DECODED_RATIO, DECODED_FLOOR = 16, 64 << 20
_BATCH_ROWS = 1 << 16


def _decoded_cap(file_bytes: int) -> int:
    return max(DECODED_RATIO * file_bytes, DECODED_FLOOR)


def _bomb(where: str, decoded: int, file_bytes: int, how: str) -> CorruptTableError:
    return CorruptTableError(
        f"{where}: {how} {decoded:,} bytes, more than {DECODED_RATIO}x the file's {file_bytes:,} bytes "
        f"(and {DECODED_FLOOR >> 20} MiB): refused as a decompression bomb"
    )


def _check_decoded_size(parquet_file: Any, dim: int | None, file_bytes: int, where: str) -> None:
    """Refuse a file whose footer says it decodes to more than the cap."""
    metadata, names = parquet_file.metadata, parquet_file.schema_arrow.names
    decoded = metadata.num_rows * 4 * dim if dim is not None else 0
    for g in range(metadata.num_row_groups):
        group = metadata.row_group(g)
        for c in range(group.num_columns):
            column = group.column(c)
            if dim is None or column.path_in_schema.split(".")[0] != "vector" or "vector" not in names:
                decoded += max(0, column.total_uncompressed_size)
    if decoded > _decoded_cap(file_bytes):
        raise _bomb(where, decoded, file_bytes, "its footer says it decodes to")


def _read_capped(parquet_file: Any, columns: list[str] | None, file_bytes: int, where: str) -> Any:
    """The columns as one Arrow table, decoded in batches and refused once they exceed the cap."""
    import pyarrow as pa

    cap, decoded, batches = _decoded_cap(file_bytes), 0, []
    for batch in parquet_file.iter_batches(batch_size=_BATCH_ROWS, columns=columns, use_threads=False):
        decoded += batch.nbytes
        if decoded > cap:
            raise _bomb(where, decoded, file_bytes, "its pages decode to more than")
        batches.append(batch)
    schema = parquet_file.schema_arrow if columns is None else pa.schema(
        [parquet_file.schema_arrow.field(c) for c in columns], metadata=parquet_file.schema_arrow.metadata)
    return pa.Table.from_batches(batches, schema=schema)


def read_table_bytes(data: Any, where: str) -> EmbeddingTable:
    """Decode and validate the bytes of one ``embeddings.parquet`` (``where`` names it in errors)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from models.store.parquet import read_vectors

    try:
        parquet_file = pq.ParquetFile(pa.BufferReader(data))
        schema = parquet_file.schema_arrow
        vtype = schema.field("vector").type if "vector" in schema.names else None
        fixed = vtype if vtype is not None and pa.types.is_fixed_size_list(vtype) else None
        _check_decoded_size(parquet_file, fixed.list_size if fixed is not None else None, len(data), where)
        fast = None
        if fixed is not None and pa.types.is_float32(fixed.value_type):
            fast = read_vectors(data, parquet_file, fixed.list_size)
        table = _read_capped(parquet_file, ["entity", "kind"] if fast is not None else None, len(data), where)
    except CorruptTableError:
        raise
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise CorruptTableError(f"{where}: not a readable Parquet file (corrupted or truncated?): {exc}") from None
    raw = schema.metadata or {}
    try:
        meta_d = {k: json.loads(raw[k.encode()]) for k in _META_KEYS}
    except KeyError as exc:
        raise CorruptTableError(
            f"{where}: schema metadata lacks {exc.args[0]!r}: not an embedding-store table"
        ) from None
    except ValueError as exc:
        raise CorruptTableError(f"{where}: schema metadata is not JSON: {exc}") from None
    for col in ("entity", "kind", "vector"):
        if col not in schema.names:
            raise CorruptTableError(f"{where}: missing column {col!r} (columns: {schema.names})")
    if vtype is None or not pa.types.is_fixed_size_list(vtype) or not pa.types.is_float32(vtype.value_type):
        raise CorruptTableError(f"{where}: column 'vector' is {vtype}, expected fixed_size_list<float32>")
    dim = vtype.list_size
    if meta_d["dim"] != dim:
        raise CorruptTableError(f"{where}: dim mismatch: metadata says {meta_d['dim']}, vectors have {dim}")
    if fast is not None:
        vectors = fast  # a read-only view of `data`
    else:
        column = table.column("vector")
        col = column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
        if col.null_count:
            raise CorruptTableError(f"{where}: {col.null_count} null vectors")
        values = col.flatten()
        if values.null_count:
            raise CorruptTableError(f"{where}: {values.null_count} null vector components")
        # A read-only view of the decoded Arrow buffer: no copy (the table never writes to it).
        vectors = values.to_numpy(zero_copy_only=True).reshape(-1, dim)
    if table.column("entity").null_count or table.column("kind").null_count:
        raise CorruptTableError(f"{where}: null entity names or kinds")
    entities = table.column("entity").to_pylist()
    kinds = table.column("kind").to_pylist()
    _check_rows(entities, kinds, vectors, where)
    meta = TableMeta(**{k: meta_d[k] for k in TableMeta.__dataclass_fields__})
    return EmbeddingTable(meta, entities, kinds, vectors, copy=False)


def read_table_file(path: str | os.PathLike[str]) -> EmbeddingTable:
    """Read and validate one ``embeddings.parquet`` (no index needed)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        raise CorruptTableError(f"{path}: no such embedding table") from None
    except OSError as exc:
        raise CorruptTableError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    return read_table_bytes(data, str(path))


def remedy(entry: IndexEntry | None) -> str:
    """How a damaged or lost version is restored, as a command to paste."""
    origin = entry.origin if entry is not None else None
    if origin and origin.get("by") == "export":
        # --force: a table changed in place can leave the stage's recorded outs looking
        # unchanged, and then `run all` would skip the export that rewrites it.
        return "`pipeline run export --force` exports it again (if the current params still produce it)"
    if entry is not None and origin and origin.get("by") == "import" and origin.get("path"):
        return f"re-import it: `{import_command(entry)}`"
    return ("re-import it with `pipeline embeddings import`, or remove its folder and run "
            "`pipeline embeddings fsck --repair`")


def import_command(entry: IndexEntry) -> str:
    """The `pipeline embeddings import` command that made an imported version."""
    import shlex

    origin = entry.origin or {}
    words = ["pipeline", "embeddings", "import", "--format", str(origin.get("format")), str(origin.get("path")),
             "--name", entry.model]
    if origin.get("names"):
        words += ["--names", str(origin["names"])]
    return shlex.join(words)


def table_path(model: str, version: str = CURRENT, root: str | os.PathLike[str] | None = None) -> Path:
    """The ``embeddings.parquet`` file of ``model@version``, to read with any Parquet
    reader (pandas, polars, duckdb, pyarrow). It is read-only: never write to it."""
    root_path = store_root(root)
    index = read_index(root_path)
    if not index.models:
        raise UnknownModelError(f"no embedding store at {root_path} ({INDEX_NAME} missing)")
    return root_path / resolve_in(index, model, version, root_path).path


def load_embeddings(model: str, version: str = CURRENT, root: str | os.PathLike[str] | None = None,
                    verify: bool = True) -> EmbeddingTable:
    """Load one version of a model from the store.

    ``version``: ``"current"`` (default: the version the current export produced, or
    an imported model's last import), ``"latest"`` (the newest stored), a version id
    or a unique prefix. ``verify`` checks the file's size against the index and that
    the content decoded from it hashes to its version id, so a file changed or
    damaged after it was stored is an error (naming the file and how to restore it),
    never a silently different answer.
    """
    root_path = store_root(root)
    index = read_index(root_path)
    if not index.models:
        raise UnknownModelError(f"no embedding store at {root_path} ({INDEX_NAME} missing)")
    entry = resolve_in(index, model, version, root_path)
    path = root_path / entry.path
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CorruptTableError(f"{path}: listed in the index but missing; {remedy(entry)}") from None
    except OSError as exc:
        raise CorruptTableError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not verify:
        table = read_table_bytes(data, str(path))
        if table.model != model or table.version != entry.version:
            raise CorruptTableError(
                f"{path}: holds {table.model}@{table.version}, the index says {entry.ref}; {remedy(entry)}"
            )
        return table
    try:
        return verified_table(data, entry, str(path))
    except CorruptTableError as exc:
        raise CorruptTableError(f"{exc}; {remedy(entry)}") from None
