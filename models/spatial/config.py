"""The `spatial` model's settings (params.yaml's ``spatial`` section and the global seed)."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, setting

METHODS = ("cosine", "glove")
DISTANCES = ("geodesic", "gap")


@dataclass(frozen=True)
class SpatialConfig:
    """The ``spatial`` params section (``seed``: the global seed)."""

    dim: int = setting(25, "embedding dimension (as DeepWalk)", min=1, max=4096)
    method: str = setting(
        "cosine", "cosine: unit vectors whose cosine is fitted to a decreasing function of\n"
        "log-closeness (1 touching, -1 at far_distance) | glove: GloVe's dot product +\n"
        "biases fitted to log-closeness.", choices=METHODS)
    distance: str = setting(
        "geodesic", "geodesic (metres walked between the reachable cells nearest the instances) | gap\n"
        "(3-D box to box, metres).", choices=DISTANCES)
    offset: float = setting(2.0, "log-closeness = -log(1 + mean distance / offset), metres", min=0.0, min_open=True)
    far_distance: float = setting(10.0, "metres fitted to cosine -1 (and that of pairs never sharing a scene)",
                                  min=0.0, min_open=True)
    x_max: float = setting(10.0, "pair weight min(1, shared scenes / x_max) ** alpha", min=0.0, min_open=True)
    alpha: float = setting(0.75, "", min=0.0, min_open=True)
    unseen_weight: float = setting(
        0.0, "Weight of the pairs that never share a training scene, fitted at far_distance\n"
        "(0: left free; navigation only compares types seen in one scene).", min=0.0)
    exclude_types: tuple[str, ...] = setting(
        ("Floor",), "Types left out of the statistics (they take their KG neighbours' mean vector).", unique=True)
    max_iter: int = setting(3000, "L-BFGS iterations at most", min=1, max=1_000_000)
    seed: int = derived(SEED)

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
        """From params.yaml's ``spatial`` section and the top-level ``seed``."""
        return from_section(cls, section, "spatial", seed=int(seed))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["exclude_types"] = list(self.exclude_types)
        return d
