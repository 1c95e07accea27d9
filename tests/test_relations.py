"""Unit tests of kg.relations on small scenes the tests build themselves."""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from kg.relations.config import ExtractOptions
from kg.relations.extract import extract_relations, scene_relations
from kg.relations.model import SceneRelations
from kg.relations.near import box_gaps
from kg.relations.parents import direct_parents, holding_problem, in_or_on
from kg.scenes.model import SceneDataError, SceneObject
from tests.support.scenes import obj, scene

FLOOR = obj("Floor|0", "Floor", (0, -0.05, 0), (10, 0.1, 10))


def rels(sr: SceneRelations) -> dict[tuple[str, str, str], int]:
    return {(r.head, r.relation, r.tail): r.count for r in sr.relations}


def test_clear_in_on_cases() -> None:
    fridge = obj("Fridge|1", "Fridge", (2, 0.9, 0), (0.8, 1.8, 0.8), ["Floor|0"], openable=True, receptacle=True)
    egg = obj("Egg|1", "Egg", (2, 1.0, 0), (0.05, 0.07, 0.05), ["Fridge|1"], pickupable=True)
    desk = obj("Desk|1", "Desk", (-2, 0.4, 0), (1.2, 0.8, 0.6), ["Floor|0"])
    book = obj("Book|1", "Book", (-2, 0.82, 0), (0.2, 0.04, 0.3), ["Desk|1"], openable=True, pickupable=True)
    shelf = obj("Shelf|1", "Shelf", (0, 1.5, 2), (1.0, 0.02, 0.3), ["Floor|0"])
    book2 = obj("Book|2", "Book", (0, 1.53, 2), (0.2, 0.04, 0.25), ["Shelf|1"], openable=True, pickupable=True)
    basin = obj("SinkBasin|1", "SinkBasin", (0, 0.85, -2), (0.5, 0.15, 0.4))
    soap_in = obj("SoapBar|1", "SoapBar", (0.05, 0.80, -2), (0.08, 0.03, 0.05), ["SinkBasin|1"], pickupable=True)
    faucet = obj("Faucet|1", "Faucet", (0, 1.0, -2.15), (0.05, 0.2, 0.1), ["SinkBasin|1"])
    tub = obj("Bathtub|1", "Bathtub", (3, 0.3, 3), (1.6, 0.6, 0.8))
    soap_ledge = obj("SoapBar|2", "SoapBar", (3.7, 0.615, 3.3), (0.08, 0.03, 0.05), ["Bathtub|1"], pickupable=True)
    toilet = obj("Toilet|1", "Toilet", (-3, 0.4, 3), (0.5, 0.8, 0.7), openable=True, receptacle=True)
    paper = obj("ToiletPaper|1", "ToiletPaper", (-3, 0.85, 3.2), (0.1, 0.1, 0.1), ["Toilet|1"], pickupable=True)
    objs = [FLOOR, fridge, egg, desk, book, shelf, book2, basin, soap_in, faucet, tub, soap_ledge, toilet, paper]
    ids = {o.object_id: o for o in objs}
    links = direct_parents(scene(objs))
    parents = links.direct
    assert not links.fixes
    assert parents["Egg|1"] == ("in", "Fridge|1")
    assert parents["Book|1"] == ("on", "Desk|1")
    assert parents["Book|2"] == ("on", "Shelf|1")
    assert parents["SoapBar|1"] == ("in", "SinkBasin|1")
    assert parents["Faucet|1"] == ("on", "SinkBasin|1")
    assert parents["SoapBar|2"] == ("on", "Bathtub|1")
    # openable alone is not a container: things rest on a Toilet
    assert parents["ToiletPaper|1"] == ("on", "Toilet|1")
    assert in_or_on(ids["Book|1"], ids["Desk|1"]) == "on"
    assert "Floor|0" not in parents  # Floor is never on/in anything


def test_direct_parent_is_innermost() -> None:
    counter = obj("CounterTop|1", "CounterTop", (0, 0.9, 0), (3, 0.05, 0.6), ["Plate|1"])  # the dump's cycle
    plate = obj("Plate|1", "Plate", (0, 0.935, 0), (0.25, 0.02, 0.25), ["CounterTop|1"])
    tomato = obj("Tomato|1", "Tomato", (0, 0.98, 0), (0.1, 0.08, 0.1), ["CounterTop|1", "Plate|1"])
    burner = obj("StoveBurner|1", "StoveBurner", (1, 0.93, 0), (0.2, 0.03, 0.2))  # flat: smaller volume than the pot
    pot = obj("Pot|1", "Pot", (1, 1.0, 0), (0.3, 0.15, 0.3), ["StoveBurner|1"])
    spatula = obj("Spatula|1", "Spatula", (1, 1.05, 0), (0.05, 0.3, 0.05), ["StoveBurner|1", "Pot|1"])
    parents = direct_parents(scene([counter, plate, tomato, burner, pot, spatula])).direct
    assert parents["Tomato|1"] == ("on", "Plate|1")
    assert parents["Spatula|1"] == ("in", "Pot|1")
    assert parents["Pot|1"] == ("on", "StoveBurner|1")


