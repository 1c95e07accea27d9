"""Two sources of the same :class:`KnowledgeGraph`.

* :func:`kg_from_relations` aggregates the per-scene relation table
  (``data/relations/relations.parquet``) over the chosen scene splits into unique
  typed triples with ``weight`` (instances), ``support`` (scenes) and ``p_tail``
  (P(tail | head, relation) = weight share among the tails of that head and
  relation), then draws the seeded link-prediction split of ``kg.graph.split``.
* :func:`kg_from_openke` reads an OpenKE knowledge base (RoboCSE's THOR_U) and keeps
  its own split; weight and support are 1 per assertion.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from kg.graph.config import KGConfig, KGInputError
from kg.graph.io import validate_relations
from kg.graph.model import KnowledgeGraph
from kg.graph.split import link_prediction_split
from kg.openke import read_openke
from kg.vocabulary import LP_SPLITS, ROOM_TYPES, SUFFIX_KINDS, SYMMETRIC_RELATIONS

if TYPE_CHECKING:
    import pandas as pd

#: KG node kind of a RoboCSE name suffix. Receptacle locations (``.l``) are physical
#: object types like ``.o``; ``.r`` are rooms; the rest are THOR_U's concept nodes.
OPENKE_KINDS: dict[str, str] = {**SUFFIX_KINDS, "l": "object"}


def aggregate_relations(df: pd.DataFrame, cfg: KGConfig) -> tuple[pd.DataFrame, dict[str, int]]:
    """Per-scene rows -> unique (head, relation, tail) with weight, support, p_tail.

    Rows from the chosen scene splits and relations; triples supported by fewer than
    ``min_support`` scenes are dropped before ``p_tail`` is computed, so ``p_tail``
    sums to 1 over the kept tails of each (head, relation).
    """
    sel = df[df["split"].isin(cfg.scene_splits) & df["relation"].isin(cfg.relations)]
    if sel.empty:
        raise KGInputError(
            f"no relation rows in scene splits {list(cfg.scene_splits)} with relations {list(cfg.relations)}"
        )
    agg = (
        sel.groupby(["head", "relation", "tail"], sort=True)
        .agg(weight=("count", "sum"), support=("scene", "nunique"))
        .reset_index()
    )
    agg["weight"] = agg["weight"].astype(np.float64)
    agg["support"] = agg["support"].astype(np.int64)
    dropped = int((agg["support"] < cfg.min_support).sum())
    agg = agg[agg["support"] >= cfg.min_support].reset_index(drop=True)
    if agg.empty:
        raise KGInputError(f"kg.min_support={cfg.min_support} drops every triple")
    agg["p_tail"] = agg["weight"] / agg.groupby(["head", "relation"])["weight"].transform("sum")
    n_scenes = int(sel["scene"].nunique())
    return agg, {"scenes_used": n_scenes, "dropped_min_support": dropped}


def kg_from_relations(df: pd.DataFrame, cfg: KGConfig) -> KnowledgeGraph:
    """The KG of the relation table ``df`` (columns of ``relations.parquet``).

    Entities: object types in name order, then room types (the four in their
    contract order, then any other ``in_room`` tail). Triples sorted by
    (head, relation, tail) id."""
    df = validate_relations(df)
    agg, counts = aggregate_relations(df, cfg)
    names = sorted(set(agg["head"]) | set(agg["tail"]))
    rooms_seen = set(df["room_type"].dropna().unique()) | set(ROOM_TYPES)
    in_room_tails = set(agg.loc[agg["relation"] == "in_room", "tail"])
    other_rooms = sorted(n for n in names if n in in_room_tails and n not in ROOM_TYPES)
    rooms = [n for n in ROOM_TYPES if n in names] + other_rooms
    objects = [n for n in names if n not in rooms]
    unknown_rooms = [n for n in rooms if n not in rooms_seen]
    if unknown_rooms:
        raise KGInputError(f"relations: in_room tails {unknown_rooms} are not room types")
    entities = tuple(objects + rooms)
    kinds = tuple(["object"] * len(objects) + ["room"] * len(rooms))
    relations = tuple(r for r in cfg.relations if r in set(agg["relation"]))
    eidx = {e: i for i, e in enumerate(entities)}
    ridx = {r: i for i, r in enumerate(relations)}
    hid = agg["head"].map(eidx).to_numpy(np.int64)
    rid = agg["relation"].map(ridx).to_numpy(np.int64)
    tid = agg["tail"].map(eidx).to_numpy(np.int64)
    order = np.lexsort((tid, rid, hid))
    hid, rid, tid = hid[order], rid[order], tid[order]
    split = link_prediction_split(
        hid, rid, tid, cfg.valid_fraction, cfg.test_fraction, cfg.seed,
        symmetric=[ridx[r] for r in relations if r in SYMMETRIC_RELATIONS],
    )
    info: dict[str, Any] = dict(counts, scene_splits=list(cfg.scene_splits), min_support=cfg.min_support, seed=cfg.seed)
    return KnowledgeGraph(
        entities=entities,
        kinds=kinds,
        relations=relations,
        triples=np.stack([hid, rid, tid], axis=1),
        weight=agg["weight"].to_numpy(np.float64)[order],
        support=agg["support"].to_numpy(np.int64)[order],
        p_tail=agg["p_tail"].to_numpy(np.float64)[order],
        split=split,
        source="relations",
        info=info,
    )


def openke_kind(name: str) -> str:
    """Kind of a RoboCSE-style name (``apple.o`` -> object, ``kitchen.r`` -> room)."""
    suffix = name.rsplit(".", 1)[-1] if "." in name else ""
    return OPENKE_KINDS.get(suffix, "room" if name in ROOM_TYPES else "object")


def kg_from_openke(folder: Path, relations: Sequence[str] | None = None) -> KnowledgeGraph:
    """The KG of an OpenKE KB, with its own train/valid/test split.

    ``relations`` (names) keeps only those relations; None keeps all. A triple found in
    several split files is an error (it would leak between splits). Weight and support
    are 1 per assertion; p_tail = 1 / (number of tails of that head and relation).
    """
    ds = read_openke(Path(folder))
    parts, labels = [], []
    for sp in LP_SPLITS:
        arr = ds.triples.get(sp)
        if arr is not None and len(arr):
            parts.append(arr)
            labels += [sp] * len(arr)
    trip = np.concatenate(parts, axis=0)
    label = np.asarray(labels, dtype=object)
    uniq, counts = np.unique(trip, axis=0, return_counts=True)
    if (counts > 1).any():
        h, r, t = uniq[np.argmax(counts > 1)].tolist()
        raise KGInputError(
            f"{folder}: triple ({ds.entities[h]}, {ds.relations[r]}, {ds.entities[t]}) appears {counts.max()} times "
            "across the split files"
        )
    rel_names = list(ds.relations)
    if relations is not None:
        unknown = sorted(set(relations) - set(rel_names))
        if unknown:
            raise KGInputError(f"{folder}/relation2id.txt: kg.openke_relations {unknown} not in the KB {rel_names}")
        keep_rel = [i for i, n in enumerate(rel_names) if n in set(relations)]
        mask = np.isin(trip[:, 1], keep_rel)
        trip, label = trip[mask], label[mask]
        remap = np.full(len(rel_names), -1, dtype=np.int64)
        remap[keep_rel] = np.arange(len(keep_rel))
        trip = np.stack([trip[:, 0], remap[trip[:, 1]], trip[:, 2]], axis=1)
        rel_names = [rel_names[i] for i in keep_rel]
    order = np.lexsort((trip[:, 2], trip[:, 1], trip[:, 0]))
    trip, label = trip[order], label[order]
    hr = trip[:, 0] * max(len(rel_names), 1) + trip[:, 1]
    _, inv, cnt = np.unique(hr, return_inverse=True, return_counts=True)
    p_tail = 1.0 / cnt[inv.reshape(-1)]
    n = len(trip)
    return KnowledgeGraph(
        entities=tuple(ds.entities),
        kinds=tuple(openke_kind(e) for e in ds.entities),
        relations=tuple(rel_names),
        triples=trip.astype(np.int64),
        weight=np.ones(n, dtype=np.float64),
        support=np.ones(n, dtype=np.int64),
        p_tail=p_tail.astype(np.float64),
        split=label,
        source="openke",
        info={"openke_kb": Path(folder).name},
    )
