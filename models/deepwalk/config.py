"""DeepWalk's settings (walks, skip-gram, which link-prediction splits feed the walk graph).

``p`` and ``q`` make the walks node2vec's (models.deepwalk.walks); at ``p = q = 1``
they are DeepWalk's, and the settings leave them out of :meth:`DeepWalkConfig.to_dict`
(the params recorded with the vectors), so that DeepWalk's vectors file stays the
same bytes.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from kg.errors import InputError
from kg.vocabulary import LP_SPLITS


@dataclass(frozen=True)
class DeepWalkConfig:
    num_walks: int = 20
    walk_length: int = 8
    window: int = 3
    dim: int = 25
    weighted: bool = False
    epochs: int = 5
    negative: int = 5
    min_count: int = 0
    seed: int = 33
    workers: int = 1
    triple_splits: tuple[str, ...] = LP_SPLITS
    #: node2vec's return parameter: a walker goes back to the node it came from with weight 1/p
    p: float = 1.0
    #: node2vec's in-out parameter: to a node two moves from the previous one with weight 1/q
    q: float = 1.0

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
        """From params.yaml's ``deepwalk`` section and the top-level ``seed``; unknown keys are an error."""
        known = set(cls.__dataclass_fields__)
        # Keys the stage itself reads (the intrinsic check); anything else is a typo
        # that would otherwise leave a setting silently at its default.
        stage_keys = {"small_volume", "intrinsic_exclude", "intrinsic_k", "intrinsic_random_trials"}
        unknown = sorted(set(dw) - known - stage_keys - {"seed"})
        if unknown:
            raise InputError(
                f"params deepwalk: unknown key(s) {unknown}; known: {sorted(known - {'seed'} | stage_keys)}"
            )
        kw = {k: v for k, v in dw.items() if k in known}
        if "triple_splits" in kw:
            kw["triple_splits"] = tuple(kw["triple_splits"])
        kw["seed"] = int(seed)
        return cls(**kw)

    @property
    def node2vec(self) -> bool:
        """Whether the walks are biased (p or q other than 1)."""
        return (self.p, self.q) != (1.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["triple_splits"] = list(self.triple_splits)
        if not self.node2vec:  # DeepWalk: recorded as it always was
            del d["p"], d["q"]
        else:
            d["p"], d["q"] = float(self.p), float(self.q)
        return d
