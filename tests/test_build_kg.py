"""Stage `build_kg` run directly (no engine) on a relation table written here and on THOR_U."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from kg.graph.config import KGInputError
from kg.graph.io import load_kg
from pipeline.stage import StageContext
from stages.build_kg import run
from stages.params_schema import default_params
from tests.support.relations import random_table

ROOT = Path(__file__).resolve().parents[1]


def params(**kg: Any) -> dict[str, Any]:
    p: dict[str, Any] = default_params()
    p["kg"].update(kg)
    return p


def write_relations(root: Path, df: pd.DataFrame) -> None:
    (root / "data/relations").mkdir(parents=True)
    df.to_parquet(root / "data/relations/relations.parquet")


def test_stage_from_relations(tmp_path: Path) -> None:
    table = random_table(n_types=30, n_scenes=6)
    table.loc[table.scene == "FloorPlan6", "split"] = "test"
    write_relations(tmp_path, table)
    run(StageContext(root=tmp_path, params=params()))
    out = tmp_path / "data/kg"
    for name in ("nodes.parquet", "triples.parquet", "kg.graphml", "metrics.json", "summary.json",
                 "openke/entity2id.txt", "openke/relation2id.txt", "openke/train2id.txt", "openke/valid2id.txt",
                 "openke/test2id.txt"):
        assert (out / name).exists(), name
    kg = load_kg(out)
    nodes = pd.read_parquet(out / "nodes.parquet")
    assert list(nodes.columns) == ["entity", "kind", "degree"]
    np.testing.assert_array_equal(nodes["degree"].to_numpy(), kg.degrees())
    triples = pd.read_parquet(out / "triples.parquet")
    assert list(triples.columns) == ["head", "relation", "tail", "weight", "support", "p_tail", "split"]
    # only the five train scenes: no triple has support above 5
    assert triples["support"].max() <= 5
    m = json.loads((out / "summary.json").read_text())
    assert m["scenes_used"] == 5 and m["nodes"]["by_kind"]["room"] == 1
    first = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    run(StageContext(root=tmp_path, params=params()))
    assert first == {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}


def test_stage_writes_to_the_engine_temp_path(tmp_path: Path) -> None:
    write_relations(tmp_path, random_table(n_types=10, n_scenes=2))
    tmp_out = tmp_path / "tmp-out" / "kg"
    run(StageContext(root=tmp_path, params=params(), out_paths={"data/kg/": tmp_out}))
    assert (tmp_out / "triples.parquet").exists() and not (tmp_path / "data/kg").exists()


def test_stage_bad_params(tmp_path: Path) -> None:
    write_relations(tmp_path, random_table(n_types=10, n_scenes=2))
    with pytest.raises(KGInputError, match="kg.source"):
        run(StageContext(root=tmp_path, params=params(source="neo4j")))
    with pytest.raises(KGInputError, match="kg.openke_path"):
        run(StageContext(root=tmp_path, params=params(source="openke", openke_path=None)))
    with pytest.raises(KGInputError, match="relations.parquet"):
        run(StageContext(root=tmp_path / "nowhere", params=params()))


def test_stage_from_openke(tmp_path: Path, shared_data: Path) -> None:
    run(StageContext(root=tmp_path, params=params(source="openke", openke_path=str(shared_data / "robocse_thor_u"))))
    kg = load_kg(tmp_path / "data/kg")
    assert kg.source == "openke" and len(kg.entities) == 210 and len(kg.triples) == 1964
    gt = (tmp_path / "data/kg/openke/gt2id.txt").read_text().splitlines()
    assert gt[0] == "1964"


def test_params_yaml_relations_are_strings() -> None:
    rels = default_params()["kg"]["relations"]
    assert rels == ["on", "in", "near", "in_room"]


@pytest.mark.slow
def test_stage_on_real_ithor_relations(tmp_path: Path, ithor_relations: Path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "data/relations").symlink_to(ithor_relations)
    run(StageContext(root=tmp_path, params=params()))
    kg = load_kg(tmp_path / "data/kg")
    m = json.loads((tmp_path / "data/kg/summary.json").read_text())
    assert m["scenes_used"] == 80  # 4 room types x 20 train scenes
    assert set(kg.relations) == {"on", "in", "near", "in_room"}
    assert m["nodes"]["by_kind"]["room"] == 4
    df = kg.to_frame()
    # every object type of a train scene is in some room
    objects = {e for e, k in zip(kg.entities, kg.kinds) if k == "object"}
    assert objects == set(df.loc[df.relation == "in_room", "head"])
    near = df[df.relation == "near"].set_index(["head", "tail"])["split"].to_dict()
    assert all(near.get((t, h), sp) == sp for (h, t), sp in near.items())
    assert all(((t, h) in near) for (h, t) in near)  # extract writes both directions
    assert df.loc[(df["head"] == "Toilet") & (df["relation"] == "in_room"), "tail"].tolist() == ["Bathroom"]
    assert (df["support"] <= 80).all() and m["edges"]["by_split"]["test"] > 0
