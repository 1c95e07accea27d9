"""ProcTHOR houses (house JSON / JSONL, optionally gzipped) -> scenes.

A house has ``rooms`` (``roomType``, ``floorPolygon``) and ``objects`` (``id``,
``assetId``, ``position`` = box centre, ``rotation``, nested ``children`` = the
objects on/in it). Types and box sizes come from the procthor wheel's
``procthor/databases/asset-database.json`` (the size is the asset's bounding box,
rotated about y by the object's yaw; x/z tilts are ignored — all but 6 of the 11,483
objects of procthor_1k have none). Each house gets a ``Floor`` object (the floor
polygon's bounding box, a 0.1 m slab under y = 0); a top-level object whose box
bottom lies within 5 cm of the floor has the Floor as its parent, children have
their parent object. Reachable cells: the points of the ``grid_size`` lattice
inside the floor polygon, at least ``agent_radius`` from its edges and outside
every floor-standing object's rotated footprint grown by ``agent_radius``.

Scene names: ``<file stem>-<house index>`` (e.g. ``train-0007``); room type from the
house's room (the largest one when there are several); split from the file name
(train / val / test) when it says so, else the iTHOR proportions 20/5/5 of 30 over
the houses of each room type in file order.
"""
from __future__ import annotations

import gzip
import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from kg.scenes.model import Scene, SceneDataError, SceneObject, Vec3, sort_scenes
from kg.scenes.parsing import reachable_array
from kg.sources.config import THOR_GRID_SIZE
from kg.sources.procthor_geometry import Footprint, polygon_area, rasterise_floor, rotated_box
from kg.sources.wheels import read_member
from kg.vocabulary import FLOOR_TYPE, normalise_room_type

ASSET_MEMBER = "procthor/databases/asset-database.json"
SOURCE = "procthor"
AGENT_RADIUS = 0.2
FLOOR_CONTACT = 0.05
#: Top-level objects whose box bottom is above this (m) do not block the agent.
BLOCK_BELOW = 1.5


@dataclass(frozen=True)
class Asset:
    asset_id: str
    object_type: str
    size: tuple[float, float, float]
    pickupable: bool
    receptacle: bool
    openable: bool


def load_asset_database(procthor_wheel: Path) -> dict[str, Asset]:
    raw = json.loads(read_member(procthor_wheel, ASSET_MEMBER))
    out: dict[str, Asset] = {}
    for _, entries in sorted(raw.items()):
        for e in entries:
            bb = e["boundingBox"]
            sec = set(e.get("secondaryProperties") or ())
            out[e["assetId"]] = Asset(
                e["assetId"], e["objectType"], (float(bb["x"]), float(bb["y"]), float(bb["z"])),
                e.get("primaryProperty") == "CanPickup", "Receptacle" in sec, "CanOpen" in sec,
            )
    return out


def house_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise SceneDataError("no such file or folder", file=path)
    files = sorted(p for p in path.iterdir() if p.name.endswith((".json", ".jsonl", ".json.gz", ".jsonl.gz")))
    if not files:
        raise SceneDataError("no house .json/.jsonl(.gz) files", file=path)
    return files


def _stem(path: Path) -> str:
    name = path.name
    for ext in (".gz", ".jsonl", ".json"):
        if name.endswith(ext):
            name = name[: -len(ext)]
    return name


def iter_houses(path: Path) -> Iterator[tuple[Path, int, Any]]:
    """(file, index in the file, house) of every house of a .json (one house or a
    list) or .jsonl file, optionally gzipped."""
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", encoding="utf-8") as f:
        if path.name.endswith((".jsonl", ".jsonl.gz")):
            for i, line in enumerate(f):
                if line.strip():
                    try:
                        yield path, i, json.loads(line)
                    except json.JSONDecodeError as e:
                        raise SceneDataError(f"line {i + 1} is not JSON: {e}", file=path) from None
        else:
            data = json.load(f)
            houses = data if isinstance(data, list) else [data]
            for i, h in enumerate(houses):
                yield path, i, h


def _vec(raw: Mapping[str, Any], key: str, *, file: Path, scene: str, oid: str) -> Vec3:
    v = raw.get(key)
    if not isinstance(v, Mapping):
        raise SceneDataError("missing or not an {x, y, z} object", file=file, scene=scene, object_id=oid, field=key)
    out = []
    for a in "xyz":
        c = v.get(a, 0.0 if key == "rotation" else None)
        if not isinstance(c, (int, float)) or isinstance(c, bool) or not math.isfinite(c):
            raise SceneDataError(
                f"{a} is {c!r}, not a finite number", file=file, scene=scene, object_id=oid, field=f"{key}.{a}"
            )
        out.append(float(c))
    return (out[0], out[1], out[2])


def _floor_polygon(room: Any, k: int, name: str, file: Path) -> np.ndarray:
    """Room ``k``'s floor polygon as (x, z) rows, or a SceneDataError naming the field."""
    pts = room.get("floorPolygon") if isinstance(room, Mapping) else None
    if not isinstance(pts, list) or len(pts) < 3:
        raise SceneDataError("needs at least 3 points", file=file, scene=name, field=f"rooms[{k}].floorPolygon")
    try:
        poly = np.array([(float(p["x"]), float(p["z"])) for p in pts])
    except (KeyError, TypeError, ValueError):
        raise SceneDataError(
            "points must be {x, z} numbers", file=file, scene=name, field=f"rooms[{k}].floorPolygon"
        ) from None
    if not np.isfinite(poly).all():
        raise SceneDataError("non-finite point", file=file, scene=name, field=f"rooms[{k}].floorPolygon")
    return poly


