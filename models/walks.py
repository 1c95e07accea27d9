"""Vectorised random walks over a CSR adjacency (DeepWalk's first-order walks).

All walkers of a chunk step together: one step is a few numpy gathers over the
whole chunk, no Python loop over walkers. Walks are cut into fixed chunks of
walkers, each with its own random stream spawned from the seed, so the walks
depend only on (graph, num_walks, walk_length, seed, weighted) — not on the
number of worker threads, which only decides how many chunks run at once
(numpy releases the GIL in the gathers, so threads do run in parallel).

A walker on a node without neighbours stays there (as if on a self-loop).
"""
from __future__ import annotations

import gc
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Walkers per chunk: small enough that a chunk's working arrays stay in cache.
CHUNK = 1 << 14


@dataclass(frozen=True)
class CSRGraph:
    """Compressed sparse rows: the neighbours of node u are ``indices[indptr[u]:indptr[u+1]]``."""

    indptr: np.ndarray  # int64 (n + 1,)
    indices: np.ndarray  # int32 (nnz,)
    weights: np.ndarray | None = None  # float64 (nnz,), > 0

    def __post_init__(self) -> None:
        if self.indptr.ndim != 1 or len(self.indptr) < 1 or self.indptr[0] != 0 or self.indptr[-1] != len(self.indices):
            raise ValueError("indptr must start at 0 and end at len(indices)")
        if self.weights is not None and len(self.weights) != len(self.indices):
            raise ValueError(f"{len(self.weights)} weights for {len(self.indices)} edges")

    @property
    def num_nodes(self) -> int:
        return len(self.indptr) - 1

    @property
    def num_edges(self) -> int:
        """Stored (directed) adjacency entries; an undirected edge counts twice, a self-loop once."""
        return len(self.indices)

    def degree(self) -> np.ndarray:
        return np.diff(self.indptr)

    def neighbours(self, u: int) -> np.ndarray:
        return self.indices[self.indptr[u]:self.indptr[u + 1]]

    @classmethod
    def from_edges(
        cls,
        src: np.ndarray,
        dst: np.ndarray,
        num_nodes: int | None = None,
        weights: np.ndarray | None = None,
        undirected: bool = True,
    ) -> "CSRGraph":
        """CSR of an edge list; parallel edges are merged (weights summed), rows sorted.

        ``undirected`` stores every edge in both directions (a self-loop once).
        """
        src = np.asarray(src, dtype=np.int64).reshape(-1)
        dst = np.asarray(dst, dtype=np.int64).reshape(-1)
        if len(src) != len(dst):
            raise ValueError(f"{len(src)} sources but {len(dst)} targets")
        if num_nodes is None:
            num_nodes = int(max(src.max(initial=-1), dst.max(initial=-1))) + 1
        if len(src) and (min(src.min(), dst.min()) < 0 or max(src.max(), dst.max()) >= num_nodes):
            raise ValueError(f"node id out of range [0, {num_nodes})")
        w = None if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        if w is not None:
            if len(w) != len(src):
                raise ValueError(f"{len(w)} weights for {len(src)} edges")
            if not (np.isfinite(w).all() and (w > 0).all()):
                raise ValueError("edge weights must be finite and > 0")
        if undirected:
            loop = src == dst
            src, dst = np.concatenate([src, dst[~loop]]), np.concatenate([dst, src[~loop]])
            if w is not None:
                w = np.concatenate([w, w[~loop]])
        key = src * num_nodes + dst
        if w is None:
            ukey = np.sort(key)  # unstable sort of the keys alone: far faster than an argsort
            if len(ukey):
                keep = np.empty(len(ukey), dtype=bool)
                keep[0] = True
                np.not_equal(ukey[1:], ukey[:-1], out=keep[1:])
                ukey = ukey[keep]
        else:
            order = np.argsort(key, kind="stable")
            key = key[order]
            first = np.ones(len(key), dtype=bool)
            first[1:] = key[1:] != key[:-1]
            ukey = key[first]
            w = np.add.reduceat(w[order], np.flatnonzero(first)) if len(key) else w
        rows = ukey // num_nodes
        indptr = np.zeros(num_nodes + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=num_nodes), out=indptr[1:])
        return cls(indptr, (ukey % num_nodes).astype(np.int32), w)


