"""``on`` / ``in``: each object's **direct** parent receptacle, and which of the two
relations links them.

Parent links are the object's ``parentReceptacles``. Links that are physically
impossible are dropped first (:func:`plausible_link`): the iTHOR dump has broken
ones (36 DiningTables list a Chair as parent, Floors list closed Cabinets, a
CounterTop lists a Cup, a DiningTable a Plate): 74 of the 3,481 listed links of the
120 scenes. A ``Floor`` is never on/in anything. Of the links left, the direct parent
is the *innermost*: the candidate that has the most other candidates among its own
(transitive) parents (Tomato on Plate on CounterTop -> Plate; Spatula in Pot on
StoveBurner -> Pot); ties (the dump has cycles such as Plate <-> CounterTop) go to
the smaller box volume, then the smaller object id.

in vs on (:func:`in_or_on`) is decided by the parent:

* ``in`` when the parent encloses what it holds (:data:`ENCLOSING_TYPES`: the
  openable storage Fridge, Cabinet, Drawer, Microwave, Safe, Box, LaundryHamper and
  the vessels Bowl, Pot, Pan, Cup, Mug, Kettle, GarbageCan, Toaster, CoffeeMachine);
* for basins with a rim or ledge (:data:`BASIN_TYPES`: Sink, SinkBasin, Bathtub,
  BathtubBasin) it depends on where the child is: ``in`` when its box centre lies
  inside the basin's footprint and more than 2 cm below the basin's top (Egg in
  SinkBasin), ``on`` otherwise (Faucet, ShowerCurtain, a SoapBar on the Bathtub's
  ledge, and the things the dump parents to the outer kitchen Sink: their bottoms
  lie at its rim height);
* ``on`` for everything else (CounterTop, Desk, Shelf, Bed, Sofa, StoveBurner,
  TowelHolder...). ``openable`` alone does not make a container: Toilet (lid),
  Laptop, Book, Blinds are openable and things rest *on* a Toilet.
"""
from __future__ import annotations

from kg.scenes.model import Scene, SceneObject
from kg.vocabulary import FLOOR_TYPE

#: Parents that enclose what they hold: always `in`.
ENCLOSING_TYPES: frozenset[str] = frozenset(
    {
        "Fridge", "Cabinet", "Drawer", "Microwave", "Safe", "Box", "LaundryHamper",
        "Bowl", "Pot", "Pan", "Cup", "Mug", "Kettle", "GarbageCan", "Toaster", "CoffeeMachine",
    }
)
#: Basins with a rim/ledge: `in` when the child sits inside, else `on`.
BASIN_TYPES: frozenset[str] = frozenset({"Sink", "SinkBasin", "Bathtub", "BathtubBasin"})
#: Parents that things hang from (a Towel's box lies below its TowelHolder's).
HANGER_TYPES: frozenset[str] = frozenset({"TowelHolder", "HandTowelHolder", "ToiletPaperHanger"})
#: A child whose box bottom is more than this (m) below its parent's is not on/in it.
BELOW_TOLERANCE = 0.2
#: Horizontal tolerance (m) of "the child's centre lies over the parent".
FOOTPRINT_MARGIN = 0.05
#: A child is in a basin when its box centre is this far (m) below the basin's top.
BASIN_DEPTH = 0.02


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
    :data:`HANGER_TYPES`), and: its box centre lies over the parent's (x, z)
    footprint (+5 cm), or its footprint is not larger than the parent's, or it rests
    on the parent's upper half (its bottom at or above the parent's centre height)
    with at most 4x the parent's footprint (a Pan on a small StoveBurner). A larger
    object beside its "parent" is a broken link: drops DiningTable->Chair,
    Floor->Cabinet, CounterTop->Cup/SinkBasin, Sofa->Chair, and by the height test
    DiningTable->Plate, Fridge->CounterTop. A Floor is never on/in anything."""
    if child.object_type == FLOOR_TYPE or child.object_id == parent.object_id:
        return False
    child_bottom = child.aabb_center[1] - child.aabb_size[1] / 2
    parent_bottom = parent.aabb_center[1] - parent.aabb_size[1] / 2
    if parent.object_type not in HANGER_TYPES and child_bottom < parent_bottom - BELOW_TOLERANCE:
        return False
    if centre_over(child, parent):
        return True
    child_area, parent_area = footprint_area(child), max(footprint_area(parent), 1e-9)
    if child_area <= parent_area:
        return True
    return child_bottom >= parent.aabb_center[1] and child_area <= 4 * parent_area


def in_or_on(child: SceneObject, parent: SceneObject) -> str:
    """`in` or `on` for a direct parent link: `in` for an enclosing parent, `in` for
    a basin when the child's box centre lies over its footprint and more than
    :data:`BASIN_DEPTH` below its top, `on` otherwise."""
    if parent.object_type in ENCLOSING_TYPES:
        return "in"
    if parent.object_type in BASIN_TYPES:
        top = parent.aabb_center[1] + parent.aabb_size[1] / 2
        return "in" if centre_over(child, parent, margin=0.0) and child.aabb_center[1] < top - BASIN_DEPTH else "on"
    return "on"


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

            def innermost_first(p: str, cands: list[str] = cands) -> tuple[int, float, str]:
                anc = ancestors(p)
                return (-sum(1 for q in cands if q != p and q in anc), box_volume(ids[p]), p)

            best = min(cands, key=innermost_first)
        out[o.object_id] = (in_or_on(o, ids[best]), best)
    return out, dropped