def house_to_scene(house: Mapping[str, Any], name: str, split: str, assets: Mapping[str, Asset], *, file: Path,
                   grid_size: float = THOR_GRID_SIZE, agent_radius: float = AGENT_RADIUS) -> Scene:
    rooms = house.get("rooms")
    if not isinstance(rooms, list) or not rooms:
        raise SceneDataError("missing or empty", file=file, scene=name, field="rooms")
    polys = [_floor_polygon(room, k, name, file) for k, room in enumerate(rooms)]
    main = max(range(len(rooms)), key=lambda k: polygon_area(polys[k]))
    room_type = normalise_room_type(rooms[main].get("roomType", ""))
    if room_type is None:
        raise SceneDataError(
            f"unknown room type {rooms[main].get('roomType')!r}", file=file, scene=name, field=f"rooms[{main}].roomType"
        )
    floor_id = f"{FLOOR_TYPE}|{name}"
    allpts = np.concatenate(polys)
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    floor_c: Vec3 = ((lo[0] + hi[0]) / 2, -0.05, (lo[1] + hi[1]) / 2)
    floor_size: Vec3 = (float(hi[0] - lo[0]), 0.1, float(hi[1] - lo[1]))
    objects: list[SceneObject] = [
        SceneObject(floor_id, FLOOR_TYPE, floor_c, floor_c, floor_size, None, (), False, False, False, True)
    ]
    blockers: list[Footprint] = []

    def visit(raw: Any, parent: str | None) -> None:
        if not isinstance(raw, Mapping):
            raise SceneDataError(
                "object entry is not a JSON object", file=file, scene=name, object_id=parent, field="children"
            )
        oid = raw.get("id")
        if not isinstance(oid, str) or not oid:
            raise SceneDataError("missing or empty id", file=file, scene=name, field="id")
        aid = raw.get("assetId")
        if not isinstance(aid, str) or aid not in assets:
            raise SceneDataError(
                f"asset {aid!r} not in {ASSET_MEMBER}", file=file, scene=name, object_id=oid, field="assetId"
            )
        a = assets[aid]
        pos = _vec(raw, "position", file=file, scene=name, oid=oid)
        rot = _vec(raw, "rotation", file=file, scene=name, oid=oid)
        aabb, corners = rotated_box(pos, a.size, rot[1])
        bottom = pos[1] - a.size[1] / 2
        parents: tuple[str, ...]
        if parent is None:
            parents = (floor_id,) if bottom <= FLOOR_CONTACT else ()
            if bottom < BLOCK_BELOW:
                blockers.append((pos[0], pos[2], a.size[0] / 2, a.size[2] / 2, rot[1]))
        else:
            parents = (parent,)
        openness = raw.get("openness", 0) or 0
        objects.append(SceneObject(oid, a.object_type, pos, pos, aabb, corners, parents, a.openable,
                                   bool(a.openable and openness > 0), a.pickupable, a.receptacle))
        for child in raw.get("children") or ():
            visit(child, oid)

    objs = house.get("objects")
    if not isinstance(objs, list):
        raise SceneDataError("missing or not a list", file=file, scene=name, field="objects")
    for o in objs:
        visit(o, None)
    cells = np.concatenate([rasterise_floor(p, blockers, grid_size, agent_radius) for p in polys])
    cells = np.unique(cells, axis=0) if len(polys) > 1 else cells
    return Scene(name, room_type, split, SOURCE, tuple(objects), reachable_array(cells, scene=name, file=file),
                 grid_size)


def _split_from_name(stem: str) -> str | None:
    for s, keys in (("train", ("train",)), ("val", ("val", "valid")), ("test", ("test",))):
        if any(k in stem.lower() for k in keys):
            return s
    return None


def proportional_split(rank: int, n: int) -> str:
    """iTHOR proportions (20/5/5 of 30) for the rank-th of n houses of a room type."""
    f = rank / max(n, 1)
    return "train" if f < 20 / 30 else "val" if f < 25 / 30 else "test"


def load_procthor(path: Path, procthor_wheel: Path, *, max_houses: int | None = None,
                  grid_size: float = THOR_GRID_SIZE,
                  agent_radius: float = AGENT_RADIUS) -> list[Scene]:
    assets = load_asset_database(procthor_wheel)
    raw: list[tuple[Path, str, Any]] = []
    for f in house_files(Path(path)):
        for file, i, house in iter_houses(f):
            if max_houses is not None and len(raw) >= max_houses:
                break
            raw.append((file, f"{_stem(file)}-{i:04d}", house))
    scenes = [house_to_scene(h, name, "train", assets, file=file, grid_size=grid_size, agent_radius=agent_radius)
              for file, name, h in raw]
    # splits: from the file name, else proportional per room type in file order
    counts: dict[str, int] = {}
    totals: dict[str, int] = {}
    for (file, _, _), s in zip(raw, scenes):
        if _split_from_name(_stem(file)) is None:
            totals[s.room_type] = totals.get(s.room_type, 0) + 1
    out = []
    for (file, _, _), s in zip(raw, scenes):
        split = _split_from_name(_stem(file))
        if split is None:
            k = counts.get(s.room_type, 0)
            counts[s.room_type] = k + 1
            split = proportional_split(k, totals[s.room_type])
        out.append(replace(s, split=split))
    return sort_scenes(out)
