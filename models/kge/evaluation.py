"""Filtered link-prediction evaluation: ranks over all entities, MRR and Hits@k.

For each test triple (h, r, t) the tail is ranked among all entities by
``s(h, r, ·)`` and the head among all entities by ``s(·, r, t)``. *Filtered*:
candidates that form a known true triple (in the splits named by
``EvalConfig.filter_splits``) are removed, except the test triple itself. Ties
with the true entity are resolved by ``EvalConfig.ties``:

* ``mean`` (realistic; LibKGE/PyKEEN's default): 1 + #higher + #equal / 2,
* ``optimistic``: 1 + #higher,  ``pessimistic``: 1 + #higher + #equal.

Head and tail ranks are pooled (each test triple counts twice), which equals the
average of the head-side and tail-side metrics (RoboCSE's protocol).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import EllipsisType
from typing import Any, Protocol

import numpy as np
import torch

from models.kge.config import TIES, EvalConfig
from models.kge.data import FilterIndex, TripleSplits


class TripleScorer(Protocol):
    """Scores every entity as the missing end of (head, relation, ?) or (?, relation, tail):
    :class:`models.kge.analogy.Analogy` itself, or :class:`ReciprocalScorer` around it."""

    def score_tails(self, heads: torch.Tensor, rels: torch.Tensor) -> torch.Tensor: ...
    def score_heads(self, rels: torch.Tensor, tails: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class ReciprocalScorer:
    """Head prediction of (?, r, t) as tail prediction of (t, r + R, ?) (reciprocal relations)."""

    model: TripleScorer
    num_relations: int

    def score_tails(self, heads: torch.Tensor, rels: torch.Tensor) -> torch.Tensor:
        return self.model.score_tails(heads, rels)

    def score_heads(self, rels: torch.Tensor, tails: torch.Tensor) -> torch.Tensor:
        return self.model.score_tails(tails, rels + self.num_relations)


def rank_of_target(scores: torch.Tensor, targets: torch.Tensor, known: torch.Tensor | None,
                   ties: str = "mean") -> torch.Tensor:
    """Filtered rank (float, 1 = best) of ``targets`` in each row of ``scores`` (B, n).

    ``known`` (B, n) bool marks candidates to filter out; the target itself is
    never filtered. Non-finite target scores rank last.
    """
    B, n = scores.shape
    rows = torch.arange(B)
    target = scores[rows, targets].unsqueeze(1)
    keep = torch.ones_like(scores, dtype=torch.bool) if known is None else ~known
    keep[rows, targets] = False  # count the target separately
    higher = ((scores > target) & keep).sum(1).double()
    equal = ((scores == target) & keep).sum(1).double()
    if ties == "mean":
        rank = 1.0 + higher + equal / 2.0
    elif ties == "optimistic":
        rank = 1.0 + higher
    elif ties == "pessimistic":
        rank = 1.0 + higher + equal
    else:
        raise ValueError(f"ties={ties!r}: expected one of {', '.join(TIES)}")
    bad = ~torch.isfinite(target.squeeze(1))
    rank[bad] = float(n)
    return rank


def summarize(ranks: np.ndarray, hits_at: Sequence[int] = (1, 3, 10)) -> dict[str, float]:
    ranks = np.asarray(ranks, dtype=np.float64)
    if len(ranks) == 0:
        return {"mrr": float("nan"), **{f"hits@{k}": float("nan") for k in hits_at}, "mean_rank": float("nan"),
                "count": 0}
    out: dict[str, float] = {"mrr": float(np.mean(1.0 / ranks))}
    for k in hits_at:
        out[f"hits@{k}"] = float(np.mean(ranks <= k))
    out["mean_rank"] = float(np.mean(ranks))
    out["count"] = int(len(ranks))
    return out


@dataclass(frozen=True)
class Ranks:
    """Head and tail ranks of each evaluated triple (same order as the triples)."""

    triples: np.ndarray
    head: np.ndarray
    tail: np.ndarray

    def metrics(self, hits_at: Sequence[int] = (1, 3, 10), relation_names: Sequence[str] = ()) -> dict[str, Any]:
        both = np.concatenate([self.head, self.tail])
        out: dict[str, Any] = summarize(both, hits_at)
        out["head"] = summarize(self.head, hits_at)
        out["tail"] = summarize(self.tail, hits_at)
        per: dict[str, Any] = {}
        for r in np.unique(self.triples[:, 1]).tolist():
            sel = self.triples[:, 1] == r
            name = relation_names[r] if r < len(relation_names) else str(r)
            per[name] = summarize(np.concatenate([self.head[sel], self.tail[sel]]), hits_at)
        out["per_relation"] = per
        return out


@torch.no_grad()
def compute_ranks(scorer: TripleScorer, triples: np.ndarray, filter_index: FilterIndex | None,
                  config: EvalConfig) -> Ranks:
    triples = np.asarray(triples, dtype=np.int64).reshape(-1, 3)
    heads, tails = [], []
    for start in range(0, len(triples), config.batch_size):
        b = triples[start : start + config.batch_size]
        h, r, t = (torch.from_numpy(np.ascontiguousarray(b[:, i])) for i in range(3))
        s_t = scorer.score_tails(h, r)
        m_t = filter_index.tail_mask(b[:, 0], b[:, 1]) if filter_index is not None else None
        tails.append(rank_of_target(s_t, t, m_t, config.ties).numpy())
        s_h = scorer.score_heads(r, t)
        m_h = filter_index.head_mask(b[:, 1], b[:, 2]) if filter_index is not None else None
        heads.append(rank_of_target(s_h, h, m_h, config.ties).numpy())
    return Ranks(triples, _concat(heads), _concat(tails))


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.empty(0)


def build_filter(data: TripleSplits, filter_splits: Sequence[str]) -> FilterIndex | None:
    """The filter of the named splits (``[]`` = raw ranking, no filter)."""
    if not filter_splits:
        return None
    missing = [s for s in filter_splits if s not in data.splits]
    if missing:
        raise KeyError(f"filter_splits {missing} not in the data (have {sorted(data.splits)})")
    return FilterIndex.build(data.union(filter_splits), data.num_entities, data.num_relations)


def evaluate(scorer: TripleScorer, data: TripleSplits, split: str, config: EvalConfig = EvalConfig(),
             filter_index: FilterIndex | None | EllipsisType = ...) -> dict[str, Any]:
    """Filtered metrics on ``data.splits[split]``: mrr, hits@k, mean_rank, count, head, tail, per_relation."""
    if filter_index is ...:
        filter_index = build_filter(data, config.filter_splits)
    ranks = compute_ranks(scorer, data.get(split), filter_index, config)
    out = ranks.metrics(config.hits_at, data.relations)
    out["split"] = split
    out["filter_splits"] = list(config.filter_splits)
    out["ties"] = config.ties
    return out