def test_broken_links_dropped() -> None:
    chair = obj("Chair|1", "Chair", (0.9, 0.45, 0), (0.5, 0.9, 0.5), ["Floor|0"])
    table = obj("DiningTable|1", "DiningTable", (0, 0.4, 0), (1.6, 0.8, 1.0), ["Chair|1", "Floor|0"])
    pan = obj("Pan|1", "Pan", (0.2, 0.99, 2.18), (0.3, 0.06, 0.5), ["StoveBurner|1"])  # handle overhangs
    burner = obj("StoveBurner|1", "StoveBurner", (0.2, 0.95, 2.0), (0.2, 0.03, 0.2))
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (10, 0.1, 10), ["Chair|1"])
    assert holding_problem(table, chair) is not None
    assert holding_problem(pan, burner) is None
    links = direct_parents(scene([floor, chair, table, pan, burner]))
    parents = links.direct
    assert parents["DiningTable|1"] == ("on", "Floor|0")
    assert parents["Pan|1"] == ("on", "StoveBurner|1")
    assert set(links.dropped) == {("DiningTable|1", "Chair|1"), ("Floor|0", "Chair|1")}
    assert {(f.child, f.parent, f.action) for f in links.fixes} == {
        ("DiningTable|1", "Chair|1", "dropped"), ("Floor|0", "Chair|1", "dropped")}


def test_box_gaps_surface_to_surface() -> None:
    a = obj("A|1", "A", (0, 0, 0), (1, 1, 1))
    b = obj("B|1", "B", (1.6, 0, 0), (1, 1, 1))  # 0.6 apart along x
    c = obj("C|1", "C", (1.3, 1.4, 0), (1, 1, 1))  # 0.3 along x, 0.4 along y -> 0.5
    d = obj("D|1", "D", (0.2, 0.2, 0.2), (0.5, 0.5, 0.5))  # overlaps A
    g = box_gaps([a, b, c, d])
    assert g[0, 1] == pytest.approx(0.6)
    assert g[0, 2] == pytest.approx(0.5)
    assert g[0, 3] == 0.0
    assert np.allclose(g, g.T)


def test_near_symmetric_counts_and_exclusions() -> None:
    table = obj("DiningTable|1", "DiningTable", (0, 0.4, 0), (1.0, 0.8, 1.0))
    mug = obj("Mug|1", "Mug", (0, 0.85, 0), (0.1, 0.1, 0.1), ["DiningTable|1"])
    chair1 = obj("Chair|1", "Chair", (0.8, 0.45, 0), (0.4, 0.9, 0.4))  # gap 0.1 to the table
    chair2 = obj("Chair|2", "Chair", (1.3, 0.45, 0), (0.4, 0.9, 0.4))  # gap 0.1 to chair1, 0.6 to table
    lamp = obj("FloorLamp|1", "FloorLamp", (3, 0.8, 3), (0.3, 1.6, 0.3))  # far from all
    living = scene([table, mug, chair1, chair2, lamp], room="LivingRoom", name="FloorPlan201")
    sr = scene_relations(living, ExtractOptions(near_gap=0.25))
    r = rels(sr)
    assert r[("Mug", "on", "DiningTable")] == 1
    assert ("Mug", "near", "DiningTable") not in r and ("DiningTable", "near", "Mug") not in r
    assert r[("Chair", "near", "DiningTable")] == r[("DiningTable", "near", "Chair")] == 1
    assert r[("Chair", "near", "Chair")] == 1
    assert not any(k[0] == "FloorLamp" and k[1] == "near" for k in r)
    assert r[("Chair", "in_room", "LivingRoom")] == 2
    # a smaller gap threshold loses the 0.1 m pairs
    r2 = rels(scene_relations(scene([table, mug, chair1, chair2, lamp]), ExtractOptions(near_gap=0.05)))
    assert not any(k[1] == "near" for k in r2)


