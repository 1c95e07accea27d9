"""What the KG is built from (params section ``kg``) and the error of bad KG input."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, setting
from kg.vocabulary import RELATIONS, SCENE_SPLITS


class KGInputError(InputError):
    """Bad input table or params; the message names the file and field."""


@dataclass(frozen=True)
class KGConfig:
    """The ``kg`` params section (``seed``: the global seed)."""

    source: str = setting("relations", "relations (the project's own extract stage) or openke (an OpenKE KB folder).",
                          choices=("relations", "openke"))
    openke_path: str | None = setting(
        None, "For source=openke: the folder with train2id/valid2id/test2id/entity2id/relation2id.", nullable=True)
    scene_splits: tuple[str, ...] = setting(
        ("train",), "Which scene splits the KG is built from (navigation is scored on the others).",
        item={"choices": SCENE_SPLITS}, min_len=1, unique=True)
    relations: tuple[str, ...] = setting(RELATIONS, "Relations to keep (in this order: relation ids follow it).",
                                         item={"choices": RELATIONS}, min_len=1, unique=True)
    min_support: int = setting(1, "Drop triples seen in fewer scenes than this.", min=1, max=1_000_000)
    valid_fraction: float = setting(
        0.1, "Link-prediction split of the unique triples (fractions of valid and test), seeded\n"
        "by the global seed; symmetric `near` pairs share a split, every entity keeps a\n"
        "train triple. source=openke keeps the KB's own split.", min=0.0, max=0.5)
    test_fraction: float = setting(0.1, "", min=0.0, max=0.5)
    openke_relations: tuple[str, ...] | None = setting(
        None, "For source=openke: relation names to keep (null = all of the KB's relations).",
        min_len=1, unique=True, nullable=True)
    seed: int = derived(SEED)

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
        return from_section(cls, kg, "kg", seed=int(seed))
