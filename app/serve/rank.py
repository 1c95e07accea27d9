"""``POST /v1/rank``: candidates ranked as Algorithm 1 ranks sub-goals.

The policy of :mod:`nav_eval.core.agents` scores each visible object by the cosine of its
type to the query (:meth:`EmbeddingTable.similarity_to_many`: NaN for a name the
model lacks; every candidate scores NaN when the model lacks the query), ranks the
scores with :func:`nav_eval.core.agents.score_ranks` (higher first, equal scores share a
rank, NaN after every present score) and takes the best rank, breaking ties by the
geodesic distance to the candidate, then objectId. This module calls the policy's
own code: :class:`nav_eval.core.agents.EmbeddingScorer` (over the table's
``similarity_to_many``, its per-(query, type) cache kept bounded here) and
:func:`nav_eval.core.agents.score_ranks`. The one part of the rule it cannot know, the
geometry, is the caller's: candidates of equal rank keep the order they were sent in,
so a caller that sends them nearest first (then by objectId) gets the policy's choice
as ``choice``.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from models.store.table import EmbeddingTable
from nav_eval.core.agents import EmbeddingScorer, score_ranks

#: (query, candidate) scores kept per table before the cache starts again (about 150 bytes each).
MAX_CACHED_SCORES = 200_000

@dataclass(frozen=True)
class Ranking:
    query: str
    #: Whether the model has the query (False only in the ``tie`` mode).
    query_known: bool
    #: Per candidate, in the order sent: its cosine to the query (NaN: the model lacks it).
    scores: np.ndarray
    #: Per candidate, in the order sent: its rank (0 = best; equal scores share one).
    ranks: list[int]
    #: Candidate positions, best first (equal ranks in the order sent).
    order: list[int]

    @property
    def choice(self) -> int | None:
        """The position of the chosen sub-goal (None without candidates)."""
        return self.order[0] if self.order else None


class Ranker:
    """The policy's scorer of one table, its cache bounded (requests may name anything)."""

    def __init__(self, table: EmbeddingTable, max_cached: int = MAX_CACHED_SCORES):
        self.table = table
        self.max_cached = max_cached
        self._scorer = EmbeddingScorer(table.similarity_to_many)

    def rank(self, query: str, candidates: Sequence[str]) -> Ranking:
        """Rank ``candidates`` (type names, repeats allowed) for ``query`` by the policy's rule.

        A query the model lacks scores every candidate NaN (they all tie), as in the
        policy; check ``table.has(query)`` first to refuse it instead.
        """
        cands = list(candidates)
        if len(self._scorer._cache) > self.max_cached:  # a fresh scorer: the same values, recomputed
            self._scorer = EmbeddingScorer(self.table.similarity_to_many)
        scores = self._scorer.type_scores(query, cands)
        ranks = score_ranks(scores)
        order = sorted(range(len(cands)), key=ranks.__getitem__)  # stable: ties keep the order sent
        return Ranking(query, self.table.has(query), scores, ranks, order)


def rank_candidates(table: EmbeddingTable, query: str, candidates: Sequence[str]) -> Ranking:
    """:meth:`Ranker.rank` once, without keeping its cache."""
    return Ranker(table).rank(query, candidates)
