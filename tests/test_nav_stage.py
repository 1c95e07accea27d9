"""The nav_eval stage end to end on the 120 real scenes.

The visibility table here is the occlusion-free stand-in of tests.support.nav_standin
(written by the test, never a stage output; casting the real one takes a minute);
the embeddings are the paper's released vectors imported into a temporary store
with the real importer."""
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from kg.vocabulary import query_types
from nav_eval.config import NavConfig
from nav_eval.core.env import SceneEnv, build_scene_envs
from nav_eval.evaluation.driver import evaluate_all
from nav_eval.evaluation.episodes import split_scene_names
from nav_eval.evaluation.single import NavResult
from pipeline.stage import StageContext
from tests.conftest import ROOT
from tests.support.nav_standin import standin_visibility

#: scenes, objects, reachable, (stand-in) visibility
Tables = tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame, pd.DataFrame]


@pytest.fixture(scope="module")
def tables(ithor_scenes: Path) -> Tables:
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    return scenes, objects, reachable, vis


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    from models.store.formats import import_vectors

    root = tmp_path_factory.mktemp("store") / "artifacts" / "embeddings"
    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=root)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=root)
    return root


@pytest.mark.slow
def test_objectnav_reachability_of_the_real_scenes(tables: Tables) -> None:
    scenes, objects, reachable, _ = tables
    # 253 of the 3,615 scene-type pairs have no reachable cell within 1.0 m of an instance
    envs = build_scene_envs(scenes, objects, reachable, objects.iloc[:0].assign(
        cell=[], area_fraction=[], visible_pixels=[]), query_types(), 0.01)
    pairs = [(e, t) for e in envs for t in sorted(set(e.objects.types))]
    far = sum(1 for e, t in pairs if (e.obj_dist2[e.type_indices(t)] > 1.0).all())
    assert (len(pairs), far) == (3615, 253)


def evaluate(envs: list[SceneEnv], embs: dict, cfg: NavConfig) -> NavResult:
    """The driver's single-object result (no tasks)."""
    return evaluate_all(envs, embs, cfg)[0]


def _subset(tables: Tables, names: list[str]) -> list[SceneEnv]:
    scenes, objects, reachable, vis = tables
    return build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=names)


@pytest.mark.slow
def test_episodes_are_paired_and_deterministic(tables: Tables, store: Path) -> None:
    from models.store import load_embeddings

    names = ["FloorPlan21", "FloorPlan226", "FloorPlan204"]  # 204: a split grid
    embs = {n: load_embeddings(n, root=store) for n in ("reference-graph", "reference-robocse")}
    cfg = NavConfig(split="all", bootstrap_samples=50)
    a = evaluate(_subset(tables, names), embs, cfg)
    b = evaluate(_subset(tables, names), embs, cfg)
    assert a.episodes.equals(b.episodes) and a.summary == b.summary
    df = a.episodes.to_pandas()
    keys = ["scene", "query", "start", "draw"]
    per_agent = {k: g[keys].reset_index(drop=True) for k, g in df[df.protocol == "seed"].groupby("embedding")}
    first = next(iter(per_agent.values()))
    assert all(g.equals(first) for g in per_agent.values())  # identical episodes for every agent
    # without relations there is no cooccurrence-prior; the other controls always play
    assert set(per_agent) == {"reference-graph", "reference-robocse", "random", "oracle", "scene-oracle-prior",
                              "inverted-reference-graph", "inverted-reference-robocse", "type-oracle-prior",
                              *(f"fixed-random-s{k}" for k in range(cfg.floor_seeds))}
    seed = df[df.protocol == "seed"]
    orc = seed[seed.embedding == "oracle"]
    assert orc.success.all() and np.allclose(orc.p, orc.l)
    # seed accounting: l counts A* nodes, so at least 1
    assert (seed.l >= 1).all()
    on = df[(df.protocol == "objectnav") & (df.embedding == "oracle")]
    assert set(on.reason) <= {"success", "no_success_cell"}
    assert a.summary["protocols"]["seed"]["best_language_baseline"] is None


def test_chained_mode_starts_where_the_last_ended(tables: Tables, store: Path) -> None:
    from models.store import load_embeddings

    embs = {"reference-graph": load_embeddings("reference-graph", root=store)}
    cfg = NavConfig(split="all", episode_mode="chained", protocols=("seed",), baselines=(), bootstrap_samples=20)
    res = evaluate(_subset(tables, ["FloorPlan301"]), embs, cfg)
    df = res.episodes.to_pandas()
    for _, chain in df.groupby("draw", sort=False):
        assert (chain["start"].to_numpy()[1:] == chain["final_cell"].to_numpy()[:-1]).all()


