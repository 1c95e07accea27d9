"""The multi-relational knowledge graph: build it, split it, write it, load it.

Two sources give the same :class:`KnowledgeGraph`:

* :func:`kg_from_relations` aggregates the per-scene relation table
  (``data/relations/relations.parquet``) over the chosen scene splits into unique
  typed triples with ``weight`` (instances), ``support`` (scenes) and
  ``p_tail`` (P(tail | head, relation) = weight share among the tails of that
  head and relation), then draws a seeded link-prediction split in which the two
  directions of a symmetric pair (``near``) always share one split and every
  entity and relation keeps at least one train triple.
* :func:`kg_from_openke` reads an OpenKE knowledge base (RoboCSE's THOR_U) and
  keeps its own split; weight and support are 1 per assertion.

:func:`write_kg` writes ``nodes.parquet``, ``triples.parquet``, ``kg.graphml``,
``openke/`` and ``metrics.json``; :func:`load_kg` reads a folder written by it.
Nothing here imports the engine.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

ROOM_TYPES: tuple[str, ...] = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")
SCENE_SPLITS: tuple[str, ...] = ("train", "val", "test")
LP_SPLITS: tuple[str, ...] = ("train", "valid", "test")
SYMMETRIC_RELATIONS: frozenset[str] = frozenset({"near"})
RELATION_COLUMNS: tuple[str, ...] = ("head", "relation", "tail", "scene", "room_type", "split", "count")
#: RoboCSE name suffix -> kind. Objects (``.o``) and receptacle locations (``.l``) are
#: both physical object types; ``.r`` are rooms; the rest are THOR_U's concept nodes.
OPENKE_KINDS: dict[str, str] = {"o": "object", "l": "object", "r": "room", "a": "action", "m": "material", "s": "state"}


class KGInputError(ValueError):
    """Bad input table or params; the message names the file and field."""


KNOWN_RELATIONS = ("on", "in", "near", "in_room")


@dataclass(frozen=True)
class KGConfig:
    scene_splits: tuple[str, ...] = ("train",)
    relations: tuple[str, ...] = ("on", "in", "near", "in_room")
    min_support: int = 1
    valid_fraction: float = 0.1
    test_fraction: float = 0.1
    seed: int = 33

    def __post_init__(self) -> None:
        bad = [s for s in self.scene_splits if s not in SCENE_SPLITS]
        if bad or not self.scene_splits:
            raise KGInputError(f"kg.scene_splits: {list(self.scene_splits)} must be a non-empty subset of {list(SCENE_SPLITS)}")
        if not self.relations:
            raise KGInputError("kg.relations: empty list")
        bad = [r for r in self.relations if not isinstance(r, str)]
        if bad:
            raise KGInputError(
                f"kg.relations: {bad} are not strings (YAML reads a bare on/off/yes/no as a boolean: quote it)"
            )
        unknown = [r for r in self.relations if r not in KNOWN_RELATIONS]
        if unknown:
            # A typo would otherwise drop that relation from the KG without a word.
            raise KGInputError(f"kg.relations: unknown relation(s) {unknown}; known: {list(KNOWN_RELATIONS)}")
        if int(self.min_support) < 1:
            raise KGInputError(f"kg.min_support: {self.min_support} must be >= 1")
        for name in ("valid_fraction", "test_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise KGInputError(f"kg.{name}: {v} must lie in [0, 1)")
        if self.valid_fraction + self.test_fraction >= 1.0:
            raise KGInputError("kg.valid_fraction + kg.test_fraction must be < 1")

    @classmethod
    def from_params(cls, kg: dict[str, Any], seed: int) -> KGConfig:
        return cls(
            scene_splits=tuple(kg.get("scene_splits", ("train",))),
            relations=tuple(kg.get("relations", ("on", "in", "near", "in_room"))),
            min_support=int(kg.get("min_support", 1)),
            valid_fraction=float(kg.get("valid_fraction", 0.1)),
            test_fraction=float(kg.get("test_fraction", 0.1)),
            seed=int(seed),
        )


@dataclass(frozen=True, eq=False)
class KnowledgeGraph:
    """Unique typed triples over named entities; ids index ``entities`` / ``relations``.

    ``triples`` is an int64 (n, 3) array of (head, relation, tail) ids; ``weight``,
    ``support``, ``p_tail`` and ``split`` are aligned with its rows.
    """

    entities: tuple[str, ...]
    kinds: tuple[str, ...]
    relations: tuple[str, ...]
    triples: np.ndarray
    weight: np.ndarray
    support: np.ndarray
    p_tail: np.ndarray
    split: np.ndarray
    source: str = "relations"
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.triples)
        if len(self.kinds) != len(self.entities):
            raise ValueError(f"{len(self.entities)} entities but {len(self.kinds)} kinds")
        if len(set(self.entities)) != len(self.entities):
            raise ValueError("duplicate entity names")
        if np.asarray(self.triples).shape != (n, 3):
            raise ValueError(f"triples must be (n, 3), got {np.asarray(self.triples).shape}")
        for name in ("weight", "support", "p_tail", "split"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, triples {n}")
        if n:
            if self.triples[:, [0, 2]].min() < 0 or self.triples[:, [0, 2]].max() >= len(self.entities):
                raise ValueError("entity id out of range")
            if self.triples[:, 1].min() < 0 or self.triples[:, 1].max() >= len(self.relations):
                raise ValueError("relation id out of range")
        bad = set(np.unique(self.split).tolist()) - set(LP_SPLITS)
        if bad:
            raise ValueError(f"unknown link-prediction splits {sorted(bad)}")

    @property
    def num_entities(self) -> int:
        return len(self.entities)

    @cached_property
    def entity_index(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.entities)}

    def split_triples(self, name: str) -> np.ndarray:
        """(head, relation, tail) ids of one link-prediction split."""
        if name not in LP_SPLITS:
            raise KeyError(f"unknown split {name!r}; have {list(LP_SPLITS)}")
        return self.triples[self.split == name]

    @cached_property
    def graph(self):
        """networkx MultiDiGraph: node attr ``kind``; one edge per triple, key = relation."""
        import networkx as nx

        g = nx.MultiDiGraph()
        for e, k in zip(self.entities, self.kinds):
            g.add_node(e, kind=k)
        for (h, r, t), w, s, p, sp in zip(
            self.triples.tolist(), self.weight.tolist(), self.support.tolist(), self.p_tail.tolist(), self.split.tolist()
        ):
            rel = self.relations[r]
            g.add_edge(self.entities[h], self.entities[t], key=rel, relation=rel, weight=float(w),
                       support=int(s), p_tail=float(p), split=sp)
        return g

    def degrees(self) -> np.ndarray:
        """Typed-edge degree (in + out, self-loops twice) of every entity, int64."""
        n = len(self.entities)
        return (np.bincount(self.triples[:, 0], minlength=n) + np.bincount(self.triples[:, 2], minlength=n)).astype(np.int64)

    def to_frame(self):
        import pandas as pd

        ents = np.asarray(self.entities, dtype=object)
        rels = np.asarray(self.relations, dtype=object)
        return pd.DataFrame({
            "head": ents[self.triples[:, 0]] if len(self.triples) else np.array([], dtype=object),
            "relation": rels[self.triples[:, 1]] if len(self.triples) else np.array([], dtype=object),
            "tail": ents[self.triples[:, 2]] if len(self.triples) else np.array([], dtype=object),
            "weight": self.weight.astype(np.float64),
            "support": self.support.astype(np.int64),
            "p_tail": self.p_tail.astype(np.float64),
            "split": self.split.astype(object),
        })


# --------------------------------------------------------------------------- relations source

def read_relations(path: Path):
    """Read ``relations.parquet`` and check its columns (errors name the file and field)."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise KGInputError(f"{path}: relation table not found")
    table = pq.read_table(path)
    missing = [c for c in RELATION_COLUMNS if c not in table.column_names]
    if missing:
        raise KGInputError(f"{path}: missing column(s) {missing}; have {table.column_names}")
    df = table.select(list(RELATION_COLUMNS)).to_pandas()
    return validate_relations(df, str(path))


