"""Filtered ranking: ties, filtering, masks and metrics against brute-force references."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from models.kge.analogy import Analogy
from models.kge.config import EvalConfig
from models.kge.data import FilterIndex, TripleSplits
from models.kge.evaluation import ReciprocalScorer, compute_ranks, evaluate, rank_of_target, summarize


def test_rank_ties_and_filter_by_hand() -> None:
    scores = torch.tensor([[3.0, 5.0, 5.0, 1.0, 5.0]])
    target = torch.tensor([1])
    assert rank_of_target(scores, target, None, "optimistic").item() == 1.0
    assert rank_of_target(scores, target, None, "pessimistic").item() == 3.0
    assert rank_of_target(scores, target, None, "mean").item() == 2.0
    known = torch.tensor([[False, True, True, False, False]])  # the target is never filtered
    assert rank_of_target(scores, target, known, "mean").item() == 1.5
    # target scoring lowest: raw rank 5, with everything else filtered 1
    assert rank_of_target(scores, torch.tensor([3]), None, "mean").item() == 5.0
    assert rank_of_target(scores, torch.tensor([3]), ~torch.zeros(1, 5, dtype=torch.bool), "mean").item() == 1.0
    with pytest.raises(ValueError, match="ties"):
        rank_of_target(scores, target, None, "random")


def test_nan_target_ranks_last() -> None:
    scores = torch.tensor([[float("nan"), 1.0, 2.0]])
    assert rank_of_target(scores, torch.tensor([0]), None).item() == 3.0


def test_summarize() -> None:
    m = summarize(np.array([1.0, 2.0, 4.0, 20.0]))
    assert m["mrr"] == pytest.approx((1 + 0.5 + 0.25 + 0.05) / 4)
    assert (m["hits@1"], m["hits@3"], m["hits@10"]) == (0.25, 0.5, 0.75)
    assert m["count"] == 4


def _random_kg(seed: int = 0, n: int = 15, R: int = 3, m: int = 120) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.stack([rng.integers(0, n, m), rng.integers(0, R, m), rng.integers(0, n, m)], axis=1)
    return np.unique(t, axis=0)


def test_filter_index_masks_match_sets() -> None:
    triples = _random_kg()
    n, R = 15, 3
    fi = FilterIndex.build(triples, n, R)
    known = set(map(tuple, triples.tolist()))
    qh = np.array([0, 3, 7, 14, 2, 2])
    qr = np.array([0, 1, 2, 0, 1, 1])
    tm = fi.tail_mask(qh, qr).numpy()
    hm = fi.head_mask(qr, qh).numpy()
    for i, (a, r) in enumerate(zip(qh, qr)):
        assert set(np.flatnonzero(tm[i])) == {t for (h, rr, t) in known if h == a and rr == r}
        assert set(np.flatnonzero(hm[i])) == {h for (h, rr, t) in known if t == a and rr == r}


def _brute_force_ranks(model: Analogy, test: np.ndarray, known: set[tuple[int, int, int]], n: int,
                       ties: str) -> tuple[list[float], list[float]]:
    heads: list[float] = []
    tails: list[float] = []
    with torch.no_grad():
        for h, r, t in test.tolist():
            for side in ("head", "tail"):
                cands = [(e, r, t) if side == "head" else (h, r, e) for e in range(n)]
                s = [model.score(torch.tensor(a), torch.tensor(b), torch.tensor(c)).item() for a, b, c in cands]
                true = s[h] if side == "head" else s[t]
                hi = eq = 0
                for e, (c, v) in enumerate(zip(cands, s)):
                    if e == (h if side == "head" else t) or c in known:
                        continue
                    hi += v > true
                    eq += v == true
                rank = {"mean": 1 + hi + eq / 2, "optimistic": 1 + hi, "pessimistic": 1 + hi + eq}[ties]
                (heads if side == "head" else tails).append(rank)
    return heads, tails


@pytest.mark.parametrize("ties", ["mean", "pessimistic"])
def test_compute_ranks_matches_brute_force(ties: str) -> None:
    triples = _random_kg(1)
    n, R = 15, 3
    torch.manual_seed(3)
    model = Analogy(n, R, 8, init="normal", init_scale=1.0)
    with torch.no_grad():  # force ties: two entities with identical rows
        model.entity.weight[4] = model.entity.weight[5]
    test = triples[::4]
    fi = FilterIndex.build(triples, n, R)
    ranks = compute_ranks(model, test, fi, EvalConfig(ties=ties, batch_size=7))
    bh, bt = _brute_force_ranks(model, test, set(map(tuple, triples.tolist())), n, ties)
    np.testing.assert_allclose(ranks.head, bh)
    np.testing.assert_allclose(ranks.tail, bt)
    raw = compute_ranks(model, test, None, EvalConfig(ties=ties))
    assert (raw.tail >= ranks.tail).all() and (raw.tail > ranks.tail).any()


def test_evaluate_pools_head_and_tail_and_per_relation() -> None:
    triples = _random_kg(2)
    rng = np.random.default_rng(0)
    idx = rng.permutation(len(triples))
    data = TripleSplits(15, 3, {"train": triples[idx[:80]], "test": triples[idx[80:]]}, relations=("a", "b", "c"))
    torch.manual_seed(0)
    model = Analogy(15, 3, 8)
    m = evaluate(model, data, "test", EvalConfig(filter_splits=("train", "test")))
    assert m["mrr"] == pytest.approx((m["head"]["mrr"] + m["tail"]["mrr"]) / 2)
    assert m["count"] == 2 * len(data.splits["test"])
    assert set(m["per_relation"]) <= {"a", "b", "c"}
    total = sum(v["count"] for v in m["per_relation"].values())
    assert total == m["count"]
    weighted = sum(v["mrr"] * v["count"] for v in m["per_relation"].values()) / total
    assert weighted == pytest.approx(m["mrr"])
    with pytest.raises(KeyError, match="valid"):
        evaluate(model, data, "test", EvalConfig(filter_splits=("train", "valid")))


def test_reciprocal_scorer_predicts_heads_with_inverse_relations() -> None:
    torch.manual_seed(0)
    model = Analogy(6, 4, 8)
    sc = ReciprocalScorer(model, 2)
    r, t = torch.tensor([1, 0]), torch.tensor([3, 5])
    torch.testing.assert_close(sc.score_heads(r, t), model.score_tails(t, r + 2))
