"""Where the embedding store lives, its layout, and the index of its versions.

Layout (``root`` is the project's ``artifacts/embeddings``, the ``root`` argument, or
``$SPATIAL_EMBEDDINGS_ROOT``)::

    <root>/index.json                              every version of every model; the `current` pins
    <root>/<model>/<version>/embeddings.parquet    one immutable table (read-only)
    <root>/<model>/<version>/entry.json            its record: creation order, shape, size, origin

The version folders are the truth: each ``entry.json`` is written with its table
(in a temporary folder renamed into place), so ``index.json`` can always be rebuilt
from them (:mod:`models.store.integrity`). The index adds one thing the folders do
not hold: ``current``, per model the version the last export made (or the last
import of an imported model). No wall-clock time is stored anywhere: versions are
ordered by ``seq``, a counter of the store's writes, so the same runs give the same
bytes on every machine.

Version references (``model@ref``): ``current`` (the default), ``latest`` (the
highest ``seq``), a version id, or a unique prefix of one.
"""
from __future__ import annotations

import difflib
import json
import os
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kg.files import fault_point
from models.store.errors import DamagedStoreError, StoreError, UnknownModelError, UnknownVersionError

#: The table format (recorded in every table; part of its version id).
FORMAT = "spatial-embeddings/1"
#: The index format.
INDEX_FORMAT = "spatial-embeddings-index/2"
INDEX_NAME = "index.json"
TABLE_NAME = "embeddings.parquet"
ENTRY_NAME = "entry.json"
ROOT_ENV = "SPATIAL_EMBEDDINGS_ROOT"
#: Prefix of the temporary folders and files of an unfinished write.
TMP_PREFIX = ".tmp-"
CURRENT, LATEST = "current", "latest"

#: A version id: the first 16 hex digits of the SHA-256 of the table's content.
VERSION_RE = re.compile(r"[0-9a-f]{16}")  # matched whole (fullmatch): `$` would let a final newline through
_MODEL_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
#: Model names the store's own files or the version aliases would shadow.
RESERVED_NAMES = (INDEX_NAME, CURRENT, LATEST)
_RESERVED_SUFFIXES = (".json", ".tmp", ".lock")

#: Fault points of a store write (kg.files.fault_point), in order.
FAULT_POINTS = ("store-tmp-written", "store-renamed", "store-index-temp-written", "store-index-replaced")


