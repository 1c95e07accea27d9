"""AI2-THOR dumps that break derivation or lose links, built from a few real 5.0 dumps
(../shared/data/ai2thor5_dumps, copied into tmp_path and edited here): a receptacle
box enlarged over the floor, a misspelt object key, a scene whose cells cannot be
derived; and a param that leaves the scene tables unchanged leaves the stages below
acquire fresh."""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from kg.scenes.model import SceneDataError
from kg.scenes.sanity import box_outliers
from kg.sources.derived_cells import derive_cells
from kg.sources.metadata_dir import load_metadata_dir
from pipeline.stage import StageContext
from tests.support.project import copy_checkout, run_in_process, set_params
from tests.support.scenes import obj

SCENES = ("FloorPlan1", "FloorPlan2", "FloorPlan201", "FloorPlan202")
#: the receptacle enlarged to cover its floor (as FloorPlan419's BathtubBasin in a dump of another version)
COVERING = ("FloorPlan201", "Sofa|-02.40|00.00|+03.42")


def _load(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def _save(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data))


@pytest.fixture()
def dumps(shared_data: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "dumps"
    folder.mkdir()
    for name in SCENES:
        shutil.copy(shared_data / "ai2thor5_dumps" / f"{name}_physics.json", folder)
    return folder


def _cover_the_floor(dumps: Path) -> None:
    path = dumps / f"{COVERING[0]}_physics.json"
    data = _load(path)
    floor = next(o for o in data.values() if o["objectType"] == "Floor")["axisAlignedBoundingBox"]
    box = data[COVERING[1]]["axisAlignedBoundingBox"]
    box["center"] = {**box["center"], "x": floor["center"]["x"], "z": floor["center"]["z"]}
    box["size"] = {**box["size"], "x": floor["size"]["x"] * 0.95, "z": floor["size"]["z"] * 0.95}
    _save(path, data)


def _without_floor(path: Path) -> None:
    data = _load(path)
    floor = {k for k, o in data.items() if o["objectType"] == "Floor"}
    for o in data.values():
        o["parentReceptacles"] = [p for p in o.get("parentReceptacles") or [] if p not in floor] or None
    _save(path, {k: o for k, o in data.items() if k not in floor})


def _acquire(root: Path, dumps: Path, **data: Any) -> dict[str, Any]:
    from stages.acquire import run

    run(StageContext(root=root, params={"data": {"source": "metadata_dir", "path": str(dumps), **data}}))
    summary: dict[str, Any] = json.loads((root / "data" / "scenes" / "summary.json").read_text())
    return summary


def test_a_receptacle_box_over_the_floor_is_an_outlier_and_cells_are_derived(dumps: Path, tmp_path: Path) -> None:
    _cover_the_floor(dumps)
    scenes = [d.scene for d in load_metadata_dir(dumps)]
    flagged = {(b.scene, b.object_id): b for b in box_outliers(scenes)}
    assert COVERING in flagged and flagged[COVERING].measure == "floor covered"
    assert flagged[COVERING].value == pytest.approx(0.95 * 0.95, abs=1e-6)
    # its type's median does not catch it: the other rules leave it alone
    assert all(b.measure == "floor covered" for k, b in flagged.items() if k == COVERING)
    summary = _acquire(tmp_path / "p", dumps, reachable="derive_all")
    assert summary["reachable_origin"]["counts"] == {"derived": 4} and "skipped_scenes" not in summary
    assert {"scene": COVERING[0], "object_id": COVERING[1]}.items() <= next(
        o for o in summary["box_outliers"]["objects"] if o["object_id"] == COVERING[1]).items()


def test_the_cause_of_underivable_cells_names_the_box() -> None:
    floor = obj("Floor|0", "Floor", (0, -0.05, 0), (4, 0.1, 3))
    # light switches on two walls: the room's bounds are the Floor box less the wall margin
    switches = [obj(f"LightSwitch|{k}", "LightSwitch", (x, 1.2, z), (0.05, 0.1, 0.05))
                for k, (x, z) in enumerate(((1.97, 1.47), (-1.97, -1.47)))]
    tub = obj("BathtubBasin|1", "BathtubBasin", (0, 0.3, 0), (3.4, 0.6, 2.4), receptacle=True)
    with pytest.raises(SceneDataError, match=r"scene FloorPlan419, field objects: no reachable cells derived: "
                                             r"the BathtubBasin box BathtubBasin\|1 covers 9\d% of the floor"):
        derive_cells([floor, *switches, tub], scene="FloorPlan419")


def test_an_underivable_scene_is_left_out_and_listed(dumps: Path, tmp_path: Path) -> None:
    _without_floor(dumps / "FloorPlan202_physics.json")
    summary = _acquire(tmp_path / "p", dumps, reachable="derive_all")
    assert summary["scenes"] == 3 and summary["reachable_origin"]["counts"] == {"derived": 3}
    assert list(summary["skipped_scenes"]) == ["FloorPlan202"]
    assert "no object of type Floor" in summary["skipped_scenes"]["FloorPlan202"]


def test_every_scene_underivable_is_an_error(dumps: Path, tmp_path: Path) -> None:
    for path in dumps.iterdir():
        _without_floor(path)
    with pytest.raises(SceneDataError, match=r"no scene left: the reachable cells of every scene could not be "
                                             r"derived \(FloorPlan1: no object of type Floor"):
        _acquire(tmp_path / "p", dumps, reachable="derive_all")
    assert not (tmp_path / "p" / "data").exists()


def test_a_misspelt_object_key_is_refused_with_file_and_field(dumps: Path) -> None:
    path = dumps / "FloorPlan2_physics.json"
    data = _load(path)
    for o in data.values():
        o["parentReceptacle"] = o.pop("parentReceptacles")
    _save(path, data)
    with pytest.raises(SceneDataError) as e:
        load_metadata_dir(dumps)
    msg = str(e.value)
    assert f"file {path}" in msg and "scene FloorPlan2" in msg and "field parentReceptacle:" in msg
    assert "did you mean 'parentReceptacles'?" in msg
    # the real keys (42 per object) pass: the same folder without the edited dump loads
    path.unlink()
    assert [d.scene.name for d in load_metadata_dir(dumps)] == ["FloorPlan1", "FloorPlan201", "FloorPlan202"]


def test_a_dump_without_any_parent_link_is_named_in_a_warning(dumps: Path, wheelhouse: Path, tmp_path: Path,
                                                             caplog: pytest.LogCaptureFixture) -> None:
    path = dumps / "FloorPlan201_physics.json"
    data = _load(path)
    for o in data.values():
        o["parentReceptacles"] = None
    _save(path, data)
    with caplog.at_level("WARNING"):
        _acquire(tmp_path / "p", dumps, wheelhouse=str(wheelhouse), cache_dir=str(tmp_path / "cache"))
    warned = [r.getMessage() for r in caplog.records if "no object lists parentReceptacles" in r.getMessage()]
    assert len(warned) == 1 and "scene FloorPlan201" in warned[0] and str(path) in warned[0]


@pytest.mark.slow
def test_unchanged_scene_tables_leave_the_stages_below_fresh(dumps: Path, wheelhouse: Path, tmp_path: Path) -> None:
    project = copy_checkout(tmp_path / "p")
    set_params(project, data={"source": "metadata_dir", "path": str(dumps), "scenes": ["FloorPlan1", "FloorPlan201"],
                              "wheelhouse": str(wheelhouse), "cache_dir": str(tmp_path / "cache")})
    code, out = run_in_process(project, "run", "visibility")
    assert code == 0, out
    tables = {p.name: p.read_bytes() for p in (project / "data" / "scenes").glob("*.parquet")}
    sight = project / "data" / "visibility" / "visibility.parquet"
    made = (sight.stat().st_ino, sight.stat().st_mtime_ns)
    # FloorPlans take their layouts under derive as under given: the tables are the same
    code, out = run_in_process(project, "run", "visibility", "-P", "data.reachable=derive")
    assert code == 0, out
    assert {p.name: p.read_bytes() for p in (project / "data" / "scenes").glob("*.parquet")} == tables
    summary = json.loads((project / "data" / "scenes" / "summary.json").read_text())
    assert summary["reachable"] == "derive"  # acquire reran and says so ...
    assert (sight.stat().st_ino, sight.stat().st_mtime_ns) == made  # ... and visibility did not
