"""The versioned store of the learned scorers (the contextual prior's model files).

Laid out like the embedding store, beside it (``artifacts/scorers/`` of a project):
``<name>/<version>/`` holds the scorer's files (``model.json``, ``spec.json``) and its
record ``entry.json`` (creation sequence, each file's size and SHA-256, the
provenance: params, code hash, training scenes, input hash); ``index.json`` lists
every version per scorer and its ``current`` (the version the last training
stored). The version id is the first 16 hex digits of the SHA-256 of the model file:
the same model is the same version, stored once. No wall-clock time anywhere.

A version is written to a temporary folder and renamed into place, and only then
listed in the index; :func:`load_scorer` checks each file's size and hash against the
record and the model file's against the version id before it parses anything, so a
changed file is an error naming it and the remedy, never a different answer.
:func:`scan_scorers` lists what is wrong; :func:`repair_scorers` rebuilds a lost or
damaged index from the version folders and removes leftovers of interrupted writes.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kg.files import write_json
from models.context.spec import MODEL_FILE, SPEC_FILE
from models.store.errors import CorruptTableError, StoreError, UnknownModelError, UnknownVersionError
from models.store.index import CURRENT, LATEST, ROOT_ENV, TMP_PREFIX, VERSION_RE, find_project, suggest

if TYPE_CHECKING:
    from models.context.model import ContextModel

INDEX_NAME = "index.json"
ENTRY_NAME = "entry.json"
INDEX_FORMAT = "spatial-scorers-index/1"
ENTRY_FORMAT = "spatial-scorers-entry/1"
#: the files of a stored version, besides its record
FILES = (MODEL_FILE, SPEC_FILE)
#: the scorers a store may hold
NAMES = ("context",)
#: how to make the pipeline's scorer again
REMEDY = "run `pipeline run train_context -f` to store it again"


def scorer_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The scorer store: ``root``, else ``$SPATIAL_EMBEDDINGS_ROOT``'s sibling ``scorers``,
    else the ``artifacts/scorers`` of the project around the working folder."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env).parent / "scorers"
    project = find_project()
    return (project if project is not None else Path.cwd()) / "artifacts" / "scorers"


@dataclass(frozen=True)
class ScorerEntry:
    name: str
    version: str
    seq: int
    #: file name -> {"bytes": int, "sha256": hex}
    files: Mapping[str, Mapping[str, Any]]
    provenance: Mapping[str, Any] = field(default_factory=dict)

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    def record(self) -> dict[str, Any]:
        return {"format": ENTRY_FORMAT, "name": self.name, "version": self.version, "seq": self.seq,
                "files": {k: dict(v) for k, v in sorted(self.files.items())}, "provenance": dict(self.provenance)}

    @classmethod
    def from_record(cls, d: Any, where: str) -> ScorerEntry:
        try:
            if d["format"] != ENTRY_FORMAT:
                raise ValueError(f"format {d['format']!r}")
            files = {str(k): {"bytes": int(v["bytes"]), "sha256": str(v["sha256"])} for k, v in d["files"].items()}
            return cls(str(d["name"]), str(d["version"]), int(d["seq"]), files, dict(d.get("provenance") or {}))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise StoreError(f"{where}: not a scorer record ({e})") from None


@dataclass
class ScorerIndex:
    #: name -> version -> entry
    scorers: dict[str, dict[str, ScorerEntry]] = field(default_factory=dict)
    current: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps({"format": INDEX_FORMAT, "scorers": {
            n: {"current": self.current.get(n), "versions": [e.record() for e in sorted(vs.values(),
                                                                                     key=lambda e: e.seq)]}
            for n, vs in sorted(self.scorers.items())}}, indent=1, sort_keys=True) + "\n"


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def version_of(model_bytes: bytes) -> str:
    return _sha(model_bytes)[:16]


def _check_name(name: object) -> str:
    if name not in NAMES:
        raise UnknownModelError(f"unknown scorer {name!r}; known: {list(NAMES)}")
    return str(name)


def read_scorer_index(root: str | os.PathLike[str] | None = None) -> ScorerIndex:
    """The index (an empty one when the store has none yet)."""
    path = scorer_root(root) / INDEX_NAME
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return ScorerIndex()
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise StoreError(f"{path}: unreadable scorer index ({e}); `pipeline embeddings fsck --repair` rebuilds "
                         "it from the version folders") from None
    if not isinstance(d, dict) or d.get("format") != INDEX_FORMAT:
        raise StoreError(f"{path}: not a scorer index of format {INDEX_FORMAT}; `pipeline embeddings fsck "
                         "--repair` rebuilds it")
    index = ScorerIndex()
    for name, rec in (d.get("scorers") or {}).items():
        entries = [ScorerEntry.from_record(r, f"{path} ({name})") for r in rec.get("versions", [])]
        index.scorers[name] = {e.version: e for e in entries}
        if rec.get("current"):
            index.current[name] = str(rec["current"])
    return index


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def store_scorer(root: str | os.PathLike[str], name: str, files: Mapping[str, bytes],
                 provenance: Mapping[str, Any]) -> tuple[ScorerEntry, bool]:
    """Store a version (``files``: :data:`FILES` -> bytes) and make it ``current``; the
    entry, and whether it is new (the same model file is the version already stored)."""
    name = _check_name(name)
    missing = [f for f in FILES if f not in files]
    if missing:
        raise StoreError(f"scorer {name}: no {missing} to store")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    index = read_scorer_index(root)
    version = version_of(files[MODEL_FILE])
    folder = root / name / version
    have = index.scorers.get(name, {}).get(version)
    new = have is None or bool(check_version(root, have))
    if new:
        seq = have.seq if have is not None else 1 + max((e.seq for vs in index.scorers.values() for e in vs.values()),
                                                          default=0)
        entry = ScorerEntry(name, version, seq, {f: {"bytes": len(files[f]), "sha256": _sha(files[f])}
                                                 for f in FILES}, dict(provenance))
        (root / name).mkdir(exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=TMP_PREFIX, dir=root / name))
        try:
            for f in FILES:
                (tmp / f).write_bytes(files[f])
            write_json(entry.record(), tmp / ENTRY_NAME, indent=1, sort_keys=True)
            if folder.exists():  # a damaged copy of this very version
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        index.scorers.setdefault(name, {})[version] = entry
        have = entry
    assert have is not None
    index.current[name] = version
    _write_atomic(root / INDEX_NAME, index.to_json())
    return have, new


def resolve_scorer(name: str, version: str = CURRENT, root: str | os.PathLike[str] | None = None) -> ScorerEntry:
    """The entry of ``name@version`` (``current``, ``latest``, an id or a unique prefix)."""
    name = _check_name(name)
    index = read_scorer_index(root)
    versions = index.scorers.get(name)
    if not versions:
        raise UnknownModelError(f"no scorer {name!r} in {scorer_root(root)} (run `pipeline run train_context`)")
    if version == CURRENT:
        version = index.current.get(name, "")
        if version not in versions:
            raise UnknownVersionError(f"scorer {name}: the index names no stored current version "
                                      "(`pipeline embeddings fsck --repair`)")
    elif version == LATEST:
        version = max(versions.values(), key=lambda e: e.seq).version
    hits = [v for v in versions if v.startswith(str(version))] if version else []
    if len(hits) != 1:
        what = "ambiguous" if hits else "unknown"
        raise UnknownVersionError(f"scorer {name}: {what} version {str(version)[:80]!r}"
                                  + ("" if hits else suggest(str(version), list(versions))))
    return versions[hits[0]]


def check_version(root: str | os.PathLike[str], entry: ScorerEntry) -> list[str]:
    """What is wrong with a stored version's files (empty: whole)."""
    folder = Path(root) / entry.name / entry.version
    problems = []
    for f, rec in sorted(entry.files.items()):
        try:
            data = (folder / f).read_bytes()
        except OSError:
            problems.append(f"{entry.name}/{entry.version}/{f}: missing")
            continue
        if len(data) != rec["bytes"] or _sha(data) != rec["sha256"]:
            problems.append(f"{entry.name}/{entry.version}/{f}: changed since it was stored")
        elif f == MODEL_FILE and version_of(data) != entry.version:
            problems.append(f"{entry.name}/{entry.version}/{f}: its hash is not the version id")
    return problems


