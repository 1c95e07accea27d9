"""DeepWalk (Perozzi et al. 2014) as in the paper's appendix, plus its intrinsic check.

The KG's relations are treated as one and its edges as undirected
(:func:`kg_walk_graph`); walks come from :mod:`models.walks`; skip-gram is gensim
``Word2Vec(sg=1)``. The corpus is handed to gensim as lists of integer node ids
(gensim keys may be any hashable): no string conversion, and the vocabulary is
built from ``np.bincount`` of the walk array instead of gensim's Python scan.

Determinism: ``workers=1`` (gensim's multi-thread updates race), a seed, and a
stable ``hashfxn`` (crc32, in place of Python's salted ``hash``); with integer keys
nothing depends on ``PYTHONHASHSEED`` (a test runs two fresh processes with
different hash seeds and compares the bytes).
"""
from __future__ import annotations

import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from models.walks import CSRGraph, random_walks, token_counts, walks_to_corpus


def stable_hash(value: object) -> int:
    """gensim ``hashfxn`` that does not depend on PYTHONHASHSEED."""
    return zlib.crc32(str(value).encode("utf-8"))


@dataclass(frozen=True)
class DeepWalkConfig:
    num_walks: int = 20
    walk_length: int = 8
    window: int = 3
    dim: int = 25
    weighted: bool = False
    epochs: int = 5
    negative: int = 5
    min_count: int = 0
    seed: int = 33
    workers: int = 1
    triple_splits: tuple[str, ...] = ("train", "valid", "test")

    def __post_init__(self) -> None:
        for name in ("num_walks", "walk_length", "window", "dim", "epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"deepwalk.{name}: {getattr(self, name)} must be >= 1")
        if self.walk_length < 2:
            raise ValueError("deepwalk.walk_length: a walk needs at least 2 nodes")
        bad = [s for s in self.triple_splits if s not in ("train", "valid", "test")]
        if bad or not self.triple_splits:
            raise ValueError(f"deepwalk.triple_splits: {list(self.triple_splits)} must be a non-empty subset of train/valid/test")

    @classmethod
    def from_params(cls, dw: Mapping[str, Any], seed: int) -> DeepWalkConfig:
        known = {f for f in cls.__dataclass_fields__}  # noqa: C416
        # Keys the stage itself reads (the intrinsic check); anything else is a typo
        # that would otherwise leave a setting silently at its default.
        stage_keys = {"small_volume", "intrinsic_exclude", "intrinsic_k", "intrinsic_random_trials"}
        unknown = sorted(set(dw) - known - stage_keys - {"seed"})
        if unknown:
            raise ValueError(f"params deepwalk: unknown key(s) {unknown}; known: {sorted(known - {'seed'} | stage_keys)}")
        kw = {k: v for k, v in dw.items() if k in known}
        if "triple_splits" in kw:
            kw["triple_splits"] = tuple(kw["triple_splits"])
        kw["seed"] = int(seed)
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["triple_splits"] = list(self.triple_splits)
        return d


def kg_walk_graph(kg, splits: Sequence[str] = ("train", "valid", "test")) -> CSRGraph:
    """Undirected, relation-merged graph of the KG's triples in ``splits``.

    A pair linked by several relations (or both directions of ``near``) becomes one
    edge whose weight is the sum of the triples' instance counts.
    """
    mask = np.isin(kg.split, list(splits))
    t = kg.triples[mask]
    return CSRGraph.from_edges(t[:, 0], t[:, 2], kg.num_entities, weights=kg.weight[mask], undirected=True)


def train_skipgram(walks: np.ndarray, num_nodes: int, cfg: DeepWalkConfig) -> np.ndarray:
    """Skip-gram vectors (num_nodes, dim) float32 from an int walk array; row i = node i.

    Every node must occur in the walks (each starts ``num_walks`` of them), else error.
    """
    from gensim.models import Word2Vec

    walks = np.asarray(walks)
    freq = token_counts(walks, num_nodes)
    model = Word2Vec(
        vector_size=cfg.dim, window=cfg.window, min_count=cfg.min_count, sg=1, hs=0, negative=cfg.negative,
        workers=1, seed=cfg.seed, hashfxn=stable_hash, epochs=cfg.epochs,
    )
    model.build_vocab_from_freq(freq)
    corpus = walks_to_corpus(walks)
    model.train(corpus_iterable=corpus, total_examples=len(corpus), total_words=int(walks.size), epochs=cfg.epochs)
    out = np.zeros((num_nodes, cfg.dim), dtype=np.float32)
    keys = np.asarray(model.wv.index_to_key, dtype=np.int64)
    out[keys] = model.wv.vectors
    missing = np.setdiff1d(np.arange(num_nodes), keys)
    if len(missing):
        raise ValueError(f"{len(missing)} nodes got no vector (min_count={cfg.min_count}): first ids {missing[:5].tolist()}")
    return out


def deepwalk(g: CSRGraph, cfg: DeepWalkConfig) -> tuple[np.ndarray, np.ndarray]:
    """(vectors, walks) of a graph."""
    walks = random_walks(g, cfg.num_walks, cfg.walk_length, cfg.seed, weighted=cfg.weighted, workers=cfg.workers)
    return train_skipgram(walks, g.num_nodes, cfg), walks


# --------------------------------------------------------------------------- intrinsic check

def _resolver(entities: Sequence[str]):
    """Map a THOR type name to a row: exact name, else RoboCSE's ``x.o`` / ``x.l``."""
    idx = {e: i for i, e in enumerate(entities)}
    low = {e.lower(): i for i, e in enumerate(entities)}

    def find(name: str, prefer: tuple[str, ...]) -> int | None:
        if name in idx:
            return idx[name]
        for suf in prefer:
            j = low.get(f"{name.lower()}{suf}")
            if j is not None:
                return j
        return low.get(name.lower())

    return find


def small_pickupable_types(objects, small_volume: float) -> list[str]:
    """Pickupable object types whose median AABB volume (m^3) is at most ``small_volume``."""
    need = ["object_type", "pickupable", "aabb_sx", "aabb_sy", "aabb_sz"]
    missing = [c for c in need if c not in objects.columns]
    if missing:
        raise ValueError(f"objects.parquet: missing column(s) {missing}")
    o = objects[objects["pickupable"].astype(bool)]
    vol = (o["aabb_sx"] * o["aabb_sy"] * o["aabb_sz"]).groupby(o["object_type"]).median()
    return sorted(vol[vol <= small_volume].index.tolist())


def _hits(unit: np.ndarray, queries: list[int], cands: np.ndarray, truth: list[set[int]], k: int) -> np.ndarray:
    out = np.zeros(len(queries), dtype=bool)
    for qi, (q, tset) in enumerate(zip(queries, truth)):
        c = cands[cands != q]
        sims = unit[c] @ unit[q]
        top = c[np.lexsort((c, -sims))[:k]]  # ties by row id
        out[qi] = bool(tset.intersection(top.tolist()))
    return out


def receptacle_check(
    vectors: np.ndarray,
    entities: Sequence[str],
    relations,
    small_types: Iterable[str],
    eval_splits: Sequence[str] = ("val", "test"),
    exclude: Iterable[str] = ("Floor",),
    k: int = 3,
    random_trials: int = 100,
    seed: int = 0,
) -> dict[str, Any]:
    """How often the top-``k`` receptacle types by cosine contain a true one.

    Queries: the ``small_types`` that sit on/in some non-excluded receptacle in the
    ``eval_splits`` scenes of the relation table. Candidates: every on/in tail type of
    the table (all scenes) but the excluded ones and the query itself. Truth: the
    query's on/in tails in the held-out scenes. Compared with ``random_trials`` draws of
    Gaussian vectors and with the exact chance rate of a random ranking.
    """
    vec = np.asarray(vectors, dtype=np.float64)
    unit = vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-12)
    find = _resolver(entities)
    excl = set(exclude)
    onin = relations[relations["relation"].isin(["on", "in"]) & ~relations["tail"].isin(excl)]
    cand_names = sorted(set(onin["tail"]))
    cand_rows = {n: find(n, (".l", ".o")) for n in cand_names}
    cands = np.asarray(sorted({r for r in cand_rows.values() if r is not None}), dtype=np.int64)
    held = onin[onin["split"].isin(list(eval_splits))]
    queries, truth, names = [], [], []
    for name in sorted(set(small_types)):
        q = find(name, (".o", ".l"))
        tails = {cand_rows.get(t) for t in held.loc[held["head"] == name, "tail"]} - {None, q}
        if q is None or not tails:
            continue
        queries.append(q)
        truth.append(tails)
        names.append(name)
    if not queries:
        return {"queries": 0, "candidates": int(len(cands)), "k": k, "hit_rate": None}
    hits = _hits(unit, queries, cands, truth, k)
    rng = np.random.default_rng(seed)
    rand = np.array([_hits(_unit(rng.standard_normal(vec.shape)), queries, cands, truth, k).mean()
                     for _ in range(random_trials)])
    from math import comb

    n_c = [len(cands) - (1 if q in set(cands.tolist()) else 0) for q in queries]
    chance = float(np.mean([1.0 - comb(n - len(t), k) / comb(n, k) for n, t in zip(n_c, truth)]))
    ents = list(entities)
    top = {}
    for name, q in zip(names, queries):
        c = cands[cands != q]
        sims = unit[c] @ unit[q]
        top[name] = [ents[i] for i in c[np.lexsort((c, -sims))[:k]].tolist()]
    return {
        "k": k,
        "queries": len(queries),
        "candidates": int(len(cands)),
        "eval_splits": list(eval_splits),
        "hit_rate": round(float(hits.mean()), 6),
        "random_vectors": {"trials": random_trials, "mean": round(float(rand.mean()), 6),
                           "std": round(float(rand.std()), 6)},
        "chance": round(chance, 6),
        "hits": {n: bool(h) for n, h in zip(names, hits.tolist())},
        "top": top,
    }


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
