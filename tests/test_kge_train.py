"""Training: negative scoring, determinism, learning, early stopping, checkpoints, config errors."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from kg.openke import read_openke
from models.kge import training
from models.kge.analogy import Analogy
from models.kge.config import TrainConfig
from models.kge.data import TripleSplits, sample_negatives, with_reciprocals
from models.kge.evaluation import evaluate
from models.kge.losses import softplus_loss
from models.kge.training import _step_softplus, load_checkpoint, train


@pytest.fixture(scope="module")
def thor_u(shared_data: Path) -> TripleSplits:
    return TripleSplits.from_openke(read_openke(shared_data / "robocse_thor_u"))


def corrupt(batch: torch.Tensor, ents: torch.Tensor, head: torch.Tensor) -> torch.Tensor:
    """The corrupted triples (B * negatives, 3) of ``sample_negatives``' draw, written out
    (the oracle of the factorised loss): row i's corruptions are rows i*negatives .. (i+1)*negatives - 1."""
    neg = batch.repeat_interleave(ents.shape[1], dim=0)
    e, h = ents.reshape(-1), head.reshape(-1)
    neg[:, 0] = torch.where(h, e, neg[:, 0])
    neg[:, 2] = torch.where(h, neg[:, 2], e)
    return neg


@pytest.mark.parametrize("dense_factor", [10_000, 0])  # the GEMM+gather path and the bmm path
@pytest.mark.parametrize("reciprocal", [False, True])
def test_factorised_negative_loss_equals_explicit_corrupted_triples(monkeypatch: pytest.MonkeyPatch, dense_factor: int,
                                                                     reciprocal: bool) -> None:
    monkeypatch.setattr(training, "DENSE_NEGATIVES_FACTOR", dense_factor)
    torch.manual_seed(0)
    model = Analogy(30, 6 if reciprocal else 3, 16, init="normal", init_scale=0.5).double()
    batch = torch.tensor([[0, 1, 2], [5, 0, 9], [29, 2, 3], [4, 1, 4]])
    cfg = TrainConfig(dim=16, negatives=7, reg_weight=0.0, reciprocal=reciprocal)
    fast = _step_softplus(model, batch, cfg, torch.Generator().manual_seed(11))
    ents, head = sample_negatives(len(batch), 7, 30, torch.Generator().manual_seed(11), tails_only=reciprocal)
    neg = corrupt(batch, ents, head)
    assert neg.shape == (28, 3)
    # each corruption changes exactly one of head / tail, never the relation
    rep = batch.repeat_interleave(7, 0)
    assert torch.equal(neg[:, 1], rep[:, 1])
    assert torch.equal(neg[head.reshape(-1), 2], rep[head.reshape(-1), 2])
    assert torch.equal(neg[~head.reshape(-1), 0], rep[~head.reshape(-1), 0])
    if reciprocal:
        assert not head.any()
    explicit = softplus_loss(model.score(batch[:, 0], batch[:, 1], batch[:, 2]),
                             model.score(neg[:, 0], neg[:, 1], neg[:, 2]))
    torch.testing.assert_close(fast, explicit)


def test_with_reciprocals() -> None:
    t = np.array([[0, 1, 2], [3, 0, 4]])
    np.testing.assert_array_equal(with_reciprocals(t, 2), [[0, 1, 2], [3, 0, 4], [2, 3, 0], [4, 2, 3]])


@pytest.mark.parametrize("loss", ["softplus", "cross_entropy"])
def test_training_is_deterministic_for_a_seed(thor_u: TripleSplits, loss: str) -> None:
    cfg = TrainConfig(dim=16, epochs=3, loss=loss, negatives=4, eval_every=2, seed=5, filter_splits=("gt",))
    a = train(thor_u, cfg, progress=False)
    b = train(thor_u, cfg, progress=False)
    assert torch.equal(a.model.entity.weight, b.model.entity.weight)
    assert torch.equal(a.model.relation.weight, b.model.relation.weight)
    assert a.history == [{k: v for k, v in h.items()} for h in b.history]
    c = train(thor_u, TrainConfig(**{**cfg.to_dict(), "seed": 6}), progress=False)
    assert not torch.equal(a.model.entity.weight, c.model.entity.weight)


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [
        dict(loss="softplus", regularizer="l2", reg_weight=1e-4, reciprocal=False, init="xavier", negatives=10,
             epochs=30, dim=40, batch_size=256),
        dict(loss="cross_entropy", regularizer="n3", reg_weight=0.05, reciprocal=True, init="normal", epochs=30, dim=40,
             batch_size=128),
    ],
)
def test_training_learns_thor_u(thor_u: TripleSplits, settings: dict[str, Any]) -> None:
    cfg = TrainConfig(eval_every=10, patience=3, filter_splits=("gt",), **settings)
    torch.manual_seed(0)
    untrained = Analogy(thor_u.num_entities, thor_u.num_relations * (2 if cfg.reciprocal else 1), cfg.dim)
    before = evaluate(training.make_scorer(untrained, cfg, thor_u.num_relations), thor_u, "test", cfg.eval_config())
    res = train(thor_u, cfg, progress=False)
    after = evaluate(res.scorer, thor_u, "test", cfg.eval_config())
    assert before["mrr"] < 0.15
    assert after["mrr"] > 0.45 and after["hits@10"] > 0.7
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < losses[0]


