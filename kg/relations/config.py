"""The ``extract`` params section: the options of relation extraction."""
from __future__ import annotations

from dataclasses import dataclass

from kg.params import setting


@dataclass(frozen=True)
class ExtractOptions:
    """The ``extract`` params section."""

    near_gap: float = setting(0.25, "Objects whose boxes are closer than this (surface to surface, metres) and\n"
                              "not on/in each other are `near`.", min=0.0, max=10.0)
    keep_floor: bool = setting(True, "Keep `Floor` as a node (a hub that everything rests on).")
    skip_invalid: bool = setting(False, "Skip invalid scenes (listed in data/relations/invalid_scenes.json) "
                                 "instead of failing.")
