"""Real AI2-THOR 5.0 dumps of 60 iTHOR FloorPlans (../shared/data/ai2thor5_dumps:
objectId-keyed maps of event.metadata objects, no cells), read in place.

The library on all 60 raw files (forms, names, the three inverted links, the
oversized Window), and the real `pipeline` end to end on a few of them: cells from
the FloorPlans' alfworld layouts; a renamed file (no FloorPlan) fails in acquire with
the clear error, and passes with `-P data.reachable=derive`.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from kg.relations.config import ExtractOptions
from kg.relations.extract import extract_relations
from kg.sources.metadata_dir import load_metadata_dir
from tests.support.project import copy_checkout, run_in_process, run_subprocess, set_params

#: (scene, child type, parent type): the big receptacle lists the small object as its parent.
INVERTED = {("FloorPlan8", "CounterTop", "Plate"), ("FloorPlan9", "Cabinet", "Cup"),
            ("FloorPlan22", "SinkBasin", "Plate")}
WINDOW = ("FloorPlan204", "Window|-04.41|+01.70|+05.98")
SUBSET = ["FloorPlan8", "FloorPlan22", "FloorPlan204", "FloorPlan227"]


@pytest.fixture(scope="module")
def dumps(shared_data: Path) -> Path:
    return shared_data / "ai2thor5_dumps"


def test_raw_files_load_in_place(dumps: Path) -> None:
    loaded = load_metadata_dir(dumps)
    names = [d.scene.name for d in loaded]
    assert names == [f"FloorPlan{n}" for n in range(1, 31)] + [f"FloorPlan{n}" for n in range(201, 231)]
    assert {d.scene.room_type for d in loaded[:30]} == {"Kitchen"} and {d.scene.room_type for d in loaded[30:]} == {
        "LivingRoom"}
    assert [d.scene.split for d in loaded[:30]] == ["train"] * 20 + ["val"] * 5 + ["test"] * 5
    assert all(d.file.name == f"{d.scene.name}_physics.json" for d in loaded)
    assert all(len(d.scene.reachable) == 0 for d in loaded)  # the dumps hold no cells


def test_inverted_links_listed_and_window_out_of_near(dumps: Path) -> None:
    scenes = [d.scene for d in load_metadata_dir(dumps)]
    res = extract_relations(scenes, ExtractOptions())
    fixes = res.metrics["parent_links"]["fixes"]
    named = {(f["scene"], f["child_type"], f["parent_type"]): f for f in fixes}
    for key in INVERTED:
        assert key in named and named[key]["action"] in ("flipped", "dropped"), key
    assert res.metrics["parent_links"]["flipped"] + res.metrics["parent_links"]["dropped"] == len(fixes)
    df = res.table.to_pandas()
    for scene, child, parent in INVERTED:
        rows = df[(df.scene == scene) & (df["head"] == child) & (df["tail"] == parent) & df.relation.isin(["on", "in"])]
        assert rows.empty, (scene, child, parent)
    assert {"scene": WINDOW[0], "object_id": WINDOW[1]} in res.metrics["near_excluded_boxes"]
    window_near = df[(df.scene == WINDOW[0]) & (df["head"] == "Window") & (df.relation == "near")]["count"].sum()
    # the other seven windows of the scene keep their near links; the 6 m box adds none
    assert 0 < window_near < 97


@pytest.mark.slow
def test_pipeline_end_to_end_on_raw_files(dumps: Path, wheelhouse: Path, tmp_path: Path) -> None:
    project = copy_checkout(tmp_path / "p")
    set_params(project, data={"source": "metadata_dir", "path": str(dumps), "scenes": SUBSET,
                              "wheelhouse": str(wheelhouse)}, nav={"split": "all"})
    proc = run_subprocess(project, "run", "all")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scenes = json.loads((project / "data/scenes/summary.json").read_text())
    assert scenes["reachable_origin"]["scenes"] == {s: "alfworld layout" for s in SUBSET}
    assert any(b["object_id"] == WINDOW[1] for b in scenes["box_outliers"]["objects"])
    rel = json.loads((project / "data/relations/summary.json").read_text())
    got = {(f["scene"], f["child_type"], f["parent_type"]) for f in rel["parent_links"]["fixes"]}
    assert {k for k in INVERTED if k[0] in SUBSET} <= got
    episodes = pq.read_table(project / "artifacts/nav_eval/episodes.parquet").to_pandas()
    assert set(episodes.scene) == set(SUBSET)
    assert (project / "reports/nav_eval.md").is_file()


@pytest.mark.slow
def test_renamed_file_fails_clearly_then_passes_with_derive(dumps: Path, wheelhouse: Path, tmp_path: Path) -> None:
    folder = tmp_path / "dumps"
    folder.mkdir()
    shutil.copy(dumps / "FloorPlan8_physics.json", folder / "my_kitchen.json")  # outside the repo
    project = copy_checkout(tmp_path / "p")
    set_params(project, data={"source": "metadata_dir", "path": str(folder), "wheelhouse": str(wheelhouse)})
    code, out = run_in_process(project, "run", "extract")
    assert code == 1, out
    assert "Traceback" not in out
    assert str(folder / "my_kitchen.json") in out and "reachablePositions" in out
    assert "GetReachablePositions" in out and "data.reachable=derive" in out
    assert not (project / "data").exists() and not (project / "pipeline.lock").exists()
    code, out = run_in_process(project, "run", "extract", "-P", "data.reachable=derive")
    assert code == 0, out
    metrics = json.loads((project / "data/scenes/summary.json").read_text())
    assert metrics["reachable_origin"]["scenes"] == {"my_kitchen": "derived"}
    assert metrics["per_room_type"]["Kitchen"]["reachable_cells"] > 50
