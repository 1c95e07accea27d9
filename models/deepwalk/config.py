"""DeepWalk's settings (walks, skip-gram, which link-prediction splits feed the walk graph).

``p`` and ``q`` make the walks node2vec's (models.deepwalk.walks); at ``p = q = 1``
they are DeepWalk's, and the settings leave them out of :meth:`DeepWalkConfig.to_dict`
(the params recorded with the vectors), so that DeepWalk's vectors file stays the
same bytes.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, setting
from kg.vocabulary import LP_SPLITS

#: The settings recorded with the vectors, in this order (the intrinsic check's are not).
RECORDED = ("num_walks", "walk_length", "window", "dim", "weighted", "epochs", "negative", "min_count", "seed",
            "workers", "triple_splits", "p", "q")


@dataclass(frozen=True)
class DeepWalkConfig:
    """The ``deepwalk`` params section (``seed``: the global seed)."""

    num_walks: int = setting(20, "walks per node (paper appendix)", min=1, max=1_000)
    walk_length: int = setting(8, "nodes per walk (paper appendix)", min=2, max=1_000)
    window: int = setting(3, "skip-gram window (paper appendix)", min=1, max=100)
    dim: int = setting(25, "embedding dimension (paper appendix)", min=1, max=4096)
    weighted: bool = setting(False, "edge-weighted transitions (by instance count) instead of uniform")
    p: float = setting(1.0, "node2vec's biases (both > 0): each move after the first goes back to the node it came\n"
                       "from with weight 1/p, to a neighbour of that node with 1, further out with 1/q.\n"
                       "p = q = 1 is DeepWalk (the same walks and vectors, byte for byte).", min=0.0, min_open=True)
    q: float = setting(1.0, "", min=0.0, min_open=True)
    triple_splits: tuple[str, ...] = setting(
        LP_SPLITS, "Which link-prediction splits of data/kg/triples.parquet form the walk graph.",
        item={"choices": LP_SPLITS}, min_len=1, unique=True)
    small_volume: float = setting(
        0.001, "Intrinsic check (metrics.json): pickupable object types whose median box volume\n"
        "is at most this (m^3) are \"small\"; receptacles are the on/in tails except these.", min=0.0)
    intrinsic_exclude: tuple[str, ...] = setting(("Floor",), "")
    intrinsic_k: int = setting(3, "", min=1, max=1_000)
    intrinsic_random_trials: int = setting(100, "", min=1, max=100_000)
    epochs: int = setting(5, "gensim Word2Vec epochs", min=1, max=10_000)
    negative: int = setting(5, "negative samples per positive in skip-gram", min=0, max=100)
    min_count: int = setting(0, "", min=0, max=1_000_000)
    seed: int = derived(SEED)
    #: gensim's worker threads: more than one makes the vectors depend on thread timing, so it is fixed
    workers: int = derived(1)

    def __post_init__(self) -> None:
        for name in ("num_walks", "walk_length", "window", "dim", "epochs"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"deepwalk.{name}: {getattr(self, name)} must be >= 1")
        if self.walk_length < 2:
            raise InputError("deepwalk.walk_length: a walk needs at least 2 nodes")
        for name in ("p", "q"):
            value = getattr(self, name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and value > 0):
                raise InputError(f"deepwalk.{name}: {value!r} must be a number > 0")
        bad = [s for s in self.triple_splits if s not in LP_SPLITS]
        if bad or not self.triple_splits:
            raise InputError(
                f"deepwalk.triple_splits: {list(self.triple_splits)} must be a non-empty subset of "
                f"{'/'.join(LP_SPLITS)}"
            )

    @classmethod
    def from_params(cls, dw: Mapping[str, Any], seed: int) -> DeepWalkConfig:
        """From params.yaml's ``deepwalk`` section and the top-level ``seed``."""
        return from_section(cls, dw, "deepwalk", seed=int(seed))

    @property
    def node2vec(self) -> bool:
        """Whether the walks are biased (p or q other than 1)."""
        return (self.p, self.q) != (1.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in RECORDED}
        d["triple_splits"] = list(self.triple_splits)
        if not self.node2vec:  # DeepWalk's own walks: p and q change nothing, so they are not recorded
            del d["p"], d["q"]
        else:
            d["p"], d["q"] = float(self.p), float(self.q)
        return d