def scorer_file(name: str = "context", version: str = CURRENT, root: str | os.PathLike[str] | None = None) -> Path:
    """The verified model file of ``name@version``."""
    entry = resolve_scorer(name, version, root)
    problems = check_version(scorer_root(root), entry)
    if problems:
        raise CorruptTableError(f"scorer {entry.ref}: {problems[0]}; {REMEDY}")
    return scorer_root(root) / entry.name / entry.version / MODEL_FILE


def load_scorer(name: str = "context", version: str = CURRENT, root: str | os.PathLike[str] | None = None,
                ) -> ContextModel:
    """The verified contextual model of ``name@version`` (:class:`models.context.model.ContextModel`;
    ``ContextScorer(model, layouts)`` plays it)."""
    from models.context.model import read_model

    return read_model(scorer_file(name, version, root))


@dataclass(frozen=True)
class ScorerScan:
    versions: int
    findings: tuple[str, ...]
    repaired: tuple[str, ...] = ()

    @property
    def clean(self) -> bool:
        return not self.findings


def _folders(root: Path) -> dict[tuple[str, str], ScorerEntry | str]:
    """(name, version) -> the record of every version folder (a string: why it has none)."""
    out: dict[tuple[str, str], ScorerEntry | str] = {}
    for name in NAMES:
        base = root / name
        if not base.is_dir():
            continue
        for folder in sorted(base.iterdir()):
            if not folder.is_dir() or not VERSION_RE.fullmatch(folder.name):
                continue
            try:
                rec = ScorerEntry.from_record(json.loads((folder / ENTRY_NAME).read_text(encoding="utf-8")),
                                              f"{name}/{folder.name}/{ENTRY_NAME}")
                out[(name, folder.name)] = rec if (rec.name, rec.version) == (name, folder.name) else \
                    f"{name}/{folder.name}/{ENTRY_NAME}: records {rec.ref}"
            except (OSError, ValueError, StoreError) as e:
                out[(name, folder.name)] = f"{name}/{folder.name}/{ENTRY_NAME}: {e}"
    return out


