"""The `spatial` model: distance statistics, the fit, the KG fallback, the
intrinsic check, and the `train_spatial` stage on hand-made and on the real iTHOR scenes."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from kg.errors import InputError
from kg.scenes.model import Scene
from kg.scenes.tables import write_scenes
from models.spatial.config import SpatialConfig
from models.spatial.fallback import FITTED, KG, RANDOM, complete
from models.spatial.fit import cosine_targets, fit
from models.spatial.intrinsic import MeasuredPairs, spearman_check
from models.spatial.stats import SceneDistances, aggregate, type_box_gaps
from models.vectors import read_vectors
from nav_eval.core.geodesics import type_geodesics
from pipeline.stage import StageContext
from stages.params_schema import default_params
from tests.support.scenes import obj, scene

OUT = "artifacts/models/spatial"
FILES = ("vectors.parquet", "pairs.parquet", "summary.json", "metrics.json", "intrinsic.json")


def params() -> dict:
    return default_params()


def unit_rows(vectors: np.ndarray) -> np.ndarray:
    v = np.asarray(vectors, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# --------------------------------------------------------------------------- statistics

def test_geodesics_walk_around_a_wall_and_not_across_components() -> None:
    # A U-shaped corridor: x in 0..4 at z = 0 and z = 1, joined at x = 4 only.
    cells = [(x * 0.25, 0.0) for x in range(17)] + [(x * 0.25, 1.0) for x in range(17)]
    cells += [(4.0, z * 0.25) for z in (1, 2, 3)]
    cells += [(9.0, 9.0)]  # an island
    geo = type_geodesics(np.array(cells), ["A", "B", "B", "C"], np.array([[0, 0], [0, 1.0], [0.5, 1.0], [9, 9]]), 0.25)
    assert geo.types == ("A", "B", "C")
    # A -> the nearer B (x = 0.5) goes round the U: 4 m out, 1 m across, 3.5 m back.
    assert geo.dist[0, 1] == pytest.approx(8.5)
    assert geo.dist[1, 0] == geo.dist[0, 1]
    assert geo.dist[1, 1] == pytest.approx(0.5)  # the two Bs, distinct instances
    assert np.isinf(geo.dist[0, 0]) and np.isinf(geo.dist[0, 2])  # one A; C on the island


def test_box_gaps_are_surface_to_surface_minima() -> None:
    types, gap = type_box_gaps(
        ["Mug", "Table", "Mug"],
        np.array([[0, 1.05, 0], [0, 0.5, 0], [3.0, 1.05, 0]]),
        np.array([[0.1, 0.1, 0.1], [1.0, 1.0, 1.0], [0.1, 0.1, 0.1]]),
    )
    assert types == ("Mug", "Table")
    assert gap[0, 1] == pytest.approx(0.0)  # the first mug rests on the table
    assert gap[0, 0] == pytest.approx(2.9)  # mug to mug
    assert np.isinf(gap[1, 1])


def test_aggregate_is_the_mean_of_per_scene_minima() -> None:
    inf = np.inf
    s1 = SceneDistances("S1", "train", ("A", "B"), np.array([[inf, 1.0], [1.0, inf]]),
                        np.array([[inf, 2.0], [2.0, inf]]))
    s2 = SceneDistances("S2", "train", ("A", "B", "C"), np.full((3, 3), 3.0), np.full((3, 3), inf))
    st = aggregate([s1, s2])
    assert st.types == ("A", "B", "C") and st.type_scenes.tolist() == [2, 2, 1]
    assert st.cooccur[0, 1] == 2 and st.cooccur[0, 2] == 1 and st.cooccur[0, 0] == 0
    assert st.mean["gap"][0, 1] == pytest.approx(2.0)
    assert st.mean["geodesic"][0, 1] == pytest.approx(2.0) and st.count["geodesic"][0, 1] == 1
    assert np.isnan(st.mean["geodesic"][0, 2])  # never connected
    with pytest.raises(InputError, match="S3"):
        SceneDistances("S3", "train", ("B", "A"), np.zeros((2, 2)), np.zeros((2, 2)))


# --------------------------------------------------------------------------- model

def test_config_names_the_bad_key() -> None:
    with pytest.raises(InputError, match="spatial: unknown key.*'dims'"):
        SpatialConfig.from_params({"dims": 3}, seed=1)
    with pytest.raises(InputError, match="spatial.method"):
        SpatialConfig.from_params({"method": "mds"}, seed=1)
    assert SpatialConfig.from_params(params()["spatial"], seed=33) == SpatialConfig(seed=33)


def test_cosine_targets_fall_from_one_to_minus_one() -> None:
    cfg = SpatialConfig()
    d = np.array([0.0, 1.0, 5.0, cfg.far_distance, 50.0])
    t = cosine_targets(-np.log1p(d / cfg.offset), cfg)
    assert t[0] == 1.0 and t[3] == pytest.approx(-1.0) and t[4] == -1.0
    assert np.all(np.diff(t) <= 0)


def test_fit_follows_a_one_dimensional_layout() -> None:
    # Types on a line, 1 m apart, in every one of 12 scenes: cosine must fall with distance.
    names = tuple(f"T{k}" for k in range(8))
    pos = np.arange(8.0)
    d = np.abs(pos[:, None] - pos[None, :])
    np.fill_diagonal(d, np.inf)
    stats = aggregate([SceneDistances(f"S{k}", "train", names, d, d) for k in range(12)])
    for method in ("cosine", "glove"):
        res = fit(stats, SpatialConfig(dim=4, method=method))
        cos = unit_rows(res.vectors) @ unit_rows(res.vectors).T
        assert res.types == names
        assert cos[0, 1] > cos[0, 3] > cos[0, 7], method
    res = fit(stats, SpatialConfig(dim=4))
    assert res.converged and np.allclose(np.linalg.norm(res.vectors, axis=1), 1.0)


def test_fallback_uses_the_kg_neighbourhood_then_a_seeded_direction() -> None:
    fitted = np.array([[1.0, 0.0], [0.0, 1.0]])
    edges = [("Apple", "in_room", "Kitchen"), ("Mug", "in_room", "Kitchen"), ("Kitchen", "x", "Hall")]
    ents = ["Apple", "Mug", "Kitchen", "Hall", "Ghost", "mug.o"]
    got = complete(ents, ["Apple", "Mug"], fitted, [(h, t, 1.0) for h, _, t in edges], seed=7)
    assert got.source == [FITTED, FITTED, KG, KG, RANDOM, FITTED]
    assert np.allclose(got.vectors[2], [np.sqrt(0.5), np.sqrt(0.5)])  # mean of its types, unit norm
    assert np.allclose(got.vectors[3], got.vectors[2])  # second round: through Kitchen
    assert np.allclose(got.vectors[5], fitted[1])  # RoboCSE name matched by its stem
    assert np.linalg.norm(got.vectors, axis=1).min() > 0.99
    again = complete(ents, ["Apple", "Mug"], fitted, [(h, t, 1.0) for h, _, t in edges], seed=7)
    assert np.array_equal(again.vectors, got.vectors)
    other = complete(ents, ["Apple", "Mug"], fitted, [(h, t, 1.0) for h, _, t in edges], seed=8)
    assert not np.array_equal(other.vectors[4], got.vectors[4])


def test_spearman_check_compares_models_on_common_pairs() -> None:
    pairs = MeasuredPairs(["A", "A", "A", "B"], ["B", "C", "D", "C"], np.array([1.0, 2.0, 3.0, 4.0]),
                          np.ones(4, dtype=np.int64))
    angle = np.array([0.0, 0.3, 0.7, 1.2])  # cos(A, x) falls with distance
    good = (["A", "B", "C", "D"], np.stack([np.cos(angle), np.sin(angle)], axis=1))
    partial = (["a", "b", "c"], good[1][:3])  # lacks D; names resolve case-insensitively
    check = spearman_check({"good": good, "partial": partial}, pairs, min_partners=3)
    assert check["measured_pairs"] == 4 and check["common_pairs"] == 3
    assert check["models"]["good"]["own"]["pairs"] == 4
    assert check["models"]["good"]["common"]["pairs"] == 3
    assert check["models"]["good"]["own"]["per_query_spearman"] == pytest.approx(-1.0)
    assert check["models"]["partial"]["own"]["pairs"] == 3


# --------------------------------------------------------------------------- the stage, hand-made scenes

CORRIDOR = tuple((x * 0.25, z * 0.25) for x in range(25) for z in range(3))  # 6 m x 0.5 m


def near_far_scene(name: str, shift: float, swap: bool = False) -> Scene:
    """B always sits next to A and C at the far end (``swap``: the other way round);
    D and E wander; every object on the floor of a 6 m corridor."""
    a, near, far = 0.3 + shift, 0.6 + shift, 5.6 - shift
    b_x, c_x = (far, near) if swap else (near, far)
    size = (0.2, 0.2, 0.2)
    return scene([
        obj("Floor|1", "Floor", (3.0, -0.05, 0.25), (6.5, 0.1, 1.0)),
        obj("A|1", "Apple", (a, 0.1, 0.25), size),
        obj("B|1", "Bowl", (b_x, 0.1, 0.25), size),
        obj("C|1", "Candle", (c_x, 0.1, 0.25), size),
        obj("D|1", "Dumbbell", (1.5 + 2 * shift, 0.1, 0.0), size),
        obj("E|1", "Egg", (4.0 - 2 * shift, 0.1, 0.5), size),
    ], name=name, room="Kitchen", cells=CORRIDOR)


def hand_made_project(root: Path, val_scene: bool = False) -> Path:
    scenes = [near_far_scene(f"FloorPlan{k}", 0.1 * k) for k in range(1, 7)]
    if val_scene:  # FloorPlan21 is a val scene: it says the opposite
        scenes.append(near_far_scene("FloorPlan21", 0.2, swap=True))
    write_scenes(scenes, root / "data/scenes")
    import stages.build_kg
    import stages.extract

    p = params()
    stages.extract.run(StageContext(root=root, params=p))
    stages.build_kg.run(StageContext(root=root, params=p))
    return root


def run_spatial(root: Path, **spatial: object) -> dict:
    import stages.train_spatial

    p = params()
    p["spatial"].update(spatial)
    stages.train_spatial.run(StageContext(root=root, params=p))
    summary = json.loads((root / OUT / "summary.json").read_text())
    # metrics.json (what `dvc metrics show` lists) is the summary's few headline figures
    headline = json.loads((root / OUT / "metrics.json").read_text())
    assert headline == stages.train_spatial.headline(summary)
    assert headline["heldout_spearman"] == summary["heldout_spearman"] and "train" not in headline
    return summary


def similarity(root: Path, a: str, b: str) -> float:
    ev = read_vectors(root / OUT / "vectors.parquet")
    u = unit_rows(ev.vectors)
    return float(u[ev.entities.index(a)] @ u[ev.entities.index(b)])


@pytest.mark.parametrize("distance", ["geodesic", "gap"])
def test_next_to_is_more_similar_than_far_away(tmp_path: Path, distance: str) -> None:
    root = hand_made_project(tmp_path)
    metrics = run_spatial(root, distance=distance)
    assert similarity(root, "Apple", "Bowl") > similarity(root, "Apple", "Candle")
    assert metrics["train"]["scenes"] == 6 and metrics["train"]["types"] == 5
    ev = read_vectors(root / OUT / "vectors.parquet")
    nodes = pd.read_parquet(root / "data/kg/nodes.parquet")
    assert ev.entities == nodes["entity"].tolist() and ev.dim == 25
    assert np.linalg.norm(ev.vectors, axis=1).min() > 0.5  # Floor and Kitchen too: none at zero
    assert metrics["vectors"]["kg_neighbourhood"] == 2  # Floor (excluded) and Kitchen
    assert ev.metadata["model"] == "spatial" and ev.metadata["params"]["distance"] == distance
    pairs = pd.read_parquet(root / OUT / "pairs.parquet")
    ab = pairs[(pairs.type_a == "Apple") & (pairs.type_b == "Bowl")].iloc[0]
    assert ab["group"] == "train" and ab["scenes"] == 6 and ab["mean_min_geodesic"] <= 0.5


def test_only_training_scenes_shape_the_vectors(tmp_path: Path) -> None:
    """A val scene with the opposite layout changes the held-out check, never the vectors."""
    without = hand_made_project(tmp_path / "a")
    with_val = hand_made_project(tmp_path / "b", val_scene=True)
    m_without, m_with = run_spatial(without), run_spatial(with_val)
    assert (without / OUT / "vectors.parquet").read_bytes() == (with_val / OUT / "vectors.parquet").read_bytes()
    assert m_without["heldout"]["scenes"] == 0 and m_with["heldout"]["scenes"] == 1
    assert m_with["heldout"]["pairs_measured"] == 10
    # On the val scene (B far, C near) the model ranks the wrong way round.
    assert m_with["heldout_spearman"]["spatial"] > 0


def test_stage_is_deterministic_and_names_a_bad_split(tmp_path: Path) -> None:
    root = hand_made_project(tmp_path / "a", val_scene=True)
    run_spatial(root)
    first = {f: (root / OUT / f).read_bytes() for f in FILES}
    shutil.rmtree(root / OUT)
    run_spatial(root)
    assert {f: (root / OUT / f).read_bytes() for f in FILES} == first
    import stages.train_spatial

    p = params()
    p["kg"]["scene_splits"] = ["test"]
    with pytest.raises(InputError, match="kg.scene_splits"):
        stages.train_spatial.run(StageContext(root=root, params=p))


# --------------------------------------------------------------------------- the stage, real scenes

@pytest.mark.slow
def test_real_ithor_spatial(tmp_path: Path, ithor_relations: Path, ithor_scenes: Path) -> None:
    """All 120 scenes: held-out closeness is predicted far better than chance, byte-identical
    on a rerun, and leaving a val scene out changes nothing of the vectors."""
    import stages.build_kg

    (tmp_path / "data").mkdir()
    (tmp_path / "data/relations").symlink_to(ithor_relations)
    (tmp_path / "data/scenes").symlink_to(ithor_scenes)
    stages.build_kg.run(StageContext(root=tmp_path, params=params()))
    metrics = run_spatial(tmp_path)
    assert metrics["train"]["scenes"] == 80 and metrics["heldout"]["scenes"] == 40
    assert metrics["vectors"]["seeded_random"] == 0
    assert metrics["heldout_spearman"]["spatial"] < -0.3  # closer pairs are more similar
    assert metrics["heldout_spearman"]["glove50"] is not None
    first = {f: (tmp_path / OUT / f).read_bytes() for f in FILES}
    run_spatial(tmp_path)
    assert {f: (tmp_path / OUT / f).read_bytes() for f in FILES} == first

    # The same project without FloorPlan21 (a val scene): same KG, same vectors.
    import stages.extract

    other = tmp_path / "other"
    (other / "data/scenes").mkdir(parents=True)
    for name in ("scenes", "objects", "reachable"):
        table = pq.read_table(ithor_scenes / f"{name}.parquet")
        keep = pc.not_equal(table.column("scene"), "FloorPlan21")
        pq.write_table(table.filter(keep), other / f"data/scenes/{name}.parquet")
    stages.extract.run(StageContext(root=other, params=params()))
    stages.build_kg.run(StageContext(root=other, params=params()))
    assert (other / "data/kg/triples.parquet").read_bytes() == (tmp_path / "data/kg/triples.parquet").read_bytes()
    m_other = run_spatial(other)
    assert m_other["heldout"]["scenes"] == 39
    assert (other / OUT / "vectors.parquet").read_bytes() == first["vectors.parquet"]