@pytest.mark.slow
def test_stage_writes_the_contract(tmp_path: Path, ithor_scenes: Path, ithor_relations: Path, tables: Tables,
                                   store: Path) -> None:
    scenes, objects, reachable, vis = tables
    shutil.copytree(ithor_scenes, tmp_path / "data" / "scenes")
    shutil.copytree(ithor_relations, tmp_path / "data" / "relations")
    (tmp_path / "data" / "visibility").mkdir(parents=True)
    vis.to_parquet(tmp_path / "data" / "visibility" / "visibility.parquet")
    shutil.copytree(store, tmp_path / "artifacts" / "embeddings")
    # Imported tables only: none of them is in the export manifest, so each scores at its latest.
    (tmp_path / "artifacts" / "export_manifest.json").write_text('{"versions": []}')
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["nav"]["bootstrap_samples"] = 200
    from stages.nav_eval import run

    run(StageContext(root=tmp_path, params=params))
    out = tmp_path / "artifacts" / "nav_eval"
    ep = pq.read_table(out / "episodes.parquet")
    assert ep.schema.names == ["scene", "room_type", "query", "start", "draw", "embedding", "protocol",
                               "success", "p", "l", "steps", "reason", "final_cell", "spl", "episode_set", "stratum"]
    df = ep.to_pandas()
    g = df[(df.embedding == "reference-graph") & (df.protocol == "seed") & (df.episode_set == "base")]
    assert g.spl.mean() == pytest.approx(json.loads((out / "summary.json").read_text())
                                         ["protocols"]["seed"]["agents"]["reference-graph"]["overall"]["SPL"])
    unseen = set(split_scene_names(scenes, "unseen"))
    assert set(df.scene) == unseen and len(unseen) == 40
    summary = json.loads((out / "summary.json").read_text())
    for protocol in ("seed", "objectnav"):
        agents = summary["protocols"][protocol]["agents"]
        assert set(agents) == {"reference-graph", "reference-robocse", "random", "oracle"}
        g = agents["reference-graph"]["overall"]
        assert 0 < g["SPL"] < g["SR"] <= 1 and g["SR_ci"][0] <= g["SR"] <= g["SR_ci"][1]
        assert set(agents["reference-graph"]) == {"overall", "Kitchen", "LivingRoom", "Bedroom", "Bathroom"}
        # the similarity-guided agent beats random search on SPL
        assert g["SPL"] > agents["random"]["overall"]["SPL"]
    assert summary["protocols"]["objectnav"]["agents"]["oracle"]["overall"]["SR"] < 1.0
    cov = pq.read_table(out / "coverage.parquet").to_pandas()
    missing = cov[(cov.embedding == "reference-graph") & ~cov.present]
    assert len(missing) > 0 and set(cov.role) == {"query", "candidate"}
    ex = json.loads((out / "examples.json").read_text())
    assert ex["reference-graph"]["success"] and len({s["object_id"] for s in ex["reference-graph"]["subgoals"]}) >= 3
    assert ex["reference-graph"]["protocol"] == "objectnav" and ex["reference-graph"]["stratum"] == "hard"
    # the benchmark: every control on the same episodes, strata, prior_gain, clustered statistics
    bench = summary["benchmark"]
    floor = {f"fixed-random-s{k}" for k in range(params["nav"]["floor_seeds"])}
    controls = {"inverted-reference-graph", "inverted-reference-robocse", "scene-oracle-prior", "cooccurrence-prior",
                "type-oracle-prior", "random", "oracle"}
    assert set(df.embedding) == {"reference-graph", "reference-robocse"} | controls | floor
    hard = bench["protocols"]["objectnav"]["sets"]["hard"]
    assert hard["episodes"] == bench["protocols"]["objectnav"]["strata_counts"]["hard_total"] > 0
    assert set(hard["agents"]) == (set(df.embedding) - floor) | {"fixed-random"}
    assert set(hard["floor_seeds"]["SPL"]) == floor and hard["floor_seeds"]["SPL_sd"] > 0
    agents = hard["agents"]
    assert agents["fixed-random"]["prior_gain"] == 0 and agents["scene-oracle-prior"]["prior_gain"] == 1
    assert agents["type-oracle-prior"]["static_gain"] == 1
    assert agents["fixed-random"]["SPL"] == pytest.approx(np.mean(list(hard["floor_seeds"]["SPL"].values())))
    gap = agents["scene-oracle-prior"]["SPL"] - agents["type-oracle-prior"]["SPL"]
    assert hard["context_gap"] == pytest.approx(gap)
    # the privileged type-oracle table is the evaluation's own: never a model of the store
    from models.store import list_models

    assert "type-oracle-prior" not in list_models(tmp_path / "artifacts" / "embeddings")
    assert not any("oracle" in p.name for p in (tmp_path / "artifacts" / "embeddings").rglob("*"))
    # the headline scene group: the test scenes only, val apart
    test_group = bench["protocols"]["objectnav"]["splits"]["test"]
    assert set(test_group["scenes"]) == set(scenes[scenes.split == "test"].scene) & set(df.scene)
    assert bench["headline_split"] == "test"
    g = hard["agents"]["reference-graph"]
    assert g["prior_gain_ci"][0] <= g["prior_gain"] <= g["prior_gain_ci"][1]
    for c in hard["comparisons"]:
        assert c["sign_flip_p_holm"] >= c["sign_flip_p"]
    assert g["SPL_ci"][1] - g["SPL_ci"][0] > g["SPL_ci_episodes"][1] - g["SPL_ci_episodes"][0]  # clustered is wider
    kinds = {(c["a"], c["b"]): c for c in hard["comparisons"]}
    inv = kinds[("reference-graph", "inverted-reference-graph")]
    assert 0 < inv["sign_flip_p"] <= 1 and inv["min_detectable_diff"] > 0 and inv["scenes"] == hard["scenes"]
    on = df[df.protocol == "objectnav"]
    assert set(on[on.episode_set == "hard_extra"].stratum) == {"hard"}
    assert (on[on.stratum == "unreachable"].reason == "no_success_cell").all()
    metrics = json.loads((out / "metrics.json").read_text())
    headline = bench["protocols"]["objectnav"]["splits"]["test"]["sets"]["hard"]
    assert metrics["protocol"] == "objectnav" and metrics["episodes"] == headline["episodes"] < hard["episodes"]
    assert set(metrics["prior_gain"]) == {"reference-graph", "reference-robocse", "cooccurrence-prior"}
    similar = json.loads((out / "similar.json").read_text())
    assert len(similar["models"]["reference-graph"]["CreditCard"]) == 5
