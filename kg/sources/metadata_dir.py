"""A folder of AI2-THOR ``event.metadata`` JSON dumps, one file per scene.

Each file (``.json`` or ``.json.gz``) holds the metadata dict — or ``{"metadata":
{...}}`` — with ``objects`` (the usual AI2-THOR object entries) and optionally
``reachablePositions`` (a list of ``{x, y, z}``, e.g. from
``controller.step("GetReachablePositions").metadata["actionReturn"]``; the dump's
own key or ``actionReturn`` are both read). Scene name: the ``sceneName`` field,
else the file stem. Room type: a ``roomType``/``room_type`` field, else the
FloorPlan number (iTHOR numbering). Split: a ``split`` field, else the FloorPlan
number (x01-x20 train, x21-x25 val, x26-x30 test), else the iTHOR proportions over
the scenes of each room type in name order.
"""
from __future__ import annotations

import gzip
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from kg.scenes.model import Scene, SceneDataError, sort_scenes
from kg.scenes.parsing import object_from_metadata, reachable_array
from kg.sources.procthor import proportional_split
from kg.vocabulary import (
    SCENE_SPLITS,
    floorplan_number,
    normalise_room_type,
    room_type_for_floorplan,
    split_for_floorplan,
)

SOURCE = "metadata_dir"


def _read_json(path: Path) -> Any:
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rt", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise SceneDataError(f"not valid JSON: {e}", file=path) from None


def scene_from_metadata(meta: Mapping[str, Any], *, file: Path, default_name: str) -> tuple[Scene, bool]:
    """(scene, split_given) from one metadata dict; split_given False means the
    split still has to be assigned."""
    if isinstance(meta.get("metadata"), Mapping) and "objects" not in meta:
        meta = meta["metadata"]
    name = meta.get("sceneName") or default_name
    if not isinstance(name, str):
        raise SceneDataError(f"sceneName is {name!r}", file=file, field="sceneName")
    n = floorplan_number(name)
    raw_room = meta.get("roomType", meta.get("room_type"))
    if raw_room is not None:
        room = normalise_room_type(raw_room)
        if room is None:
            raise SceneDataError(f"unknown room type {raw_room!r}", file=file, scene=name, field="roomType")
    elif n is not None:
        try:
            room = room_type_for_floorplan(n)
        except ValueError as e:
            raise SceneDataError(str(e), file=file, scene=name, field="sceneName") from None
    else:
        raise SceneDataError(
            "no roomType field and the name is not an iTHOR FloorPlan", file=file, scene=name, field="roomType"
        )
    split = meta.get("split")
    given = split is not None
    if given and split not in SCENE_SPLITS:
        raise SceneDataError(f"unknown split {split!r}", file=file, scene=name, field="split")
    if not given and n is not None:
        split, given = split_for_floorplan(n), True
    objs = meta.get("objects")
    if not isinstance(objs, list):
        raise SceneDataError("missing or not a list", file=file, scene=name, field="objects")
    objects = tuple(object_from_metadata(o, scene=name, file=file) for o in objs)
    cells_raw = meta.get("reachablePositions", meta.get("actionReturn"))
    cells = reachable_array(cells_raw, scene=name, file=file)
    return Scene(name, room, split or "train", SOURCE, objects, cells), given


def load_metadata_dir(folder: Path) -> list[Scene]:
    folder = Path(folder)
    if not folder.is_dir():
        raise SceneDataError("not a folder", file=folder)
    files = sorted(p for p in folder.iterdir() if p.name.endswith((".json", ".json.gz")))
    if not files:
        raise SceneDataError("no .json / .json.gz metadata files", file=folder)
    loaded = []
    for f in files:
        data = _read_json(f)
        if not isinstance(data, Mapping):
            raise SceneDataError("top level is not a JSON object", file=f)
        stem = f.name[: -len(".json.gz")] if f.name.endswith(".json.gz") else f.stem
        loaded.append(scene_from_metadata(data, file=f, default_name=stem))
    names = [s.name for s, _ in loaded]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise SceneDataError(f"several files for scenes {dup}", file=folder, field="sceneName")
    pending = sort_scenes([s for s, given in loaded if not given])
    totals: dict[str, int] = {}
    for s in pending:
        totals[s.room_type] = totals.get(s.room_type, 0) + 1
    seen: dict[str, int] = {}
    assigned = {}
    for s in pending:
        k = seen.get(s.room_type, 0)
        seen[s.room_type] = k + 1
        assigned[s.name] = proportional_split(k, totals[s.room_type])
    return sort_scenes(
        [Scene(s.name, s.room_type, assigned.get(s.name, s.split), s.source, s.objects, s.reachable) for s, _ in loaded]
    )
