"""Retraining seeds in nav_eval (bench.seeds): every seed's table of a model plays the
same episodes as the model's main table, the episodes and every other agent are as
without the seeds, and the benchmark pools the seeds per episode.

Real iTHOR scenes with the occlusion-free stand-in sight; the model is the paper's
released graph vectors, its "retraining seeds" two tables of the same entities with
other vectors (what a retrained model is to nav_eval)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from kg.vocabulary import query_types
from nav_eval.benchmark.summary import seed_agent_name
from nav_eval.core.env import nav_tables
from nav_eval.evaluation.driver import evaluate_all
from nav_eval.evaluation.single import NavConfig
from tests.support.nav_standin import standin_visibility

SCENES = ["FloorPlan21", "FloorPlan226", "FloorPlan327"]
MODEL = "reference-graph"
EPISODE = ["protocol", "scene", "query", "start", "draw", "episode_set", "stratum"]


@pytest.fixture(scope="module")
def real(ithor_scenes: Path, shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from models.store import load_embeddings
    from models.store.formats import import_vectors
    from models.store.versions import write_version

    root = tmp_path_factory.mktemp("seeds-store")
    import_vectors("spatialembeddings-graph", shared_data / "spatialembeddings", MODEL, root=root)
    main = load_embeddings(MODEL, root=root)
    seeds = {}
    for seed in (34, 35):
        vectors = main.vectors + np.random.default_rng(seed).normal(0, 0.5, main.vectors.shape)
        sv = write_version(MODEL, main.entities, main.kinds, vectors, params={"seed": seed}, root=root,
                           make_current=False)
        seeds[seed] = load_embeddings(MODEL, sv.entry.version, root=root)
    frames = {n: pd.read_parquet(ithor_scenes / f"{n}.parquet") for n in ("scenes", "objects", "reachable")}
    vis = standin_visibility(frames["objects"], frames["reachable"], query_types())
    arrow = {n: pa.Table.from_pandas(f, preserve_index=False) for n, f in frames.items()}
    tables = nav_tables(arrow["scenes"], arrow["objects"], arrow["reachable"],
                        pa.Table.from_pandas(vis, preserve_index=False), query_types(), 0.01, scene_names=SCENES)
    return {"tables": tables, "main": main, "seeds": seeds}


@pytest.mark.slow
def test_seeds_change_vectors_not_episodes_and_pool_per_episode(real: dict[str, Any]) -> None:
    main, seeds = real["main"], real["seeds"]
    assert len({main.version, *(t.version for t in seeds.values())}) == 3
    assert not np.allclose(main.vectors, seeds[34].vectors)
    nav = NavConfig(split="all", bootstrap_samples=40, permutation_samples=40, floor_seeds=2, protocols=("objectnav",))
    plain, _ = evaluate_all(real["tables"], {MODEL: main}, nav)
    seeded, _ = evaluate_all(real["tables"], {MODEL: main}, nav, seed_embeddings={MODEL: seeds})
    df = seeded.episodes.to_pandas()
    before = plain.episodes.to_pandas()
    names = [MODEL, *(seed_agent_name(MODEL, s) for s in seeds)]
    # every agent of the run without seeds plays exactly as before; the seeds are added agents
    assert set(df["embedding"]) == set(before["embedding"]) | set(names[1:])
    kept = df[~df["embedding"].isin(names[1:])].reset_index(drop=True)
    pd.testing.assert_frame_equal(kept, before)
    # the seeds play the model's episodes (the training seed never draws episodes), not its outcomes
    by = {n: df[df["embedding"] == n].reset_index(drop=True) for n in names}
    for n in names[1:]:
        pd.testing.assert_frame_equal(by[n][EPISODE], by[MODEL][EPISODE])
    assert any(not by[n]["spl"].equals(by[MODEL]["spl"]) for n in names[1:])
    # the benchmark's model is the mean of its seeds' agents per episode, averaged over scenes
    bench = seeded.summary["benchmark"]
    assert bench["roles"]["model_seeds"] == {MODEL: names}
    s = bench["protocols"]["objectnav"]["sets"]["hard"]
    hard = {n: by[n][by[n]["stratum"] == "hard"] for n in names}
    pooled = np.mean([hard[n]["spl"].to_numpy() for n in names], axis=0)
    expect = pd.Series(pooled).groupby(hard[MODEL]["scene"].to_numpy()).mean().mean()
    assert s["agents"][MODEL]["SPL"] == pytest.approx(expect) and s["agents"][MODEL]["seeds"] == 3
    assert set(s["model_seeds"][MODEL]["SPL"]) == set(names)
    assert not any(a.startswith(f"{MODEL}-seed") for a in s["agents"])
    assert "model_seeds" not in plain.summary["benchmark"]["roles"]