#: Uniform walks draw float32 uniforms while every degree is at most this: floor(r * d)
#: with r on float32's 2^-24 grid gives each neighbour 1/d to within 2^-24 (relative
#: bias <= d / 2^24 = 2.4e-4 here) and never reaches d. Larger degrees use exact
#: 32-bit integers (bias <= d / 2^32), about 15% slower.
FLOAT32_MAX_DEGREE = 4096


def _chunk_walks(
    g: CSRGraph, starts: np.ndarray, walk_length: int, rng: np.random.Generator,
    deg: np.ndarray, cum: np.ndarray | None, has_dead_ends: bool, out: np.ndarray,
) -> None:
    """Walk ``starts`` for ``walk_length`` nodes into ``out`` (len(starts), walk_length).

    ``deg`` is float32 (float path), uint64 (integer path) or int64 (weighted path).
    """
    m = len(starts)
    steps = np.empty((walk_length, m), dtype=np.int32)
    steps[0] = starts
    indptr, indices = g.indptr, g.indices
    lo = np.empty(m, dtype=np.int64)
    d = np.empty(m, dtype=deg.dtype)
    pos = np.empty(m, dtype=np.int64)
    if deg.dtype == np.float32:
        f = np.empty(m, dtype=np.float32)
    elif deg.dtype == np.uint64:
        x = pos.view(np.uint64)
        shift = np.uint64(32)
    for t in range(1, walk_length):
        cur = steps[t - 1]
        np.take(indptr, cur, out=lo)
        np.take(deg, cur, out=d)
        if cum is not None:
            hi = lo + d
            base = np.where(lo > 0, cum[np.maximum(lo - 1, 0)], 0.0)
            tot = cum[np.maximum(hi - 1, 0)] - base
            pos[:] = np.searchsorted(cum, base + rng.random(m) * tot, side="right")
            np.clip(pos, lo, np.maximum(hi - 1, lo), out=pos)
        elif deg.dtype == np.float32:
            rng.random(out=f, dtype=np.float32)
            f *= d
            pos[:] = f  # truncation = floor (f >= 0)
            pos += lo
        else:
            # Lemire's multiply-shift: floor(r * d / 2^32) for a uniform 32-bit r.
            x[:] = rng.integers(0, 1 << 32, size=m, dtype=np.uint32)
            np.multiply(x, d, out=x)
            np.right_shift(x, shift, out=x)
            pos += lo
        if has_dead_ends:
            dead = d == 0
            pos[dead] = 0
            nxt = indices[pos]
            steps[t] = np.where(dead, cur, nxt)
        else:
            np.take(indices, pos, out=steps[t])
    out[:] = steps.T


def random_walks(
    g: CSRGraph,
    num_walks: int,
    walk_length: int,
    seed: int,
    weighted: bool = False,
    workers: int = 1,
) -> np.ndarray:
    """``num_walks`` walks of ``walk_length`` nodes from every node: int32 (num_walks * n, walk_length).

    Round k starts one walk at every node, in an order drawn from the seed
    (DeepWalk shuffles the nodes each round). ``weighted`` picks the next node with
    probability proportional to the edge weight, otherwise uniformly.
    """
    if num_walks < 1 or walk_length < 1:
        raise ValueError(f"num_walks ({num_walks}) and walk_length ({walk_length}) must be >= 1")
    if weighted and g.weights is None:
        raise ValueError("weighted walks need a graph with weights")
    n = g.num_nodes
    ss = np.random.SeedSequence(int(seed))
    order_ss, walk_ss = ss.spawn(2)
    order_rng = np.random.default_rng(order_ss)
    starts = np.concatenate([order_rng.permutation(n).astype(np.int32) for _ in range(num_walks)]) if n else np.zeros(0, np.int32)
    total = len(starts)
    if g.num_edges == 0:  # nowhere to go: every walker stays at its start
        return np.repeat(starts[:, None], walk_length, axis=1)
    out = np.empty((total, walk_length), dtype=np.int32)
    degree = g.degree()
    has_dead_ends = bool((degree == 0).any())
    cum = np.cumsum(g.weights) if weighted else None
    if weighted:
        deg = degree.astype(np.int64)
    elif degree.max() <= FLOAT32_MAX_DEGREE:
        deg = degree.astype(np.float32)
    else:
        deg = degree.astype(np.uint64)
    bounds = list(range(0, total, CHUNK))
    rngs = [np.random.default_rng(s) for s in walk_ss.spawn(len(bounds))]

    def job(i: int) -> None:
        a = bounds[i]
        b = min(a + CHUNK, total)
        _chunk_walks(g, starts[a:b], walk_length, rngs[i], deg, cum, has_dead_ends, out[a:b])

    if workers <= 1 or len(bounds) <= 1:
        for i in range(len(bounds)):
            job(i)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(job, range(len(bounds))))
    return out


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
        return np.asarray(walks).tolist()
    finally:
        if enabled:
            gc.enable()


