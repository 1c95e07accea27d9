"""Where the embedding store lives and its index of versions.

Layout (``root`` defaults to the project's ``artifacts/embeddings``; override with
the ``root`` argument or the ``SPATIAL_EMBEDDINGS_ROOT`` environment variable)::

    <root>/index.json                              all versions per model, creation time
    <root>/<model>/<version>/embeddings.parquet    one immutable table

``index.json`` lists, per model, its versions in creation order with their creation
time (the only wall-clock time in the store), shape, source and the SHA-256 of the
table file; ``latest`` resolves to the newest. Writers hold :class:`IndexLock`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from models.store.errors import StoreError, UnknownModelError, UnknownVersionError

FORMAT = "spatial-embeddings/1"
INDEX_NAME = "index.json"
TABLE_NAME = "embeddings.parquet"
ROOT_ENV = "SPATIAL_EMBEDDINGS_ROOT"


def _project_root() -> Path | None:
    here = Path(__file__).resolve().parents[2]
    return here if (here / "pyproject.toml").is_file() else None


def store_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The store folder: ``root`` argument, else ``$SPATIAL_EMBEDDINGS_ROOT``, else the project's
    artifacts/embeddings."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env)
    project = _project_root()
    return (project if project is not None else Path.cwd()) / "artifacts" / "embeddings"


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


def index_path(root: Path) -> Path:
    return root / INDEX_NAME


def read_index(root: str | os.PathLike[str] | None = None) -> dict[str, list[IndexEntry]]:
    """model -> its versions in creation order (oldest first). An absent store is empty."""
    path = index_path(store_root(root))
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


def write_index(root: Path, index: dict[str, list[IndexEntry]]) -> None:
    data = {
        "format": FORMAT,
        "models": {
            model: [{k: v for k, v in e.__dict__.items() if k != "model"} for e in entries]
            for model, entries in sorted(index.items())
        },
    }
    tmp = root / f".{INDEX_NAME}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, index_path(root))


class IndexLock:
    """An exclusive lock on the index (fcntl where available; a no-op elsewhere)."""

    def __init__(self, root: Path):
        self.path = root / ".index.lock"
        self.fh: IO[str] | None = None

    def __enter__(self) -> IndexLock:
        self.fh = open(self.path, "a+")
        try:
            import fcntl
            fcntl.flock(self.fh, fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover - non-POSIX
            pass
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fh is not None:
            self.fh.close()


def list_models(root: str | os.PathLike[str] | None = None) -> list[str]:
    """Names of the models in the store, sorted."""
    return sorted(read_index(root))


def list_versions(model: str, root: str | os.PathLike[str] | None = None) -> list[IndexEntry]:
    """The versions of ``model``, oldest first."""
    index = read_index(root)
    if model not in index:
        raise UnknownModelError(_unknown_model_msg(model, index, store_root(root)))
    return list(index[model])


def _unknown_model_msg(model: str, index: dict[str, list[IndexEntry]], root: Path) -> str:
    known = ", ".join(sorted(index)) or "none"
    return f"no model {model!r} in the embedding store {root} (models: {known})"


def resolve_version(model: str, version: str | None = "latest",
                    root: str | os.PathLike[str] | None = None) -> IndexEntry:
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
