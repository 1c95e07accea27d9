"""Typed spatial relations between object types, per scene (`extract`).

Relations (DESIGN.md "Relations"), per scene, aggregated to object *types*:

- ``on`` / ``in``: child -> its **direct** parent receptacle (one per object).
  Parent links are the object's ``parentReceptacles``. Links that are physically
  impossible are dropped first (:func:`plausible_link`): the dump has broken ones
  (36 DiningTables list a Chair as parent, Floors list closed Cabinets, a CounterTop
  lists a Cup, a DiningTable a Plate): 74 of the 3,481 listed links of the 120
  scenes. ``Floor`` itself is never on/in anything. Of the links left, the
  direct parent is the *innermost*: the candidate that has the most other candidates
  among its own (transitive) parents — Tomato on Plate on CounterTop -> Plate;
  Spatula in Pot on StoveBurner -> Pot — ties (the dump has cycles such as Plate <->
  CounterTop) by the smaller box volume, then the object id.
- in vs on (:func:`in_or_on`), decided by the parent:
  * ``in`` when the parent is an enclosing container: the openable storage
    (Fridge, Cabinet, Drawer, Microwave, Safe, Box, LaundryHamper) and vessels
    (Bowl, Pot, Pan, Cup, Mug, Kettle, GarbageCan, Toaster, CoffeeMachine) — see
    :data:`ENCLOSING_TYPES`;
  * for basins with a rim or ledge (Sink, SinkBasin, Bathtub, BathtubBasin) it
    depends on where the child is: ``in`` when its box centre lies inside the
    basin's footprint and more than 2 cm below the basin's top (Egg in SinkBasin),
    ``on`` otherwise (Faucet, ShowerCurtain, a SoapBar on the Bathtub's ledge, and
    the things the dump parents to the outer kitchen Sink: their bottoms lie at its
    rim height);
  * ``on`` for everything else (CounterTop, Desk, Shelf, Bed, Sofa, StoveBurner,
    TowelHolder…). ``openable`` alone does not make a container: Toilet (lid),
    Laptop, Book, Blinds are openable and things rest *on* a Toilet.
- ``near``: two objects whose axis-aligned boxes are closer than ``near_gap``
  (surface to surface; 0 when they overlap) and neither lists the other as a parent
  (a dropped broken link does not count: a DiningTable listing a Chair is near it).
  Symmetric: rows (A, near, B) and (B, near, A) with the same count, the number of
  unordered instance pairs; (A, near, A) once.
- ``in_room``: object type -> room type, count = instances.
With ``keep_floor`` false, ``Floor`` objects are dropped before anything else.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from kg.scenes import ROOM_TYPES, Scene, SceneDataError, SceneObject, validate_scene

RELATIONS: tuple[str, ...] = ("on", "in", "near", "in_room")

RELATIONS_SCHEMA = pa.schema(
    [
        ("head", pa.string()),
        ("relation", pa.string()),
        ("tail", pa.string()),
        ("scene", pa.string()),
        ("room_type", pa.string()),
        ("split", pa.string()),
        ("count", pa.int64()),
    ]
)

#: Parents that enclose what they hold: always `in`.
ENCLOSING_TYPES: frozenset[str] = frozenset(
    {
        "Fridge", "Cabinet", "Drawer", "Microwave", "Safe", "Box", "LaundryHamper",
        "Bowl", "Pot", "Pan", "Cup", "Mug", "Kettle", "GarbageCan", "Toaster", "CoffeeMachine",
    }
)
#: Basins with a rim/ledge: `in` when the child sits inside, else `on`.
BASIN_TYPES: frozenset[str] = frozenset({"Sink", "SinkBasin", "Bathtub", "BathtubBasin"})

FLOOR = "Floor"
#: Parents that things hang from (a Towel's box lies below its TowelHolder's).
HANGER_TYPES: frozenset[str] = frozenset({"TowelHolder", "HandTowelHolder", "ToiletPaperHanger"})
#: A child whose box bottom is more than this (m) below its parent's is not on/in it.
BELOW_TOLERANCE = 0.2
#: Horizontal tolerance (m) of "the child's centre lies over the parent".
FOOTPRINT_MARGIN = 0.05
#: A child is in a basin when its box centre is this far (m) below the basin's top.
BASIN_DEPTH = 0.02


@dataclass(frozen=True)
class ExtractOptions:
    near_gap: float = 0.25
    keep_floor: bool = True
    skip_invalid: bool = False


@dataclass(frozen=True)
class Relation:
    head: str
    relation: str
    tail: str
    count: int


@dataclass(frozen=True)
class SceneRelations:
    scene: str
    room_type: str
    split: str
    relations: tuple[Relation, ...]
    #: object id -> (relation, direct parent id) for every object with an on/in link.
    direct_parents: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    #: (child id, parent id) links dropped as implausible.
    dropped_links: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class InvalidScene:
    scene: str
    reason: str
    object_id: str | None
    field: str | None

    def to_json(self) -> dict:
        return {"scene": self.scene, "reason": self.reason, "object_id": self.object_id, "field": self.field}


@dataclass(frozen=True)
class ExtractResult:
    table: pa.Table
    scenes: tuple[SceneRelations, ...]
    invalid: tuple[InvalidScene, ...]
    metrics: dict


# --------------------------------------------------------------------------- geometry


def _bounds(o: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(o.aabb_center, dtype=np.float64)
    h = np.asarray(o.aabb_size, dtype=np.float64) / 2
    return c - h, c + h


def centre_over(child: SceneObject, parent: SceneObject, margin: float = FOOTPRINT_MARGIN) -> bool:
    """The child's box centre lies within the parent's (x, z) footprint (+ margin)."""
    return all(
        abs(child.aabb_center[k] - parent.aabb_center[k]) <= parent.aabb_size[k] / 2 + margin for k in (0, 2)
    )


def footprint_area(o: SceneObject) -> float:
    return float(o.aabb_size[0] * o.aabb_size[2])


def box_volume(o: SceneObject) -> float:
    return float(o.aabb_size[0] * o.aabb_size[1] * o.aabb_size[2])


def plausible_link(child: SceneObject, parent: SceneObject) -> bool:
    """Whether ``child`` can physically be on/in ``parent``. Its box bottom must not
    lie more than 20 cm below the parent's (things hang below only from the
    :data:`HANGER_TYPES`), and: its box centre lies over
    the parent's (x, z) footprint (+5 cm), or its footprint is not larger than the
    parent's, or it rests on the parent's upper half (its bottom at or above the
    parent's centre height) with at most 4x the parent's footprint (a Pan on a small
    StoveBurner). A larger object beside its "parent" is a broken link: drops
    DiningTable->Chair, Floor->Cabinet, CounterTop->Cup/SinkBasin, Sofa->Chair, and
    by the height test DiningTable->Plate, Fridge->CounterTop.
    A Floor is never on/in anything."""
    if child.object_type == FLOOR or child.object_id == parent.object_id:
        return False
    child_bottom = child.aabb_center[1] - child.aabb_size[1] / 2
    parent_bottom = parent.aabb_center[1] - parent.aabb_size[1] / 2
    if parent.object_type not in HANGER_TYPES and child_bottom < parent_bottom - BELOW_TOLERANCE:
        return False
    if centre_over(child, parent):
        return True
    ca, pa_ = footprint_area(child), max(footprint_area(parent), 1e-9)
    if ca <= pa_:
        return True
    return child_bottom >= parent.aabb_center[1] and ca <= 4 * pa_


def in_or_on(child: SceneObject, parent: SceneObject) -> str:
    """`in` or `on` for a direct parent link (see the module docstring)."""
    if parent.object_type in ENCLOSING_TYPES:
        return "in"
    if parent.object_type in BASIN_TYPES:
        top = parent.aabb_center[1] + parent.aabb_size[1] / 2
        return "in" if centre_over(child, parent, margin=0.0) and child.aabb_center[1] < top - BASIN_DEPTH else "on"
    return "on"


def box_gaps(objects: Sequence[SceneObject]) -> np.ndarray:
    """(n, n) surface-to-surface Euclidean distances between axis-aligned boxes
    (0 where they touch or overlap)."""
    if not objects:
        return np.zeros((0, 0))
    c = np.array([o.aabb_center for o in objects], dtype=np.float64)
    h = np.array([o.aabb_size for o in objects], dtype=np.float64) / 2
    d = np.abs(c[:, None, :] - c[None, :, :]) - h[:, None, :] - h[None, :, :]
    return np.sqrt((np.clip(d, 0, None) ** 2).sum(-1))


def direct_parents(scene: Scene) -> tuple[dict[str, tuple[str, str]], list[tuple[str, str]]]:
    """object id -> (relation, direct parent id), and the dropped (child, parent) links."""
    ids = {o.object_id: o for o in scene.objects}
    kept: dict[str, list[str]] = {}
    dropped: list[tuple[str, str]] = []
    for o in scene.objects:
        keep = []
        for p in dict.fromkeys(o.parent_ids):  # de-duplicate, keep order
            if plausible_link(o, ids[p]):
                keep.append(p)
            else:
                dropped.append((o.object_id, p))
        kept[o.object_id] = keep

    def ancestors(oid: str) -> set[str]:
        seen: set[str] = set()
        stack = list(kept.get(oid, ()))
        while stack:
            q = stack.pop()
            if q in seen:
                continue
            seen.add(q)
            stack.extend(kept.get(q, ()))
        return seen

    out: dict[str, tuple[str, str]] = {}
    for o in scene.objects:
        cands = kept[o.object_id]
        if not cands:
            continue
        if len(cands) == 1:
            best = cands[0]
        else:
            def key(p: str) -> tuple:
                anc = ancestors(p)
                return (-sum(1 for q in cands if q != p and q in anc), box_volume(ids[p]), p)

            best = min(cands, key=key)
        out[o.object_id] = (in_or_on(o, ids[best]), best)
    return out, dropped


def scene_relations(scene: Scene, opts: ExtractOptions) -> SceneRelations:
    """All relations of one (validated) scene, aggregated to types."""
    if not opts.keep_floor:
        floor_ids = {o.object_id for o in scene.objects if o.object_type == FLOOR}
        objs = tuple(
            SceneObject(**{**o.__dict__, "parent_ids": tuple(p for p in o.parent_ids if p not in floor_ids)})
            for o in scene.objects
            if o.object_type != FLOOR
        )
        scene = Scene(scene.name, scene.room_type, scene.split, scene.source, objs, scene.reachable)
    ids = {o.object_id: o for o in scene.objects}
    parents, dropped = direct_parents(scene)
    counts: dict[tuple[str, str, str], int] = {}

    def add(h: str, r: str, t: str, n: int = 1) -> None:
        counts[(h, r, t)] = counts.get((h, r, t), 0) + n

    for oid, (rel, pid) in parents.items():
        add(ids[oid].object_type, rel, ids[pid].object_type)
    objs = list(scene.objects)
    gaps = box_gaps(objs)
    index = {o.object_id: i for i, o in enumerate(objs)}
    linked = np.zeros(gaps.shape, dtype=bool)
    broken = set(dropped)
    for o in objs:
        for p in o.parent_ids:
            if p in index and (o.object_id, p) not in broken:
                linked[index[o.object_id], index[p]] = linked[index[p], index[o.object_id]] = True
    ii, jj = np.nonzero(np.triu((gaps < opts.near_gap) & ~linked, k=1))
    for i, j in zip(ii.tolist(), jj.tolist()):
        a, b = objs[i].object_type, objs[j].object_type
        add(a, "near", b)
        if a != b:
            add(b, "near", a)
    for o in objs:
        add(o.object_type, "in_room", scene.room_type)
    order = {r: k for k, r in enumerate(RELATIONS)}
    rels = tuple(
        Relation(h, r, t, n) for (h, r, t), n in sorted(counts.items(), key=lambda kv: (order[kv[0][1]], kv[0][0], kv[0][2]))
    )
    return SceneRelations(scene.name, scene.room_type, scene.split, rels, parents, tuple(dropped))


def relations_table(results: Iterable[SceneRelations]) -> pa.Table:
    cols: dict[str, list] = {f.name: [] for f in RELATIONS_SCHEMA}
    for sr in results:
        for r in sr.relations:
            cols["head"].append(r.head)
            cols["relation"].append(r.relation)
            cols["tail"].append(r.tail)
            cols["scene"].append(sr.scene)
            cols["room_type"].append(sr.room_type)
            cols["split"].append(sr.split)
            cols["count"].append(int(r.count))
    return pa.table(cols, schema=RELATIONS_SCHEMA)


def extract_relations(scenes: Sequence[Scene], opts: ExtractOptions, *, file: str | Path | None = None) -> ExtractResult:
    """Validate every scene and extract its relations. An invalid scene raises
    :class:`SceneDataError` (naming scene, object, field) unless
    ``opts.skip_invalid``, which skips it and reports it in ``invalid``."""
    done: list[SceneRelations] = []
    invalid: list[InvalidScene] = []
    for s in scenes:
        try:
            validate_scene(s, file=file)
        except SceneDataError as e:
            if not opts.skip_invalid:
                raise
            invalid.append(InvalidScene(s.name, e.reason, e.object_id, e.field))
            continue
        done.append(scene_relations(s, opts))
    table = relations_table(done)
    return ExtractResult(table, tuple(done), tuple(invalid), relation_metrics(done, invalid, scenes, opts))


def relation_metrics(done: Sequence[SceneRelations], invalid: Sequence[InvalidScene], scenes: Sequence[Scene], opts: ExtractOptions) -> dict:
    kept = {sr.scene for sr in done}
    per_type: dict[str, dict[str, int]] = {r: {"rows": 0, "instances": 0, "unique_triples": 0} for r in RELATIONS}
    uniq: dict[str, set] = {r: set() for r in RELATIONS}
    for sr in done:
        for r in sr.relations:
            per_type[r.relation]["rows"] += 1
            per_type[r.relation]["instances"] += r.count
            uniq[r.relation].add((r.head, r.tail))
    for r in RELATIONS:
        per_type[r]["unique_triples"] = len(uniq[r])
    per_room = {rt: sum(1 for sr in done if sr.room_type == rt) for rt in ROOM_TYPES}
    return {
        "scenes": len(done),
        "invalid_scenes": len(invalid),
        "objects": sum(len(s.objects) for s in scenes if s.name in kept),
        "relations": per_type,
        "rows": sum(v["rows"] for v in per_type.values()),
        "scenes_per_room_type": per_room,
        "dropped_parent_links": sum(len(sr.dropped_links) for sr in done),
        "near_gap": opts.near_gap,
        "keep_floor": opts.keep_floor,
    }
