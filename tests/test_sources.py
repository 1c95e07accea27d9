"""Scene sources: wheel fetching (cache, checksum, offline errors), metadata_dir and
procthor sources, and the acquire stage on each."""
from __future__ import annotations

import gzip
import io
import json
import os
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from kg.files import sha256_file
from kg.scenes.mapping import check_mapping
from kg.scenes.model import SceneDataError
from kg.scenes.tables import load_scenes
from kg.scenes.validation import validate_scene
from kg.sources.wheels import ALFWORLD, PROCTHOR, WheelFetchError, fetch_wheel
from pipeline.stage import StageContext
from tests.support.scenes import raw_object

NO_REGISTRY = {"PIP_CONFIG_FILE": os.devnull, "PIP_INDEX_URL": "http://127.0.0.1:9/simple", "PIP_FIND_LINKS": ""}


@pytest.fixture
def no_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    """pip sees no config file, no find-links, and an index URL nobody listens on."""
    for k, v in NO_REGISTRY.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("PIP_EXTRA_INDEX_URL", raising=False)


def test_fetch_from_wheelhouse_then_cache_hit(wheelhouse: Path, tmp_path: Path, no_registry: None) -> None:
    cache = tmp_path / "cache"
    got = fetch_wheel(ALFWORLD, cache_dir=cache, wheelhouse=wheelhouse)
    assert got == cache / ALFWORLD.filename and sha256_file(got) == ALFWORLD.sha256
    # a verified cached copy is used with no source at all
    t0 = time.perf_counter()
    again = fetch_wheel(ALFWORLD, cache_dir=cache, wheelhouse=tmp_path / "nowhere", offline=True)
    assert again == got and time.perf_counter() - t0 < 1.0
    assert [p.name for p in cache.iterdir()] == [ALFWORLD.filename]  # no temp leftovers


def test_corrupt_cache_and_wheelhouse_are_rejected(wheelhouse: Path, tmp_path: Path, no_registry: None) -> None:
    bad_house = tmp_path / "house"
    bad_house.mkdir()
    src = wheelhouse / ALFWORLD.filename
    data = bytearray(src.read_bytes())
    data[-100] ^= 0xFF
    (bad_house / ALFWORLD.filename).write_bytes(bytes(data))
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / ALFWORLD.filename).write_bytes(bytes(data))  # a corrupt cached copy is not trusted
    with pytest.raises(WheelFetchError, match="sha256") as e:
        fetch_wheel(ALFWORLD, cache_dir=cache, wheelhouse=bad_house)
    assert ALFWORLD.sha256 in str(e.value)
    # the good wheelhouse repairs the cache
    assert sha256_file(fetch_wheel(ALFWORLD, cache_dir=cache, wheelhouse=wheelhouse)) == ALFWORLD.sha256


def test_registry_unreachable_and_no_local_copy(tmp_path: Path, no_registry: None) -> None:
    with pytest.raises(WheelFetchError) as e:
        fetch_wheel(PROCTHOR, cache_dir=tmp_path / "cache", wheelhouse=None)
    msg = str(e.value)
    assert "procthor==0.0.1.dev2" in msg and "package registry" in msg and "wheelhouse" in msg
    with pytest.raises(WheelFetchError, match="offline and no local wheel folder"):
        fetch_wheel(PROCTHOR, cache_dir=tmp_path / "cache", offline=True)