def test_keep_floor_false_drops_floor_everywhere() -> None:
    chair = obj("Chair|1", "Chair", (0, 0.45, 0), (0.5, 0.9, 0.5), ["Floor|0"])
    sofa = obj("Sofa|1", "Sofa", (2, 0.4, 0), (2, 0.8, 1), ["Floor|0"])
    keep = rels(scene_relations(scene([FLOOR, chair, sofa]), ExtractOptions(keep_floor=True)))
    assert keep[("Chair", "on", "Floor")] == 1 and ("Floor", "in_room", "Kitchen") in keep
    drop = rels(scene_relations(scene([FLOOR, chair, sofa]), ExtractOptions(keep_floor=False)))
    assert not any("Floor" in (h, t) for h, _, t in drop)
    assert drop[("Chair", "in_room", "Kitchen")] == 1


@pytest.mark.parametrize(
    "bad, field",
    [
        (lambda o: [o[0], o[0]], "object_id"),  # duplicate id
        (lambda o: [o[0], obj("Mug|1", "Mug", (0, 1, 0), (0.1, 0.1, 0.1), ["Nope|9"])], "parent_ids"),
        (lambda o: [o[0], obj("Mug|1", "Mug", (0, math.nan, 0), (0.1, 0.1, 0.1))], "position.y"),
        (lambda o: [o[0], obj("Mug|1", "Mug", (0, 1, 0), (0.1, math.inf, 0.1))], "aabb_size.y"),
        (lambda o: [o[0], obj("Mug|1", "", (0, 1, 0), (0.1, 0.1, 0.1))], "object_type"),
    ],
)
def test_bad_scene_raises_naming_scene_object_field(
    bad: Callable[[list[SceneObject]], list[SceneObject]], field: str
) -> None:
    good = [obj("Table|1", "DiningTable", (0, 0.4, 0), (1, 0.8, 1))]
    s = scene(bad(good), name="FloorPlan7")
    with pytest.raises(SceneDataError) as e:
        extract_relations([s], ExtractOptions())
    assert e.value.scene == "FloorPlan7" and e.value.field == field
    assert "FloorPlan7" in str(e.value) and field in str(e.value)
    if field != "object_id":
        assert e.value.object_id == "Mug|1" and "Mug|1" in str(e.value)


def test_unknown_room_type_and_skip_invalid() -> None:
    good = scene([obj("Table|1", "DiningTable", (0, 0.4, 0), (1, 0.8, 1))], name="FloorPlan2")
    bad = scene([obj("Table|1", "DiningTable", (0, 0.4, 0), (1, 0.8, 1))], name="FloorPlan3", room="Garage")
    with pytest.raises(SceneDataError, match="FloorPlan3.*room_type.*Garage"):
        extract_relations([good, bad], ExtractOptions())
    res = extract_relations([good, bad], ExtractOptions(skip_invalid=True))
    assert [i.scene for i in res.invalid] == ["FloorPlan3"]
    assert res.invalid[0].field == "room_type"
    assert set(res.table.column("scene").to_pylist()) == {"FloorPlan2"}
    assert res.metrics["scenes"] == 1 and res.metrics["invalid_scenes"] == 1


def test_broken_link_pair_can_be_near() -> None:
    chair = obj("Chair|1", "Chair", (0.9, 0.45, 0), (0.5, 0.9, 0.5))
    table = obj("DiningTable|1", "DiningTable", (0, 0.4, 0), (1.6, 0.8, 1.0), ["Chair|1"])
    r = rels(scene_relations(scene([chair, table]), ExtractOptions()))
    assert ("DiningTable", "on", "Chair") not in r
    assert r[("DiningTable", "near", "Chair")] == r[("Chair", "near", "DiningTable")] == 1


def test_height_rule_and_hangers() -> None:
    table = obj("DiningTable|1", "DiningTable", (0, 0.4, 0), (1.6, 0.8, 1.0), ["Plate|1"])
    plate = obj("Plate|1", "Plate", (0, 0.81, 0), (0.25, 0.02, 0.25), ["DiningTable|1"])
    holder = obj("TowelHolder|1", "TowelHolder", (2, 1.5, 0), (0.6, 0.05, 0.1))
    towel = obj("Towel|1", "Towel", (2, 1.2, 0.02), (0.5, 0.6, 0.05), ["TowelHolder|1"])
    assert holding_problem(table, plate) is not None  # its centre is over the plate, but it stands far below it
    assert holding_problem(plate, table) is None
    links = direct_parents(scene([table, plate, holder, towel]))
    parents = links.direct
    assert parents["Plate|1"] == ("on", "DiningTable|1") and "DiningTable|1" not in parents
    assert parents["Towel|1"] == ("on", "TowelHolder|1")
    # the table is no receptacle here, so the inverted link cannot be flipped: dropped
    assert links.dropped == [("DiningTable|1", "Plate|1")]
