"""The `spatial` model's settings (params.yaml's ``spatial`` section and the global seed)."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from kg.errors import InputError

METHODS = ("cosine", "glove")
DISTANCES = ("geodesic", "gap")


@dataclass(frozen=True)
class SpatialConfig:
    dim: int = 25
    #: cosine: unit vectors whose cosine is fitted to a decreasing function of
    #: log-closeness (1 touching, -1 at far_distance); glove: GloVe's dot product +
    #: biases fitted to log-closeness.
    method: str = "cosine"
    #: Which measured distance the model is fitted to: geodesic (metres walked between
    #: the reachable cells nearest the instances) or gap (3-D box to box, metres).
    distance: str = "geodesic"
    #: Closeness of a pair at mean distance d: offset / (offset + d), in (0, 1].
    offset: float = 2.0
    #: A pair's weight: min(1, scenes / x_max) ** alpha (scenes it co-occurs in).
    x_max: float = 10.0
    alpha: float = 0.75
    #: The distance (metres) fitted to cosine -1 (and that of pairs never sharing a scene).
    far_distance: float = 10.0
    #: The weight of pairs that never share a training scene (0: left free).
    unseen_weight: float = 0.0
    #: Object types left out of the statistics (they take the KG neighbourhood's vector).
    exclude_types: tuple[str, ...] = ("Floor",)
    max_iter: int = 3000
    seed: int = 33

    def __post_init__(self) -> None:
        if int(self.dim) < 1:
            raise InputError(f"spatial.dim: {self.dim} must be >= 1")
        if self.method not in METHODS:
            raise InputError(f"spatial.method: {self.method!r} must be one of {list(METHODS)}")
        if self.distance not in DISTANCES:
            raise InputError(f"spatial.distance: {self.distance!r} must be one of {list(DISTANCES)}")
        for name in ("offset", "x_max", "alpha", "far_distance"):
            if not float(getattr(self, name)) > 0:
                raise InputError(f"spatial.{name}: {getattr(self, name)} must be > 0")
        if not float(self.unseen_weight) >= 0:
            raise InputError(f"spatial.unseen_weight: {self.unseen_weight} must be >= 0")
        if int(self.max_iter) < 1:
            raise InputError(f"spatial.max_iter: {self.max_iter} must be >= 1")

    @classmethod
    def from_params(cls, section: Mapping[str, Any], seed: int) -> SpatialConfig:
        """From params.yaml's ``spatial`` section and the top-level ``seed``; unknown keys are an error."""
        known = set(cls.__dataclass_fields__) - {"seed"}
        unknown = sorted(set(section) - known)
        if unknown:
            raise InputError(f"params spatial: unknown key(s) {unknown}; known: {sorted(known)}")
        kw = dict(section)
        if "exclude_types" in kw:
            kw["exclude_types"] = tuple(kw["exclude_types"] or ())
        return cls(**kw, seed=int(seed))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["exclude_types"] = list(self.exclude_types)
        return d
