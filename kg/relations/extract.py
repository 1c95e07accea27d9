"""Typed spatial relations between object types, per scene (stage ``extract``).

Per scene, aggregated to object *types* (``count`` = instances in that scene):

- ``on`` / ``in``: child -> its direct parent receptacle, one per object
  (``kg.relations.parents`` says how the parent and the relation are chosen).
- ``near``: two objects whose boxes are closer than ``near_gap`` and that are not
  parent-linked (``kg.relations.near``); box outliers (``kg.scenes.sanity``) are
  near nothing. Symmetric: rows (A, near, B) and
  (B, near, A) with the same count, the number of unordered instance pairs;
  (A, near, A) once.
- ``in_room``: object type -> the scene's room type.

With ``keep_floor`` false, ``Floor`` objects are dropped before anything else.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from pathlib import Path

from kg.relations.config import ExtractOptions
from kg.relations.model import ExtractResult, InvalidScene, Relation, SceneRelations
from kg.relations.near import near_pairs
from kg.relations.parents import direct_parents
from kg.relations.tables import relation_metrics, relations_table
from kg.scenes.model import Scene, SceneDataError
from kg.scenes.sanity import box_outliers
from kg.scenes.validation import validate_scene
from kg.vocabulary import FLOOR_TYPE, RELATIONS


def _without_floor(scene: Scene) -> Scene:
    floor_ids = {o.object_id for o in scene.objects if o.object_type == FLOOR_TYPE}
    objs = tuple(
        dataclasses.replace(o, parent_ids=tuple(p for p in o.parent_ids if p not in floor_ids))
        for o in scene.objects
        if o.object_type != FLOOR_TYPE
    )
    return Scene(scene.name, scene.room_type, scene.split, scene.source, objs, scene.reachable, scene.grid_size)


def scene_relations(scene: Scene, opts: ExtractOptions, near_excluded: Collection[str] = ()) -> SceneRelations:
    """All relations of one (validated) scene, aggregated to types; objects in
    ``near_excluded`` (box outliers) are near nothing."""
    if not opts.keep_floor:
        scene = _without_floor(scene)
    ids = {o.object_id: o for o in scene.objects}
    links = direct_parents(scene)
    parents, dropped = links.direct, links.dropped
    counts: dict[tuple[str, str, str], int] = {}

    def add(h: str, r: str, t: str, n: int = 1) -> None:
        counts[(h, r, t)] = counts.get((h, r, t), 0) + n

    for oid, (rel, pid) in parents.items():
        add(ids[oid].object_type, rel, ids[pid].object_type)
    objs = list(scene.objects)
    excluded = tuple(sorted(set(near_excluded) & set(ids)))
    for i, j in near_pairs(objs, opts.near_gap, dropped, excluded):
        a, b = objs[i].object_type, objs[j].object_type
        add(a, "near", b)
        if a != b:
            add(b, "near", a)
    for o in objs:
        add(o.object_type, "in_room", scene.room_type)
    order = {r: k for k, r in enumerate(RELATIONS)}
    rels = tuple(
        Relation(h, r, t, n)
        for (h, r, t), n in sorted(counts.items(), key=lambda kv: (order[kv[0][1]], kv[0][0], kv[0][2]))
    )
    return SceneRelations(scene.name, scene.room_type, scene.split, rels, parents, tuple(dropped), links.fixes,
                          links.listed, excluded)


def extract_relations(
    scenes: Sequence[Scene], opts: ExtractOptions, *, file: str | Path | None = None
) -> ExtractResult:
    """Validate every scene and extract its relations. An invalid scene raises
    :class:`SceneDataError` (naming ``file``, scene, object, field) unless
    ``opts.skip_invalid``, which skips it and reports it in ``invalid``. Box
    outliers (``kg.scenes.sanity``, over the valid scenes) are near nothing."""
    valid: list[Scene] = []
    invalid: list[InvalidScene] = []
    for s in scenes:
        try:
            validate_scene(s, file=file)
        except SceneDataError as e:
            if not opts.skip_invalid:
                raise
            invalid.append(InvalidScene(s.name, e.reason, e.object_id, e.field))
            continue
        valid.append(s)
    outliers: dict[str, set[str]] = {}
    for b in box_outliers(valid):
        outliers.setdefault(b.scene, set()).add(b.object_id)
    done = [scene_relations(s, opts, outliers.get(s.name, ())) for s in valid]
    table = relations_table(done)
    return ExtractResult(table, tuple(done), tuple(invalid), relation_metrics(done, invalid, scenes, opts))