def test_pip_find_links_env_is_honoured(
    wheelhouse: Path, tmp_path: Path, no_registry: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PIP_FIND_LINKS", str(wheelhouse))
    got = fetch_wheel(ALFWORLD, cache_dir=tmp_path / "c", wheelhouse=None)
    assert sha256_file(got) == ALFWORLD.sha256


# --------------------------------------------------------------------------- metadata_dir


def _ithor_dump(wheelhouse: Path) -> Any:
    with zipfile.ZipFile(wheelhouse / PROCTHOR.filename) as z:
        return json.loads(z.read("procthor/databases/ai2thor-object-metadata.json"))


def _layout(wheelhouse: Path, n: int) -> np.ndarray:
    with zipfile.ZipFile(wheelhouse / ALFWORLD.filename) as z:
        layout: np.ndarray = np.load(io.BytesIO(z.read(f"alfworld/gen/layouts/FloorPlan{n}-layout.npy")))
        return layout


@pytest.mark.slow
def test_metadata_dir_matches_ithor(wheelhouse: Path, ithor_scenes: Path, tmp_path: Path) -> None:
    """Real event.metadata object lists written as dumps the way a user would, read
    back through the metadata_dir source: same scenes as acquire's ithor source."""
    dump = _ithor_dump(wheelhouse)
    folder = tmp_path / "dumps"
    folder.mkdir()
    picks = [("kitchens", 0, 1), ("living_rooms", 22, 223), ("bathrooms", 29, 430)]
    for key, i, n in picks:
        cells = [{"x": float(x), "y": 0.9, "z": float(z)} for x, z in _layout(wheelhouse, n)]
        meta = {"objects": dump[key][i], "reachablePositions": cells}
        if n == 223:  # name from a field, gzipped, wrapped as {"metadata": ...}
            with gzip.open(folder / "some-dump.json.gz", "wt") as f:
                json.dump({"metadata": {**meta, "sceneName": f"FloorPlan{n}"}}, f)
        else:
            (folder / f"FloorPlan{n}.json").write_text(json.dumps(meta))
    root = tmp_path / "proj"
    from stages.acquire import run

    run(StageContext(root=root, params={"data": {"source": "metadata_dir", "path": str(folder)}}))
    mine = load_scenes(root / "data" / "scenes")
    ref = {s.name: s for s in load_scenes(ithor_scenes)}
    assert [s.name for s in mine] == ["FloorPlan1", "FloorPlan223", "FloorPlan430"]
    assert [s.split for s in mine] == ["train", "val", "test"]
    assert [s.room_type for s in mine] == ["Kitchen", "LivingRoom", "Bathroom"]
    for s in mine:
        r = ref[s.name]
        assert s.objects == r.objects
        assert np.array_equal(s.reachable, r.reachable)
        assert s.source == "metadata_dir"


def _write(folder: Path, name: str, meta: dict[str, Any]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(meta))


def test_metadata_dir_room_type_field_and_errors(tmp_path: Path) -> None:
    from kg.sources.metadata_dir import load_metadata_dir

    _write(tmp_path / "a", "house_a.json", {"roomType": "living room", "objects": [raw_object()]})
    _write(tmp_path / "a", "house_b.json", {"roomType": "LivingRoom", "split": "test", "objects": [raw_object()]})
    scenes = [d.scene for d in load_metadata_dir(tmp_path / "a")]
    assert [(s.name, s.room_type, s.split) for s in scenes] == [
        ("house_a", "LivingRoom", "train"), ("house_b", "LivingRoom", "test")]
    assert scenes[0].reachable.shape == (0, 2)

    _write(tmp_path / "b", "x.json", {"roomType": "Garage", "objects": [raw_object()]})
    with pytest.raises(SceneDataError, match=r"x\.json, scene x, field roomType: unknown room type 'Garage'"):
        load_metadata_dir(tmp_path / "b")

    pos = {"x": 0, "y": float("nan"), "z": 0}
    _write(tmp_path / "c", "FloorPlan5.json", {"objects": [raw_object(position=pos)]})
    with pytest.raises(SceneDataError, match=r"FloorPlan5\.json, scene FloorPlan5, object Mug\|1, field position\.y"):
        load_metadata_dir(tmp_path / "c")

    bad = raw_object()
    del bad["axisAlignedBoundingBox"]
    _write(tmp_path / "d", "FloorPlan6.json", {"objects": [bad]})
    with pytest.raises(SceneDataError, match=r"object Mug\|1, field axisAlignedBoundingBox"):
        load_metadata_dir(tmp_path / "d")


def test_acquire_validates_and_writes_nothing_on_bad_input(tmp_path: Path) -> None:
    from stages.acquire import run

    _write(tmp_path / "dumps", "FloorPlan7.json", {"objects": [raw_object(), raw_object()]})  # duplicate id
    root = tmp_path / "proj"
    with pytest.raises(SceneDataError, match=r"scene FloorPlan7, object Mug\|1, field object_id: duplicate"):
        run(StageContext(root=root, params={"data": {"source": "metadata_dir", "path": str(tmp_path / "dumps")}}))
    assert not (root / "data" / "scenes").exists()


# --------------------------------------------------------------------------- procthor


def test_procthor_rasterise_and_boxes() -> None:
    from kg.sources.procthor_geometry import rasterise_floor, rotated_box

    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], dtype=float)
    free = rasterise_floor(square, [], 0.25, agent_radius=0.2)
    # lattice points 0.25..1.75 on both axes (0 and 2 are closer than 0.2 to a wall)
    assert len(free) == 49 and free.min() == 0.25 and free.max() == 1.75
    blocked = rasterise_floor(square, [(1.0, 1.0, 0.2, 0.04, 0.0)], 0.25, agent_radius=0.2)
    gone = {tuple(p) for p in free} - {tuple(p) for p in blocked}
    assert gone == {(x, 1.0) for x in (0.75, 1.0, 1.25)}
    rotated = rasterise_floor(square, [(1.0, 1.0, 0.2, 0.04, 90.0)], 0.25, agent_radius=0.2)
    assert {tuple(p) for p in free} - {tuple(p) for p in rotated} == {(1.0, z) for z in (0.75, 1.0, 1.25)}
    aabb, corners = rotated_box((0, 0.5, 0), (2.0, 1.0, 0.5), 90.0)
    assert aabb == pytest.approx((0.5, 1.0, 2.0))
    pts = np.array(corners)
    assert np.ptp(pts[:, 0]) == pytest.approx(0.5) and np.ptp(pts[:, 2]) == pytest.approx(2.0)


