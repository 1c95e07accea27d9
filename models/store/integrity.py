"""Checking and repairing a store: the index rebuilt from the version folders,
leftovers of interrupted writes, folders without a record, damaged tables.

:func:`scan_store` reads everything and changes nothing; :func:`repair_store` also
does what can be done without the original data: it removes the ``.tmp-*``
leftovers, writes the record (``entry.json``) of a version folder whose table is
whole but whose record is missing or wrong, and rewrites ``index.json`` from the
folders (keeping the ``current`` pins of the old index, or taking the ones given).
A damaged table cannot be repaired from the store: the scan says which, and the
finding's ``remedy`` how to restore it (the export makes the pipeline's again; an
import is re-imported with the command its record holds).
``pipeline embeddings fsck [--repair]`` prints these findings; the `export` stage
repairs its seeded copy of the store the same way before it adds to it.
"""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from models.store.errors import StoreError
from models.store.index import (
    INDEX_NAME,
    TABLE_NAME,
    TMP_PREFIX,
    VERSION_RE,
    Index,
    IndexEntry,
    index_path,
    parse_index,
    store_lock,
    validate_model_name,
    write_index,
)
from models.store.versions import (
    check_table_file,
    read_entry,
    remedy,
    remove_version_folder,
    write_entry,
)

#: What a finding is about.
DAMAGED, LOST, ORPHAN, RECORD, LEFTOVER, STRAY, INDEX = (
    "damaged", "lost", "orphan", "record", "leftover", "stray", "index")


@dataclass(frozen=True)
class Finding:
    """One thing wrong with a store."""

    kind: str
    #: The file or folder, relative to the store root.
    path: str
    detail: str
    #: The version concerned (damaged, lost, orphan, record), with what its record says.
    entry: IndexEntry | None = None

    @property
    def repairable(self) -> bool:
        """Whether :func:`repair_store` fixes it (damaged and lost tables need their data)."""
        return self.kind in (ORPHAN, RECORD, LEFTOVER, INDEX)

    @property
    def remedy(self) -> str:
        if self.kind in (DAMAGED, LOST):
            return remedy(self.entry)
        if self.kind == STRAY:
            return "not part of the store: move it elsewhere"
        return "`pipeline embeddings fsck --repair` fixes it"

    def line(self) -> str:
        what = self.entry.ref if self.entry is not None else self.path
        return f"{self.kind:<8} {what}: {self.detail}; {self.remedy}"


@dataclass
class StoreScan:
    """What :func:`scan_store` found: the index the folders make, and the findings."""

    root: Path
    #: The index as rebuilt from the folders (whole and adoptable versions; damaged ones
    #: whose record is readable are listed too, so that they stay visible).
    index: Index
    findings: list[Finding] = field(default_factory=list)
    #: What repair_store did (one line each).
    repaired: list[str] = field(default_factory=list)
    #: Whether the index was missing or unreadable (its `current` pins with it).
    index_lost: bool = False

    @property
    def clean(self) -> bool:
        return not self.findings

    def of_kind(self, *kinds: str) -> list[Finding]:
        return [f for f in self.findings if f.kind in kinds]

    @property
    def damaged(self) -> list[Finding]:
        """Damaged or lost versions: the store cannot restore them by itself."""
        return self.of_kind(DAMAGED, LOST)


def _old_index(root: Path) -> tuple[Index | None, str | None]:
    """The index as it is (None when missing or not valid) and what is wrong with it."""
    path = index_path(root)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, "missing"
    except IsADirectoryError:
        return None, "is a folder, not a file"
    except (OSError, UnicodeDecodeError) as exc:
        return None, f"unreadable ({exc})"
    try:
        return parse_index(text, str(path)), None
    except StoreError:
        return None, "not a valid index (damaged, truncated, or an older format)"


def _legacy_order(root: Path) -> dict[tuple[str, str], int]:
    """(model, version) -> rank by creation time in an index of the store's first format
    (entries with a ``created`` time), so that folders adopted from it keep their order."""
    try:
        data = json.loads(index_path(root).read_text(encoding="utf-8"))
        stamped = [(str(e["created"]), model, str(e["version"])) for model, es in data["models"].items() for e in es]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}
    return {(m, v): i for i, (_, m, v) in enumerate(sorted(stamped))}