def validate_relations(df, where: str = "relations"):
    missing = [c for c in RELATION_COLUMNS if c not in df.columns]
    if missing:
        raise KGInputError(f"{where}: missing column(s) {missing}")
    for col in ("head", "relation", "tail", "scene", "split"):
        if df[col].isna().any():
            row = int(np.flatnonzero(df[col].isna().to_numpy())[0])
            raise KGInputError(f"{where}: field {col!r} is null in row {row}")
    bad = sorted(set(df["split"].unique()) - set(SCENE_SPLITS))
    if bad:
        raise KGInputError(f"{where}: field 'split' has unknown values {bad}; expected {list(SCENE_SPLITS)}")
    counts = df["count"].to_numpy()
    if df["count"].isna().any() or (counts < 1).any():
        row = int(np.flatnonzero(df["count"].isna().to_numpy() | (np.nan_to_num(counts.astype(float)) < 1))[0])
        raise KGInputError(f"{where}: field 'count' must be an integer >= 1 (row {row}: {df['count'].iloc[row]!r})")
    return df


def aggregate_relations(df, cfg: KGConfig):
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


def link_prediction_split(
    heads: np.ndarray,
    relations: np.ndarray,
    tails: np.ndarray,
    valid_fraction: float,
    test_fraction: float,
    seed: int,
    symmetric: Iterable[int] = (),
) -> np.ndarray:
    """Seeded train/valid/test labels for unique triples given as id arrays.

    Triples are grouped first: (r, min(h, t), max(h, t)) for symmetric relations, so
    both directions of a pair share a split; (r, h, t) otherwise. Groups are sorted,
    permuted by ``seed``, and the first ``round(test_fraction * G)`` go to test, the next
    ``round(valid_fraction * G)`` to valid. Then, in permuted order, a held-out group
    whose head, tail or relation has no train triple yet is moved to train, so every
    entity and relation is trainable (held-out fractions may end a little lower).
    """
    h = np.asarray(heads, dtype=np.int64)
    r = np.asarray(relations, dtype=np.int64)
    t = np.asarray(tails, dtype=np.int64)
    sym = np.isin(r, np.fromiter(symmetric, dtype=np.int64))
    a = np.where(sym, np.minimum(h, t), h)
    b = np.where(sym, np.maximum(h, t), t)
    keys = np.stack([r, a, b], axis=1)
    uniq, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    n_groups = len(uniq)
    rng = np.random.default_rng(seed)
    order = rng.permutation(n_groups)
    n_test = int(round(test_fraction * n_groups))
    n_valid = int(round(valid_fraction * n_groups))
    label = np.zeros(n_groups, dtype=np.int8)  # 0 train, 1 valid, 2 test
    label[order[:n_test]] = 2
    label[order[n_test:n_test + n_valid]] = 1

    members: list[list[int]] = [[] for _ in range(n_groups)]
    for i, g in enumerate(group.tolist()):
        members[g].append(i)
    train_rows = label[group] == 0
    ent_seen = np.zeros(int(max(h.max(initial=-1), t.max(initial=-1))) + 1, dtype=bool)
    rel_seen = np.zeros(int(r.max(initial=-1)) + 1, dtype=bool)
    ent_seen[h[train_rows]] = True
    ent_seen[t[train_rows]] = True
    rel_seen[r[train_rows]] = True
    for g in order[: n_test + n_valid].tolist():
        rows = members[g]
        if all(ent_seen[h[i]] and ent_seen[t[i]] and rel_seen[r[i]] for i in rows):
            continue
        label[g] = 0
        for i in rows:
            ent_seen[h[i]] = ent_seen[t[i]] = rel_seen[r[i]] = True
    return np.asarray(LP_SPLITS, dtype=object)[label[group]]


