"""Random walks over a CSR adjacency, in numba kernels: DeepWalk's first-order walks,
and node2vec's second-order ones (return parameter ``p``, in-out parameter ``q``).

Every walker is independent: ``prange`` hands blocks of walkers to numba's threads,
and each random draw is a pure function of (seed, walker index, step) — a
counter-based generator (splitmix64's output function of
``key ^ walker * 0x9E3779B97F4A7C15 ^ step * 0xBF58476D1CE4E5B9``), no shared stream.
The shuffled start order of each round is drawn the same way, keyed by (round,
position). So the walks depend only on (graph, num_walks, walk_length, seed,
weighted), never on the number of worker threads or on how numba schedules them.
The kernels compile on first use and are cached on disk (``cache=True``).

A walker on a node without neighbours stays there (as if on a self-loop).

node2vec (Grover & Leskovec 2016): from ``cur``, having come from ``prev``, the next
node ``x`` is drawn with probability proportional to ``w(cur, x) * a(x)``, where
``a = 1/p`` if ``x == prev``, ``1`` if ``x`` is a neighbour of ``prev``, else ``1/q``;
the first move is first-order. The kernel samples this by rejection (as KnightKing
does): a candidate drawn as DeepWalk draws it, kept with probability ``a(x) / max a``;
the neighbour test is a binary search in ``prev``'s sorted row, made only when the
acceptance draw falls above ``min a`` (below it every candidate is kept). Attempt
``k`` of a step draws from the seed key mixed with ``k``, so the walks stay a pure
function of the inputs; after :data:`MAX_ATTEMPTS` rejections the move is drawn
exactly from the whole row (still the same distribution). ``p = q = 1`` is DeepWalk: :func:`random_walks` then runs the
first-order kernel, and the walks are DeepWalk's, byte for byte.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt
from numba import njit, prange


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
        src: npt.ArrayLike,
        dst: npt.ArrayLike,
        num_nodes: int | None = None,
        weights: npt.ArrayLike | None = None,
        undirected: bool = True,
    ) -> CSRGraph:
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


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_STEP = np.uint64(0xBF58476D1CE4E5B9)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S32 = np.uint64(32)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2^-53


@njit(cache=True, nogil=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    """splitmix64's output function: a bijection of uint64 with full avalanche."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, nogil=True, inline="always")
def _draw(key: np.uint64, walker: int, step: int) -> np.uint64:
    """The random 64 bits of (seed key, walker, step): a counter-based generator."""
    return _mix(key ^ (np.uint64(walker) * _GOLDEN) ^ (np.uint64(step) * _STEP))


#: Rejected candidates after which a node2vec move is drawn exactly instead (rejection
#: followed by an exact draw is still exact; it bounds a step's cost when the bias makes
#: acceptance rare, e.g. p and q both large on a node whose only neighbour is ``prev``).
MAX_ATTEMPTS = 32

#: Walkers stepped together inside one parallel task. A single walk is a chain of
#: dependent cache misses (row start, then neighbour); stepping a block of independent
#: walkers one step at a time, in two passes (row lookups and draws, then the
#: neighbour gathers), lets the CPU overlap many misses. Only speed depends on it.
BLOCK = 256


