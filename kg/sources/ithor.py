"""The 120 real iTHOR scenes: object metadata from the procthor wheel, reachable
cells from the alfworld wheel.

The procthor wheel's ``ai2thor-object-metadata.json`` lists, per room type, the
``event.metadata['objects']`` of its 30 iTHOR scenes in floor-plan order; the
alfworld wheel holds each FloorPlan's ``layout.npy`` of reachable (x, z) cells (row
order = cell index). The dump names no scenes, so the pairing of its entries with
FloorPlan numbers is checked geometrically (:func:`check_ithor_mapping`).
"""
from __future__ import annotations

import json
from pathlib import Path

from kg.scenes.mapping import MappingCheck, check_mapping
from kg.scenes.model import Scene, SceneDataError, sort_scenes
from kg.scenes.parsing import object_from_metadata
from kg.sources.layouts import read_layouts
from kg.sources.wheels import ALFWORLD, PROCTHOR, read_member
from kg.vocabulary import FLOORPLAN_BASE, ROOM_TYPES, split_for_index

METADATA_MEMBER = "procthor/databases/ai2thor-object-metadata.json"
SOURCE = "ithor"
WHEELS = (PROCTHOR, ALFWORLD)

#: Keys of the dump -> room type; under each key, entry i is FloorPlan{base+i+1}.
#: (The dump's `robothor` key is ignored.)
DUMP_KEYS: dict[str, str] = dict(zip(("kitchens", "living_rooms", "bedrooms", "bathrooms"), ROOM_TYPES))


def load_ithor(procthor_wheel: Path, alfworld_wheel: Path, *, order: dict[str, list[int]] | None = None) -> list[Scene]:
    """Build the 120 iTHOR scenes from the two wheels.

    ``order`` (tests only) maps a dump key to the list of dump indices to pair with
    FloorPlan base+1..base+30, to show that a wrong pairing fails :func:`check_mapping`.
    """
    meta_file = f"{procthor_wheel.name}!{METADATA_MEMBER}"
    dump = json.loads(read_member(procthor_wheel, METADATA_MEMBER))
    layouts = read_layouts(alfworld_wheel, [FLOORPLAN_BASE[r] + i for r in ROOM_TYPES for i in range(1, 31)])
    scenes: list[Scene] = []
    for key, room in DUMP_KEYS.items():
        entries = dump.get(key)
        if not isinstance(entries, list) or len(entries) != 30:
            raise SceneDataError(f"expected a list of 30 scenes under {key!r}", file=meta_file, field=key)
        idx = order.get(key, list(range(30))) if order else list(range(30))
        for i in range(1, 31):
            name = f"FloorPlan{FLOORPLAN_BASE[room] + i}"
            raw = entries[idx[i - 1]]
            if not isinstance(raw, list):
                raise SceneDataError(
                    "scene entry is not a list of objects", file=meta_file, scene=name, field=f"{key}[{idx[i - 1]}]"
                )
            objs = tuple(object_from_metadata(o, scene=name, file=meta_file) for o in raw)
            scenes.append(Scene(name, room, split_for_index(i), SOURCE, objs, layouts[FLOORPLAN_BASE[room] + i]))
    return sort_scenes(scenes)


def check_ithor_mapping(scenes: list[Scene]) -> MappingCheck:
    """At least 99% of the pickupable objects lie within 1.5 m of a reachable cell."""
    return check_mapping(scenes, radius=1.5, min_fraction=0.99)