def kg_from_relations(df, cfg: KGConfig) -> KnowledgeGraph:
    """The KG of the relation table ``df`` (columns of ``relations.parquet``)."""
    df = validate_relations(df)
    agg, info = aggregate_relations(df, cfg)
    names = sorted(set(agg["head"]) | set(agg["tail"]))
    rooms_seen = set(df["room_type"].dropna().unique()) | set(ROOM_TYPES)
    in_room_tails = set(agg.loc[agg["relation"] == "in_room", "tail"])
    rooms = [n for n in ROOM_TYPES if n in names] + sorted(n for n in names if n in in_room_tails and n not in ROOM_TYPES)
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
    info = dict(info, scene_splits=list(cfg.scene_splits), min_support=cfg.min_support, seed=cfg.seed)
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


# --------------------------------------------------------------------------- OpenKE source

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
    from kg.openke import read_openke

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
            f"{folder}: triple ({ds.entities[h]}, {ds.relations[r]}, {ds.entities[t]}) appears {counts.max()} times across the split files"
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


# --------------------------------------------------------------------------- metrics, write, load

def kg_metrics(kg: KnowledgeGraph) -> dict[str, Any]:
    deg = kg.degrees()
    kinds = np.asarray(kg.kinds, dtype=object)
    rel = kg.triples[:, 1]
    by_rel = {name: int((rel == i).sum()) for i, name in enumerate(kg.relations)}
    by_rel_split = {
        name: {sp: int(((rel == i) & (kg.split == sp)).sum()) for sp in LP_SPLITS} for i, name in enumerate(kg.relations)
    }
    head_kind = kinds[kg.triples[:, 0]] if len(kg.triples) else np.array([], dtype=object)
    tail_kind = kinds[kg.triples[:, 2]] if len(kg.triples) else np.array([], dtype=object)
    pair = {}
    for hk, tk in zip(head_kind.tolist(), tail_kind.tolist()):
        pair[f"{hk}->{tk}"] = pair.get(f"{hk}->{tk}", 0) + 1
    top = np.lexsort((np.arange(len(deg)), -deg))[:10]
    isolated = int((deg == 0).sum())
    summary = lambda d: {  # noqa: E731
        "min": int(d.min()), "median": float(np.median(d)), "mean": round(float(d.mean()), 6), "max": int(d.max())
    } if len(d) else {}
    return {
        "source": kg.source,
        **{k: v for k, v in kg.info.items()},
        "nodes": {
            "total": len(kg.entities),
            "by_kind": {k: int((kinds == k).sum()) for k in sorted(set(kg.kinds))},
            "isolated": isolated,
        },
        "edges": {
            "total": int(len(kg.triples)),
            "by_relation": by_rel,
            "by_split": {sp: int((kg.split == sp).sum()) for sp in LP_SPLITS},
            "by_relation_split": by_rel_split,
            "by_kind_pair": dict(sorted(pair.items())),
        },
        "degree": {
            **summary(deg),
            "by_kind": {k: summary(deg[kinds == k]) for k in sorted(set(kg.kinds))},
            "top": [[kg.entities[i], int(deg[i])] for i in top.tolist()],
        },
    }