@njit(parallel=True, cache=True, nogil=True)
def _walk_uniform(indptr: np.ndarray, indices: np.ndarray, starts: np.ndarray, key: np.uint64, out: np.ndarray) -> None:
    """Uniform walks: the next node is ``indices[lo + floor(r32 * d / 2^32)]``.

    ``r32`` is the top 32 bits of the draw (Lemire's multiply-shift, exact in uint64
    because d < 2^32): every neighbour gets probability floor or ceil of 2^32/d over
    2^32, i.e. 1/d within 2^-32 absolute (relative bias <= d / 2^32).
    """
    total, length = out.shape
    nblocks = (total + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        a = blk * BLOCK
        m = min(a + BLOCK, total) - a
        pos = np.empty(m, dtype=np.int64)  # the chosen edge, or -1 to stay put
        for j in range(m):
            out[a + j, 0] = starts[a + j]
        for t in range(1, length):
            for j in range(m):
                cur = out[a + j, t - 1]
                lo = indptr[cur]
                d = indptr[cur + 1] - lo
                if d > 0:
                    r = _draw(key, a + j, t) >> _S32
                    pos[j] = lo + np.int64((r * np.uint64(d)) >> _S32)
                else:
                    pos[j] = -1
            for j in range(m):
                p = pos[j]
                out[a + j, t] = indices[p] if p >= 0 else out[a + j, t - 1]


@njit(parallel=True, cache=True, nogil=True)
def _start_nodes(n: int, rounds: int, key: np.uint64) -> np.ndarray:
    """Round k's block ``out[k*n:(k+1)*n]`` is a permutation of 0..n-1 (Fisher-Yates,
    draws keyed by (round, position), so rounds shuffle in parallel)."""
    out = np.empty(rounds * n, dtype=np.int32)
    for k in prange(rounds):
        base = k * n
        for i in range(n):
            out[base + i] = i
        for i in range(n - 1, 0, -1):
            r = _draw(key, k, i) >> _S32
            j = np.int64((r * np.uint64(i + 1)) >> _S32)
            tmp = out[base + i]
            out[base + i] = out[base + j]
            out[base + j] = tmp
    return out


@njit(parallel=True, cache=True, nogil=True)
def _row_cumsum(indptr: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Cumulative weights within each row (each row starts again from 0)."""
    n = len(indptr) - 1
    cum = np.empty(len(weights), dtype=np.float64)
    for u in prange(n):
        acc = 0.0
        for j in range(indptr[u], indptr[u + 1]):
            acc += weights[j]
            cum[j] = acc
    return cum


@njit(cache=True, nogil=True, inline="always")
def _weighted_index(cum: np.ndarray, lo: int, hi: int, x: float) -> int:
    """The edge of row ``[lo, hi)`` whose cumulative weight first exceeds ``x`` (a binary
    search; the answer is in [lo, hi - 1], so the last edge catches rounding)."""
    a = lo
    b = hi - 1
    while a < b:
        mid = (a + b) >> 1
        if cum[mid] > x:
            b = mid
        else:
            a = mid + 1
    return a


@njit(parallel=True, cache=True, nogil=True)
def _walk_weighted(indptr: np.ndarray, indices: np.ndarray, cum: np.ndarray, starts: np.ndarray, key: np.uint64,
                   out: np.ndarray) -> None:
    """Weighted walks: a uniform x in [0, row total) from the top 53 bits of the draw,
    then the first edge of the row whose cumulative weight exceeds x (binary search).

    ``cum`` holds the cumulative weights within each row (``_row_cumsum``).
    """
    total, length = out.shape
    nblocks = (total + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        a0 = blk * BLOCK
        m = min(a0 + BLOCK, total) - a0
        los = np.empty(m, dtype=np.int64)
        his = np.empty(m, dtype=np.int64)
        xs = np.empty(m, dtype=np.float64)
        for j in range(m):
            out[a0 + j, 0] = starts[a0 + j]
        for t in range(1, length):
            for j in range(m):
                cur = out[a0 + j, t - 1]
                lo = indptr[cur]
                hi = indptr[cur + 1]
                los[j] = lo
                his[j] = hi
                if hi > lo:
                    xs[j] = np.float64(_draw(key, a0 + j, t) >> _S11) * _INV53 * cum[hi - 1]
            for j in range(m):
                lo = los[j]
                hi = his[j]
                if hi > lo:
                    out[a0 + j, t] = indices[_weighted_index(cum, lo, hi, xs[j])]
                else:
                    out[a0 + j, t] = out[a0 + j, t - 1]


@njit(cache=True, nogil=True, inline="always")
def _has_edge(indptr: np.ndarray, indices: np.ndarray, u: int, x: int) -> bool:
    """Whether ``x`` is in ``u``'s (sorted) row: a binary search."""
    a = indptr[u]
    b = indptr[u + 1]
    while a < b:
        mid = (a + b) >> 1
        v = indices[mid]
        if v == x:
            return True
        if v < x:
            a = mid + 1
        else:
            b = mid
    return False


@njit(cache=True, nogil=True, inline="always")
def _candidate(indices: np.ndarray, cum: np.ndarray, weighted: bool, lo: int, hi: int, r: np.uint64) -> int:
    """The neighbour DeepWalk's kernels draw from the random bits ``r`` (uniform, or by weight)."""
    if not weighted:
        return indices[lo + np.int64(((r >> _S32) * np.uint64(hi - lo)) >> _S32)]
    return indices[_weighted_index(cum, lo, hi, np.float64(r >> _S11) * _INV53 * cum[hi - 1])]


@njit(parallel=True, cache=True, nogil=True)
def _walk_node2vec(indptr: np.ndarray, indices: np.ndarray, cum: np.ndarray, weighted: bool, starts: np.ndarray,
                   key: np.uint64, inv_p: float, inv_q: float, out: np.ndarray) -> None:
    """node2vec walks by rejection sampling (see the module doc); ``cum`` is the
    rows' cumulative weights when ``weighted`` (else unused).

    Unweighted with ``1/p`` above ``max(1, 1/q)`` (a walker drawn back), the return
    weight is folded: candidates come from the row's ``d`` slots plus
    ``(1/p - env) / env`` extra slots that stand for ``prev``, under the envelope
    ``env = max(1, 1/q)``, and ``prev`` is always kept. Its proposal mass then
    matches its weight, so far fewer candidates are rejected than under the envelope
    ``1/p``; the walks' distribution is the same.
    """
    total, length = out.shape
    fold = (not weighted) and inv_p > max(1.0, inv_q)
    env = max(1.0, inv_q) if fold else max(inv_p, 1.0, inv_q)
    extra = (inv_p - env) / env if fold else 0.0
    low = min(1.0, inv_q) if fold else min(inv_p, 1.0, inv_q)  # below it, every candidate but prev is kept
    nblocks = (total + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        a0 = blk * BLOCK
        m = min(a0 + BLOCK, total) - a0
        for j in range(m):
            out[a0 + j, 0] = starts[a0 + j]
        for t in range(1, length):
            for j in range(m):
                w = a0 + j
                cur = out[w, t - 1]
                lo = indptr[cur]
                hi = indptr[cur + 1]
                if hi == lo:
                    out[w, t] = cur
                    continue
                r = _draw(key, w, t)
                if t == 1:  # the first move is first-order: DeepWalk's draw
                    out[w, t] = _candidate(indices, cum, weighted, lo, hi, r)
                    continue
                prev = out[w, t - 2]
                attempt = 0
                while True:
                    if fold:
                        slot = np.float64(r >> _S11) * _INV53 * (hi - lo + extra)
                        x = indices[lo + np.int64(slot)] if slot < hi - lo else prev
                    else:
                        x = _candidate(indices, cum, weighted, lo, hi, r)
                    if fold and x == prev:
                        break
                    u = np.float64(_mix(r ^ _GOLDEN) >> _S11) * _INV53 * env
                    if u < low:
                        break
                    if x == prev:
                        a = inv_p
                    elif _has_edge(indptr, indices, prev, x):
                        a = 1.0
                    else:
                        a = inv_q
                    if u < a:
                        break
                    attempt += 1
                    r = _draw(key ^ _mix(np.uint64(attempt)), w, t)
                    if attempt == MAX_ATTEMPTS:
                        x = _exact_node2vec(indptr, indices, cum, weighted, lo, hi, prev, inv_p, inv_q, r)
                        break
                out[w, t] = x


@njit(cache=True, nogil=True)
def _exact_node2vec(indptr: np.ndarray, indices: np.ndarray, cum: np.ndarray, weighted: bool, lo: int, hi: int,
                    prev: int, inv_p: float, inv_q: float, r: np.uint64) -> int:
    """The node2vec move drawn exactly: every neighbour's ``w * a`` summed, then the
    neighbour where the draw falls (for the rare step rejection keeps missing)."""
    total = 0.0
    for k in range(lo, hi):
        total += _bias_weight(indptr, indices, cum, weighted, lo, k, prev, inv_p, inv_q)
    target = np.float64(r >> _S11) * _INV53 * total
    acc = 0.0
    for k in range(lo, hi):
        acc += _bias_weight(indptr, indices, cum, weighted, lo, k, prev, inv_p, inv_q)
        if acc > target:
            return indices[k]
    return indices[hi - 1]


@njit(cache=True, nogil=True, inline="always")
def _bias_weight(indptr: np.ndarray, indices: np.ndarray, cum: np.ndarray, weighted: bool, lo: int, k: int,
                 prev: int, inv_p: float, inv_q: float) -> float:
    """``w(cur, x) * a(x)`` of the edge at position ``k`` of ``cur``'s row (starting at ``lo``)."""
    x = indices[k]
    w = (cum[k] - (cum[k - 1] if k > lo else 0.0)) if weighted else 1.0
    if x == prev:
        return w * inv_p
    if _has_edge(indptr, indices, prev, x):
        return w
    return w * inv_q


def _rows_sorted(indptr: np.ndarray, indices: np.ndarray) -> bool:
    """Whether every row's neighbours are strictly increasing (what the node2vec neighbour test needs)."""
    if len(indices) < 2:
        return True
    up = indices[1:] > indices[:-1]
    starts = indptr[1:-1]
    starts = starts[(starts > 0) & (starts < len(indices))]
    up[starts - 1] = True  # a new row may start lower
    return bool(up.all())


def random_walks(
    g: CSRGraph,
    num_walks: int,
    walk_length: int,
    seed: int,
    weighted: bool = False,
    workers: int = 1,
    p: float = 1.0,
    q: float = 1.0,
) -> np.ndarray:
    """``num_walks`` walks of ``walk_length`` nodes from every node: int32 (num_walks * n, walk_length).

    Round k starts one walk at every node, in an order drawn from the seed
    (DeepWalk shuffles the nodes each round); row ``i`` is walker ``i``. ``weighted``
    picks the next node with probability proportional to the edge weight, otherwise
    uniformly. ``p`` and ``q`` (> 0) bias each move after the first as node2vec does
    (module doc; the rows must be sorted, as :meth:`CSRGraph.from_edges` makes them);
    ``p = q = 1`` are DeepWalk's walks. ``workers`` numba threads run the call (capped
    at numba's maximum); the result does not depend on it.
    """
    if num_walks < 1 or walk_length < 1:
        raise ValueError(f"num_walks ({num_walks}) and walk_length ({walk_length}) must be >= 1")
    if not (np.isfinite(p) and np.isfinite(q) and p > 0 and q > 0):
        raise ValueError(f"p ({p}) and q ({q}) must be finite and > 0")
    second_order = (p, q) != (1.0, 1.0)
    if weighted and g.weights is None:
        raise ValueError("weighted walks need a graph with weights")
    n = g.num_nodes
    order_key, key = (np.uint64(k) for k in np.random.SeedSequence(int(seed)).generate_state(2, np.uint64))
    indptr = np.ascontiguousarray(g.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(g.indices, dtype=np.int32)
    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
    try:
        starts = _start_nodes(n, num_walks, order_key)
        if g.num_edges == 0 or n == 0:  # nowhere to go: every walker stays at its start
            return np.repeat(starts[:, None], walk_length, axis=1)
        out = np.empty((n * num_walks, walk_length), dtype=np.int32)
        if second_order:
            if not _rows_sorted(indptr, indices):
                raise ValueError("node2vec walks need each row's neighbours sorted (CSRGraph.from_edges sorts them)")
            cum = (_row_cumsum(indptr, np.ascontiguousarray(g.weights, dtype=np.float64)) if weighted
                   else np.zeros(1, dtype=np.float64))
            _walk_node2vec(indptr, indices, cum, weighted, starts, key, 1.0 / float(p), 1.0 / float(q), out)
        elif weighted:
            cum = _row_cumsum(indptr, np.ascontiguousarray(g.weights, dtype=np.float64))
            _walk_weighted(indptr, indices, cum, starts, key, out)
        else:
            _walk_uniform(indptr, indices, starts, key, out)
    finally:
        numba.set_num_threads(before)
    return out