@pytest.mark.slow
def test_procthor_1k(shared_data: Path, wheelhouse: Path, tmp_path: Path) -> None:
    from kg.relations.config import ExtractOptions
    from kg.relations.extract import extract_relations
    from stages.acquire import run

    root = tmp_path / "proj"
    params = {"data": {"source": "procthor", "path": str(shared_data / "procthor_1k"), "wheelhouse": str(wheelhouse),
                       "cache_dir": str(tmp_path / "cache"), "max_houses": None, "grid_size": 0.25}}
    run(StageContext(root=root, params=params))
    scenes = load_scenes(root / "data" / "scenes")
    assert len(scenes) == 600
    rooms = {s.room_type for s in scenes}
    assert rooms == {"Kitchen", "LivingRoom", "Bedroom"}
    assert {s.split for s in scenes if s.name.startswith("train-")} == {"train"}
    assert {s.split for s in scenes if s.name.startswith("val-")} == {"val"}
    for s in scenes:
        validate_scene(s)
        assert len(s.reachable) > 0
        assert sum(o.object_type == "Floor" for o in s.objects) == 1
        # cells on the 0.25 m lattice
        assert np.allclose(s.reachable / 0.25, np.round(s.reachable / 0.25))
    # the rasterised cells are real free space: pickupables are near them
    assert check_mapping(scenes, min_fraction=0.95).ok
    res = extract_relations(scenes, ExtractOptions())
    trip = {(h, r, t) for h, r, t in zip(*(res.table.column(c).to_pylist() for c in ("head", "relation", "tail")))}
    assert ("Egg", "in", "Fridge") in trip and ("Television", "on", "TVStand") in trip
    # max_houses limits, deterministically
    params["data"]["max_houses"] = 25
    run(StageContext(root=tmp_path / "p2", params=params))
    assert pq.read_table(tmp_path / "p2" / "data" / "scenes" / "scenes.parquet").num_rows == 25
