"""The typed results of relation extraction."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from kg.relations.parents import LinkFix

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass(frozen=True)
class Relation:
    head: str
    relation: str
    tail: str
    count: int


@dataclass(frozen=True)
class SceneRelations:
    scene: str
    room_type: str
    split: str
    relations: tuple[Relation, ...]
    #: object id -> (relation, direct parent id) for every object with an on/in link.
    direct_parents: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    #: (child id, parent id) links dropped as implausible.
    dropped_links: tuple[tuple[str, str], ...] = ()
    #: every flipped or dropped listed link, with its reason.
    link_fixes: tuple[LinkFix, ...] = ()
    #: parent links the scene lists (each (child, parent) once).
    listed_links: int = 0
    #: objects whose boxes are outliers (``kg.scenes.sanity``), left out of ``near``.
    near_excluded: tuple[str, ...] = ()


@dataclass(frozen=True)
class InvalidScene:
    scene: str
    reason: str
    object_id: str | None
    field: str | None

    def to_json(self) -> dict[str, str | None]:
        return {"scene": self.scene, "reason": self.reason, "object_id": self.object_id, "field": self.field}


@dataclass(frozen=True)
class ExtractResult:
    table: pa.Table
    scenes: tuple[SceneRelations, ...]
    invalid: tuple[InvalidScene, ...]
    metrics: dict[str, Any]
