"""DeepWalk's intrinsic check: do a small object's nearest receptacle types hold it?

Used by the ``train_deepwalk`` stage as a sanity figure next to the vectors (the
receptacle top-k hit rate, against random vectors and the exact chance rate).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from math import comb
from typing import Any

import numpy as np

from kg.errors import InputError
from models.deepwalk.config import DeepWalkConfig


def _resolver(entities: Sequence[str]) -> Callable[[str, tuple[str, ...]], int | None]:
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


def small_pickupable_types(objects: Any, small_volume: float) -> list[str]:
    """Pickupable object types whose median AABB volume (m^3) is at most ``small_volume``.

    ``objects`` is a DataFrame with the columns of ``data/scenes/objects.parquet`` named below.
    """
    need = ["object_type", "pickupable", "aabb_sx", "aabb_sy", "aabb_sz"]
    missing = [c for c in need if c not in objects.columns]
    if missing:
        raise InputError(f"objects.parquet: missing column(s) {missing}")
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
    relations: Any,
    small_types: Iterable[str],
    config: DeepWalkConfig,
    eval_splits: Sequence[str] = ("val", "test"),
) -> dict[str, Any]:
    """How often the top-``k`` receptacle types by cosine contain a true one (``k``,
    ``exclude``, ``random_trials``, ``seed``: the config's ``intrinsic_*`` keys and seed).

    Queries: the ``small_types`` that sit on/in some non-excluded receptacle in the
    ``eval_splits`` scenes of the relation table. Candidates: every on/in tail type of
    the table (all scenes) but the excluded ones and the query itself. Truth: the
    query's on/in tails in the held-out scenes. Compared with ``random_trials`` draws of
    Gaussian vectors and with the exact chance rate of a random ranking.
    """
    vec = np.asarray(vectors, dtype=np.float64)
    unit = vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-12)
    find = _resolver(entities)
    exclude, k, random_trials, seed = (config.intrinsic_exclude, config.intrinsic_k, config.intrinsic_random_trials,
                                       config.seed)
    excl = set(exclude)
    onin = relations[relations["relation"].isin(["on", "in"]) & ~relations["tail"].isin(excl)]
    cand_names = sorted(set(onin["tail"]))
    cand_rows = {n: find(n, (".l", ".o")) for n in cand_names}
    cands = np.asarray(sorted({r for r in cand_rows.values() if r is not None}), dtype=np.int64)
    held = onin[onin["split"].isin(list(eval_splits))]
    queries: list[int] = []
    truth: list[set[int]] = []
    names: list[str] = []
    for name in sorted(set(small_types)):
        q = find(name, (".o", ".l"))
        rows = (cand_rows.get(t) for t in held.loc[held["head"] == name, "tail"])
        tails = {r for r in rows if r is not None and r != q}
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
    unit: np.ndarray = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return unit
