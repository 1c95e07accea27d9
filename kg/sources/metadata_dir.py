"""A folder of AI2-THOR metadata dumps, one file per scene (``.json`` or ``.json.gz``).

Each file holds one of (README, "Supported AI2-THOR metadata"):

* an ``event.metadata`` dict, or ``{"metadata": {...}}``: ``objects`` (the object
  entries), optionally ``sceneName``, ``agent`` (``position``), ``sceneBounds``
  (``center``, ``size``), ``reachablePositions`` (a list of ``{x, y, z}``, e.g.
  ``controller.step("GetReachablePositions").metadata["actionReturn"]``;
  ``actionReturn`` is read too), ``roomType`` and ``split``;
* a bare list of object entries (``event.metadata["objects"]``);
* an objectId-keyed map of object entries (``{o["objectId"]: o for o in ...}``);
  every key must equal its entry's ``objectId``.

Scene name: ``sceneName``, else the file stem; AI2-THOR's ``FloorPlan8_physics`` (and
a file ``FloorPlan8_physics.json``) is scene ``FloorPlan8``. Room type: a
``roomType``/``room_type`` field, else the FloorPlan number (1-30 Kitchen, 201-230
LivingRoom, 301-330 Bedroom, 401-430 Bathroom), else one room word in the file name
(``my_kitchen.json``), else an error asking for it. Split: a ``split`` field, else the
FloorPlan number (x01-x20 train, x21-x25 val, x26-x30 test), else the iTHOR
proportions over the scenes of each room type in name order.

Reachable cells (param ``data.reachable``, :func:`complete_cells`): the dump's own;
for a dump of an iTHOR FloorPlan that saved none, the pinned alfworld layout (as the
``ithor`` source); any other scene without cells is an error naming the file and the
two ways out, unless ``derive`` (``kg.sources.derived_cells``).
"""
from __future__ import annotations

import gzip
import json
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from kg.scenes.model import Scene, SceneDataError, sort_scenes
from kg.scenes.parsing import finite_number, object_from_metadata, reachable_array
from kg.scenes.sanity import box_outliers
from kg.scenes.validation import validate_scene
from kg.sources.config import THOR_GRID_SIZE
from kg.sources.derived_cells import DERIVED_ORIGIN, SceneHints, all_skipped_error, derive_or_skip
from kg.sources.layouts import LAYOUT_ORIGIN, read_layouts
from kg.sources.procthor import proportional_split
from kg.vocabulary import (
    SCENE_SPLITS,
    floorplan_number,
    ithor_scene_name,
    normalise_room_type,
    room_type_for_floorplan,
    room_type_in_name,
    split_for_floorplan,
)

SOURCE = "metadata_dir"
#: Values of ``data.reachable``.
REACHABLE_MODES = ("given", "derive", "derive_all")
#: How acquire's metrics name cells the dump itself holds.
DUMP_ORIGIN = "dump"


@dataclass(frozen=True)
class DumpScene:
    """One file's scene, before its reachable cells are completed."""

    scene: Scene
    file: Path
    #: the split came from a field or the FloorPlan number (else it is assigned later).
    split_given: bool
    hints: SceneHints


def _read_json(path: Path) -> Any:
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rt", encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError, EOFError, gzip.BadGzipFile, zlib.error) as e:
        raise SceneDataError(f"not readable as JSON: {e}", file=path) from None
    except RecursionError:
        raise SceneDataError("JSON nested too deeply", file=path) from None


def _point(raw: Any, *, file: Path, scene: str, field: str) -> tuple[float, float, float]:
    if not isinstance(raw, Mapping):
        raise SceneDataError("not an {x, y, z} object", file=file, scene=scene, field=field)
    out = []
    for axis in "xyz":
        v = raw.get(axis)
        if v is None or not finite_number(v):
            raise SceneDataError(f"{axis} is {v!r}, not a finite number", file=file, scene=scene,
                                 field=f"{field}.{axis}")
        out.append(float(v))
    return out[0], out[1], out[2]


def _hints(meta: Mapping[str, Any], *, file: Path, scene: str) -> SceneHints:
    bounds = None
    raw = meta.get("sceneBounds")
    if raw is not None:
        if not isinstance(raw, Mapping):
            raise SceneDataError("not a {center, size} object", file=file, scene=scene, field="sceneBounds")
        cx, _, cz = _point(raw.get("center"), file=file, scene=scene, field="sceneBounds.center")
        sx, _, sz = _point(raw.get("size"), file=file, scene=scene, field="sceneBounds.size")
        if sx <= 0 or sz <= 0:
            raise SceneDataError(f"size {sx} x {sz} is not positive", file=file, scene=scene, field="sceneBounds.size")
        bounds = (cx - sx / 2, cz - sz / 2, cx + sx / 2, cz + sz / 2)
    agent = None
    raw = meta.get("agent")
    if raw is not None:
        if not isinstance(raw, Mapping):
            raise SceneDataError("not an object with a position", file=file, scene=scene, field="agent")
        if raw.get("position") is not None:
            x, _, z = _point(raw.get("position"), file=file, scene=scene, field="agent.position")
            agent = (x, z)
    return SceneHints(bounds, agent)