def write_kg(folder: Path, kg: KnowledgeGraph) -> dict[str, Any]:
    """Write the five outputs into ``folder``; returns the metrics written."""
    import networkx as nx
    import pyarrow as pa
    import pyarrow.parquet as pq

    from kg.openke import write_openke

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {b"kg": json.dumps({"source": kg.source, "relations": list(kg.relations)}, sort_keys=True).encode()}
    nodes = pa.table(
        [pa.array(list(kg.entities), pa.string()), pa.array(list(kg.kinds), pa.string()), pa.array(kg.degrees(), pa.int64())],
        schema=pa.schema([("entity", pa.string()), ("kind", pa.string()), ("degree", pa.int64())], metadata=meta),
    )
    pq.write_table(nodes, folder / "nodes.parquet", compression="zstd")
    df = kg.to_frame()
    tschema = pa.schema(
        [("head", pa.string()), ("relation", pa.string()), ("tail", pa.string()), ("weight", pa.float64()),
         ("support", pa.int64()), ("p_tail", pa.float64()), ("split", pa.string())],
        metadata=meta,
    )
    triples = pa.Table.from_pandas(df, schema=tschema, preserve_index=False).replace_schema_metadata(meta)
    pq.write_table(triples, folder / "triples.parquet", compression="zstd")
    nx.write_graphml(kg.graph, folder / "kg.graphml")
    splits = {sp: kg.split_triples(sp) for sp in LP_SPLITS}
    splits["gt"] = kg.triples  # every triple: the filter set of filtered ranking
    write_openke(folder / "openke", list(kg.entities), list(kg.relations), splits)
    metrics = kg_metrics(kg)
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return metrics


def load_kg(path: Path) -> KnowledgeGraph:
    """Read a folder written by :func:`write_kg` (``data/kg/``)."""
    import pyarrow.parquet as pq

    folder = Path(path)
    for name in ("nodes.parquet", "triples.parquet"):
        if not (folder / name).exists():
            raise KGInputError(f"{folder / name}: not found (run build_kg)")
    nodes = pq.read_table(folder / "nodes.parquet")
    for col in ("entity", "kind"):
        if col not in nodes.column_names:
            raise KGInputError(f"{folder / 'nodes.parquet'}: missing column {col!r}")
    tt = pq.read_table(folder / "triples.parquet")
    missing = [c for c in ("head", "relation", "tail", "weight", "support", "p_tail", "split") if c not in tt.column_names]
    if missing:
        raise KGInputError(f"{folder / 'triples.parquet'}: missing column(s) {missing}")
    meta = json.loads((tt.schema.metadata or {}).get(b"kg", b"{}"))
    entities = nodes.column("entity").to_pylist()
    eidx = {e: i for i, e in enumerate(entities)}
    rel_col = tt.column("relation").to_pylist()
    relations = list(meta.get("relations") or dict.fromkeys(rel_col))
    ridx = {r: i for i, r in enumerate(relations)}

    def ids(col: str, index: dict[str, int], fname: str) -> np.ndarray:
        vals = tt.column(col).to_pylist() if col != "relation" else rel_col
        try:
            return np.fromiter((index[v] for v in vals), dtype=np.int64, count=len(vals))
        except KeyError as e:
            raise KGInputError(f"{folder / 'triples.parquet'}: field {col!r} value {e.args[0]!r} not in {fname}") from None

    trip = np.stack([ids("head", eidx, "nodes.parquet"), ids("relation", ridx, "the relation list"),
                     ids("tail", eidx, "nodes.parquet")], axis=1) if tt.num_rows else np.zeros((0, 3), np.int64)
    return KnowledgeGraph(
        entities=tuple(entities),
        kinds=tuple(nodes.column("kind").to_pylist()),
        relations=tuple(relations),
        triples=trip,
        weight=tt.column("weight").to_numpy().astype(np.float64),
        support=tt.column("support").to_numpy().astype(np.int64),
        p_tail=tt.column("p_tail").to_numpy().astype(np.float64),
        split=np.asarray(tt.column("split").to_pylist(), dtype=object),
        source=str(meta.get("source", "relations")),
    )
