"""DeepWalk (Perozzi et al. 2014) as in the paper's appendix: random walks, then skip-gram.

The KG's relations are treated as one and its edges as undirected
(:func:`models.deepwalk.graph.kg_walk_graph`); walks come from
:mod:`models.deepwalk.walks`; skip-gram is gensim ``Word2Vec(sg=1)``. The corpus is
handed to gensim as lists of integer node ids (gensim keys may be any hashable): no
string conversion, and the vocabulary is built from ``np.bincount`` of the walk
array instead of gensim's Python scan.

Determinism: ``workers=1`` (gensim's multi-thread updates race), a seed, and a
stable ``hashfxn`` (crc32, in place of Python's salted ``hash``); with integer keys
nothing depends on ``PYTHONHASHSEED`` (a test runs two fresh processes with
different hash seeds and compares the bytes).
"""
from __future__ import annotations

import gc
import zlib

import numpy as np

from kg.errors import InputError
from models.deepwalk.config import DeepWalkConfig
from models.deepwalk.walks import CSRGraph, random_walks


def stable_hash(value: object) -> int:
    """gensim ``hashfxn`` that does not depend on PYTHONHASHSEED."""
    return zlib.crc32(str(value).encode("utf-8"))


def walks_to_corpus(walks: np.ndarray) -> list[list[int]]:
    """The walk array as gensim sentences: one list of int node ids per walk.

    gensim accepts any hashable token, so no string conversion is needed. The
    cyclic garbage collector is paused while the lists are made (lists of ints hold
    no cycles; with it running, millions of new lists trigger repeated full
    collections and the conversion takes several times longer).
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        corpus: list[list[int]] = np.asarray(walks).tolist()
        return corpus
    finally:
        if enabled:
            gc.enable()


def token_counts(walks: np.ndarray, num_nodes: int) -> dict[int, int]:
    """{node id: occurrences} of the nodes that occur: gensim's ``build_vocab_from_freq`` input."""
    counts = np.bincount(np.asarray(walks).reshape(-1), minlength=num_nodes)
    nz = np.flatnonzero(counts)
    return dict(zip(nz.tolist(), counts[nz].tolist()))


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
        raise InputError(
            f"{len(missing)} nodes got no vector (min_count={cfg.min_count}): first ids {missing[:5].tolist()}"
        )
    return out


def deepwalk(g: CSRGraph, cfg: DeepWalkConfig) -> tuple[np.ndarray, np.ndarray]:
    """(vectors, walks) of a graph."""
    walks = random_walks(g, cfg.num_walks, cfg.walk_length, cfg.seed, weighted=cfg.weighted, workers=cfg.workers)
    return train_skipgram(walks, g.num_nodes, cfg), walks
