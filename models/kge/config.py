"""The ``analogy`` params section: ANALOGY's training (light: no torch at import, so
that the params schema derived from it stays cheap to load)."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, setting
from kg.vocabulary import LP_SPLITS

OPTIMIZERS = ("adagrad", "adam")
LOSSES = ("softplus", "cross_entropy")
REGULARIZERS = ("none", "l2", "n3")
#: the rank of a tie: mean (realistic) | optimistic | pessimistic
TIES = ("mean", "optimistic", "pessimistic")


def check_dim(dim: int) -> None:
    """A usable ANALOGY dimension (a params value): a positive multiple of 4."""
    if dim <= 0 or dim % 4:
        raise InputError(f"ANALOGY dim must be a positive multiple of 4 (d/2 real + d/4 2x2 blocks), got {dim}")


@dataclass(frozen=True)
class EvalConfig:
    filter_splits: tuple[str, ...] = LP_SPLITS
    ties: str = "mean"
    hits_at: tuple[int, ...] = (1, 3, 10)
    batch_size: int = 1024

    def __post_init__(self) -> None:
        if self.ties not in TIES:
            raise InputError(f"ties={self.ties!r}: expected one of {', '.join(TIES)}")


@dataclass(frozen=True)
class TrainConfig:
    """The ``analogy`` params section (``seed``: the global seed). The defaults are the
    tuned protocol (preset ``thor_u``)."""

    dim: int = setting(100, "entity dimension (d/2 real + d/4 complex pairs)", min=4, max=4096)
    epochs: int = setting(200, "", min=1, max=100_000)
    batch_size: int = setting(128, "", min=1, max=1 << 20)
    lr: float = setting(0.1, "learning rate", min=0.0, min_open=True)
    optimizer: str = setting("adagrad", "adagrad (paper) | adam", choices=OPTIMIZERS)
    loss: str = setting("cross_entropy", "softplus (negative sampling, RoboCSE) | cross_entropy (1-vs-all)",
                        choices=LOSSES)
    negatives: int = setting(50, "negatives per positive (softplus loss only), head or tail corrupted",
                             min=1, max=10_000)
    regularizer: str = setting("n3", "l2 | n3 | none", choices=REGULARIZERS)
    reg_weight: float = setting(0.05, "", min=0.0)
    reciprocal: bool = setting(True, "learn inverse relations; heads are predicted as tails of (t, r^-1, ?)")
    label_smoothing: float = setting(0.0, "cross_entropy only", min=0.0, max=1.0)
    init: str = setting("normal", "xavier | normal (std = init_scale)", choices=("xavier", "normal"))
    init_scale: float = setting(0.001, "", min=0.0, min_open=True)
    eval_every: int = setting(5, "epochs between validation evaluations (early stopping)", min=1, max=100_000)
    patience: int = setting(10, "evaluations without improvement before stopping", min=1, max=100_000)
    threads: int = setting(1, "torch CPU threads while training (the sums' order, so the bytes, follow it)",
                           min=1, max=256)
    filter_splits: tuple[str, ...] = setting(
        LP_SPLITS, "Filtered ranking: the triples removed from the candidate list (gt = gt2id.txt).",
        item={"choices": LP_SPLITS}, unique=True)
    ties: str = setting("mean", "rank of a tie: mean (realistic) | optimistic | pessimistic",
                        choices=TIES)
    seed: int = derived(SEED)

    def __post_init__(self) -> None:
        check_dim(self.dim)
        object.__setattr__(self, "filter_splits", tuple(self.filter_splits))
        if self.ties not in TIES:
            raise InputError(f"ties={self.ties!r}: expected one of {', '.join(TIES)}")
        checks = [
            (self.loss in LOSSES, f"loss={self.loss!r}: expected one of {', '.join(LOSSES)}"),
            (self.regularizer in REGULARIZERS,
             f"regularizer={self.regularizer!r}: expected one of {', '.join(REGULARIZERS)}"),
            (self.optimizer in OPTIMIZERS, f"optimizer={self.optimizer!r}: expected one of {', '.join(OPTIMIZERS)}"),
            (self.epochs >= 1, f"epochs={self.epochs}: must be >= 1"),
            (self.batch_size >= 1, f"batch_size={self.batch_size}: must be >= 1"),
            (self.lr > 0, f"lr={self.lr}: must be > 0"),
            (self.negatives >= 1, f"negatives={self.negatives}: must be >= 1"),
            (self.reg_weight >= 0, f"reg_weight={self.reg_weight}: must be >= 0"),
            (self.eval_every >= 1, f"eval_every={self.eval_every}: must be >= 1"),
            (self.patience >= 1, f"patience={self.patience}: must be >= 1"),
            (self.threads >= 1, f"threads={self.threads}: must be >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise InputError(f"analogy params: {msg}")

    @classmethod
    def from_mapping(cls, params: Mapping[str, Any], **overrides: Any) -> TrainConfig:
        """From a params section (e.g. params.yaml ``analogy:``), its values converted from text where they are text."""
        merged = {**dict(params), **overrides}
        seed = merged.pop("seed", None)
        types: dict[str, Any] = {f.name: type(f.default) for f in fields(cls)}
        out = {}
        for name, value in merged.items():
            typ = types.get(name)
            try:
                if name == "filter_splits":
                    value = (value,) if isinstance(value, str) else tuple(value or ())
                elif typ is bool:
                    if isinstance(value, str):
                        if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                            raise ValueError(value)
                        value = value.lower() in ("true", "1", "yes")
                    value = bool(value)
                elif typ in (int, float, str):
                    if typ is int and isinstance(value, float) and not value.is_integer():
                        raise ValueError(value)
                    value = typ(value)
            except (TypeError, ValueError):
                kind = typ.__name__ if typ else "value"
                raise InputError(f"analogy params: {name}={value!r} is not a valid {kind}") from None
            out[name] = value
        extra = {} if seed is None else {"seed": int(seed)}
        return from_section(cls, out, "analogy", **extra)

    def eval_config(self) -> EvalConfig:
        return EvalConfig(filter_splits=self.filter_splits, ties=self.ties)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["filter_splits"] = list(self.filter_splits)
        return d