def find_project(start: Path | None = None) -> Path | None:
    """The nearest folder upwards from ``start`` (default: the working folder) holding
    both params.yaml and pyproject.toml, as the ``pipeline`` command finds it."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "params.yaml").is_file() and (folder / "pyproject.toml").is_file():
            return folder
    return None


def store_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The store folder: ``root``, else ``$SPATIAL_EMBEDDINGS_ROOT``, else the
    ``artifacts/embeddings`` of the project around the working folder (or of the
    working folder itself)."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env)
    project = find_project()
    return (project if project is not None else Path.cwd()) / "artifacts" / "embeddings"


def validate_model_name(model: object) -> str:
    """``model`` if it can name a model folder of the store, else StoreError saying why."""
    if not isinstance(model, str) or not _MODEL_RE.fullmatch(model) or model in (".", ".."):
        raise StoreError(
            f"invalid model name {model!r}: use 1-64 letters, digits, '_', '-', '.' (starting with a letter or digit)"
        )
    folded = model.casefold()
    if folded in RESERVED_NAMES or folded.endswith(_RESERVED_SUFFIXES):
        raise StoreError(
            f"model name {model!r} is reserved: the store's {INDEX_NAME}, the version aliases "
            f"{CURRENT!r}/{LATEST!r} and names ending in {', '.join(_RESERVED_SUFFIXES)} cannot name a model"
        )
    return model


@dataclass(frozen=True)
class IndexEntry:
    """One stored version, as its ``entry.json`` and the index record it."""

    model: str
    version: str
    #: Creation order in the store (0, 1, 2, ...): `latest` is the highest.
    seq: int
    dim: int
    rows: int
    #: Size of the table file (its content is checked against ``version`` at every load).
    bytes: int
    source: str = ""
    #: Who made it: {"by": "export"}, or {"by": "import", "format", "path", "names"}
    #: (what re-imports it); None when unknown (a folder adopted without a record).
    origin: dict[str, Any] | None = None

    @property
    def path(self) -> str:
        """The table file, relative to the store root."""
        return f"{self.model}/{self.version}/{TABLE_NAME}"

    @property
    def ref(self) -> str:
        return f"{self.model}@{self.version}"

    def record(self) -> dict[str, Any]:
        """The JSON object of ``entry.json`` (and of the index, which adds ``path``)."""
        return asdict(self)

    @classmethod
    def from_record(cls, data: Mapping[str, Any], where: str) -> IndexEntry:
        try:
            entry = cls(**{k: data[k] for k in ("model", "version", "seq", "dim", "rows", "bytes")},
                        source=data.get("source", ""), origin=data.get("origin"))
        except (KeyError, TypeError) as exc:
            raise StoreError(f"{where}: not a store entry (missing {exc})") from None
        if not (isinstance(entry.version, str) and VERSION_RE.fullmatch(entry.version)):
            raise StoreError(f"{where}: version {entry.version!r} is not 16 hex digits")
        ints = (entry.seq, entry.dim, entry.rows, entry.bytes)
        if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in ints):
            raise StoreError(f"{where}: seq, dim, rows and bytes must be non-negative integers")
        if not isinstance(entry.source, str):
            raise StoreError(f"{where}: source must be a string")
        if entry.origin is not None and not isinstance(entry.origin, dict):
            raise StoreError(f"{where}: origin must be an object or null")
        return entry


@dataclass
class Index:
    """The store's index: every version per model (oldest first) and the `current` pins."""

    models: dict[str, list[IndexEntry]] = field(default_factory=dict)
    current: dict[str, str] = field(default_factory=dict)

    def entries(self) -> Iterator[IndexEntry]:
        for model in sorted(self.models):
            yield from self.models[model]

    def next_seq(self) -> int:
        return 1 + max((e.seq for e in self.entries()), default=-1)

    def find(self, model: str, version: str) -> IndexEntry | None:
        return next((e for e in self.models.get(model, []) if e.version == version), None)

    def put(self, entry: IndexEntry) -> None:
        """Add or replace ``entry`` (versions stay ordered by seq)."""
        rest = [e for e in self.models.get(entry.model, []) if e.version != entry.version]
        self.models[entry.model] = sorted([*rest, entry], key=lambda e: e.seq)

    def drop(self, model: str, version: str) -> None:
        left = [e for e in self.models.get(model, []) if e.version != version]
        if left:
            self.models[model] = left
        else:
            self.models.pop(model, None)
        if self.current.get(model) == version:
            del self.current[model]

    def to_json(self) -> str:
        data = {
            "format": INDEX_FORMAT,
            "current": {m: v for m, v in sorted(self.current.items()) if self.find(m, v) is not None},
            "models": {m: [{**e.record(), "path": e.path} for e in es] for m, es in sorted(self.models.items()) if es},
        }
        return json.dumps(data, indent=2, sort_keys=True) + "\n"


def index_path(root: Path) -> Path:
    return root / INDEX_NAME


def parse_index(text: str, where: str) -> Index:
    """An index from its JSON text (StoreError, naming ``where``, if it is not one)."""
    try:
        data = json.loads(text)
        if not isinstance(data, dict) or data.get("format") != INDEX_FORMAT:
            raise ValueError(f"format is {data.get('format') if isinstance(data, dict) else None!r}, "
                             f"expected {INDEX_FORMAT!r}")
        models = data["models"]
        current = data.get("current", {})
        if not isinstance(models, dict) or not isinstance(current, dict):
            raise ValueError("'models' and 'current' must be objects")
        index = Index(current={str(k): str(v) for k, v in current.items()})
        for model, records in models.items():
            for r in records:
                entry = IndexEntry.from_record({**r, "model": model}, where)
                if r.get("path", entry.path) != entry.path:
                    raise ValueError(f"{entry.ref}: path {r.get('path')!r} is not {entry.path!r}")
                index.put(entry)
        return index
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise StoreError(
            f"{where}: not a valid embedding-store index ({exc}); rebuild it from the version folders with "
            "`pipeline embeddings fsck --repair` (or `pipeline run all`)"
        ) from None


