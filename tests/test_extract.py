"""The `extract` stage: real iTHOR relations, bad input, determinism."""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from kg.relations.tables import RELATIONS_SCHEMA
from kg.scenes.model import Scene, SceneDataError
from kg.scenes.tables import load_scenes, write_scenes
from pipeline.stage import StageContext
from stages.extract import run
from tests.support.scenes import obj

PARAMS = {"extract": {"near_gap": 0.25, "keep_floor": True, "skip_invalid": False}}


def _small_scenes(bad_parent: bool = False) -> list[Scene]:
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (6, 0.1, 6))
    table = obj("DiningTable|1", "DiningTable", (0, 0.4, 0), (1, 0.8, 1), ["Floor|0"])
    mug = obj("Mug|1", "Mug", (0, 0.85, 0), (0.1, 0.1, 0.1), ["Ghost|9" if bad_parent else "DiningTable|1"])
    good_mug = obj("Mug|1", "Mug", (0, 0.85, 0), (0.1, 0.1, 0.1), ["DiningTable|1"])
    cells = np.array([[1.0, 1.0], [1.25, 1.0]])
    return [
        Scene("FloorPlan1", "Kitchen", "train", "test", (floor, table, mug), cells),
        Scene("FloorPlan2", "Kitchen", "train", "test", (floor, table, good_mug), cells),
    ]


def test_extract_small_scene_and_determinism(tmp_path: Path) -> None:
    write_scenes(_small_scenes(), tmp_path / "data" / "scenes")
    run(StageContext(root=tmp_path, params=PARAMS))
    out = tmp_path / "data" / "relations"
    t = pq.read_table(out / "relations.parquet")
    assert t.schema.equals(RELATIONS_SCHEMA)
    rows = set(zip(*(t.column(c).to_pylist() for c in ("head", "relation", "tail", "scene"))))
    assert ("Mug", "on", "DiningTable", "FloorPlan1") in rows
    assert ("DiningTable", "on", "Floor", "FloorPlan2") in rows
    assert json.loads((out / "invalid_scenes.json").read_text()) == []
    m = json.loads((out / "summary.json").read_text())
    assert m["scenes"] == 2 and m["relations"]["on"]["instances"] == 4
    first = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
    run(StageContext(root=tmp_path, params=PARAMS))
    assert first == {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}


def test_extract_bad_input_raises_and_writes_nothing(tmp_path: Path) -> None:
    write_scenes(_small_scenes(bad_parent=True), tmp_path / "data" / "scenes")
    with pytest.raises(SceneDataError) as e:
        run(StageContext(root=tmp_path, params=PARAMS))
    msg = str(e.value)
    assert all(part in msg for part in ("objects.parquet", "FloorPlan1", "Mug|1", "parent_ids", "Ghost|9"))
    assert not (tmp_path / "data" / "relations").exists()


def test_extract_skip_invalid_lists_scene(tmp_path: Path) -> None:
    write_scenes(_small_scenes(bad_parent=True), tmp_path / "data" / "scenes")
    run(StageContext(root=tmp_path, params={"extract": {**PARAMS["extract"], "skip_invalid": True}}))
    out = tmp_path / "data" / "relations"
    inv = json.loads((out / "invalid_scenes.json").read_text())
    assert [(i["scene"], i["object_id"], i["field"]) for i in inv] == [("FloorPlan1", "Mug|1", "parent_ids")]
    t = pq.read_table(out / "relations.parquet")
    assert set(t.column("scene").to_pylist()) == {"FloorPlan2"}


def test_nan_in_table_is_named(tmp_path: Path) -> None:
    s = _small_scenes()
    nan_mug = obj("Mug|1", "Mug", (0, 0.85, math.nan), (0.1, 0.1, 0.1), ["DiningTable|1"])
    bad = Scene("FloorPlan1", "Kitchen", "train", "test", s[0].objects[:2] + (nan_mug,), s[0].reachable)
    write_scenes([bad, s[1]], tmp_path / "data" / "scenes")
    with pytest.raises(SceneDataError, match=r"scene FloorPlan1, object Mug\|1, field position\.z"):
        run(StageContext(root=tmp_path, params=PARAMS))


@pytest.mark.slow
def test_ithor_relations(ithor_scenes: Path, ithor_relations: Path) -> None:
    t = pq.read_table(ithor_relations / "relations.parquet")
    assert t.schema.equals(RELATIONS_SCHEMA)
    df = t.to_pandas()
    assert set(df.relation) == {"on", "in", "near", "in_room"}
    assert df.scene.nunique() == 120
    assert not df.duplicated(["head", "relation", "tail", "scene"]).any()
    # in_room counts every object once
    assert df[df.relation == "in_room"]["count"].sum() == 5670
    # at most one direct parent per object
    scenes = load_scenes(ithor_scenes)
    per_scene_objects = {s.name: len(s.objects) for s in scenes}
    onin = df[df.relation.isin(["on", "in"])].groupby("scene")["count"].sum()
    assert all(onin[s] <= per_scene_objects[s] for s in onin.index)
    # the clear cases of the data
    triples = {(h, r, t) for h, r, t in zip(df["head"], df.relation, df["tail"])}
    for tr in [("Egg", "in", "Fridge"), ("Book", "on", "Desk"), ("Book", "on", "Shelf"), ("Tomato", "on", "Plate"),
               ("Fork", "in", "Drawer"), ("DishSponge", "in", "SinkBasin"), ("ToiletPaper", "on", "Toilet"),
               ("Pillow", "on", "Bed"), ("Spatula", "in", "Pot")]:
        assert tr in triples, tr
    for tr in [("DiningTable", "on", "Chair"), ("Egg", "on", "Fridge"), ("ToiletPaper", "in", "Toilet")]:
        assert tr not in triples, tr
    assert not ((df["head"] == "Floor") & df.relation.isin(["on", "in"])).any()
    # near is symmetric with equal counts
    near = df[df.relation == "near"]
    fwd = {(h, t, s): c for h, t, s, c in zip(near["head"], near["tail"], near.scene, near["count"])}
    assert all(fwd.get((t, h, s)) == c for (h, t, s), c in fwd.items())
    # splits and room types copied from the scenes table
    assert set(zip(df.scene, df.room_type, df.split)) <= {(s.name, s.room_type, s.split) for s in scenes}
    m = json.loads((ithor_relations / "summary.json").read_text())
    assert m["scenes"] == 120 and m["objects"] == 5670
    assert {k: v["rows"] for k, v in m["relations"].items()} == df.relation.value_counts().to_dict()
    assert json.loads((ithor_relations / "invalid_scenes.json").read_text()) == []


@pytest.mark.slow
def test_ithor_keep_floor_false(ithor_scenes: Path, tmp_path: Path) -> None:
    import shutil

    shutil.copytree(ithor_scenes, tmp_path / "data" / "scenes")
    run(StageContext(root=tmp_path, params={"extract": {**PARAMS["extract"], "keep_floor": False}}))
    df = pq.read_table(tmp_path / "data" / "relations" / "relations.parquet").to_pandas()
    assert not ((df["head"] == "Floor") | (df["tail"] == "Floor")).any()
    assert df[df.relation == "in_room"]["count"].sum() == 5670 - 120  # one Floor per scene
