"""models.deepwalk.walks: CSR construction and the vectorised walk kernel (and edge-list files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models.deepwalk.edgelist import read_edgelist
from models.deepwalk.walks import BLOCK, CSRGraph, random_walks


def random_graph(n: int = 3000, m: int = 12000, seed: int = 0) -> CSRGraph:
    rng = np.random.default_rng(seed)
    return CSRGraph.from_edges(rng.integers(0, n, m), rng.integers(0, n, m), n)


def edge_set(g: CSRGraph) -> set[tuple[int, int]]:
    rows = np.repeat(np.arange(g.num_nodes), g.degree())
    return set(zip(rows.tolist(), g.indices.tolist()))


def test_from_edges_merges_symmetrises_and_sorts() -> None:
    g = CSRGraph.from_edges([0, 1, 0, 2, 2], [1, 0, 2, 2, 3], 5, weights=[1.0, 2.0, 3.0, 4.0, 5.0])
    assert g.indptr.tolist() == [0, 2, 3, 6, 7, 7]
    assert g.indices.tolist() == [1, 2, 0, 0, 2, 3, 2]
    # (0,1) and (1,0) merge: weight 3 both ways; the self-loop is stored once
    assert g.weights is not None
    assert g.weights.tolist() == [3.0, 3.0, 3.0, 3.0, 4.0, 5.0, 5.0]
    d = CSRGraph.from_edges([0, 0], [1, 1], 2, undirected=False)
    assert d.indptr.tolist() == [0, 1, 1] and d.indices.tolist() == [1]
    with pytest.raises(ValueError, match="out of range"):
        CSRGraph.from_edges([0], [5], 3)
    with pytest.raises(ValueError, match="> 0"):
        CSRGraph.from_edges([0], [1], 2, weights=[0.0])


def test_walks_follow_edges_start_everywhere_and_are_seeded() -> None:
    g = random_graph()
    assert g.num_nodes * 20 > 2 * BLOCK  # several blocks of walkers
    w = random_walks(g, 20, 8, seed=5)
    assert w.shape == (20 * g.num_nodes, 8) and w.dtype == np.int32
    assert (np.bincount(w[:, 0], minlength=g.num_nodes) == 20).all()
    # round k starts every node once
    for k in (0, 19):
        assert sorted(w[k * g.num_nodes:(k + 1) * g.num_nodes, 0].tolist()) == list(range(g.num_nodes))
    edges = edge_set(g)
    dead = set(np.flatnonzero(g.degree() == 0).tolist())
    steps = set(zip(w[:, :-1].ravel().tolist(), w[:, 1:].ravel().tolist()))
    assert all(s in edges or (s[0] == s[1] and s[0] in dead) for s in steps)
    assert np.array_equal(w, random_walks(g, 20, 8, seed=5))
    assert np.array_equal(w, random_walks(g, 20, 8, seed=5, workers=2))
    assert not np.array_equal(w, random_walks(g, 20, 8, seed=6))


def test_uniform_and_weighted_transition_frequencies() -> None:
    # star: 0 linked to 1..4 with weights 1, 2, 3, 4
    g = CSRGraph.from_edges([0, 0, 0, 0], [1, 2, 3, 4], 5, weights=[1.0, 2.0, 3.0, 4.0])
    n = 40000
    for weighted, p in ((False, np.full(4, 0.25)), (True, np.arange(1, 5) / 10.0)):
        w = random_walks(g, n, 3, seed=1, weighted=weighted)
        nxt = w[w[:, 0] == 0, 1]
        freq = np.bincount(nxt, minlength=5)[1:] / len(nxt)
        sd = np.sqrt(p * (1 - p) / len(nxt))
        assert np.all(np.abs(freq - p) < 5 * sd), (weighted, freq)
        # from a leaf the only move is back to the hub
        assert (w[w[:, 0] != 0, 1] == 0).all()
    with pytest.raises(ValueError, match="weights"):
        random_walks(CSRGraph.from_edges([0], [1], 2), 1, 3, seed=0, weighted=True)


def test_isolated_node_stays_put() -> None:
    g = CSRGraph.from_edges([0], [1], 3)
    w = random_walks(g, 3, 5, seed=0)
    assert (w[w[:, 0] == 2] == 2).all()
    assert set(w[w[:, 0] == 0].ravel().tolist()) <= {0, 1}
    wg = CSRGraph.from_edges([0, 1], [1, 2], 4, weights=[1.0, 2.0])  # node 3 last and isolated
    ww = random_walks(wg, 4, 5, seed=0, weighted=True)
    assert (ww[ww[:, 0] == 3] == 3).all()
    empty = random_walks(CSRGraph.from_edges([], [], 3), 2, 4, seed=0)
    assert empty.shape == (6, 4) and (empty == empty[:, :1]).all()


def test_read_edgelist_names_and_ints(tmp_path: Path) -> None:
    p = tmp_path / "g.edg"
    p.write_text("a\tb\nb\tc\nc\ta\nd\ta\n")
    g, names = read_edgelist(p)
    assert names.tolist() == ["a", "b", "c", "d"]
    assert g.neighbours(0).tolist() == [1, 2, 3]
    q = tmp_path / "i.edg"
    q.write_text("10\t7\t2.5\n7\t3\t1\n")
    g, names = read_edgelist(q, weighted=True)
    assert names.tolist() == [3, 7, 10]
    assert g.weights is not None
    assert g.neighbours(1).tolist() == [0, 2] and g.weights.tolist() == [1.0, 1.0, 2.5, 2.5]
    r = tmp_path / "sparse.edg"
    r.write_text("1000000000\t5\n5\t7\n")
    g, names = read_edgelist(r)
    assert names.tolist() == [5, 7, 1000000000] and g.neighbours(0).tolist() == [1, 2]
    with pytest.raises(ValueError, match="columns"):
        read_edgelist(p, weighted=True)


def test_high_degree_hub_picks_uniformly_among_many_neighbours() -> None:
    leaves = 5000  # a hub of high degree: each neighbour must stay reachable, uniformly
    g = CSRGraph.from_edges(np.zeros(leaves, dtype=int), np.arange(1, leaves + 1), leaves + 1)
    w = random_walks(g, 4, 3, seed=2)
    from_leaf = w[w[:, 0] != 0]
    assert (from_leaf[:, 1] == 0).all() and (from_leaf[:, 2] >= 1).all()
    picks = from_leaf[:, 2]
    n = len(picks)
    assert abs((picks <= leaves // 2).mean() - 0.5) < 5 * np.sqrt(0.25 / n)
    expected_distinct = leaves * (1 - np.exp(-n / leaves))
    assert len(np.unique(picks)) > 0.97 * expected_distinct


def test_walks_identical_for_any_number_of_workers_and_seeded() -> None:
    import numba

    g = random_graph(seed=3)
    rng = np.random.default_rng(0)
    wg = CSRGraph(g.indptr, g.indices, rng.uniform(0.1, 5.0, g.num_edges))
    before = numba.get_num_threads()
    for weighted in (False, True):
        one = random_walks(wg, 7, 9, seed=11, weighted=weighted, workers=1)
        assert np.array_equal(one, random_walks(wg, 7, 9, seed=11, weighted=weighted, workers=2))
        assert np.array_equal(one, random_walks(wg, 7, 9, seed=11, weighted=weighted, workers=64))  # capped
        assert np.array_equal(one, random_walks(wg, 7, 9, seed=11, weighted=weighted))
        other = random_walks(wg, 7, 9, seed=12, weighted=weighted, workers=2)
        assert not np.array_equal(one, other)
        assert (one[:, 1:] != other[:, 1:]).mean() > 0.5  # not just a shifted copy
        # every step follows an edge
        edges = edge_set(wg)
        steps = set(zip(one[:, :-1].ravel().tolist(), one[:, 1:].ravel().tolist()))
        dead = set(np.flatnonzero(wg.degree() == 0).tolist())
        assert all(s in edges or (s[0] == s[1] and s[0] in dead) for s in steps)
    assert numba.get_num_threads() == before  # restored after the call
    # a shorter walk is a prefix of a longer one with the same seed (draws keyed by walker and step)
    assert np.array_equal(random_walks(g, 3, 4, seed=2), random_walks(g, 3, 9, seed=2)[:, :4])


def test_steps_are_independent_draws() -> None:
    # star 0 - {1..4}: a walk from the hub alternates hub / leaf; the two leaf choices
    # (steps 1 and 3) of one walker must be independent and uniform over the 16 pairs
    g = CSRGraph.from_edges([0, 0, 0, 0], [1, 2, 3, 4], 5)
    w = random_walks(g, 40000, 4, seed=4, workers=2)
    hub = w[w[:, 0] == 0]
    assert (hub[:, 2] == 0).all()
    pairs = np.bincount((hub[:, 1] - 1) * 4 + (hub[:, 3] - 1), minlength=16)
    expected = len(hub) / 16
    chi2 = ((pairs - expected) ** 2 / expected).sum()
    assert chi2 < 45.0, pairs  # 15 degrees of freedom: p ~ 1e-4


def test_weighted_transitions_match_weights_on_many_rows() -> None:
    rng = np.random.default_rng(7)
    n = 200
    src = rng.integers(0, n, 3000)
    dst = rng.integers(0, n, 3000)
    g = CSRGraph.from_edges(src, dst, n, weights=rng.uniform(0.01, 10.0, 3000))
    w = random_walks(g, 400, 2, seed=9, weighted=True, workers=2)
    # pooled over all rows: observed counts per edge vs. their probabilities
    row = np.repeat(np.arange(n), g.degree())
    assert g.weights is not None
    rowsum = np.bincount(row, weights=g.weights, minlength=n)
    p = g.weights / rowsum[row]
    key = w[:, 0].astype(np.int64) * n + w[:, 1]
    edge_key = row.astype(np.int64) * n + g.indices
    pos = np.searchsorted(edge_key, key)
    assert (edge_key[pos] == key).all()  # every move is an edge
    observed = np.bincount(pos, minlength=g.num_edges)
    expected = p * 400
    z = (observed - expected) / np.sqrt(expected * (1 - p))
    assert abs(z.mean()) < 0.1 and 0.8 < z.std() < 1.2, (z.mean(), z.std())
    assert np.abs(z).max() < 6


def test_each_round_is_its_own_shuffle() -> None:
    g = random_graph(n=500, m=2000)
    w = random_walks(g, 4, 2, seed=1, workers=2)
    rounds = w[:, 0].reshape(4, g.num_nodes)
    assert all(sorted(r.tolist()) == list(range(g.num_nodes)) for r in rounds)
    assert not (rounds[0] == np.arange(g.num_nodes)).all()
    assert all((rounds[0] != rounds[k]).mean() > 0.9 for k in (1, 2, 3))
    assert random_walks(CSRGraph.from_edges([], [], 0), 3, 4, seed=0).shape == (0, 4)


# --------------------------------------------------------------------------- node2vec

def cycle(n: int, weights: np.ndarray | None = None) -> CSRGraph:
    """The cycle 0-1-...-(n-1)-0: from any node, one neighbour is where the walker came
    from and the other is two moves away from it (n >= 5: no triangles)."""
    return CSRGraph.from_edges(np.arange(n), (np.arange(n) + 1) % n, n, weights=weights)


def second_moves(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(prev, cur, next) of every walker's second move: one move per walker, so the
    moves are independent draws."""
    return w[:, 0], w[:, 1], w[:, 2]


