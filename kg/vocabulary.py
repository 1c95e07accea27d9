"""The project's one vocabulary: room types, scene and link-prediction splits,
relations, the iTHOR FloorPlan numbering, the object-type lists.

Every package reads these names from here (``kg`` is the base layer that
``models`` and ``nav_eval`` may import; see docs/ARCHITECTURE.md). Pure and
cheap: the two type lists are read from ``kg/data/`` on first use.
"""
from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources

#: The four iTHOR room types, in the contract's order (scenes sort by it).
ROOM_TYPES: tuple[str, ...] = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")
#: Scene splits (iTHOR: x01-x20 train, x21-x25 val, x26-x30 test).
SCENE_SPLITS: tuple[str, ...] = ("train", "val", "test")
#: Link-prediction splits of the KG's unique triples.
LP_SPLITS: tuple[str, ...] = ("train", "valid", "test")
#: The typed relations extract finds (``in_room``: object type -> room type).
RELATIONS: tuple[str, ...] = ("on", "in", "near", "in_room")
#: Relations kept in both directions; their two triples share a link-prediction split.
SYMMETRIC_RELATIONS: frozenset[str] = frozenset({"near"})
#: The floor's object type: a hub every standing object rests on.
FLOOR_TYPE = "Floor"
#: FloorPlan number offset of each room type (FloorPlan201 is the first living room).
FLOORPLAN_BASE: dict[str, int] = {"Kitchen": 0, "LivingRoom": 200, "Bedroom": 300, "Bathroom": 400}
#: Node kinds of the KG and the store's ``kind`` column; RoboCSE suffixes map onto them.
SUFFIX_KINDS: dict[str, str] = {
    "o": "object",
    "l": "location",
    "r": "room",
    "a": "action",
    "s": "state",
    "m": "material",
}

_FLOORPLAN_RE = re.compile(r"FloorPlan(\d+)(?:_physics)?\Z")


def floorplan_number(scene: str) -> int | None:
    """``"FloorPlan201"`` (or ``FloorPlan201_physics``) -> 201; None for other names."""
    m = _FLOORPLAN_RE.search(scene)
    return int(m.group(1)) if m else None


_ITHOR_NAME_RE = re.compile(r"(FloorPlan\d+)(?:_physics)?")


def ithor_scene_name(name: str) -> str | None:
    """The iTHOR scene a name denotes: ``"FloorPlan8"`` and AI2-THOR's
    ``"FloorPlan8_physics"`` (its ``sceneName``, and the usual dump file stem) ->
    ``"FloorPlan8"``; None for any other name."""
    m = _ITHOR_NAME_RE.fullmatch(name)
    return m.group(1) if m else None


def room_type_in_name(name: str) -> str | None:
    """The one room type named by a word of ``name`` (``my_kitchen-2`` -> Kitchen,
    ``living_room_a`` / ``LivingRoom3`` -> LivingRoom); None when it names none or
    several."""
    key = re.sub(r"[^a-z]", "", name.lower())
    found = {room for room in ROOM_TYPES if room.lower() in key}
    return found.pop() if len(found) == 1 else None


def room_type_for_floorplan(number: int) -> str:
    """iTHOR convention: 1-30 Kitchen, 201-230 LivingRoom, 301-330 Bedroom, 401-430 Bathroom."""
    for room, base in FLOORPLAN_BASE.items():
        if base + 1 <= number <= base + 30:
            return room
    raise ValueError(f"FloorPlan{number} is not an iTHOR room scene (1-30, 201-230, 301-330, 401-430)")


def split_for_index(index: int) -> str:
    """iTHOR split by the scene's 1-based index within its room type: 1-20 train,
    21-25 val, 26-30 test."""
    if not 1 <= index <= 30:
        raise ValueError(f"iTHOR scene index {index} not in 1..30")
    return "train" if index <= 20 else "val" if index <= 25 else "test"


def split_for_floorplan(number: int) -> str:
    return split_for_index(number % 100 if number > 100 else number)


def normalise_room_type(value: str) -> str | None:
    """Map spellings like 'kitchens', 'living_room', 'Living Room', 'LivingRoom' to
    the contract's room type; None when it is not one of the four."""
    key = re.sub(r"[^a-z]", "", str(value).lower())
    if key.endswith("s"):
        key = key[:-1]
    return {"kitchen": "Kitchen", "livingroom": "LivingRoom", "bedroom": "Bedroom", "bathroom": "Bathroom"}.get(key)


def _read_list(name: str) -> tuple[str, ...]:
    text = resources.files("kg").joinpath("data", name).read_text(encoding="utf-8")
    names = tuple(line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#"))
    if len(set(names)) != len(names):
        raise ValueError(f"kg/data/{name} lists a name twice")
    return names


@lru_cache(maxsize=1)
def thor_types() -> tuple[str, ...]:
    """The 118 iTHOR object types (``kg/data/thor_types.txt``), sorted."""
    return _read_list("thor_types.txt")


@lru_cache(maxsize=1)
def query_types() -> tuple[str, ...]:
    """The paper's 111 query object types (``kg/data/query_types.txt``), in the paper's order."""
    return _read_list("query_types.txt")
