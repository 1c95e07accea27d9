"""What the KG is built from (params section ``kg``) and the error of bad KG input."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.errors import InputError
from kg.vocabulary import RELATIONS, SCENE_SPLITS


class KGInputError(InputError):
    """Bad input table or params; the message names the file and field."""


@dataclass(frozen=True)
class KGConfig:
    #: Scene splits whose relation rows form the KG.
    scene_splits: tuple[str, ...] = ("train",)
    #: Relations kept, in this order (relation ids follow it).
    relations: tuple[str, ...] = RELATIONS
    #: Drop triples seen in fewer scenes than this.
    min_support: int = 1
    #: Link-prediction split fractions of the unique triples.
    valid_fraction: float = 0.1
    test_fraction: float = 0.1
    seed: int = 33

    def __post_init__(self) -> None:
        bad = [s for s in self.scene_splits if s not in SCENE_SPLITS]
        if bad or not self.scene_splits:
            raise KGInputError(
                f"kg.scene_splits: {list(self.scene_splits)} must be a non-empty subset of {list(SCENE_SPLITS)}"
            )
        if not self.relations:
            raise KGInputError("kg.relations: empty list")
        not_str = [r for r in self.relations if not isinstance(r, str)]
        if not_str:
            raise KGInputError(
                f"kg.relations: {not_str} are not strings (YAML reads a bare on/off/yes/no as a boolean: quote it)"
            )
        unknown = [r for r in self.relations if r not in RELATIONS]
        if unknown:
            # A typo would otherwise drop that relation from the KG without a word.
            raise KGInputError(f"kg.relations: unknown relation(s) {unknown}; known: {list(RELATIONS)}")
        if int(self.min_support) < 1:
            raise KGInputError(f"kg.min_support: {self.min_support} must be >= 1")
        for name in ("valid_fraction", "test_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise KGInputError(f"kg.{name}: {v} must lie in [0, 1)")
        if self.valid_fraction + self.test_fraction >= 1.0:
            raise KGInputError("kg.valid_fraction + kg.test_fraction must be < 1")

    @classmethod
    def from_params(cls, kg: Mapping[str, Any], seed: int) -> KGConfig:
        return cls(
            scene_splits=tuple(kg.get("scene_splits", ("train",))),
            relations=tuple(kg.get("relations", RELATIONS)),
            min_support=int(kg.get("min_support", 1)),
            valid_fraction=float(kg.get("valid_fraction", 0.1)),
            test_fraction=float(kg.get("test_fraction", 0.1)),
            seed=int(seed),
        )
