"""Sight on the 120 real iTHOR scenes: fast caster vs the exact reference, the egg
rule, the broken-link scenes, and the `visibility` stage itself."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kg.vocabulary import query_types
from nav_eval.sight.agreement import agreement, sample_views
from nav_eval.sight.boxes import SceneBoxes, boxes_from_frame
from nav_eval.sight.occlusion import ancestors, hide_matrix
from nav_eval.sight.raycast import candidate_mask, cast_scene, cast_view_exact, scene_eyes
from nav_eval.sight.table import SCHEMA, SightParams

pytestmark = pytest.mark.slow
QUERY = list(query_types())
#: objects, reachable, scenes
Tables = tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]


@pytest.fixture(scope="module")
def tables(ithor_scenes: Path) -> Tables:
    return (pd.read_parquet(ithor_scenes / "objects.parquet"), pd.read_parquet(ithor_scenes / "reachable.parquet"),
            pd.read_parquet(ithor_scenes / "scenes.parquet"))


def scene_boxes(objects: pd.DataFrame, name: str) -> SceneBoxes:
    g = objects[objects["scene"] == name].sort_values("object_id", kind="stable").reset_index(drop=True)
    return boxes_from_frame(g)


def test_fast_agrees_with_exact_on_200_sampled_views(tables: Tables) -> None:
    objects, reachable, _ = tables
    views = sample_views(reachable, 200, seed=7)
    assert len({v[0] for v in views}) > 60  # spread over the scenes
    agr = agreement(objects, reachable, SightParams(), views)
    s = agr.summary()
    assert s["mean_jaccard_threshold"] >= 0.95
    assert s["mean_jaccard_seen"] >= 0.95
    assert s["area_max_abs_diff"] < 0.005
    # Same maths at the same resolution: only float ties at box edges may differ.
    assert s["identical_views"] >= 0.9 * len(views)


def test_fast_agrees_with_exact_with_oriented_boxes(tables: Tables) -> None:
    objects, reachable, _ = tables
    views = sample_views(reachable, 20, seed=11)
    s = agreement(objects, reachable, SightParams(use_obb=True), views).summary()
    assert s["mean_jaccard_threshold"] >= 0.95 and s["mean_jaccard_seen"] >= 0.95
    assert s["identical_views"] >= 18


def test_eggs_in_closed_fridges_never_seen_others_are(tables: Tables) -> None:
    objects, reachable, _ = tables
    eggs = objects[objects["object_type"] == "Egg"]
    assert len(eggs) == 30
    hidden: list[bool] = []
    free: list[bool] = []
    for name in sorted(eggs["scene"].unique()):
        boxes = scene_boxes(objects, name)
        closed = boxes.openable & ~boxes.is_open
        cells = reachable[reachable["scene"] == name][["x", "z"]].to_numpy()
        anc = ancestors(boxes)
        sight = cast_scene(boxes, cells, SightParams().camera, candidate_mask(boxes, QUERY))
        for i, t in enumerate(boxes.object_type):
            if t == "Egg":
                seen = bool(sight.counts[:, :, i].any())
                (hidden if any(closed[j] for j in anc[i]) else free).append(seen)
    assert len(hidden) == 17  # 17 of the 30 eggs are in a closed fridge
    assert not any(hidden)
    assert sum(free) >= len(free) - 1


def test_broken_link_scenes(tables: Tables) -> None:
    objects, reachable, _ = tables
    floors = objects[(objects["object_type"] == "Floor") & (objects["parent_ids"].map(len) > 0)]
    tables_on_chairs = objects[(objects["object_type"] == "DiningTable")
                               & objects["parent_ids"].map(lambda ps: any(p.startswith("Chair|") for p in ps))]
    assert len(floors) > 0 and len(tables_on_chairs) > 0
    names = sorted(set(floors["scene"]))[:2] + sorted(set(tables_on_chairs["scene"]))[:2]
    cam = SightParams().camera
    for name in names:
        boxes = scene_boxes(objects, name)
        anc = ancestors(boxes)
        floor = boxes.object_type.index("Floor")
        floor_parents = {boxes.object_id.index(p) for p in boxes.parent_ids[floor] if p in boxes.object_id}
        cut = 0
        for i, a in enumerate(anc):
            assert set(a) == direct_chain(boxes, i, floor)  # never through the Floor; cycles end
            cut += bool(floor in a and floor_parents - a)
        if name in set(floors["scene"]):
            assert cut > 0  # objects on the Floor do not inherit its (closed cabinet) parents
        cells = reachable[reachable["scene"] == name][["x", "z"]].to_numpy()
        cand = candidate_mask(boxes, QUERY)
        sight = cast_scene(boxes, cells[::7], cam, cand)
        hide = hide_matrix(boxes)
        for c in range(0, len(cells[::7]), max(1, len(cells[::7]) // 2)):
            eye = scene_eyes(boxes, cells[::7][c:c + 1], cam)[0]
            exact = cast_view_exact(boxes, eye, 0.0, cam, cand, hide)
            np.testing.assert_array_equal(sight.counts[c, 0] > 0, exact.counts > 0)


def boxes_direct(boxes: SceneBoxes, i: int) -> set[int]:
    index = {o: k for k, o in enumerate(boxes.object_id)}
    return {index[p] for p in boxes.parent_ids[i] if p in index}


def direct_chain(boxes: SceneBoxes, i: int, floor: int) -> set[int]:
    """Ancestors of i reachable without passing through the Floor (the Floor has none)."""
    seen: set[int] = set()
    stack = [] if i == floor else [i]
    while stack:
        k = stack.pop()
        for p in boxes_direct(boxes, k):
            if p not in seen:
                seen.add(p)
                if p != floor:
                    stack.append(p)
    return seen


def test_visibility_stage_on_real_scenes(tables: Tables, ithor_scenes: Path, tmp_path: Path) -> None:
    import yaml

    from pipeline.stage import StageContext
    from stages.visibility import run

    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "scenes").symlink_to(ithor_scenes)
    params = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    names = ["FloorPlan1", "FloorPlan212", "FloorPlan305", "FloorPlan430"]
    params["sight"]["scenes"] = names
    run(StageContext(root=tmp_path, params=params))
    out = tmp_path / "data" / "visibility"
    table = pq.read_table(out / "visibility.parquet")
    assert table.schema.equals(SCHEMA)
    df = table.to_pandas()
    assert sorted(df["scene"].unique()) == sorted(names)
    key = list(zip(df["scene"], df["cell"], df["view"], df["object_id"]))
    assert key == sorted(key) and len(set(key)) == len(key)
    assert df["object_type"].isin(QUERY).all()
    assert (df["visible_pixels"] >= 1).all() and ((df["area_fraction"] > 0) & (df["area_fraction"] <= 1)).all()
    assert set(df["view"]) == {0, 1, 2, 3}
    objects, reachable, _ = tables
    n_cells = reachable[reachable["scene"].isin(names)].groupby("scene").size()
    assert (df.groupby("scene")["cell"].max() < n_cells).all()
    metrics = json.loads((out / "summary.json").read_text())
    assert metrics["views"] == 4 * int(n_cells.sum())
    assert json.loads((out / "metrics.json").read_text())["views"] == metrics["views"]  # the DVC headline
    assert set(metrics["per_room_type"]) == {"Kitchen", "LivingRoom", "Bedroom", "Bathroom"}
    for room in metrics["per_room_type"].values():
        assert 0 < room["visible_above_threshold"] <= room["seen_any_pixel"] <= room["query_objects"]
    # Deterministic: a second run writes the same bytes.
    first = (out / "visibility.parquet").read_bytes()
    run(StageContext(root=tmp_path, params=params))
    assert (out / "visibility.parquet").read_bytes() == first
