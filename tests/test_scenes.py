"""Unit tests of the scene model (kg.scenes): naming, parsing, tables, validation, mapping check."""
from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from kg.scenes.mapping import check_mapping
from kg.scenes.model import Scene, SceneDataError, SceneObject
from kg.scenes.parsing import object_from_metadata, reachable_array
from kg.scenes.tables import OBJECTS_SCHEMA, load_scenes, write_scenes
from kg.scenes.validation import validate_scene
from kg.vocabulary import normalise_room_type, room_type_for_floorplan, split_for_floorplan
from tests.support.scenes import obj, scene


def test_floorplan_numbering() -> None:
    assert [room_type_for_floorplan(n) for n in (1, 30, 201, 230, 301, 330, 401, 430)] == [
        "Kitchen", "Kitchen", "LivingRoom", "LivingRoom", "Bedroom", "Bedroom", "Bathroom", "Bathroom"]
    for bad in (0, 31, 200, 231, 431, 501):
        with pytest.raises(ValueError):
            room_type_for_floorplan(bad)
    assert [split_for_floorplan(n) for n in (1, 20, 21, 25, 26, 30, 220, 221, 426)] == [
        "train", "train", "val", "val", "test", "test", "train", "val", "test"]
    assert normalise_room_type("living_rooms") == "LivingRoom" and normalise_room_type("Bath room") == "Bathroom"
    assert normalise_room_type("garage") is None


RAW: dict[str, Any] = {
    "objectId": "Sink|+01.00|+00.90|-01.00|SinkBasin", "objectType": "SinkBasin",
    "position": {"x": 1.0, "y": 0.9, "z": -1.0},
    "axisAlignedBoundingBox": {"center": {"x": 1.0, "y": 0.85, "z": -1.0}, "size": {"x": 0.5, "y": 0.2, "z": 0.4}},
    "objectOrientedBoundingBox": {"cornerPoints": [[float(i), 0.0, 1.0] for i in range(8)]},
    "parentReceptacles": ["Sink|+01.00|+00.90|-01.00"], "openable": False, "isOpen": False,
    "pickupable": False, "receptacle": True,
}


def test_object_from_metadata_uses_object_type() -> None:
    o = object_from_metadata(RAW, scene="FloorPlan1")
    assert o.object_type == "SinkBasin" and o.object_id.endswith("|SinkBasin")
    assert o.aabb_center == (1.0, 0.85, -1.0) and o.aabb_size == (0.5, 0.2, 0.4)
    assert o.obb_corners is not None and len(o.obb_corners) == 8 and o.parent_ids == ("Sink|+01.00|+00.90|-01.00",)
    assert object_from_metadata({**RAW, "parentReceptacles": None}, scene="s").parent_ids == ()


@pytest.mark.parametrize(
    "change, field",
    [
        ({"objectType": None}, "objectType"),
        ({"position": {"x": 1, "y": math.inf, "z": 0}}, "position.y"),
        ({"position": {"x": 1, "z": 0}}, "position.y"),
        ({"axisAlignedBoundingBox": {"center": {"x": 0, "y": 0, "z": 0}}}, "axisAlignedBoundingBox.size"),
        ({"objectOrientedBoundingBox": {"cornerPoints": [[0, 0, 0]] * 7}}, "objectOrientedBoundingBox.cornerPoints"),
        ({"parentReceptacles": "Sink"}, "parentReceptacles"),
        ({"isOpen": "yes"}, "isOpen"),
    ],
)
def test_object_from_metadata_errors_name_the_field(change: dict[str, Any], field: str) -> None:
    with pytest.raises(SceneDataError) as e:
        object_from_metadata({**RAW, **change}, scene="FloorPlan9", file="dump.json")
    assert (e.value.file, e.value.scene, e.value.field) == ("dump.json", "FloorPlan9", field)
    assert e.value.object_id == RAW["objectId"]
    assert str(e.value).startswith(f"file dump.json, scene FloorPlan9, object {RAW['objectId']}, field {field}:")


