"""The feature spec of the contextual scorer: every column, named, in its group.

Groups (each an ablation step; ``base`` is always on):

- ``base``: the number of candidates (the walk to a candidate is no feature: it
  changes at every step, and a prior that follows it turns back and forth);
- ``embedding``: each embedding's similarity of the query to the candidate's type,
  and that similarity less the best candidate's;
- ``object``: the candidate's relations among the objects seen (its parent's type
  similarity when the parent was seen, the types it holds), whether it stands on
  the floor, its height and box size;
- ``seen``: the bag of types seen in this episode so far, the room-type posterior
  they give and the query's presence expected from it;
- ``geometry``: the distance from the candidate to the nearest seen instance of each
  of the query's ``related_k`` most related types (and their minimum).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, setting

#: the model file and the feature spec's file (in train_context's folder and in each stored version)
MODEL_FILE = "model.json"
SPEC_FILE = "spec.json"
GROUPS = ("base", "embedding", "object", "seen", "geometry")
#: the ablation steps, each adding one group to the previous
ABLATION = (("base", "embedding"), ("base", "embedding", "object"), ("base", "embedding", "object", "seen"), GROUPS)
TARGETS = ("distance", "relative")


@dataclass(frozen=True)
class Column:
    name: str
    group: str


@dataclass(frozen=True)
class FeatureSpec:
    """Which features a model reads; :meth:`columns` names each of them in order."""

    #: the embeddings whose similarities are features (the first one also picks the related types)
    embeddings: tuple[str, ...]
    #: the types of the seen-type bag
    types: tuple[str, ...]
    rooms: tuple[str, ...]
    related_k: int = 3
    groups: tuple[str, ...] = GROUPS

    def __post_init__(self) -> None:
        unknown = [g for g in self.groups if g not in GROUPS]
        if unknown or "base" not in self.groups:
            raise InputError(f"context.groups: must include 'base' and be among {GROUPS}, got {list(self.groups)}")
        if not self.embeddings:
            raise InputError("context.embeddings: at least one embedding is needed")
        if self.related_k < 1:
            raise InputError(f"context.related_k must be at least 1, got {self.related_k}")

    def columns(self) -> tuple[Column, ...]:
        cols = [Column("n_candidates", "base")]
        if "embedding" in self.groups:
            for e in self.embeddings:
                cols += [Column(f"sim:{e}:candidate", "embedding"), Column(f"sim:{e}:candidate_vs_best", "embedding")]
        if "object" in self.groups:
            cols += [Column("parent_seen", "object"), Column("on_floor", "object"), Column("holds_n", "object")]
            for e in self.embeddings:
                cols += [Column(f"sim:{e}:parent", "object"), Column(f"sim:{e}:holds_max", "object")]
            cols += [Column(n, "object") for n in ("bottom_m", "top_m", "size_max_m", "log_volume")]
        if "seen" in self.groups:
            cols += [Column(f"seen:{t}", "seen") for t in self.types]
            cols += [Column("seen_n_types", "seen")]
            cols += [Column(f"room:{r}", "seen") for r in self.rooms]
            cols += [Column("room:query_presence", "seen")]
        if "geometry" in self.groups:
            cols += [Column(f"related{k}_m", "geometry") for k in range(1, self.related_k + 1)]
            cols += [Column("related_min_m", "geometry")]
        return tuple(cols)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns())

    def to_dict(self) -> dict[str, Any]:
        return {"embeddings": list(self.embeddings), "types": list(self.types), "rooms": list(self.rooms),
                "related_k": self.related_k, "groups": list(self.groups),
                "columns": [{"name": c.name, "group": c.group} for c in self.columns()]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FeatureSpec:
        spec = cls(tuple(d["embeddings"]), tuple(d["types"]), tuple(d["rooms"]), int(d["related_k"]),
                   tuple(d["groups"]))
        if "columns" in d and [c["name"] for c in d["columns"]] != list(spec.names):
            raise InputError("context model: the stored feature columns do not match the spec's")
        return spec


@dataclass(frozen=True)
class ContextConfig:
    """The ``context`` params section (every value checked here)."""

    embeddings: tuple[str, ...] = setting(
        ("spatial", "deepwalk", "train-geodesic"),
        "Similarity features: trained models among spatial, deepwalk, analogy, and\n"
        "train-geodesic (the training scenes' mean per-scene minimum walk between the types),\n"
        "train-instance (their mean walk from an instance of a type to the nearest query).",
        item={"choices": ("spatial", "deepwalk", "analogy", "train-geodesic", "train-instance")}, min_len=1,
        unique=True)
    groups: tuple[str, ...] = setting(
        ("base", "embedding", "object"),
        "Feature groups (base always; the ablation removes them from the end): base, embedding,\n"
        "object, seen, geometry. The seen types and the geometry are left out: on splits.val the\n"
        "model without them scored highest (README, the ablation).",
        item={"choices": GROUPS}, min_len=1, unique=True)
    related_k: int = setting(3, "the query's most related types whose seen instances are measured to", min=1,
                             max=20)
    bag_size: int = setting(16, "seen-type bag: the types whose frequency differs most between rooms", min=1,
                            max=200)
    target: str = setting("relative", "relative (walk less the decision's best: a ranking) | distance (the walk)",
                          choices=TARGETS)
    oracle_share: float = setting(0.0, "share of moves that follow the target-nearest candidate while recording",
                                  min=0.0, max=1.0)
    starts_per_pair: int = setting(2, "seeded start cells per (training scene, query type)", min=1, max=1_000)
    hard_starts_per_pair: int = setting(0, "and start cells of the hard stratum", min=0, max=1_000)
    max_decisions: int = setting(8, "decisions recorded per episode at most", min=1, max=10_000)
    commit_margin: float = setting(
        1.0, "Metres of predicted walk the sub-goal being walked to may trail the best candidate\n"
        "and be kept (scores change at every scan; chosen on splits.val, README).", min=0.0, max=1000.0)
    max_iter: int = setting(100, "boosting iterations (trees)", min=1, max=100_000)
    learning_rate: float = setting(0.1, "", min=0.0, min_open=True, max=1.0)
    max_leaf_nodes: int = setting(31, "", min=2, max=1 << 16)
    min_samples_leaf: int = setting(40, "", min=1, max=1 << 20)
    l2_regularization: float = setting(0.0, "", min=0.0)
    threads: int = setting(1, "fitting threads (one: the same bytes on any machine)", min=1, max=256)
    seed: int = derived(SEED)

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise InputError(f"context.target must be one of {TARGETS}, got {self.target!r}")
        for key in ("bag_size", "starts_per_pair", "max_decisions", "max_iter", "max_leaf_nodes", "min_samples_leaf",
                    "threads"):
            if int(getattr(self, key)) < 1:
                raise InputError(f"context.{key} must be at least 1, got {getattr(self, key)!r}")
        if int(self.hard_starts_per_pair) < 0:
            raise InputError(f"context.hard_starts_per_pair must be >= 0, got {self.hard_starts_per_pair!r}")
        if not 0 < self.learning_rate <= 1:
            raise InputError(f"context.learning_rate must be in (0, 1], got {self.learning_rate!r}")
        if not 0 <= self.oracle_share <= 1:
            raise InputError(f"context.oracle_share must be in [0, 1], got {self.oracle_share!r}")
        if not self.commit_margin >= 0:
            raise InputError(f"context.commit_margin must be >= 0, got {self.commit_margin!r}")
        if self.l2_regularization < 0:
            raise InputError(f"context.l2_regularization must be >= 0, got {self.l2_regularization!r}")

    @classmethod
    def from_params(cls, params: Mapping[str, Any], seed: int) -> ContextConfig:
        """From params.yaml's ``context`` section and the top-level ``seed``."""
        return from_section(cls, params, "context", seed=int(seed))

    def spec(self, types: Sequence[str], rooms: Sequence[str]) -> FeatureSpec:
        return FeatureSpec(tuple(self.embeddings), tuple(types), tuple(rooms), int(self.related_k),
                           tuple(self.groups))

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