def test_p_q_one_is_deepwalk_walk_for_walk() -> None:
    g = random_graph()
    wg = CSRGraph.from_edges(*np.random.default_rng(1).integers(0, 3000, (2, 12000)), 3000,
                             weights=np.random.default_rng(2).random(12000) + 0.1)
    for graph, weighted in ((g, False), (wg, True)):
        deepwalk = random_walks(graph, 5, 8, seed=5, weighted=weighted)
        assert np.array_equal(deepwalk, random_walks(graph, 5, 8, seed=5, weighted=weighted, p=1, q=1.0))
        # biased walks: the first move (first-order) is DeepWalk's, the rest differ
        biased = random_walks(graph, 5, 8, seed=5, weighted=weighted, p=0.25, q=4.0)
        assert np.array_equal(biased[:, :2], deepwalk[:, :2]) and not np.array_equal(biased, deepwalk)
        edges = edge_set(graph)
        dead = set(np.flatnonzero(graph.degree() == 0).tolist())
        steps = set(zip(biased[:, :-1].ravel().tolist(), biased[:, 1:].ravel().tolist()))
        assert all(s in edges or (s[0] == s[1] and s[0] in dead) for s in steps)
        assert np.array_equal(biased, random_walks(graph, 5, 8, seed=5, weighted=weighted, p=0.25, q=4.0,
                                                   workers=2))