def token_counts(walks: np.ndarray, num_nodes: int) -> dict[int, int]:
    """{node id: occurrences} of the nodes that occur: gensim's ``build_vocab_from_freq`` input."""
    counts = np.bincount(np.asarray(walks).reshape(-1), minlength=num_nodes)
    nz = np.flatnonzero(counts)
    return dict(zip(nz.tolist(), counts[nz].tolist()))


# --------------------------------------------------------------------------- edge-list files

def read_edge_arrays(path: Path, weighted: bool = False, use_threads: bool = True):
    """Read a tab-separated ``u v [w]`` edge list (PecanPy's ``.edg``).

    Returns ``(src, dst, weights or None, names)``: int64 node ids and the names indexed
    by id. String names are numbered in order of first appearance; integer names stay
    integers and are numbered in increasing order.
    """
    import pyarrow as pa
    import pyarrow.csv as pcsv

    path = Path(path)
    ncols = 3 if weighted else 2
    try:
        table = pcsv.read_csv(
            path,
            read_options=pcsv.ReadOptions(autogenerate_column_names=True, use_threads=use_threads),
            parse_options=pcsv.ParseOptions(delimiter="\t"),
        )
    except (pa.ArrowInvalid, FileNotFoundError) as e:
        raise ValueError(f"{path}: cannot read edge list ({e})") from None
    if table.num_columns < ncols:
        raise ValueError(f"{path}: expected {ncols} tab-separated columns (u v{' w' if weighted else ''}), got {table.num_columns}")
    u = table.column(0).combine_chunks()
    v = table.column(1).combine_chunks()
    m = len(u)
    if pa.types.is_integer(u.type) and pa.types.is_integer(v.type):
        names, inv = _first_appearance_ids(np.concatenate([u.to_numpy(), v.to_numpy()]))
    else:
        both = pa.concat_arrays([u.cast(pa.string()), v.cast(pa.string())])
        enc = both.dictionary_encode()  # dictionary in order of first appearance
        names = np.asarray(enc.dictionary.to_pylist(), dtype=object)
        inv = enc.indices.to_numpy().astype(np.int64)
    w = table.column(2).to_numpy().astype(np.float64) if weighted else None
    return inv[:m], inv[m:], w, names


def read_edgelist(path: Path, weighted: bool = False, use_threads: bool = True) -> tuple[CSRGraph, np.ndarray]:
    """An edge-list file as an undirected CSR graph plus the node names indexed by id."""
    src, dst, w, names = read_edge_arrays(path, weighted, use_threads)
    return CSRGraph.from_edges(src, dst, len(names), w, undirected=True), names


def _first_appearance_ids(arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer names -> (names, ids): ids number the distinct names in increasing order."""
    arr = np.asarray(arr, dtype=np.int64)
    if not len(arr):
        return arr, arr
    lo, hi = int(arr.min()), int(arr.max())
    if hi - lo < 4 * len(arr) + 1024:  # dense range: a presence table, no sort
        present = np.zeros(hi - lo + 1, dtype=bool)
        present[arr - lo] = True
        rank = np.cumsum(present) - 1
        return np.flatnonzero(present) + lo, rank[arr - lo]
    names, inv = np.unique(arr, return_inverse=True)
    return names, inv.reshape(-1)
