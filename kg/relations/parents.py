"""``on`` / ``in``: each object's **direct** parent receptacle, and which of the two
relations links them.

Parent links are the object's ``parentReceptacles``, checked by size and support
first (:func:`check_parent_links`): a parent must be able to hold the child
(:func:`holding_problem`: its footprint not smaller than the child's, the child's
bottom near the parent's top or inside it). Dumps list links the other way round
(an AI2-THOR 5.0 CounterTop lists the Plate on it, a Cabinet the Cup in it): such a
link is **flipped** when the reverse passes the strict test :func:`rests_on_or_in`,
else **dropped** (36 DiningTables of the iTHOR dump list a Chair beside them).
Cycles (two objects listing each other, longer rings) are broken by the same strict
test. Every flip and drop is a :class:`LinkFix`, listed with its reason in
``data/relations/summary.json``. A ``Floor`` is never on/in anything. Of the links
left, the direct parent is the *innermost*: the candidate that has the most other
candidates among its own (transitive) parents (Tomato on Plate on CounterTop ->
Plate; Spatula in Pot on StoveBurner -> Pot); ties go to the smaller box volume,
then the smaller object id.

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

from dataclasses import dataclass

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
#: ... nor one whose bottom is more than this (m) above the parent's top.
ABOVE_TOLERANCE = 0.2
#: "Rests on the top": the child's bottom within this (m) of the parent's top.
REST_TOLERANCE = 0.05
#: A child resting on its parent may overhang it up to this footprint ratio (Pan on StoveBurner).
OVERHANG_FACTOR = 5.0
#: "Lies inside": the child's box within the parent's grown by this (m).
INSIDE_MARGIN = 0.05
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


def _bottom(o: SceneObject) -> float:
    return o.aabb_center[1] - o.aabb_size[1] / 2


def _top(o: SceneObject) -> float:
    return o.aabb_center[1] + o.aabb_size[1] / 2


def holding_problem(child: SceneObject, parent: SceneObject) -> str | None:
    """Why ``parent`` cannot hold ``child`` as the dump says (None: it can).

    A Floor is never on/in anything and nothing is its own parent. The child's box
    bottom lies neither more than :data:`BELOW_TOLERANCE` below the parent's bottom
    (things hang lower only from the :data:`HANGER_TYPES`) nor more than
    :data:`ABOVE_TOLERANCE` above the parent's top (a Floor's top excepted: anything
    standing in the room may list the Floor). The parent's (x, z) footprint is not
    smaller than the child's, unless the child rests on the parent (its bottom at or
    above the parent's centre height or within :data:`REST_TOLERANCE` of its top)
    with at most :data:`OVERHANG_FACTOR` times the parent's footprint: a Pan on a
    small StoveBurner. A bigger box over a smaller one is the tell of an inverted
    link (CounterTop on Plate), and so is a pickupable parent of a fixed child
    (Cabinet in Cup)."""
    if child.object_id == parent.object_id:
        return "the object lists itself as its parent"
    if child.object_type == FLOOR_TYPE:
        return "a Floor is never on or in anything"
    if parent.object_type not in HANGER_TYPES and _bottom(child) < _bottom(parent) - BELOW_TOLERANCE:
        return f"the child's bottom lies more than {BELOW_TOLERANCE} m below the parent's"
    if parent.object_type == FLOOR_TYPE:
        return None
    if parent.pickupable and not child.pickupable:
        return "a pickupable object never holds a fixed (non-pickupable) one"
    if parent.object_type not in HANGER_TYPES and _bottom(child) > _top(parent) + ABOVE_TOLERANCE:
        return f"the child's bottom lies more than {ABOVE_TOLERANCE} m above the parent's top"
    child_area, parent_area = footprint_area(child), footprint_area(parent)
    if child_area <= parent_area:
        return None
    resting = _bottom(child) >= min(parent.aabb_center[1], _top(parent) - REST_TOLERANCE)
    if resting and child_area <= OVERHANG_FACTOR * parent_area:
        return None
    return "the child's footprint is larger than the parent's"


def rests_on_or_in(child: SceneObject, parent: SceneObject) -> bool:
    """The strict test of a link the dump does not state plainly (a flipped link,
    a pair that lists each other): ``parent`` can hold ``child`` and the child
    either rests on the parent's top (its bottom within :data:`REST_TOLERANCE` of it,
    its centre over the parent's footprint) or its box lies inside the parent's
    grown by :data:`INSIDE_MARGIN`. Anything rests on a Floor."""
    if holding_problem(child, parent) is not None:
        return False
    if parent.object_type == FLOOR_TYPE:
        return True
    if abs(_bottom(child) - _top(parent)) <= REST_TOLERANCE and centre_over(child, parent, margin=0.0):
        return True
    return all(
        parent.aabb_center[k] - parent.aabb_size[k] / 2 - INSIDE_MARGIN
        <= child.aabb_center[k] - child.aabb_size[k] / 2
        and child.aabb_center[k] + child.aabb_size[k] / 2
        <= parent.aabb_center[k] + parent.aabb_size[k] / 2 + INSIDE_MARGIN
        for k in range(3)
    )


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


@dataclass(frozen=True)
class LinkFix:
    """A listed parent link that was not used as listed. ``child`` lists ``parent``
    in its parentReceptacles; ``action`` is ``flipped`` (used the other way round:
    ``parent`` on/in ``child``) or ``dropped``."""

    child: str
    parent: str
    child_type: str
    parent_type: str
    action: str
    reason: str

    def to_json(self, scene: str) -> dict[str, str]:
        return {"scene": scene, "child": self.child, "parent": self.parent, "child_type": self.child_type,
                "parent_type": self.parent_type, "action": self.action, "reason": self.reason}


@dataclass(frozen=True)
class ParentLinks:
    #: object id -> (relation, direct parent id) for every object with an on/in link.
    direct: dict[str, tuple[str, str]]
    #: every listed link not used as listed, in object order.
    fixes: tuple[LinkFix, ...]
    #: (child, parent) links listed in the scene (each once).
    listed: int

    @property
    def dropped(self) -> list[tuple[str, str]]:
        """(child, parent) of the dropped links: the pair is no longer parent-linked."""
        return [(f.child, f.parent) for f in self.fixes if f.action == "dropped"]


def _find_cycle(kept: dict[str, list[str]]) -> list[tuple[str, str]] | None:
    """The (child, parent) links of one cycle of the kept links, or None."""
    state: dict[str, int] = {}
    for root in kept:
        if state.get(root):
            continue
        stack: list[tuple[str, int]] = [(root, 0)]
        path: list[str] = []
        while stack:
            node, i = stack.pop()
            if i == 0:
                state[node] = 1
                path.append(node)
            parents = kept.get(node, [])
            if i < len(parents):
                stack.append((node, i + 1))
                nxt = parents[i]
                if state.get(nxt) == 1:
                    ring = path[path.index(nxt):]
                    return [(ring[k], ring[(k + 1) % len(ring)]) for k in range(len(ring))]
                if not state.get(nxt):
                    stack.append((nxt, 0))
            else:
                state[node] = 2
                path.pop()
    return None


def check_parent_links(scene: Scene) -> tuple[dict[str, list[str]], list[LinkFix], int]:
    """The links kept per object (as listed, plus flipped ones), the fixes, the number listed.

    Per listed link (child lists parent): kept when :func:`holding_problem` finds
    nothing; else **flipped** when the child is a receptacle (AI2-THOR's flag) and
    the reverse passes the strict test :func:`rests_on_or_in` (the parent rests on
    or lies in the child: CounterTop listing a Plate), else **dropped**. Two objects that list each other (a cycle
    the dump states: Cup in Cabinet, Cabinet in Cup) keep a link only if it passes
    the strict test. Any cycle left (A in B in C in A) loses its links that fail
    the strict test, or all of them when none does."""
    ids = {o.object_id: o for o in scene.objects}
    listed = {o.object_id: list(dict.fromkeys(o.parent_ids)) for o in scene.objects}
    kept: dict[str, list[str]] = {o.object_id: [] for o in scene.objects}
    fixes: list[LinkFix] = []
    flipped: list[tuple[str, str]] = []

    def fix(child: str, parent: str, action: str, reason: str) -> None:
        fixes.append(LinkFix(child, parent, ids[child].object_type, ids[parent].object_type, action, reason))

    for o in scene.objects:
        for p in listed[o.object_id]:
            child, parent = o, ids[p]
            problem = holding_problem(child, parent)
            mutual = p != o.object_id and o.object_id in listed.get(p, ())
            if problem is None and mutual and not rests_on_or_in(child, parent):
                problem = "the two list each other and the child neither rests on nor lies in the parent"
            if problem is None:
                kept[o.object_id].append(p)
            elif p != o.object_id and child.receptacle and rests_on_or_in(parent, child):
                fix(o.object_id, p, "flipped", problem)
                flipped.append((p, o.object_id))
            else:
                fix(o.object_id, p, "dropped", problem)
    for child_id, parent_id in flipped:
        if parent_id not in kept[child_id]:
            kept[child_id].append(parent_id)
    while (ring := _find_cycle(kept)) is not None:
        weak = [(c, p) for c, p in ring if not rests_on_or_in(ids[c], ids[p])]
        for c, p in weak or ring:
            kept[c].remove(p)
            fix(c, p, "dropped", f"cycle of {len(ring)} links ({' -> '.join(c for c, _ in ring)})")
    return kept, fixes, sum(len(v) for v in listed.values())


def direct_parents(scene: Scene) -> ParentLinks:
    """Each object's direct parent and relation, after :func:`check_parent_links`.

    Of an object's kept parents the direct one is the innermost: the candidate with
    the most other candidates among its own (transitive) parents; ties go to the
    smaller box volume, then the smaller object id."""
    ids = {o.object_id: o for o in scene.objects}
    kept, fixes, listed = check_parent_links(scene)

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
    return ParentLinks(out, tuple(fixes), listed)