def read_index(root: str | os.PathLike[str] | None = None) -> Index:
    """The index of the store at ``root``; an empty one when there is no store at all.

    A missing index beside version folders, or one that is not valid, is a
    StoreError that says how to rebuild it (readers never write to the store).
    """
    base = store_root(root)
    path = index_path(base)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if any(p.is_dir() and not p.name.startswith(".") for p in _children(base)):
            raise StoreError(
                f"{path} is missing but {base} holds version folders; rebuild the index with "
                "`pipeline embeddings fsck --repair` (or `pipeline run all`)"
            ) from None
        return Index()
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: cannot read the store index ({exc})") from None
    return parse_index(text, str(path))


def _children(folder: Path) -> list[Path]:
    try:
        return list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []


def write_index(root: Path, index: Index) -> None:
    """Replace ``index.json`` atomically (temporary file, then rename)."""
    text = index.to_json()
    path = index_path(root)
    if path.is_dir():
        raise DamagedStoreError(
            f"{path} is a folder, not the store's index (an import under that name; imports refuse it): "
            f"move it out of the store (`mv {path} {root.parent / 'index.json.moved'}`), then try again"
        )
    tmp = root / f"{TMP_PREFIX}{INDEX_NAME}.{os.getpid()}"
    try:
        tmp.write_text(text, encoding="utf-8")
        fault_point("store-index-temp-written")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fault_point("store-index-replaced")


@contextmanager
def store_lock(root: Path) -> Iterator[None]:
    """Exclusive lock of one store for a writer: ``flock`` on the store folder itself,
    so that no lock file sits among the store's content."""
    import fcntl

    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def list_models(root: str | os.PathLike[str] | None = None) -> list[str]:
    """Names of the models in the store, sorted."""
    return sorted(read_index(root).models)


def list_versions(model: str, root: str | os.PathLike[str] | None = None) -> list[IndexEntry]:
    """The versions of ``model``, oldest first."""
    index = read_index(root)
    if model not in index.models:
        raise UnknownModelError(unknown_model_message(model, index, store_root(root)))
    return list(index.models[model])


def suggest(word: str, choices: list[str], key: Any = None) -> str:
    """'; did you mean X?' for the closest of ``choices``, or ''."""
    norm = key or (lambda s: s.casefold())
    by_key: dict[str, str] = {}
    for c in choices:
        by_key.setdefault(norm(c), c)
    close = difflib.get_close_matches(norm(word), list(by_key), n=3, cutoff=0.6)
    if not close:
        return ""
    names = [by_key[c] for c in close]
    return f"; did you mean {' or '.join(repr(n) for n in names)}?"


def unknown_model_message(model: str, index: Index, root: Path) -> str:
    known = sorted(index.models)
    if not known:
        return f"no model {model!r}: the embedding store {root} is empty (no {INDEX_NAME})"
    return f"no model {model!r} in the embedding store {root} (models: {', '.join(known)}){suggest(model, known)}"


def resolve_in(index: Index, model: str, version: str | None, root: Path) -> IndexEntry:
    """The entry ``model@version`` names in ``index`` (see the module doc for references)."""
    if model not in index.models:
        raise UnknownModelError(unknown_model_message(model, index, root))
    entries = index.models[model]
    if version in (None, "", CURRENT):
        pinned = index.current.get(model)
        found = index.find(model, pinned) if pinned else None
        return found or entries[-1]
    if version == LATEST:
        return entries[-1]
    matches = [e for e in entries if e.version == version] or [e for e in entries if e.version.startswith(version)]
    if len(matches) == 1:
        return matches[0]
    known = ", ".join(e.version for e in entries)
    if not matches:
        raise UnknownVersionError(
            f"model {model!r} has no version {version!r} (versions: {known}; or {CURRENT!r}, {LATEST!r})"
        )
    raise UnknownVersionError(f"version prefix {version!r} of model {model!r} is ambiguous (versions: {known})")


def parse_ref(ref: str) -> tuple[str, str]:
    """``"deepwalk@3fa2"`` -> ``("deepwalk", "3fa2")``; ``"deepwalk"`` -> ``("deepwalk", "current")``."""
    model, _, version = ref.partition("@")
    return model, version or CURRENT