def _object_entries(data: Any, *, file: Path) -> tuple[Mapping[str, Any], list[Any]]:
    """(metadata fields, object entries) of one file, in any of the three forms."""
    if isinstance(data, list):
        return {}, data
    if not isinstance(data, Mapping):
        raise SceneDataError(
            f"top level is {type(data).__name__}: expected an event.metadata object, a list of objects or an "
            "objectId-keyed map of objects", file=file,
        )
    if isinstance(data.get("metadata"), Mapping) and "objects" not in data:
        data = data["metadata"]
    if "objects" in data:
        objs = data["objects"]
        if isinstance(objs, Mapping):
            objs = _entries_of_map(objs, file=file, field="objects")
        if not isinstance(objs, list):
            raise SceneDataError(f"is {type(objs).__name__}, not a list of objects", file=file, field="objects")
        return data, objs
    if not data:
        raise SceneDataError("empty JSON object: no objects", file=file, field="objects")
    return {}, _entries_of_map(data, file=file, field=None)


def _entries_of_map(data: Mapping[str, Any], *, file: Path, field: str | None) -> list[Any]:
    """The entries of an objectId-keyed map; each key must be its entry's objectId."""
    out = []
    for key, entry in data.items():
        if not isinstance(entry, Mapping):
            raise SceneDataError(
                f"entry {key!r} is {type(entry).__name__}: neither an event.metadata object (it has no objects "
                "list) nor an objectId-keyed map of objects", file=file, field=field,
            )
        if entry.get("objectId") != key:
            raise SceneDataError(
                f"key {key!r} of the object map differs from its objectId {entry.get('objectId')!r}",
                file=file, object_id=str(key), field="objectId",
            )
        out.append(entry)
    return out


def _room_type(meta: Mapping[str, Any], name: str, stem: str, *, file: Path) -> str:
    raw = meta.get("roomType", meta.get("room_type"))
    if raw is not None:
        room = normalise_room_type(raw) if isinstance(raw, str) else None
        if room is None:
            raise SceneDataError(f"unknown room type {raw!r} (expected Kitchen, LivingRoom, Bedroom or Bathroom)",
                                 file=file, scene=name, field="roomType")
        return room
    n = floorplan_number(name) if ithor_scene_name(name) else None
    if n is not None:
        try:
            return room_type_for_floorplan(n)
        except ValueError as e:
            raise SceneDataError(str(e), file=file, scene=name, field="sceneName") from None
    room = room_type_in_name(stem)
    if room is None:
        raise SceneDataError(
            "no room type: the scene is no iTHOR FloorPlan and the file name names no room; add a roomType field "
            "(Kitchen, LivingRoom, Bedroom or Bathroom) to the event.metadata object, or put the room in the "
            "file name (e.g. my_kitchen.json)", file=file, scene=name, field="roomType",
        )
    return room


def scene_from_metadata(data: Any, *, file: Path, default_name: str) -> DumpScene:
    """One file's content (any of the three forms) -> its scene, validated."""
    meta, entries = _object_entries(data, file=file)
    raw_name = meta.get("sceneName") or default_name
    if not isinstance(raw_name, str):
        raise SceneDataError(f"sceneName is {raw_name!r}, not a string", file=file, field="sceneName")
    name = ithor_scene_name(raw_name) or raw_name
    room = _room_type(meta, name, default_name, file=file)
    raw_split = meta.get("split")
    given = raw_split is not None
    if given and (not isinstance(raw_split, str) or raw_split not in SCENE_SPLITS):
        raise SceneDataError(f"unknown split {raw_split!r} (expected train, val or test)", file=file, scene=name,
                             field="split")
    split = str(raw_split) if given else "train"
    n = floorplan_number(name) if ithor_scene_name(name) else None
    if not given and n is not None:
        split, given = split_for_floorplan(n), True
    objects = tuple(object_from_metadata(o, scene=name, file=file) for o in entries)
    cells_field = "reachablePositions" if "reachablePositions" in meta else "actionReturn"
    cells = reachable_array(meta.get(cells_field), scene=name, file=file, field_name=cells_field)
    scene = Scene(name, room, split, SOURCE, objects, cells)
    validate_scene(scene, file=file)
    return DumpScene(scene, file, given, _hints(meta, file=file, scene=name))


