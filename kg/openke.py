"""Tolerant reader for OpenKE-format knowledge bases (``*2id.txt`` files).

OpenKE folders hold ``entity2id.txt`` / ``relation2id.txt`` (a count line, then
``name<TAB>id``) and ``train2id.txt`` / ``valid2id.txt`` / ``test2id.txt`` /
optionally ``gt2id.txt`` (a count line, then ``head tail relation``). RoboCSE's
files mix comma, space and tab separators, so any of them is accepted; a line
that cannot be read raises an error naming the file and the line number.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kg.errors import InputError

_SEP = re.compile(r"[,\s]+")
SPLIT_FILES = {"train": "train2id.txt", "valid": "valid2id.txt", "test": "test2id.txt", "gt": "gt2id.txt"}


class OpenKEFormatError(InputError):
    """An OpenKE file that cannot be read; the message names the file and line."""


@dataclass(frozen=True)
class OpenKEDataset:
    """Ids are OpenKE's own; ``triples[split]`` is an int64 (n, 3) array of (head, relation, tail)."""

    entities: list[str]
    relations: list[str]
    triples: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_entities(self) -> int:
        return len(self.entities)

    @property
    def num_relations(self) -> int:
        return len(self.relations)


def _fields(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise OpenKEFormatError(f"{path}: file not found") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = [p for p in _SEP.split(line.strip()) if p]
        if parts:
            rows.append((lineno, parts))
    if not rows:
        raise OpenKEFormatError(f"{path}: empty file")
    return rows


def _body(path: Path, rows: list[tuple[int, list[str]]]) -> list[tuple[int, list[str]]]:
    """Drop the count line and check it against the number of rows."""
    lineno, first = rows[0]
    if len(first) != 1 or not first[0].isdigit():
        raise OpenKEFormatError(f"{path}:{lineno}: expected the row count, got {' '.join(first)!r}")
    body = rows[1:]
    if int(first[0]) != len(body):
        raise OpenKEFormatError(f"{path}:{lineno}: header says {first[0]} rows, file has {len(body)}")
    return body


def read_names(path: Path) -> list[str]:
    """``name<sep>id`` rows -> names indexed by id (ids must be 0..n-1, each once)."""
    path = Path(path)
    body = _body(path, _fields(path))
    names: list[str | None] = [None] * len(body)
    for lineno, parts in body:
        if len(parts) != 2 or not parts[1].isdigit():
            raise OpenKEFormatError(f"{path}:{lineno}: expected 'name id', got {' '.join(parts)!r}")
        idx = int(parts[1])
        if idx >= len(names) or names[idx] is not None:
            raise OpenKEFormatError(f"{path}:{lineno}: id {idx} out of range or repeated")
        names[idx] = parts[0]
    return names  # type: ignore[return-value]


def read_triples(path: Path, num_entities: int, num_relations: int) -> np.ndarray:
    """``head tail relation`` rows (OpenKE order) -> (n, 3) array of (head, relation, tail)."""
    path = Path(path)
    body = _body(path, _fields(path))
    out = np.empty((len(body), 3), dtype=np.int64)
    for i, (lineno, parts) in enumerate(body):
        if len(parts) != 3 or not all(p.isdigit() for p in parts):
            raise OpenKEFormatError(f"{path}:{lineno}: expected 'head tail relation' ids, got {' '.join(parts)!r}")
        h, t, r = (int(p) for p in parts)
        if h >= num_entities or t >= num_entities:
            raise OpenKEFormatError(f"{path}:{lineno}: entity id out of range (have {num_entities})")
        if r >= num_relations:
            raise OpenKEFormatError(f"{path}:{lineno}: relation id {r} out of range (have {num_relations})")
        out[i] = (h, r, t)
    return out


def read_openke(folder: Path) -> OpenKEDataset:
    folder = Path(folder)
    if not folder.is_dir():
        raise OpenKEFormatError(f"{folder}: not a folder")
    entities = read_names(folder / "entity2id.txt")
    relations = read_names(folder / "relation2id.txt")
    triples = {}
    for split, name in SPLIT_FILES.items():
        path = folder / name
        if path.exists():
            triples[split] = read_triples(path, len(entities), len(relations))
    if "train" not in triples:
        raise OpenKEFormatError(f"{folder}: no train2id.txt")
    return OpenKEDataset(entities, relations, triples)


def write_openke(folder: Path, entities: list[str], relations: list[str], splits: dict[str, np.ndarray]) -> None:
    """Write (head, relation, tail) id arrays in the canonical OpenKE layout (space separated)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for fname, names in (("entity2id.txt", entities), ("relation2id.txt", relations)):
        lines = [str(len(names))] + [f"{n}\t{i}" for i, n in enumerate(names)]
        (folder / fname).write_text("\n".join(lines) + "\n", encoding="utf-8")
    for split, arr in splits.items():
        arr = np.asarray(arr, dtype=np.int64).reshape(-1, 3)
        lines = [str(len(arr))] + [f"{h} {t} {r}" for h, r, t in arr.tolist()]
        (folder / SPLIT_FILES[split]).write_text("\n".join(lines) + "\n", encoding="utf-8")
