"""Scene input rules on hand-made scenes and dumps: the three dump forms, names and
room types, reachable cells (dump, layout, error, derive), file-named errors raised
in acquire, parent links checked by size and support (flips, drops, cycles), box
outliers kept out of near, derived cells."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kg.relations.config import ExtractOptions
from kg.relations.extract import extract_relations, scene_relations
from kg.relations.parents import check_parent_links, direct_parents
from kg.scenes.model import SceneDataError
from kg.scenes.sanity import box_outliers
from kg.sources.derived_cells import SceneHints, derive_cells
from kg.sources.metadata_dir import complete_cells, load_metadata_dir
from pipeline.stage import StageContext
from tests.support.scenes import obj, raw_object, scene


def _raw(oid: str, otype: str, center: tuple[float, float, float], size: tuple[float, float, float],
         parents: list[str] | None = None, **flags: Any) -> dict[str, Any]:
    c = {"x": center[0], "y": center[1], "z": center[2]}
    return raw_object(oid, otype, position=c, axisAlignedBoundingBox={
        "center": c, "size": {"x": size[0], "y": size[1], "z": size[2]}}, parentReceptacles=parents, **flags)


def _room(extra: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """A 4 x 4 m room: Floor, a table on it, a mug on the table, a painting and a window
    on two walls."""
    return [
        _raw("Floor|0", "Floor", (0, -0.05, 0), (4, 0.1, 4), pickupable=False, receptacle=True),
        _raw("Painting|1", "Painting", (-1.97, 1.5, -1.5), (0.05, 0.6, 0.8), pickupable=False),
        _raw("Window|1", "Window", (1.5, 1.5, 1.97), (0.9, 1.2, 0.05), pickupable=False),
        _raw("DiningTable|1", "DiningTable", (0, 0.4, 0), (1, 0.8, 1), ["Floor|0"], pickupable=False,
             receptacle=True),
        _raw("Mug|1", "Mug", (0, 0.85, 0), (0.1, 0.1, 0.1), ["DiningTable|1"]),
        *(extra or []),
    ]


def _write(folder: Path, name: str, data: Any) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(data))
    return folder / name


def _acquire(root: Path, folder: Path, **data: Any) -> None:
    from stages.acquire import run

    run(StageContext(root=root, params={"data": {"source": "metadata_dir", "path": str(folder), **data}}))


CELLS = [{"x": x, "y": 0.9, "z": z} for x in (1.0, 1.25) for z in (1.0, 1.25)]


# --------------------------------------------------------------------------- dump forms and names


def test_three_dump_forms_and_names(tmp_path: Path) -> None:
    objs = _room()
    _write(tmp_path, "FloorPlan8_physics.json", {o["objectId"]: o for o in objs})  # objectId map
    _write(tmp_path, "FloorPlan209.json", objs)  # bare list
    _write(tmp_path, "dump3.json", {"sceneName": "FloorPlan330_physics", "objects": objs,
                                    "reachablePositions": CELLS})  # event.metadata
    _write(tmp_path, "my_bathroom.json", {"metadata": {"objects": objs}})  # room from the file name
    dumps = load_metadata_dir(tmp_path)
    got = [(d.scene.name, d.scene.room_type, d.scene.split, len(d.scene.objects)) for d in dumps]
    assert got == [("FloorPlan8", "Kitchen", "train", 5), ("FloorPlan209", "LivingRoom", "train", 5),
                   ("FloorPlan330", "Bedroom", "test", 5), ("my_bathroom", "Bathroom", "train", 5)]
    assert [len(d.scene.reachable) for d in dumps] == [0, 0, 4, 0]


@pytest.mark.parametrize("name, data, where, says", [
    ("house.json", _room(), ("house.json", "scene house", "field roomType"), "add a roomType field"),
    ("FloorPlan99.json", _room(), ("FloorPlan99.json", "field sceneName"), "not an iTHOR room scene"),
    ("FloorPlan1.json", {"Mug|1": raw_object("Mug|2")}, ("FloorPlan1.json", "object Mug|1", "field objectId"),
     "differs from its objectId"),
    ("FloorPlan1.json", {"objects": 5}, ("FloorPlan1.json", "field objects"), "not a list"),
    ("FloorPlan1.json", 7, ("FloorPlan1.json",), "top level is int"),
    ("FloorPlan1.json", {"objects": _room(), "reachablePositions": 5},
     ("FloorPlan1.json", "scene FloorPlan1", "field reachablePositions"), "expected a list"),
    ("FloorPlan1.json", {"objects": _room(), "sceneBounds": {"center": {"x": 0}}},
     ("FloorPlan1.json", "field sceneBounds.center.y"), "not a finite number"),
    ("FloorPlan1.json", [raw_object(axisAlignedBoundingBox=None, objectBounds={"objectBoundsCorners": []})],
     ("FloorPlan1.json", "object Mug|1", "field axisAlignedBoundingBox"), "AI2-THOR 2.x"),
])
def test_bad_dump_errors_name_where(tmp_path: Path, name: str, data: Any, where: tuple[str, ...], says: str) -> None:
    _write(tmp_path, name, data)
    with pytest.raises(SceneDataError) as e:
        load_metadata_dir(tmp_path)
    msg = str(e.value)
    assert says in msg and all(w in msg for w in where), msg


@pytest.mark.parametrize("objects, where", [
    (_room([raw_object("Mug|1")]), ("object Mug|1", "field object_id", "duplicate")),
    (_room([raw_object("Egg|1", "Egg", parentReceptacles=["Ghost|9"])]), ("object Egg|1", "field parent_ids",
                                                                          "Ghost|9")),
    ([], ("field objects", "no objects")),
    ([{**o, "parentReceptacles": None} for o in _room() if o["objectType"] != "Floor"],
     ("field objects", "no object of type Floor")),
])
def test_acquire_names_file_scene_object_field(tmp_path: Path, objects: list[Any], where: tuple[str, ...]) -> None:
    dumps = tmp_path / "dumps"
    _write(dumps, "FloorPlan7.json", {"objects": objects, "reachablePositions": CELLS})
    root = tmp_path / "proj"
    with pytest.raises(SceneDataError) as e:
        _acquire(root, dumps)
    msg = str(e.value)
    assert str(dumps / "FloorPlan7.json") in msg and "scene FloorPlan7" in msg, msg
    assert all(w in msg for w in where), msg
    assert not (root / "data").exists()


# --------------------------------------------------------------------------- reachable cells


def test_no_cells_fails_naming_both_ways_out_and_derive_passes(tmp_path: Path) -> None:
    dumps = tmp_path / "dumps"
    f = _write(dumps, "my_kitchen.json", {o["objectId"]: o for o in _room()})
    with pytest.raises(SceneDataError) as e:
        _acquire(tmp_path / "a", dumps)
    msg = str(e.value)
    assert str(f) in msg and "field reachablePositions" in msg
    assert "GetReachablePositions" in msg and "-P data.reachable=derive" in msg
    assert not (tmp_path / "a" / "data").exists()
    _acquire(tmp_path / "b", dumps, reachable="derive")
    metrics = json.loads((tmp_path / "b" / "data" / "scenes" / "summary.json").read_text())
    assert metrics["reachable_origin"]["scenes"] == {"my_kitchen": "derived"}
    assert metrics["reachable_cells"] > 20


@pytest.mark.slow
def test_floorplan_without_cells_takes_the_alfworld_layout(tmp_path: Path, wheelhouse: Path) -> None:
    from kg.sources.ithor import load_ithor
    from kg.sources.wheels import ALFWORLD, PROCTHOR

    dumps = tmp_path / "dumps"
    _write(dumps, "FloorPlan5_physics.json", _room())
    _write(dumps, "FloorPlan6.json", {"objects": _room(), "reachablePositions": CELLS})
    scenes, origin, _ = complete_cells(load_metadata_dir(dumps), "given", lambda: wheelhouse / ALFWORLD.filename)
    assert origin == {"FloorPlan5": "alfworld layout", "FloorPlan6": "dump"}
    ref = {s.name: s for s in load_ithor(wheelhouse / PROCTHOR.filename, wheelhouse / ALFWORLD.filename)}
    assert np.array_equal(scenes[0].reachable, ref["FloorPlan5"].reachable)
    assert len(scenes[1].reachable) == 4
    derived, origin, _ = complete_cells(load_metadata_dir(dumps), "derive_all", lambda: 1 / 0)  # type: ignore[arg-type,return-value]
    assert set(origin.values()) == {"derived"} and all(len(s.reachable) for s in derived)


def test_derived_cells_keep_off_obstacles_and_follow_the_agent() -> None:
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (6, 0.1, 4))
    wall = obj("Painting|1", "Painting", (0, 1.5, 1.95), (1, 0.8, 0.05))  # bounds the room at z = 2
    table = obj("DiningTable|1", "DiningTable", (-1.5, 0.4, 0), (1, 0.8, 1))
    counter = obj("CounterTop|1", "CounterTop", (1.5, 0.9, 0), (1, 0.02, 1))  # thin raised slab: no obstacle
    divider = obj("Shelf|1", "Shelf", (0, 0.5, 0), (0.2, 1.0, 4))  # splits the room in two halves
    objs = [floor, wall, table, counter, divider]
    cells = derive_cells(objs, scene="s")
    assert len(cells) and np.allclose(cells / 0.25, np.round(cells / 0.25))
    # no cell within the table's footprint grown by the agent's radius
    assert not ((np.abs(cells[:, 0] + 1.5) < 0.7) & (np.abs(cells[:, 1]) < 0.7)).any()
    # the counter top does not block: cells under it
    assert ((np.abs(cells[:, 0] - 1.5) < 0.5) & (np.abs(cells[:, 1]) < 0.5)).any()
    # one component only: the largest (right half, its counter not blocking), or the agent's
    assert (cells[:, 0] > 0).all()
    left = derive_cells(objs, scene="s", hints=SceneHints(agent=(-2.0, 1.0)))
    assert (left[:, 0] < 0).all()
    # sceneBounds cut the room
    cut = derive_cells(objs, scene="s", hints=SceneHints(bounds=(0.0, -2.0, 2.0, 0.0)))
    assert cut[:, 1].max() <= 0.0 - 0.2 and cut[:, 0].min() >= 0.2
    with pytest.raises(SceneDataError, match="no object of type Floor"):
        derive_cells([table], scene="s")


# --------------------------------------------------------------------------- parent links


def _pair_rows(objs: list[Any]) -> set[tuple[str, str, str]]:
    sr = scene_relations(scene(objs), ExtractOptions())
    return {(r.head, r.relation, r.tail) for r in sr.relations if r.relation in ("on", "in")}


def test_inverted_link_flipped_or_dropped_and_listed() -> None:
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (6, 0.1, 6), receptacle=True)
    counter = obj("CounterTop|1", "CounterTop", (0, 0.9, 0), (2.4, 0.02, 0.6), ["Plate|1"], receptacle=True)
    plate = obj("Plate|1", "Plate", (0.2, 0.92, 0.1), (0.25, 0.02, 0.25), pickupable=True, receptacle=True)
    chair = obj("Chair|1", "Chair", (2.0, 0.45, 2.0), (0.5, 0.9, 0.5), ["Floor|0"], receptacle=True)
    table = obj("DiningTable|1", "DiningTable", (1.2, 0.4, 2.0), (1.2, 0.8, 1.0), ["Chair|1"], receptacle=True)
    links = direct_parents(scene([floor, counter, plate, chair, table]))
    fixes = {(f.child, f.parent): f for f in links.fixes}
    assert fixes[("CounterTop|1", "Plate|1")].action == "flipped"
    assert fixes[("DiningTable|1", "Chair|1")].action == "dropped"
    assert "footprint" in fixes[("DiningTable|1", "Chair|1")].reason
    assert links.direct["Plate|1"] == ("on", "CounterTop|1") and "CounterTop|1" not in links.direct
    res = extract_relations([scene([floor, counter, plate, chair, table], name="FloorPlan3")], ExtractOptions())
    listed = res.metrics["parent_links"]
    assert listed["flipped"] == 1 and listed["dropped"] == 1 and res.metrics["dropped_parent_links"] == 1
    assert {(f["scene"], f["child"], f["parent"], f["action"]) for f in listed["fixes"]} == {
        ("FloorPlan3", "CounterTop|1", "Plate|1", "flipped"), ("FloorPlan3", "DiningTable|1", "Chair|1", "dropped")}


def test_cycles_are_broken_and_listed() -> None:
    table = obj("SideTable|1", "SideTable", (0, 0.3, 0), (1.2, 0.6, 0.6), receptacle=True)
    # two house plants side by side on the table, listing each other (and one itself)
    plant_a = obj("HousePlant|1", "HousePlant", (-0.3, 0.75, 0), (0.3, 0.3, 0.3), ["HousePlant|2", "HousePlant|1"],
                  receptacle=True)
    plant_b = obj("HousePlant|2", "HousePlant", (0.3, 0.75, 0), (0.3, 0.3, 0.3), ["HousePlant|1", "SideTable|1"],
                  receptacle=True)
    kept, fixes, listed = check_parent_links(scene([table, plant_a, plant_b]))
    assert listed == 4
    assert kept["HousePlant|1"] == [] and kept["HousePlant|2"] == ["SideTable|1"]
    assert {(f.child, f.parent, f.action) for f in fixes} == {
        ("HousePlant|1", "HousePlant|2", "dropped"), ("HousePlant|1", "HousePlant|1", "dropped"),
        ("HousePlant|2", "HousePlant|1", "dropped")}
    assert ("HousePlant", "on", "HousePlant") not in _pair_rows([table, plant_a, plant_b])
    # a cup in a cabinet that lists the cup back: the cup stays in, the inverted link is flipped
    cabinet = obj("Cabinet|1", "Cabinet", (0, 2.0, 0), (0.3, 0.7, 0.3), ["Cup|1"], openable=True, receptacle=True)
    cup = obj("Cup|1", "Cup", (0, 1.72, 0), (0.11, 0.13, 0.11), ["Cabinet|1"], pickupable=True, receptacle=True)
    links = direct_parents(scene([cabinet, cup]))
    assert links.direct == {"Cup|1": ("in", "Cabinet|1")}
    assert [(f.child, f.action) for f in links.fixes] == [("Cabinet|1", "flipped")]
    # a ring of three boxes stacked in a way no box can be: every link that fails the strict test goes
    a = obj("Box|a", "Box", (0, 0.5, 0), (0.5, 0.5, 0.5), ["Box|b"], receptacle=True)
    b = obj("Box|b", "Box", (0, 0.5, 0), (0.5, 0.5, 0.5), ["Box|c"], receptacle=True)
    c = obj("Box|c", "Box", (0, 0.5, 0), (0.5, 0.5, 0.5), ["Box|a"], receptacle=True)
    kept, fixes, _ = check_parent_links(scene([a, b, c]))
    assert all(not v for v in kept.values())
    assert sorted(f.child for f in fixes) == ["Box|a", "Box|b", "Box|c"] and all("cycle" in f.reason for f in fixes)


# --------------------------------------------------------------------------- box sanity


def test_box_outliers_reported_and_excluded_from_near_only() -> None:
    def room(k: int, window_size: tuple[float, float, float]) -> Any:
        floor = obj("Floor|0", "Floor", (0, -0.05, 0), (8, 0.1, 8))
        window = obj("Window|1", "Window", (0, 1.5, 3.9), window_size)
        plant = obj("HousePlant|1", "HousePlant", (0, 0.3, 3.5), (0.4, 0.6, 0.4))
        return scene([floor, window, plant], name=f"FloorPlan{200 + k}", room="LivingRoom")

    normal = [room(k, (1.2, 1.4, 0.1)) for k in range(1, 5)]
    huge = room(5, (4.45, 2.53, 6.23))
    wide = scene([obj("Floor|0", "Floor", (0, -0.05, 0), (3, 0.1, 3)),
                  obj("Rug|1", "Rug", (0, 0.01, 0), (3.5, 0.02, 1))])
    found = box_outliers([*normal, huge, wide])
    assert [(b.scene, b.object_id, b.measure) for b in found] == [
        ("FloorPlan205", "Window|1", "horizontal extent"), ("FloorPlan1", "Rug|1", "larger than the room")]
    res = extract_relations([*normal, huge], ExtractOptions(near_gap=0.25))
    rows = {(sr.scene, r.head, r.relation, r.tail) for sr in res.scenes for r in sr.relations}
    assert ("FloorPlan201", "Window", "near", "HousePlant") in rows
    assert ("FloorPlan205", "Window", "near", "HousePlant") not in rows
    assert ("FloorPlan205", "Window", "in_room", "LivingRoom") in rows  # still an object of the scene
    assert res.metrics["near_excluded_boxes"] == [{"scene": "FloorPlan205", "object_id": "Window|1"}]