def test_early_stopping_restores_best_and_checkpoint(thor_u: TripleSplits, tmp_path: Path) -> None:
    # A huge Adam step overshoots after the first evaluations: validation MRR stops improving.
    cfg = TrainConfig(dim=16, epochs=200, loss="cross_entropy", optimizer="adam", lr=0.5, regularizer="none",
                      eval_every=1, patience=3, filter_splits=("gt",))
    ckpt = tmp_path / "best.pt"
    res = train(thor_u, cfg, progress=False, checkpoint=ckpt)
    assert res.epochs_run < cfg.epochs
    evals = [h["valid_mrr"] for h in res.history if "valid_mrr" in h]
    assert res.epochs_run == res.best_epoch + cfg.patience
    assert max(evals) == pytest.approx(res.best_valid["mrr"])
    again = evaluate(res.scorer, thor_u, "valid", cfg.eval_config())
    assert again["mrr"] == pytest.approx(res.best_valid["mrr"])  # the returned model is the best one
    model, cfg2 = load_checkpoint(ckpt, thor_u.num_entities, thor_u.num_relations)
    assert cfg2 == cfg
    assert torch.equal(model.entity.weight, res.model.entity.weight)


def test_no_valid_split_trains_all_epochs(thor_u: TripleSplits) -> None:
    data = TripleSplits(thor_u.num_entities, thor_u.num_relations, {"train": thor_u.splits["train"]})
    res = train(data, TrainConfig(dim=8, epochs=2, negatives=2, filter_splits=("train",)), progress=False)
    assert res.epochs_run == 2 and res.best_epoch == 2 and res.best_valid == {}
    assert res.triples_seen == 2 * len(thor_u.splits["train"]) and res.triples_per_second > 0


def test_config_from_mapping_and_errors() -> None:
    cfg = TrainConfig.from_mapping({"dim": "200", "reciprocal": "true", "filter_splits": "gt", "epochs": 5.0})
    assert (cfg.dim, cfg.reciprocal, cfg.filter_splits, cfg.epochs) == (200, True, ("gt",), 5)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['dimm'\]"):
        TrainConfig.from_mapping({"dimm": 3})
    with pytest.raises(ValueError, match="multiple of 4"):
        TrainConfig.from_mapping({"dim": 30})
    with pytest.raises(ValueError, match="loss='hinge'"):
        TrainConfig.from_mapping({"loss": "hinge"})
    with pytest.raises(ValueError, match="epochs=1.5 is not a valid int"):
        TrainConfig.from_mapping({"epochs": 1.5})
    with pytest.raises(ValueError, match="reciprocal='maybe'"):
        TrainConfig.from_mapping({"reciprocal": "maybe"})
    with pytest.raises(ValueError, match="ties"):
        TrainConfig(ties="random")


def test_bad_splits_are_rejected() -> None:
    with pytest.raises(ValueError, match="entity id out of range"):
        TripleSplits(3, 1, {"train": np.array([[0, 0, 3]])})
    with pytest.raises(ValueError, match="no training triples"):
        TripleSplits(3, 1, {"valid": np.array([[0, 0, 1]])})


@pytest.mark.slow
def test_thor_u_preset_reaches_the_goal_on_one_seed(thor_u: TripleSplits) -> None:
    """The tuned preset under RoboCSE's protocol (filter gt2id, test split), seed 0.

    The 5-seed mean is benchmarks/kge_thor_u.py's job; one seed must already clear
    RoboCSE's reported ANALOGY figures (MRR 0.64, Hits@10 0.86) by a margin.
    """
    from models.kge.experiment import make_config, run_experiment

    exp = run_experiment(thor_u, make_config(preset_name="thor_u", filter_splits=["gt"], seed=0))
    assert exp.test["mrr"] >= 0.70 and exp.test["hits@10"] >= 0.88
    assert exp.result.epochs_run < exp.result.config.epochs  # early stopping kicked in