def test_reachable_array_forms() -> None:
    assert reachable_array([{"x": 1, "y": 0.9, "z": 2}], scene="s").tolist() == [[1.0, 2.0]]
    assert reachable_array(np.array([[1.0, 2.0]]), scene="s").shape == (1, 2)
    with pytest.raises(SceneDataError, match="entry 0"):
        reachable_array([{"x": float("nan"), "z": 0}], scene="s")


def _scene(name: str, room: str, objs: list[SceneObject], cells: Sequence[Sequence[float]] = ((0.0, 0.0),)) -> Scene:
    return scene(objs, name=name, room=room, cells=cells)


def _o(oid: str, otype: str = "Mug", pos: Sequence[float] = (0.0, 1.0, 0.0), pickup: bool = True) -> SceneObject:
    return obj(oid, otype, pos, (0.1, 0.1, 0.1), pickupable=pickup)


def test_tables_sorted_and_round_trip_and_deterministic(tmp_path: Path) -> None:
    scenes = [
        _scene("FloorPlan301", "Bedroom", [_o("b|2"), _o("b|1")], [(1, 1), (0, 0)]),
        _scene("FloorPlan2", "Kitchen", [_o("k|1")]),
        _scene("FloorPlan10", "Kitchen", [_o("k|1")]),
    ]
    write_scenes(scenes, tmp_path / "a")
    write_scenes(list(reversed(scenes)), tmp_path / "b")
    for f in ("scenes.parquet", "objects.parquet", "reachable.parquet", "metrics.json", "summary.json"):
        digests = [hashlib.sha256((tmp_path / d / f).read_bytes()).digest() for d in ("a", "b")]
        assert digests[0] == digests[1]
    back = load_scenes(tmp_path / "a")
    assert [s.name for s in back] == ["FloorPlan2", "FloorPlan10", "FloorPlan301"]
    assert [o.object_id for o in back[2].objects] == ["b|1", "b|2"]
    # cell order is the source's (cell index = row within scene), not sorted
    assert back[2].reachable.tolist() == [[1.0, 1.0], [0.0, 0.0]]
    assert pq.read_table(tmp_path / "a" / "objects.parquet").schema.equals(OBJECTS_SCHEMA)


def test_load_scenes_missing_column_named(tmp_path: Path) -> None:
    write_scenes([_scene("FloorPlan1", "Kitchen", [_o("k|1")])], tmp_path)
    t = pq.read_table(tmp_path / "objects.parquet").drop(["aabb_sx"])
    pq.write_table(t, tmp_path / "objects.parquet")
    with pytest.raises(SceneDataError, match=r"objects\.parquet, field aabb_sx: missing column"):
        load_scenes(tmp_path)


def test_validate_scene() -> None:
    ok = _scene("FloorPlan1", "Kitchen", [_o("a|1")])
    validate_scene(ok)
    with pytest.raises(SceneDataError, match="field split"):
        validate_scene(Scene("FloorPlan1", "Kitchen", "dev", "t", ok.objects, ok.reachable))
    with pytest.raises(SceneDataError, match="no objects"):
        validate_scene(Scene("FloorPlan1", "Kitchen", "train", "t", (), ok.reachable))


def test_check_mapping_radius() -> None:
    objs = [_o("a|1", pos=(1.0, 1.0, 1.0)), _o("t|1", "Table", (9, 0, 9), pickup=False)]
    near = _scene("FloorPlan1", "Kitchen", objs, [(0.0, 0.0)])
    far = _scene("FloorPlan2", "Kitchen", [_o("a|1", pos=(3.0, 1.0, 0.0))], [(0.0, 0.0)])
    c = check_mapping([near, far], radius=1.5, min_fraction=0.5)
    assert (c.objects, c.near, c.far) == (2, 1, (("FloorPlan2", "a|1"),)) and c.ok
    assert not check_mapping([near, far], radius=1.5, min_fraction=0.99).ok