@pytest.mark.parametrize("p, q", [(0.25, 1.0), (1.0, 0.25), (4.0, 1.0), (1e6, 1e6)])
def test_return_probability_on_a_cycle_is_node2vecs(p: float, q: float) -> None:
    """On a cycle the second move returns with probability (1/p) / (1/p + 1/q), not
    DeepWalk's 1/2: an exact binomial test of each, 20,000 independent moves. (p = q =
    1e6 makes rejection fail on nearly every try: the exact draw after MAX_ATTEMPTS.)"""
    from scipy.stats import binomtest

    w = random_walks(cycle(1000), 20, 3, seed=11, p=p, q=q)
    prev, _, nxt = second_moves(w)
    returns = int((nxt == prev).sum())
    expected = (1 / p) / (1 / p + 1 / q)
    assert binomtest(returns, len(w), expected).pvalue > 1e-3, (returns, len(w), expected)
    if expected != 0.5:
        assert binomtest(returns, len(w), 0.5).pvalue < 1e-12  # measurably not DeepWalk


@pytest.mark.parametrize("clique_q", [0.1, 2.0])
def test_return_probability_in_a_clique_and_with_weights(clique_q: float) -> None:
    """In a clique every other neighbour of ``cur`` is a neighbour of ``prev`` (weight
    1): return probability (1/p) / (1/p + k - 2), whatever q (which sets how the kernel
    proposes: 1/q = 10 is the envelope, or, with 1/q = 0.5, the return weight is folded);
    on a cycle with edge weights 1 and 3 alternating, w_prev/p / (w_prev/p + w_other/q)."""
    from scipy.stats import binomtest

    k, p = 6, 0.2
    clique = np.array([(i, j) for i in range(k) for j in range(i + 1, k)])
    g = CSRGraph.from_edges(clique[:, 0], clique[:, 1], k)
    w = random_walks(g, 4000, 3, seed=2, p=p, q=clique_q)  # no node is two moves away
    prev, _, nxt = second_moves(w)
    expected = (1 / p) / (1 / p + k - 2)
    assert binomtest(int((nxt == prev).sum()), len(w), expected).pvalue > 1e-3
    assert binomtest(int((nxt == prev).sum()), len(w), 1 / (k - 1)).pvalue < 1e-12
    n, p, q = 1000, 0.5, 2.0
    weights = np.where(np.arange(n) % 2 == 0, 1.0, 3.0)  # edge i -> i+1
    w = random_walks(cycle(n, weights), 40, 3, seed=3, weighted=True, p=p, q=q)
    prev, cur, nxt = second_moves(w)
    back_edge = np.where(cur == (prev + 1) % n, prev, cur)  # the edge (prev, cur) is edge min-index i -> i+1
    w_prev = weights[back_edge]
    w_other = 4.0 - w_prev
    for wp in (1.0, 3.0):
        sel = w_prev == wp
        expected = (wp / p) / (wp / p + (4.0 - wp) / q)
        assert binomtest(int((nxt[sel] == prev[sel]).sum()), int(sel.sum()), expected).pvalue > 1e-3
    assert (w_other > 0).all()