def _origin_of_source(source: str) -> dict[str, str] | None:
    return {"by": "export"} if source.startswith(("train:", "language:")) else None


def scan_store(root: Path) -> StoreScan:
    """Check every version folder of the store at ``root`` (each table decoded, its
    content hashed and compared with the version id it is stored under, its record
    with the table) and compare the index with what the folders hold. Writes nothing."""
    root = Path(root)
    old, index_problem = _old_index(root)
    legacy = _legacy_order(root) if old is None else {}
    scan = StoreScan(root, Index(), index_lost=old is None)
    adopt: list[tuple[str, str, IndexEntry]] = []  # (model, version, entry without its final seq)
    for child in sorted(_entries(root)):
        rel = child.name
        if rel == INDEX_NAME and child.is_file():
            continue
        if rel.startswith(TMP_PREFIX):
            scan.findings.append(Finding(LEFTOVER, rel, "left by an interrupted write"))
            continue
        if not child.is_dir() or child.is_symlink():
            scan.findings.append(Finding(STRAY, rel, "a file that is no part of the store"))
            continue
        try:
            validate_model_name(rel)
        except StoreError as exc:
            scan.findings.append(Finding(STRAY, rel + "/", str(exc)))
            continue
        for folder in sorted(_entries(child)):
            vrel = f"{rel}/{folder.name}"
            if folder.name.startswith(TMP_PREFIX):
                scan.findings.append(Finding(LEFTOVER, vrel, "left by an interrupted write"))
            elif not (folder.is_dir() and VERSION_RE.fullmatch(folder.name)):
                scan.findings.append(Finding(STRAY, vrel, "not a version folder (16 hex digits)"))
            else:
                _check_version(scan, old, folder, adopt)
    # Folders nothing records come last, in their first-format creation order if known.
    seq = scan.index.next_seq()
    for _model, _version, entry in sorted(adopt, key=lambda a: (legacy.get((a[0], a[1]), len(legacy)), a[0], a[1])):
        scan.index.put(replace(entry, seq=seq))
        seq += 1
    adopted = {(m, v): scan.index.find(m, v) for m, v, _entry in adopt}
    scan.findings = [replace(f, entry=adopted.get((f.entry.model, f.entry.version), f.entry))
                     if f.kind == ORPHAN and f.entry is not None else f for f in scan.findings]
    if old is not None:
        for entry in old.entries():
            if scan.index.find(entry.model, entry.version) is None and not any(
                    f.entry is not None and f.entry.ref == entry.ref for f in scan.findings):
                scan.findings.append(Finding(LOST, entry.path, "listed in the index, but its folder is gone", entry))
                scan.index.put(entry)  # still listed (readers get the error), until restored or forgotten
        scan.index.current = {m: v for m, v in old.current.items() if scan.index.find(m, v) is not None}
    if index_problem is not None:
        scan.findings.append(Finding(INDEX, INDEX_NAME, f"{index_problem}: rebuilt from the version folders"))
    elif old is not None and old.to_json() != scan.index.to_json():
        scan.findings.append(Finding(INDEX, INDEX_NAME, "does not match the version folders"))
    return scan


def _entries(folder: Path) -> list[Path]:
    try:
        return list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []


def _check_version(scan: StoreScan, old: Index | None, folder: Path, adopt: list[tuple[str, str, IndexEntry]]) -> None:
    model, version = folder.parent.name, folder.name
    rel = f"{model}/{version}"
    listed = old.find(model, version) if old is not None else None
    try:
        entry: IndexEntry | None = read_entry(folder)
        record_problem = None
    except StoreError as exc:
        entry, record_problem = None, str(exc).removeprefix(f"{folder}/")
    path = folder / TABLE_NAME
    table, problem = check_table_file(path, model, version)
    known = entry or listed
    if table is not None:
        fixed = IndexEntry(
            model=model, version=version, seq=known.seq if known else -1, dim=table.dim, rows=len(table),
            bytes=path.stat().st_size, source=table.meta.source,
            origin=known.origin if known is not None else _origin_of_source(table.meta.source),
        )
        if entry is not None and entry == fixed:
            scan.index.put(entry)
            return
        why = record_problem or "its record does not match its (whole) table"
        scan.findings.append(Finding(ORPHAN if known is None else RECORD, rel, why, fixed))
        if known is not None:
            scan.index.put(fixed)
        else:
            adopt.append((model, version, fixed))  # its seq comes after every recorded one
        return
    detail = str(problem) if record_problem is None else f"{record_problem}; table: {problem}"
    scan.findings.append(Finding(DAMAGED, rel, detail, known))
    if known is not None:
        scan.index.put(known)  # still listed: readers get the error (and its remedy), not an older version


def repair_store(root: Path, current: Mapping[str, str] | None = None, forget_lost: bool = False) -> StoreScan:
    """:func:`scan_store`, then fix what the store itself can: leftovers removed, records
    of whole tables written, ``index.json`` rewritten from the folders (the pins an
    unreadable index lost come from ``current``, model -> version, else are each
    model's newest version). Damaged versions stay findings, and so do
    lost ones (listed, but their folder is gone) unless ``forget_lost``: then the index
    forgets them, and the repair log says how to restore each."""
    root = Path(root)
    try:
        return _repair(root, current, forget_lost)
    except OSError as exc:  # a full disk, a read-only store: each step is atomic, so what is done stays done
        raise StoreError(f"{root}: cannot repair the store: {exc.strerror or exc}"
                         f"{f' ({exc.filename})' if exc.filename else ''}; run the repair again once it can be "
                         "written") from None


def _repair(root: Path, current: Mapping[str, str] | None, forget_lost: bool) -> StoreScan:
    with store_lock(root):
        scan = scan_store(root)
        for finding in scan.of_kind(LEFTOVER):
            path = root / finding.path
            if path.is_dir() and not path.is_symlink():
                import shutil

                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            scan.repaired.append(f"removed {finding.path} ({finding.detail})")
        for finding in scan.of_kind(ORPHAN, RECORD):
            assert finding.entry is not None
            entry = scan.index.find(finding.entry.model, finding.entry.version) or finding.entry
            folder = root / entry.model / entry.version
            os.chmod(folder, 0o755)
            write_entry(folder, entry)  # renamed over the old record (never written through: it may be a link)
            scan.repaired.append(f"wrote the record of {entry.ref} ({finding.detail})")
        if forget_lost:
            for finding in scan.of_kind(LOST):
                assert finding.entry is not None
                scan.index.drop(finding.entry.model, finding.entry.version)
                scan.repaired.append(f"forgot {finding.entry.ref if finding.entry else finding.path} "
                                     f"({finding.detail}); to restore it: {finding.remedy}")
        if scan.index_lost:
            # The pins went with the index: the ones given (what the export made), else each
            # model's newest version, which is what an unpinned model resolves to anyway.
            for model, entries in scan.index.models.items():
                given = (current or {}).get(model)
                scan.index.current[model] = given if given and scan.index.find(model, given) else entries[-1].version
        index_file = index_path(root)
        if index_file.is_dir() or (scan.index.models and (not index_file.is_file() or index_file.read_text(
                encoding="utf-8") != scan.index.to_json())):
            write_index(root, scan.index)
            scan.repaired.append(f"rewrote {INDEX_NAME} from the version folders")
        scan.findings = [f for f in scan.findings if not (f.repairable or (forget_lost and f.kind == LOST))]
    return scan


def drop_version(root: Path, index: Index, entry: IndexEntry) -> None:
    """Remove a version from a store (its folder, if any, and its index entry)."""
    folder = root / entry.model / entry.version
    if folder.exists():
        remove_version_folder(folder)
    index.drop(entry.model, entry.version)


def rebuild_index(root: Path) -> Index:
    """The index the version folders make (for a writer whose index is missing or damaged)."""
    return scan_store(root).index
