"""The versioned, append-only embedding store and its consumer API.

Layout (``root`` defaults to the project's ``artifacts/embeddings``; override with
the ``root`` argument or the ``SPATIAL_EMBEDDINGS_ROOT`` environment variable)::

    <root>/index.json                              all versions per model, creation time
    <root>/<model>/<version>/embeddings.parquet    one immutable table

A table has the columns ``entity`` (string), ``kind`` (string) and ``vector``
(``fixed_size_list<float32>[dim]``). Its Arrow schema metadata holds, each as a
JSON value under its own key: ``model``, ``version``, ``dim``, ``params``,
``input_hash``, ``code_hash``, ``metrics``, ``alias`` (the name-alias rule or
null), ``source`` and ``format``. No wall-clock time is in the file: the
creation time lives only in the index.

The version id is the first 16 hex digits of the SHA-256 of the table's content
(model, rows, vectors and all metadata but the version itself): the same content
always gets the same version and is stored once; new content gets a new version
next to the old ones, which are never overwritten (written to a temporary folder,
then renamed into place). ``latest`` resolves to the newest version in the index.

Consumers::

    from models.store import load_embeddings, list_models
    table = load_embeddings("deepwalk")            # latest version
    table.similarity("Apple", "credit card")       # cosine; names resolve loosely
    table.most_similar("Fridge", k=5)              # [(name, cosine), ...]
    table.similarity_to_many("Apple", ["Bowl", "NoSuchThing"])  # NaN for missing

Alias rule (RoboCSE-style tables such as ``reference-robocse``): rows named
``bed.o`` (object) and ``bed.l`` (location) are one name ``Bed`` (mapped to the
AI2-THOR type list); ``similarity("Bed", x)`` is the max over the pairs of rows,
as in the paper. The raw row names (``bed.l``) still resolve to their one row.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from models import names as _names

FORMAT = "spatial-embeddings/1"
INDEX_NAME = "index.json"
TABLE_NAME = "embeddings.parquet"
ROOT_ENV = "SPATIAL_EMBEDDINGS_ROOT"
#: The RoboCSE rule of the paper: ``x.o`` / ``x.l`` (and the room ``x.r``) are one name, scored by max.
ROBOCSE_ALIAS: dict[str, Any] = {"rule": "max", "suffixes": ["o", "l", "r"], "map": "thor"}
_MODEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_VERSION_RE = re.compile(r"^[0-9a-f]{16}$")
_META_KEYS = ("model", "version", "dim", "params", "input_hash", "code_hash", "metrics", "alias", "source", "format")


class StoreError(Exception):
    """Base of every error of the embedding store."""


class UnknownModelError(StoreError, LookupError):
    pass


class UnknownVersionError(StoreError, LookupError):
    pass


class CorruptTableError(StoreError):
    """The file is not a valid embedding table (truncated, wrong schema, NaN, duplicates, ...)."""


class ImmutableVersionError(StoreError):
    """A version folder exists with different content (the store is never overwritten)."""


# --------------------------------------------------------------------------- root

def _project_root() -> Path | None:
    here = Path(__file__).resolve().parents[1]
    return here if (here / "pyproject.toml").is_file() else None


def store_root(root: str | os.PathLike | None = None) -> Path:
    """The store folder: ``root`` argument, else ``$SPATIAL_EMBEDDINGS_ROOT``, else the project's artifacts/embeddings."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env)
    project = _project_root()
    return (project if project is not None else Path.cwd()) / "artifacts" / "embeddings"


# --------------------------------------------------------------------------- metadata

@dataclass(frozen=True)
class TableMeta:
    model: str
    version: str
    dim: int
    params: dict[str, Any] = field(default_factory=dict)
    input_hash: str | None = None
    code_hash: str | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    alias: dict[str, Any] | None = None
    source: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "model": self.model, "version": self.version, "dim": self.dim, "params": self.params,
            "input_hash": self.input_hash, "code_hash": self.code_hash, "metrics": self.metrics,
            "alias": self.alias, "source": self.source, "format": FORMAT,
        }


@dataclass(frozen=True)
class IndexEntry:
    model: str
    version: str
    created: str  # ISO-8601 UTC
    dim: int
    rows: int
    sha256: str
    path: str  # relative to the store root
    source: str = ""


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
        seen: set[str] = set()
        dup = sorted({e for e in entities if e in seen or seen.add(e)})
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


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


# --------------------------------------------------------------------------- index

def _index_path(root: Path) -> Path:
    return root / INDEX_NAME