def test_node2vec_refuses_bad_biases_and_unsorted_rows() -> None:
    g = cycle(10)
    for p, q in ((0.0, 1.0), (1.0, -1.0), (float("nan"), 1.0), (1.0, float("inf"))):
        with pytest.raises(ValueError, match="must be finite and > 0"):
            random_walks(g, 1, 3, seed=0, p=p, q=q)
    unsorted = CSRGraph(g.indptr, g.indices[::-1].copy())
    with pytest.raises(ValueError, match="sorted"):
        random_walks(unsorted, 1, 3, seed=0, p=2.0)


@pytest.mark.parametrize("p, q", [(0.5, 2.0), (2.0, 0.5), (0.3, 0.3)])
def test_second_moves_on_a_clustered_graph_follow_node2vecs_three_weights(p: float, q: float) -> None:
    """A graph with many triangles, so that all three kinds of move occur: back to
    ``prev`` (1/p), to a common neighbour (1), further out (1/q). Per kind, the count
    of independent second moves against its exact expectation (a sum of per-walker
    probabilities, whose variance is the Poisson-binomial one): |z| < 4 for each kind."""
    rng = np.random.default_rng(7)
    n = 2000
    tri = rng.integers(0, n, (3000, 3))
    src = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2], rng.integers(0, n, 4000)])
    dst = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0], rng.integers(0, n, 4000)])
    keep = src != dst
    g = CSRGraph.from_edges(src[keep], dst[keep], n)
    w = random_walks(g, 20, 3, seed=4, p=p, q=q)
    prev, cur, nxt = second_moves(w)
    moved = g.degree()[prev] > 0  # a walker that started on an isolated node never moved
    prev, cur, nxt = prev[moved], cur[moved], nxt[moved]
    rows = [set(g.neighbours(u).tolist()) for u in range(n)]
    observed = np.zeros(3)
    expected = np.zeros(3)
    variance = np.zeros(3)
    for a, b, c in zip(prev.tolist(), cur.tolist(), nxt.tolist()):
        common = len(rows[b] & rows[a] - {a})
        far = len(rows[b]) - 1 - common
        weights = np.array([1 / p, common, far / q])
        probs = weights / weights.sum()
        observed[0 if c == a else 1 if c in rows[a] else 2] += 1
        expected += probs
        variance += probs * (1 - probs)
    assert (expected > 500).all(), expected  # every kind well represented
    z = (observed - expected) / np.sqrt(variance)
    assert (np.abs(z) < 4).all(), (observed, expected, z)
