"""The ``data/relations/`` files (docs/CONTRACTS.md): the relation table's schema,
its rows, its metrics, and writing the folder deterministically."""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from kg.files import write_json
from kg.relations.config import ExtractOptions
from kg.relations.model import ExtractResult, InvalidScene, SceneRelations
from kg.scenes.model import Scene
from kg.scenes.tables import write_table
from kg.vocabulary import RELATIONS, ROOM_TYPES

RELATIONS_SCHEMA = pa.schema(
    [
        ("head", pa.string()),
        ("relation", pa.string()),
        ("tail", pa.string()),
        ("scene", pa.string()),
        ("room_type", pa.string()),
        ("split", pa.string()),
        ("count", pa.int64()),
    ]
)

RELATIONS_FILE = "relations.parquet"
INVALID_FILE = "invalid_scenes.json"
#: The few headline numbers (DVC's metric) and the full account.
METRICS_FILE = "metrics.json"
SUMMARY_FILE = "summary.json"


def relations_table(results: Iterable[SceneRelations]) -> pa.Table:
    """One row per (head, relation, tail, scene), in the scenes' and relations' order."""
    cols: dict[str, list[Any]] = {f.name: [] for f in RELATIONS_SCHEMA}
    for sr in results:
        for r in sr.relations:
            cols["head"].append(r.head)
            cols["relation"].append(r.relation)
            cols["tail"].append(r.tail)
            cols["scene"].append(sr.scene)
            cols["room_type"].append(sr.room_type)
            cols["split"].append(sr.split)
            cols["count"].append(int(r.count))
    return pa.table(cols, schema=RELATIONS_SCHEMA)


def relation_metrics(
    done: Sequence[SceneRelations], invalid: Sequence[InvalidScene], scenes: Sequence[Scene], opts: ExtractOptions
) -> dict[str, Any]:
    """Rows, instances and unique (head, tail) pairs per relation; scene and object counts."""
    kept = {sr.scene for sr in done}
    per_type: dict[str, dict[str, int]] = {r: {"rows": 0, "instances": 0, "unique_triples": 0} for r in RELATIONS}
    uniq: dict[str, set[tuple[str, str]]] = {r: set() for r in RELATIONS}
    for sr in done:
        for r in sr.relations:
            per_type[r.relation]["rows"] += 1
            per_type[r.relation]["instances"] += r.count
            uniq[r.relation].add((r.head, r.tail))
    for name in RELATIONS:
        per_type[name]["unique_triples"] = len(uniq[name])
    per_room = {rt: sum(1 for sr in done if sr.room_type == rt) for rt in ROOM_TYPES}
    return {
        "scenes": len(done),
        "invalid_scenes": len(invalid),
        "objects": sum(len(s.objects) for s in scenes if s.name in kept),
        "relations": per_type,
        "rows": sum(v["rows"] for v in per_type.values()),
        "scenes_per_room_type": per_room,
        "dropped_parent_links": sum(len(sr.dropped_links) for sr in done),
        "flipped_parent_links": sum(1 for sr in done for f in sr.link_fixes if f.action == "flipped"),
        "parent_links": {
            "listed": sum(sr.listed_links for sr in done),
            "flipped": sum(1 for sr in done for f in sr.link_fixes if f.action == "flipped"),
            "dropped": sum(1 for sr in done for f in sr.link_fixes if f.action == "dropped"),
            "fixes": [f.to_json(sr.scene) for sr in done for f in sr.link_fixes],
        },
        "near_excluded_boxes": [{"scene": sr.scene, "object_id": oid} for sr in done for oid in sr.near_excluded],
        "near_gap": opts.near_gap,
        "keep_floor": opts.keep_floor,
    }


def write_relations(result: ExtractResult, folder: Path) -> None:
    """``relations.parquet``, ``invalid_scenes.json`` (``[]`` if none), ``summary.json``
    (every count and list) and ``metrics.json`` (its headline numbers)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_table(result.table, folder / RELATIONS_FILE)
    write_json([i.to_json() for i in result.invalid], folder / INVALID_FILE)
    write_json(result.metrics, folder / SUMMARY_FILE)
    write_json(relation_headline(result.metrics), folder / METRICS_FILE)


def relation_headline(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The numbers of summary.json worth a column in ``dvc metrics show``."""
    out: dict[str, Any] = {k: summary[k] for k in ("scenes", "invalid_scenes", "rows") if k in summary}
    for relation, counts in summary.get("relations", {}).items():
        out[f"{relation}_instances"] = counts.get("instances")
    for k in ("flipped_parent_links", "dropped_parent_links"):
        if k in summary:
            out[k] = summary[k]
    return out