def read_index(root: str | os.PathLike | None = None) -> dict[str, list[IndexEntry]]:
    """model -> its versions in creation order (oldest first). An absent store is empty."""
    path = _index_path(store_root(root))
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        models = data["models"]
        return {
            model: [IndexEntry(model=model, **{k: e[k] for k in IndexEntry.__dataclass_fields__ if k != "model"})
                    for e in entries]
            for model, entries in models.items()
        }
    except (ValueError, KeyError, TypeError) as exc:
        raise StoreError(f"{path}: not a valid embedding-store index ({exc})") from None


def _write_index(root: Path, index: dict[str, list[IndexEntry]]) -> None:
    data = {
        "format": FORMAT,
        "models": {
            model: [{k: v for k, v in e.__dict__.items() if k != "model"} for e in entries]
            for model, entries in sorted(index.items())
        },
    }
    tmp = root / f".{INDEX_NAME}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, _index_path(root))


class _IndexLock:
    """An exclusive lock on the index (fcntl where available; a no-op elsewhere)."""

    def __init__(self, root: Path):
        self.path = root / ".index.lock"
        self.fh = None

    def __enter__(self):
        self.fh = open(self.path, "a+")
        try:
            import fcntl
            fcntl.flock(self.fh, fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover - non-POSIX
            pass
        return self

    def __exit__(self, *exc):
        self.fh.close()


def list_models(root: str | os.PathLike | None = None) -> list[str]:
    """Names of the models in the store, sorted."""
    return sorted(read_index(root))


def list_versions(model: str, root: str | os.PathLike | None = None) -> list[IndexEntry]:
    """The versions of ``model``, oldest first."""
    index = read_index(root)
    if model not in index:
        raise UnknownModelError(_unknown_model_msg(model, index, store_root(root)))
    return list(index[model])


def _unknown_model_msg(model: str, index: dict, root: Path) -> str:
    known = ", ".join(sorted(index)) or "none"
    return f"no model {model!r} in the embedding store {root} (models: {known})"


def resolve_version(model: str, version: str = "latest", root: str | os.PathLike | None = None) -> IndexEntry:
    """``latest`` -> the newest version; otherwise an exact id or a unique prefix of one."""
    entries = list_versions(model, root)
    if version in (None, "", "latest"):
        return entries[-1]
    matches = [e for e in entries if e.version == version] or [e for e in entries if e.version.startswith(version)]
    if len(matches) == 1:
        return matches[0]
    known = ", ".join(e.version for e in entries)
    if not matches:
        raise UnknownVersionError(f"model {model!r} has no version {version!r} (versions: {known})")
    raise UnknownVersionError(f"version prefix {version!r} of model {model!r} is ambiguous (versions: {known})")


def parse_ref(ref: str) -> tuple[str, str]:
    """``"deepwalk@3fa2"`` -> ``("deepwalk", "3fa2")``; ``"deepwalk"`` -> ``("deepwalk", "latest")``."""
    model, _, version = ref.partition("@")
    return model, version or "latest"


# --------------------------------------------------------------------------- write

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
    root: str | os.PathLike | None = None,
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
    meta_fields = {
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
    with _IndexLock(root_path):
        index = read_index(root_path)
        existing = [e for e in index.get(model, []) if e.version == version]
        if final_dir.exists():
            sha = _sha256_file(final_dir / TABLE_NAME) if (final_dir / TABLE_NAME).exists() else None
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
            sha = _sha256_file(final_dir / TABLE_NAME)
        when = (created or datetime.now(UTC)).astimezone(UTC)
        entry = IndexEntry(
            model=model, version=version, created=when.isoformat(timespec="microseconds").replace("+00:00", "Z"),
            dim=meta.dim, rows=len(entities), sha256=sha, path=rel, source=source,
        )
        index.setdefault(model, []).append(entry)
        _write_index(root_path, index)
    return StoredVersion(entry, created_new=True)


# --------------------------------------------------------------------------- read

def read_table_file(path: str | os.PathLike) -> EmbeddingTable:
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
        raise CorruptTableError(f"{path}: schema metadata lacks {exc.args[0]!r}: not an embedding-store table") from None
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


def load_embeddings(model: str, version: str = "latest", root: str | os.PathLike | None = None,
                    verify: bool = True) -> EmbeddingTable:
    """Load one version of a model from the store (``latest`` = newest).

    ``verify`` checks the file's SHA-256 against the index, so a file changed or
    damaged after it was stored is an error, never a silently different answer.
    """
    root_path = store_root(root)
    if not _index_path(root_path).exists():
        raise UnknownModelError(f"no embedding store at {root_path} ({INDEX_NAME} missing)")
    entry = resolve_version(model, version, root_path)
    path = root_path / entry.path
    if not path.is_file():
        raise CorruptTableError(f"{path}: listed in the index but missing")
    if verify:
        sha = _sha256_file(path)
        if sha != entry.sha256:
            raise CorruptTableError(f"{path}: content changed since it was stored (sha256 {sha[:12]} != {entry.sha256[:12]})")
    table = read_table_file(path)
    if table.model != model or table.version != entry.version:
        raise CorruptTableError(
            f"{path}: holds {table.model}@{table.version}, the index says {model}@{entry.version}"
        )
    return table


# --------------------------------------------------------------------------- table

class EmbeddingTable:
    """One immutable embedding table with name resolution and cosine similarity.

    Name resolution (:meth:`has`, :meth:`vector`, :meth:`similarity`, ...): the
    exact entity name first, then the case/separator-insensitive key
    (``CreditCard`` = ``credit card`` = ``creditcard``). Unknown names raise KeyError.
    """

    def __init__(self, meta: TableMeta, entities: Sequence[str], kinds: Sequence[str], vectors: np.ndarray):
        self.meta = meta
        self._entities = tuple(entities)
        self._kinds = tuple(kinds)
        vec = np.array(vectors, dtype=np.float32, copy=True)
        vec.setflags(write=False)
        self._vectors = vec
        norms = np.sqrt(np.einsum("ij,ij->i", vec, vec, dtype=np.float64))
        with np.errstate(divide="ignore", invalid="ignore"):
            unit = np.where(norms[:, None] > 0, vec / norms[:, None], 0.0).astype(np.float32)
        unit.setflags(write=False)
        self._unit = unit
        self._row = {e: i for i, e in enumerate(self._entities)}
        self._groups: tuple[tuple[str, ...], list[np.ndarray], np.ndarray] | None = None
        self._keys: dict[str, list[int]] | None = None

    # -- identity
    @property
    def model(self) -> str:
        return self.meta.model

    @property
    def version(self) -> str:
        return self.meta.version

    @property
    def dim(self) -> int:
        return self.meta.dim

    @property
    def entities(self) -> list[str]:
        """The raw entity names (the ``entity`` column), in table order."""
        return list(self._entities)

    @property
    def kinds(self) -> list[str]:
        return list(self._kinds)

    @property
    def vectors(self) -> np.ndarray:
        """The (n, dim) float32 matrix (read-only)."""
        return self._vectors

    @property
    def alias(self) -> dict[str, Any] | None:
        return self.meta.alias

    def __len__(self) -> int:
        return len(self._entities)

    def __repr__(self) -> str:
        return f"EmbeddingTable({self.model}@{self.version}, {len(self)} x {self.dim})"

    # -- names and groups
    def _build_groups(self) -> None:
        """Group rows under resolvable names (one row per group unless the alias rule merges)."""
        alias = self.meta.alias
        suffixes = set(alias.get("suffixes", [])) if alias else set()
        group_rows: dict[str, list[int]] = {}
        for i, ent in enumerate(self._entities):
            name = ent
            if alias:
                base, suffix = _names.split_suffix(ent)
                if suffix is not None and suffix in suffixes:
                    mapped = _names.thor_name(base) if alias.get("map") == "thor" else None
                    name = mapped or base
            group_rows.setdefault(name, []).append(i)
        gnames = tuple(group_rows)
        rows = [np.asarray(r, dtype=np.intp) for r in group_rows.values()]
        keys: dict[str, list[int]] = {}
        for g, name in enumerate(gnames):
            keys.setdefault(_names.name_key(name), []).append(g)
        self._groups = (gnames, rows, np.array([len(r) for r in rows]))
        self._group_of = {n: g for g, n in enumerate(gnames)}
        row_group = np.empty(len(self._entities), dtype=np.intp)
        for g, r in enumerate(rows):
            row_group[r] = g
        self._row_group = row_group
        self._keys = keys

    @property
    def names(self) -> list[str]:
        """Resolvable names, one per group: for alias tables ``Bed`` for (``bed.o``, ``bed.l``), else the entities."""
        if self._groups is None:
            self._build_groups()
        return list(self._groups[0])

    def _resolve(self, name: str) -> np.ndarray:
        """Row indices of a name (several for an alias group)."""
        if not isinstance(name, str):
            raise KeyError(f"entity name must be a string, got {name!r}")
        if self._groups is None:
            self._build_groups()
        gnames, rows, _ = self._groups
        g = self._group_of.get(name)
        if g is not None:
            return rows[g]
        i = self._row.get(name)
        if i is not None:
            return np.array([i], dtype=np.intp)
        hits = self._keys.get(_names.name_key(name), [])
        if len(hits) == 1:
            return rows[hits[0]]
        if len(hits) > 1:
            raise KeyError(f"{name!r} is ambiguous in {self.model}@{self.version}: {[gnames[h] for h in hits]}")
        raise KeyError(f"{name!r} is not in {self.model}@{self.version} ({len(self)} entities)")

    def resolve(self, name: str) -> list[str]:
        """The raw entity names a name stands for (``Bed`` -> ``['bed.l', 'bed.o']`` in a RoboCSE table)."""
        return [self._entities[i] for i in self._resolve(name)]

    def has(self, name: str) -> bool:
        try:
            self._resolve(name)
        except KeyError:
            return False
        return True

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self.has(name)

    def vector(self, name: str) -> np.ndarray:
        """The vector of a name (a copy). For an alias group, the row of the first suffix of the rule (``.o``)."""
        rows = self._resolve(name)
        if len(rows) > 1 and self.meta.alias:
            order = {s: k for k, s in enumerate(self.meta.alias.get("suffixes", []))}
            rows = sorted(rows, key=lambda i: order.get(_names.split_suffix(self._entities[i])[1], len(order)))
        return self._vectors[rows[0]].copy()

    # -- similarity
    def similarity(self, a: str, b: str) -> float:
        """Cosine similarity; for alias groups the max over their rows (the paper's RoboCSE rule)."""
        ra, rb = self._resolve(a), self._resolve(b)
        sims = self._unit[ra] @ self._unit[rb].T
        return float(sims.max())

    def similarity_to_many(self, query: str, candidates: Iterable[str]) -> np.ndarray:
        """Cosine similarity of ``query`` to each candidate, as a float64 array.

        A candidate missing from the table gets NaN (so one call scores every
        object type in a scene; test with ``np.isnan``). A missing *query* raises
        KeyError: check :meth:`has` first.
        """
        q = self._resolve(query)
        qu = self._unit[q]
        cands = list(candidates)
        out = np.full(len(cands), np.nan, dtype=np.float64)
        for j, c in enumerate(cands):
            try:
                rows = self._resolve(c)
            except KeyError:
                continue
            out[j] = float((self._unit[rows] @ qu.T).max())
        return out

    def most_similar(self, name: str, k: int = 10) -> list[tuple[str, float]]:
        """The ``k`` names (see :attr:`names`) most similar to ``name``, itself excluded; ties by name."""
        if not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        q = self._resolve(name)
        gnames, rows, sizes = self._groups
        if len(q) == 1:
            row_sims = self._unit @ self._unit[q[0]]
        else:
            row_sims = (self._unit @ self._unit[q].T).max(axis=1)
        if len(gnames) == len(self._entities):  # no merged rows: group g is row g
            group_sims = row_sims
        else:
            group_sims = np.array([row_sims[r].max() for r in rows])
        own = np.unique(self._row_group[q])
        group_sims = group_sims.astype(np.float64)
        group_sims[own] = -np.inf
        k = min(int(k), len(gnames) - len(own))
        if k <= 0:
            return []
        top = np.argpartition(-group_sims, k - 1)[:k] if k < len(group_sims) else np.arange(len(group_sims))
        # Exact ties at the cut are broken by name: widen to all groups scoring >= the k-th.
        kth = np.sort(group_sims[top])[::-1][k - 1]
        cand = np.flatnonzero(group_sims >= kth)
        ranked = sorted(cand.tolist(), key=lambda g: (-group_sims[g], gnames[g]))[:k]
        return [(gnames[g], float(group_sims[g])) for g in ranked]

    # -- conversions
    def to_pandas(self):
        """DataFrame with columns entity, kind, vector (one float32 array per row)."""
        import pandas as pd

        return pd.DataFrame({"entity": list(self._entities), "kind": list(self._kinds), "vector": list(self._vectors)})

    def to_keyed_vectors(self):
        """gensim KeyedVectors of the raw entity names."""
        from gensim.models import KeyedVectors

        kv = KeyedVectors(vector_size=self.dim, count=0, dtype=np.float32)
        kv.add_vectors(list(self._entities), np.array(self._vectors))
        return kv


def describe(table: EmbeddingTable) -> dict[str, Any]:
    """JSON-able summary of a table (for `pipeline embeddings show`)."""
    kinds: dict[str, int] = {}
    for k in table.kinds:
        kinds[k] = kinds.get(k, 0) + 1
    d = table.meta.as_dict()
    d.update({"rows": len(table), "names": len(table.names), "kinds": dict(sorted(kinds.items()))})
    return d