def _leftovers(root: Path) -> list[Path]:
    return sorted(p for base in (root, *(root / n for n in NAMES)) if base.is_dir()
                  for p in base.iterdir() if p.name.startswith(TMP_PREFIX))


def scan_scorers(root: str | os.PathLike[str] | None = None) -> ScorerScan:
    """Every version's files against its record, the index against the folders; changes nothing."""
    root = scorer_root(root)
    findings: list[str] = []
    try:
        index = read_scorer_index(root)
    except StoreError as e:
        findings.append(str(e))
        index = ScorerIndex()
    folders = _folders(root)
    for (name, version), rec in folders.items():
        if isinstance(rec, str):
            findings.append(f"{rec}; {REMEDY}")
            continue
        findings += [f"{p}; {REMEDY}" for p in check_version(root, rec)]
        if version not in index.scorers.get(name, {}):
            findings.append(f"{name}/{version}: not in {INDEX_NAME} (`--repair` lists it)")
    for name, versions in index.scorers.items():
        for version in versions:
            if (name, version) not in folders:
                findings.append(f"{name}/{version}: in {INDEX_NAME} but its folder is gone; {REMEDY}")
        cur = index.current.get(name)
        if cur is not None and cur not in versions:
            findings.append(f"{INDEX_NAME}: current of {name} is {cur}, which is not stored; {REMEDY}")
    findings += [f"{p.relative_to(root)}: leftover of an interrupted write (`--repair` removes it)"
                 for p in _leftovers(root)]
    return ScorerScan(sum(1 for r in folders.values() if not isinstance(r, str)), tuple(findings))


def repair_scorers(root: str | os.PathLike[str] | None = None) -> ScorerScan:
    """Remove leftovers and rewrite the index from the whole version folders (the old
    ``current`` kept where it is still whole, else the newest); then scan again."""
    root = scorer_root(root)
    repaired: list[str] = []
    for p in _leftovers(root):
        shutil.rmtree(p) if p.is_dir() else p.unlink()
        repaired.append(f"removed {p.relative_to(root)}")
    try:
        old = read_scorer_index(root)
    except StoreError:
        old = ScorerIndex()
    index = ScorerIndex()
    for (name, version), rec in sorted(_folders(root).items()):
        if isinstance(rec, ScorerEntry) and not check_version(root, rec):
            index.scorers.setdefault(name, {})[version] = rec
    for name, versions in index.scorers.items():
        cur = old.current.get(name)
        index.current[name] = cur if cur in versions else max(versions.values(), key=lambda e: e.seq).version
    if index.to_json() != old.to_json() and (index.scorers or (root / INDEX_NAME).exists()):
        root.mkdir(parents=True, exist_ok=True)
        _write_atomic(root / INDEX_NAME, index.to_json())
        repaired.append(f"rewrote {INDEX_NAME} from the version folders")
    scan = scan_scorers(root)
    return ScorerScan(scan.versions, scan.findings, tuple(repaired))
