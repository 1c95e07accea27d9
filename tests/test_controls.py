"""The benchmark's controls: their definitions on hand-made scenes and on the real
training relations."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nav_eval.agents import EmbeddingScorer, PolicyConfig, SimilarityAgent
from nav_eval.controls import (
    COOCCURRENCE_PRIOR,
    InvertedScorer,
    SceneOraclePriorAgent,
    cooccurrence_prior,
)
from nav_eval.task import TaskConfig, make_task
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
