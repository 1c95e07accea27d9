"""kg.graph on small relation tables written here and on RoboCSE's real THOR_U KB."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kg.graph.build import kg_from_openke, kg_from_relations
from kg.graph.config import KGConfig, KGInputError
from kg.graph.io import load_kg, read_relations, write_kg
from kg.graph.split import link_prediction_split
from tests.support.relations import random_table


def rows(*specs: tuple[str, str, str, str, str, int]) -> pd.DataFrame:
    """(head, relation, tail, scene, split, count) -> relation-table rows."""
    room = {"FloorPlan1": "Kitchen", "FloorPlan2": "Kitchen", "FloorPlan21": "Kitchen", "FloorPlan201": "LivingRoom"}
    return pd.DataFrame(
        [dict(head=h, relation=r, tail=t, scene=s, room_type=room[s], split=sp, count=c) for h, r, t, s, sp, c in specs]
    )


@pytest.fixture
def small_table() -> pd.DataFrame:
    return rows(
        ("Apple", "on", "CounterTop", "FloorPlan1", "train", 2),
        ("Apple", "on", "CounterTop", "FloorPlan2", "train", 1),
        ("Apple", "in", "Fridge", "FloorPlan2", "train", 1),
        ("Apple", "in", "Fridge", "FloorPlan21", "val", 5),  # val scene: not in the default KG
        ("Apple", "near", "Bread", "FloorPlan1", "train", 1),
        ("Bread", "near", "Apple", "FloorPlan1", "train", 1),
        ("Apple", "in_room", "Kitchen", "FloorPlan1", "train", 2),
        ("Apple", "in_room", "Kitchen", "FloorPlan2", "train", 2),
        ("Bread", "in_room", "Kitchen", "FloorPlan1", "train", 1),
        ("CounterTop", "in_room", "Kitchen", "FloorPlan1", "train", 1),
        ("Fridge", "in_room", "Kitchen", "FloorPlan2", "train", 1),
        ("Sofa", "in_room", "LivingRoom", "FloorPlan201", "train", 1),
        ("Pillow", "on", "Sofa", "FloorPlan201", "train", 3),
        ("Pillow", "in_room", "LivingRoom", "FloorPlan201", "train", 3),
    )


def test_aggregation_weights_support_and_p_tail(small_table: pd.DataFrame) -> None:
    kg = kg_from_relations(small_table, KGConfig(valid_fraction=0.0, test_fraction=0.0))
    df = kg.to_frame().set_index(["head", "relation", "tail"])
    assert df.loc[("Apple", "on", "CounterTop"), "weight"] == 3.0
    assert df.loc[("Apple", "on", "CounterTop"), "support"] == 2
    # the val-scene row is excluded: Apple in Fridge only from FloorPlan2
    assert df.loc[("Apple", "in", "Fridge"), "weight"] == 1.0
    assert df.loc[("Apple", "in_room", "Kitchen"), "p_tail"] == 1.0
    sums = kg.to_frame().groupby(["head", "relation"])["p_tail"].sum()
    np.testing.assert_allclose(sums.to_numpy(), 1.0)
    assert kg.entities[-2:] == ("Kitchen", "LivingRoom")
    assert dict(zip(kg.entities, kg.kinds))["Kitchen"] == "room"
    assert dict(zip(kg.entities, kg.kinds))["Sofa"] == "object"
    g = kg.graph
    assert g.number_of_edges() == len(kg.triples)
    assert g["Apple"]["CounterTop"]["on"]["support"] == 2
    assert g.nodes["LivingRoom"]["kind"] == "room"


def test_scene_splits_and_min_support(small_table: pd.DataFrame) -> None:
    all_kg = kg_from_relations(small_table, KGConfig(scene_splits=("train", "val"), valid_fraction=0, test_fraction=0))
    df = all_kg.to_frame().set_index(["head", "relation", "tail"])
    assert df.loc[("Apple", "in", "Fridge"), "weight"] == 6.0
    strict = kg_from_relations(small_table, KGConfig(min_support=2, valid_fraction=0, test_fraction=0))
    kept = set(map(tuple, strict.to_frame()[["head", "relation", "tail"]].to_numpy().tolist()))
    assert kept == {("Apple", "on", "CounterTop"), ("Apple", "in_room", "Kitchen")}
    assert strict.info["dropped_min_support"] == len(kg_from_relations(small_table, KGConfig()).triples) - 2
    only_on = kg_from_relations(small_table, KGConfig(relations=("on",), valid_fraction=0, test_fraction=0))
    assert only_on.relations == ("on",)


def test_bad_input_names_the_field(small_table: pd.DataFrame, tmp_path: Path) -> None:
    with pytest.raises(KGInputError, match="'count'"):
        kg_from_relations(small_table.assign(count=0), KGConfig())
    with pytest.raises(KGInputError, match="'split'"):
        kg_from_relations(small_table.assign(split="training"), KGConfig())
    with pytest.raises(KGInputError, match="scene_splits"):
        KGConfig(scene_splits=("valid",))
    with pytest.raises(KGInputError, match="quote"):
        KGConfig(relations=(True, "in"))  # type: ignore[arg-type]  # what YAML makes of an unquoted `on`
    path = tmp_path / "relations.parquet"
    small_table.drop(columns=["count"]).to_parquet(path)
    with pytest.raises(KGInputError, match=r"relations\.parquet.*count"):
        read_relations(path)


def test_split_is_seeded_symmetric_and_covers_entities() -> None:
    table = random_table()
    cfg = KGConfig(valid_fraction=0.15, test_fraction=0.15, seed=7)
    kg = kg_from_relations(table, cfg)
    again = kg_from_relations(table.sample(frac=1.0, random_state=3), cfg)  # row order must not matter
    assert (kg.split == again.split).all() and (kg.triples == again.triples).all()
    other = kg_from_relations(table, KGConfig(valid_fraction=0.15, test_fraction=0.15, seed=8))
    assert (kg.split != other.split).any()
    df = kg.to_frame()
    counts = df["split"].value_counts()
    assert counts["valid"] > 0.08 * len(df) and counts["test"] > 0.08 * len(df)
    near = df[df.relation == "near"].set_index(["head", "tail"])["split"]
    pairs = 0
    for (h, t), sp in near.items():
        if (t, h) in near.index:
            pairs += 1
            assert near[(t, h)] == sp, (h, t)
    assert pairs > 100
    train = df[df.split == "train"]
    assert set(kg.entities) == set(train["head"]) | set(train["tail"])
    assert set(kg.relations) == set(train["relation"])


def test_split_helper_moves_uncovered_triples_to_train() -> None:
    # entity 3 appears in one triple only: it can never be held out
    h = np.array([0, 1, 2, 0, 1, 2, 0, 2])
    r = np.zeros(8, dtype=int)
    t = np.array([1, 2, 0, 2, 0, 1, 3, 2])
    for seed in range(20):
        lab = link_prediction_split(h, r, t, 0.3, 0.3, seed)
        assert lab[6] == "train"


def test_write_load_roundtrip_and_determinism(small_table: pd.DataFrame, tmp_path: Path) -> None:
    kg = kg_from_relations(small_table, KGConfig(valid_fraction=0.2, test_fraction=0.2))
    metrics = write_kg(tmp_path / "a", kg)
    write_kg(tmp_path / "b", kg_from_relations(small_table, KGConfig(valid_fraction=0.2, test_fraction=0.2)))
    files = ("nodes.parquet", "triples.parquet", "kg.graphml", "metrics.json", "summary.json", "openke/train2id.txt",
             "openke/gt2id.txt")
    for name in files:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    back = load_kg(tmp_path / "a")
    assert back.entities == kg.entities and back.relations == kg.relations
    assert (back.triples == kg.triples).all() and (back.split == kg.split).all()
    np.testing.assert_array_equal(back.p_tail, kg.p_tail)
    assert metrics["edges"]["total"] == len(kg.triples)
    assert metrics["edges"]["by_relation"]["on"] == 2
    assert metrics["nodes"]["by_kind"] == {"object": 6, "room": 2}
    assert sum(metrics["edges"]["by_split"].values()) == len(kg.triples)
    import networkx as nx

    g = nx.read_graphml(tmp_path / "a" / "kg.graphml")
    assert g.number_of_edges() == len(kg.triples) and g.nodes["Kitchen"]["kind"] == "room"
    from kg.openke import read_openke

    ds = read_openke(tmp_path / "a" / "openke")
    assert ds.entities == list(kg.entities)
    assert sum(len(ds.triples[s]) for s in ("train", "valid", "test")) == len(kg.triples)
    np.testing.assert_array_equal(ds.triples["train"], kg.split_triples("train"))


def test_openke_source_real_thor_u(shared_data: Path) -> None:
    kg = kg_from_openke(shared_data / "robocse_thor_u")
    from kg.openke import read_openke

    ds = read_openke(shared_data / "robocse_thor_u")
    assert kg.entities == tuple(ds.entities) and len(kg.entities) == 210
    names = (shared_data / "spatialembeddings" / "graph_columns.tsv").read_text().split()
    assert set(names) == set(kg.entities)
    assert {sp: int((kg.split == sp).sum()) for sp in ("train", "valid", "test")} == {
        sp: len(ds.triples[sp]) for sp in ("train", "valid", "test")
    }
    own = {tuple(x) for x in ds.triples["test"].tolist()}
    assert {tuple(x) for x in kg.split_triples("test").tolist()} == own
    kinds = dict(zip(kg.entities, kg.kinds))
    assert kinds["kitchen.r"] == "room" and kinds["apple.o"] == "object" and kinds["countertop.l"] == "object"
    spatial = kg_from_openke(shared_data / "robocse_thor_u", relations=["ObjOnLoc", "ObjInLoc"])
    assert spatial.relations == ("ObjInLoc", "ObjOnLoc")
    with pytest.raises(KGInputError, match="relation2id"):
        kg_from_openke(shared_data / "robocse_thor_u", relations=["on"])
