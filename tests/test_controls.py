"""The benchmark's controls: their definitions on hand-made scenes and on the real
training relations."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nav_eval.benchmark.controls import (
    COOCCURRENCE_PRIOR,
    InvertedScorer,
    SceneOraclePriorAgent,
    cooccurrence_prior,
)
from nav_eval.core.agents import EmbeddingScorer, PolicyConfig, SimilarityAgent
from nav_eval.core.task import TaskConfig, make_task
from tests.test_policy import corridor_env

SIM = {"DiningTable": 0.9, "Sofa": 0.1, "Chair": 0.5, "Apple": 1.0}
CHAIR_NEAR_START = ("Chair|n|0|0", "Chair", 0.25, 0.3)


def _scorer(sim: dict[str, float]) -> EmbeddingScorer:
    return EmbeddingScorer(lambda _q, names: np.array([sim.get(n, np.nan) for n in names]))


def _env():
    rows = [(c, o, 0.05, 900) for c in range(20) for o in ("DiningTable|4|0|0.5", "Sofa|-1|0|0", "Chair|n|0|0")]
    rows += [(c, "Apple|4|1|0.6", 0.002 if c < 10 else 0.02, 20) for c in range(20)]
    return corridor_env(extra_objects=[CHAIR_NEAR_START], vis_rows=rows)


def test_scene_oracle_prior_picks_the_candidate_nearest_the_target() -> None:
    env = _env()
    for protocol in ("seed", "objectnav"):
        task = make_task(env, "Apple", 0, TaskConfig(protocol, "seed", 1.0, 0.0))
        sop = SceneOraclePriorAgent(PolicyConfig())
        d = dict(zip(env.objects.ids, sop.distances(env, task)))
        # the table stands at the apple's cell; the chair by the start, the sofa behind it
        assert d["DiningTable|4|0|0.5"] == 0 < d["Chair|n|0|0"] < d["Sofa|-1|0|0"]
        r = sop.run(env, task, 0, record=True)
        firsts = [env.objects.ids[j] for _, j in r.trajectory]
        assert firsts[0] == "DiningTable|4|0|0.5" and r.success
        # a similarity that prefers the sofa goes the other way first
        sofa_first = SimilarityAgent("sofa", _scorer({"Sofa": 1.0, "Chair": 0.5, "DiningTable": 0.1}))
        assert env.objects.ids[sofa_first.run(env, task, 0, record=True).trajectory[0][1]] == "Sofa|-1|0|0"
        # nearest to the agent is not the rule: the chair by the start is never first
        assert sop.ranks(env, task)[env.objects.ids.index("DiningTable|4|0|0.5")] == 0


def test_inverted_control_is_least_similar_first_and_missing_stays_last() -> None:
    env = _env()
    task = make_task(env, "Apple", 0, TaskConfig("seed", "seed", 1.0, 0.0))
    base = _scorer(SIM)
    inv = SimilarityAgent("inverted-hand", InvertedScorer(base))
    assert env.objects.ids[inv.run(env, task, 0, record=True).trajectory[0][1]] == "Sofa|-1|0|0"
    fwd = SimilarityAgent("hand", base)
    assert env.objects.ids[fwd.run(env, task, 0, record=True).trajectory[0][1]] == "DiningTable|4|0|0.5"
    missing = _scorer({"Sofa": 0.1, "Chair": 0.5})  # no DiningTable: last both ways
    for agent in (SimilarityAgent("m", missing), SimilarityAgent("inverted-m", InvertedScorer(missing))):
        ranks = agent.ranks(env, "Apple")
        assert ranks[env.objects.ids.index("DiningTable|4|0|0.5")] == max(ranks)


@pytest.fixture(scope="module")
def relations(ithor_relations: Path) -> pd.DataFrame:
    return pd.read_parquet(ithor_relations / "relations.parquet")


def test_cooccurrence_prior_reads_training_scenes_only(relations: pd.DataFrame) -> None:
    prior = cooccurrence_prior(relations)
    train = relations[relations["split"] == "train"]
    assert prior.scenes == train["scene"].nunique() == 80
    alone = cooccurrence_prior(train)
    # adding a val scene's relations changes nothing
    val_scene = relations[(relations["split"] == "val") & (relations["scene"] == "FloorPlan21")]
    assert len(val_scene) > 0
    plus_val = cooccurrence_prior(pd.concat([train, val_scene]))
    for a, b in ((prior, alone), (prior, plus_val)):
        assert a.types == b.types and a.scenes == b.scenes
        assert np.array_equal(a.present, b.present) and np.array_equal(a.together, b.together)
        assert np.array_equal(a.linked, b.linked)
    # the same rows as a training scene do change it (the check above is not vacuous)
    as_train = cooccurrence_prior(pd.concat([train, val_scene.assign(split="train")]))
    assert as_train.scenes == 81 and not np.array_equal(as_train.together, prior.together)


def test_cooccurrence_prior_scores(relations: pd.DataFrame) -> None:
    prior = cooccurrence_prior(relations, room_weight=0.25)
    train = relations[relations["split"] == "train"]
    knife = set(train[(train["head"] == "Knife") & (train["relation"] == "in_room")]["scene"])
    both = knife & set(train[(train["head"] == "CounterTop") & (train["relation"] == "in_room")]["scene"])
    pairs = train[train["relation"].isin(["near", "on", "in"])]
    linked = {s for h, t, s in zip(pairs["head"], pairs["tail"], pairs["scene"])
              if {h, t} == {"Knife", "CounterTop"}}
    n = len(knife)
    expect = (len(linked) + 0.25 * len(both) + 1) / (1.25 * n + 2)
    got = prior.similarity_to_many("Knife", ["CounterTop", "Bed", "NoSuchType"])
    assert got[0] == pytest.approx(expect)
    assert got[1] == got[2] == pytest.approx(1 / (1.25 * n + 2))  # never together: the smoothed floor
    top = prior.most_similar("Knife", prior.types, 5)
    assert top[0][0] in {"CounterTop", "Cabinet", "Drawer", "Sink"} and len(top) == 5
    assert COOCCURRENCE_PRIOR == "cooccurrence-prior"
    with pytest.raises(ValueError, match="split"):
        cooccurrence_prior(relations[relations["split"] != "train"])


# -- the fixed-random floor and the type-oracle prior ------------------------------------
def test_fixed_random_is_one_table_constant_through_an_episode() -> None:
    from nav_eval.benchmark.controls import fixed_random_score, fixed_random_similarity
    from nav_eval.core.agents import SimilarityMatrix

    sim = fixed_random_similarity(33, 0)
    # a pair's score depends on the pair and the seed alone: not on the other names or their order
    a = sim("Apple", ["Sofa", "Chair", "DiningTable"])
    b = sim("Apple", ["DiningTable", "Sofa"])
    assert a[0] == b[1] and a[2] == b[0] == fixed_random_score(33, 0, "Apple", "DiningTable")
    assert fixed_random_score(33, 1, "Apple", "Sofa") != a[0] != fixed_random_score(34, 0, "Apple", "Sofa")
    env = _env()
    matrix = SimilarityMatrix.of(sim, ["Apple"], sorted(set(env.objects.types)))
    agent = SimilarityAgent("fixed-random-s0", EmbeddingScorer(matrix.similarity_to_many))
    task = make_task(env, "Apple", 0, TaskConfig("seed", "seed", 1.0, 0.0))
    r = agent.run(env, task, 0, record=True)
    score = dict(zip(env.objects.types, EmbeddingScorer(sim).object_scores(env, "Apple")))
    chosen = {j for _, j in r.trajectory}
    assert r.trajectory
    for cell, j in r.trajectory:
        # every scan ranks by the same table: the chosen type scores at least as high as
        # any type visible there that was never a sub-goal (so not yet reached)
        others = [k for k in env.visible[cell] if k not in chosen]
        assert all(score[env.objects.types[j]] >= score[env.objects.types[k]] for k in others)
    # replaying the episode chooses the same sub-goals (nothing is redrawn)
    assert agent.run(env, task, 0, record=True).trajectory == r.trajectory


def _type_geodesics_of(ithor_scenes: Path, split: str) -> dict:
    from kg.vocabulary import query_types
    from nav_eval.core.geodesics import type_geodesics

    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    objects = objects[objects["object_type"].isin(set(query_types()))]
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    cells = {n: g[["x", "z"]].to_numpy() for n, g in reachable.groupby("scene")}
    out = {}
    grid_size = dict(zip(scenes["scene"], scenes["grid_size"]))
    for name in scenes[scenes["split"] == split]["scene"]:
        o = objects[objects["scene"] == name]
        out[name] = type_geodesics(cells[name], o["object_type"].tolist(), o[["pos_x", "pos_z"]].to_numpy(),
                                   float(grid_size[name]))
    return out


@pytest.mark.slow
def test_fixed_random_is_uninformative_and_the_type_oracle_is_not(ithor_scenes: Path) -> None:
    """Over every (training scene, query type): the rank, among the scene's other types,
    of the type truly nearest the query (geodesic). Under the floor its mean normalised
    rank is chance (1/2, no ties) within sampling error; under the type oracle of the
    same scenes it is far below 1/2."""
    from nav_eval.benchmark.controls import fixed_random_score, type_oracle_prior

    per_scene = _type_geodesics_of(ithor_scenes, "train")
    oracle = type_oracle_prior(per_scene)
    queries = []  # (query, candidate types, index of the true nearest)
    for g in per_scene.values():
        for i, q in enumerate(g.types):
            others = [k for k in range(len(g.types)) if k != i]
            d = g.dist[i, others]
            if len(others) >= 2 and np.isfinite(d).any():
                queries.append((q, [g.types[k] for k in others], int(np.argmin(d))))
    assert len(queries) > 1000

    def mean_rank(score) -> float:
        ranks = []
        for q, cands, true in queries:
            s = np.asarray([score(q, c) for c in cands])
            ranks.append(float((s > s[true]).sum()) / (len(cands) - 1))
        return float(np.mean(ranks))

    per_seed = np.asarray([mean_rank(lambda q, c, k=k: fixed_random_score(33, k, q, c)) for k in range(40)])
    se = per_seed.std(ddof=1) / np.sqrt(len(per_seed))
    assert abs(per_seed.mean() - 0.5) < 3.5 * se and se < 0.01
    # a static table of the same scenes' mean distances does rank it well above chance
    assert mean_rank(lambda q, c: float(oracle.similarity_to_many(q, [c])[0])) < 0.35


def test_type_oracle_reads_the_evaluated_scenes_only(ithor_scenes: Path) -> None:
    """The type oracle of the evaluation is the mean over the evaluated scenes of their
    per-scene minimum geodesics; a training scene changes nothing, an evaluated one does."""
    from kg.vocabulary import query_types
    from nav_eval.benchmark.controls import TYPE_ORACLE_PRIOR, type_oracle_prior
    from nav_eval.config import NavConfig
    from nav_eval.core.env import build_scene_envs
    from nav_eval.evaluation.driver import control_matrices, split_scenes
    from nav_eval.evaluation.driver import scene_source as as_source

    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    names = ["FloorPlan1", "FloorPlan2", "FloorPlan21", "FloorPlan26", "FloorPlan227"]
    empty = objects.iloc[:0].assign(cell=[], area_fraction=[], visible_pixels=[])
    envs = build_scene_envs(scenes, objects, reachable, empty, query_types(), 0.01, scene_names=names)
    assert {e.split for e in envs} == {"train", "val", "test"}
    cfg = NavConfig(split="unseen", floor_seeds=2)
    queries = tuple(query_types())

    def oracle(env_list):
        source = as_source(env_list)
        return control_matrices(cfg, source, split_scenes(source, cfg.split), queries)

    got = oracle(envs)
    assert list(got) == ["fixed-random-s0", "fixed-random-s1", TYPE_ORACLE_PRIOR]
    m = got[TYPE_ORACLE_PRIOR]
    evaluated = {n: g for split in ("val", "test") for n, g in _type_geodesics_of(ithor_scenes, split).items()
                 if n in names}
    assert sorted(evaluated) == ["FloorPlan21", "FloorPlan227", "FloorPlan26"]
    direct = type_oracle_prior(evaluated)
    q, o = "Toaster", "CoffeeMachine"
    d = [g.dist[g.types.index(q), g.types.index(o)] for g in evaluated.values() if q in g.types and o in g.types]
    assert d and m.similarity_to_many(q, [o])[0] == pytest.approx(-np.mean(d))
    assert np.array_equal(m.values, np.asarray(
        [[direct.similarity_to_many(qq, [n])[0] for n in m.names] for qq in m.queries]), equal_nan=True)
    # without the training scenes: the same table; without an evaluated scene: another one
    train_free = [e for e in envs if e.split != "train"]
    assert np.array_equal(oracle(train_free)[TYPE_ORACLE_PRIOR].values, m.values, equal_nan=True)
    fewer = [e for e in envs if e.scene != "FloorPlan26"]
    assert not np.array_equal(oracle(fewer)[TYPE_ORACLE_PRIOR].values, m.values, equal_nan=True)