def load_metadata_dir(folder: Path) -> list[DumpScene]:
    """Every dump of ``folder``, validated, with splits assigned, in scene order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SceneDataError("not a folder (data.path must name a folder of metadata dumps)", file=folder)
    files = sorted(p for p in folder.iterdir() if p.name.endswith((".json", ".json.gz")) and p.is_file())
    if not files:
        raise SceneDataError("no .json / .json.gz metadata files", file=folder)
    loaded = []
    for f in files:
        stem = f.name[: -len(".json.gz")] if f.name.endswith(".json.gz") else f.stem
        loaded.append(scene_from_metadata(_read_json(f), file=f, default_name=stem))
    by_name: dict[str, list[Path]] = {}
    for d in loaded:
        by_name.setdefault(d.scene.name, []).append(d.file)
    dup = {n: fs for n, fs in by_name.items() if len(fs) > 1}
    if dup:
        n, fs = sorted(dup.items())[0]
        raise SceneDataError(f"several files for scene {n}: {', '.join(f.name for f in fs)}", file=folder,
                             scene=n, field="sceneName")
    pending = sort_scenes([d.scene for d in loaded if not d.split_given])
    totals: dict[str, int] = {}
    for s in pending:
        totals[s.room_type] = totals.get(s.room_type, 0) + 1
    seen: dict[str, int] = {}
    assigned = {}
    for s in pending:
        k = seen.get(s.room_type, 0)
        seen[s.room_type] = k + 1
        assigned[s.name] = proportional_split(k, totals[s.room_type])
    out = [replace(d, scene=replace(d.scene, split=assigned.get(d.scene.name, d.scene.split))) for d in loaded]
    order = {s.name: i for i, s in enumerate(sort_scenes([d.scene for d in out]))}
    return sorted(out, key=lambda d: order[d.scene.name])


def _layout_number(scene: Scene) -> int | None:
    """The FloorPlan number whose alfworld layout belongs to the scene, if any."""
    if ithor_scene_name(scene.name) is None:
        return None
    n = floorplan_number(scene.name)
    try:
        return n if n is not None and room_type_for_floorplan(n) == scene.room_type else None
    except ValueError:
        return None


def no_cells_error(d: DumpScene) -> SceneDataError:
    return SceneDataError(
        "no reachable cells: the dump saved no reachablePositions and the scene is no iTHOR FloorPlan whose "
        "layout the project has. Either save them into the dump (reachablePositions = "
        'controller.step("GetReachablePositions").metadata["actionReturn"]), or run with '
        "-P data.reachable=derive (an approximation from the object boxes; README, Supported AI2-THOR metadata)",
        file=d.file, scene=d.scene.name, field="reachablePositions",
    )


def complete_cells(
    dumps: Sequence[DumpScene], mode: str, alfworld_wheel: Callable[[], Path], *,
    grid_size: float = THOR_GRID_SIZE,
) -> tuple[list[Scene], dict[str, str], dict[str, str]]:
    """(scenes with reachable cells, scene -> where its cells come from, scene -> why
    it was left out).

    ``mode`` (``data.reachable``): ``given`` — the dump's cells, else a FloorPlan's
    alfworld layout, else :func:`no_cells_error`; ``derive`` — the same, with
    derived cells instead of the error; ``derive_all`` — derived cells for every
    scene (to measure the approximation). A scene whose cells cannot be derived is
    left out, its cause recorded; when that leaves no scene, the error names them.
    ``alfworld_wheel`` is called only when a layout is needed.
    """
    if mode not in REACHABLE_MODES:
        raise SceneDataError(f"unknown data.reachable {mode!r} (expected one of {', '.join(REACHABLE_MODES)})")
    origin: dict[str, str] = {}
    numbers: dict[str, int] = {}
    for d in dumps:
        s = d.scene
        if mode == "derive_all":
            origin[s.name] = DERIVED_ORIGIN
        elif len(s.reachable):
            origin[s.name] = DUMP_ORIGIN
        elif (n := _layout_number(s)) is not None:
            origin[s.name], numbers[s.name] = LAYOUT_ORIGIN, n
        elif mode == "derive":
            origin[s.name] = DERIVED_ORIGIN
        else:
            raise no_cells_error(d)
    layouts = read_layouts(alfworld_wheel(), numbers.values()) if numbers else {}
    outliers: dict[str, set[str]] = {}
    if DERIVED_ORIGIN in origin.values():
        for b in box_outliers([d.scene for d in dumps]):
            outliers.setdefault(b.scene, set()).add(b.object_id)
    out = []
    skipped: dict[str, str] = {}
    for d in dumps:
        s = d.scene
        cells: np.ndarray | None = s.reachable
        spacing: float | None = None  # given cells: read off them
        if origin[s.name] == LAYOUT_ORIGIN:
            cells = layouts[numbers[s.name]]
        elif origin[s.name] == DERIVED_ORIGIN:
            cells = derive_or_skip(s.objects, skipped, scene=s.name, hints=d.hints,
                                   ignore=outliers.get(s.name, set()), grid_size=grid_size, file=str(d.file))
            spacing = grid_size
        if cells is None:
            del origin[s.name]
        else:
            out.append(replace(s, reachable=cells, grid_size=spacing))
    if not out and skipped:
        raise all_skipped_error(skipped)
    return out, origin, skipped
