"""Walk generation: ours (models.deepwalk.walks, a numba kernel) vs PecanPy (numba), same graph, same work.

    .venv/bin/python benchmarks/walks.py \
        --pecanpy-python .bench-venvs/pecanpy/bin/python [--repeats 5] [--workers 1 2] \
        [--sections deepwalk node2vec] [--p 0.5 --q 2]

PecanPy lives in its own environment (``python -m venv .bench-venvs/pecanpy &&
.bench-venvs/pecanpy/bin/pip install pecanpy``); each measurement runs in a fresh
process of the right interpreter. The graph: ``--nodes`` 100,000 nodes and
``--edges`` 1,000,000 distinct undirected edges drawn uniformly (seeded), written
once as PecanPy's tab-separated ``.edg`` file that both sides read.

Same work: PecanPy's ``walk_length`` 8 means 8 moves, i.e. 9 nodes per walk (its
walk matrix has walk_length + 1 node columns); ours counts nodes, so ours runs
with 9. ``num_walks`` 20 walks from every node: 2,000,000 walks, 18,000,000 nodes.

Measured, each a median over ``--repeats`` fresh processes:
* kernel: walk generation alone on a loaded graph, after a warm-up call on each side
  so numba's compilation (or cache load) is excluded: PecanPy's ``_random_walks``,
  ours ``random_walks`` (shuffled starts included). The median of 3 timed calls.
* end to end, from the edge file to the corpus in the form gensim takes: load the
  edge file, compile (CSR / PecanPy's preprocessing), the walks (each side's first
  call: PecanPy compiles, as in its CLI; ours loads numba's on-disk cache, compiled
  on the very first run), and the corpus. PecanPy: node-id
  string lists (``simulate_walks``' mapping). Ours: the
  int32 walk array as lists of int node ids (``walks_to_corpus``: gensim accepts any
  hashable key; made with the cyclic GC paused).
* gensim's vocabulary build, reported apart (``vocab``; both sides pay gensim's
  per-word ``prepare_vocab``): PecanPy ``Word2Vec.build_vocab`` (a Python scan of
  all tokens); ours ``build_vocab_from_freq`` of ``np.bincount(walks)``
  (``token_counts``), the same counts gensim's scan finds (a test checks it).

node2vec (``--sections node2vec``, ``--p``/``--q``, default 0.5 and 2): the walk
kernel alone, as above (a warm-up call first, then the median of 3 timed calls, per
process), ours ``random_walks(..., p, q)`` against PecanPy's ``SparseOTF`` and
``PreComp`` ``_random_walks`` with the same p and q; PreComp's preprocessing (its
second-order alias tables) is reported apart and in a second ratio. Each side's
return rate (the share of moves back to the node before) is printed as a check that
both walk the same biased chain.

Prints one JSON object (all seconds, medians) and small tables with the ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OURS = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from models.deepwalk.edgelist import read_edge_arrays
from models.deepwalk.skipgram import token_counts, walks_to_corpus
from models.deepwalk.walks import CSRGraph, random_walks
path, mode = sys.argv[2], sys.argv[6]
workers, num_walks, walk_nodes = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
import pyarrow as pa, pyarrow.csv  # noqa: E401  imports are not timed, on either side
from gensim.models import Word2Vec
pa.set_cpu_count(max(workers, 1)); pa.set_io_thread_count(max(workers, 1))
out = {}
t0 = time.perf_counter()
src, dst, _, names = read_edge_arrays(path, use_threads=workers > 1)
t1 = time.perf_counter()
g = CSRGraph.from_edges(src, dst, len(names), undirected=True)
t2 = time.perf_counter()
walks = random_walks(g, num_walks, walk_nodes, seed=0, workers=workers)
t3 = time.perf_counter()
out.update(load=t1 - t0, compile=t2 - t1, first_walks=t3 - t2)
if mode == "e2e":
    t4 = time.perf_counter()
    corpus = walks_to_corpus(walks)
    t5 = time.perf_counter()
    model = Word2Vec(vector_size=25, window=3, min_count=0, sg=1, workers=workers, seed=0)
    model.build_vocab_from_freq(token_counts(walks, g.num_nodes))
    t6 = time.perf_counter()
    out.update(corpus=t5 - t4, end_to_end=t5 - t0, vocab_build=t6 - t5, tokens=int(sum(map(len, corpus))),
               vocab=len(model.wv))
else:
    ks = []
    for _ in range(3):
        a = time.perf_counter()
        random_walks(g, num_walks, walk_nodes, seed=1, workers=workers)
        ks.append(time.perf_counter() - a)
    out.update(kernel=sorted(ks)[1], walks=int(walks.shape[0]), nodes_per_walk=int(walks.shape[1]))
print("RESULT " + json.dumps(out))
"""

PECANPY = r"""
import json, sys, time
path, mode = sys.argv[2], sys.argv[6]
workers, num_walks, walk_length = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
import numpy as np
from pecanpy import pecanpy
from numba_progress import ProgressBar
from gensim.models import Word2Vec  # imports are not timed, on either side
out = {}
t0 = time.perf_counter()
g = pecanpy.FirstOrderUnweighted(p=1, q=1, workers=workers, verbose=False, random_state=0)
g.read_edg(path, weighted=False, directed=False)
t1 = time.perf_counter()
g._preprocess_transition_probs()
nodes = np.array(range(g.num_nodes), dtype=np.uint32)
start = np.concatenate([nodes] * num_walks)
np.random.seed(0); np.random.shuffle(start)
move_forward = g.get_move_forward(); has_nbrs = g.get_has_nbrs()
t2 = time.perf_counter()
def kernel(seed):
    with ProgressBar(total=len(start), disable=True) as bar:
        return g._random_walks(len(start), walk_length, seed, start, has_nbrs, move_forward, bar)
mat = kernel(0)  # first call: numba compiles move_forward and the kernel
t3 = time.perf_counter()
out.update(load=t1 - t0, compile=t2 - t1, first_walks=t3 - t2)
if mode == "e2e":
    t4 = time.perf_counter()
    walks = [g._map_walk(w) for w in mat]
    t5 = time.perf_counter()
    model = Word2Vec(vector_size=25, window=3, min_count=0, sg=1, workers=workers, seed=0)
    model.build_vocab(walks)
    t6 = time.perf_counter()
    out.update(corpus=t5 - t4, end_to_end=t5 - t0, vocab_build=t6 - t5, tokens=int(sum(map(len, walks))),
               vocab=len(model.wv))
else:
    ks = []
    for s in range(3):
        a = time.perf_counter(); kernel(s + 1); ks.append(time.perf_counter() - a)
    out.update(kernel=sorted(ks)[1], walks=int(mat.shape[0]), nodes_per_walk=int(mat.shape[1] - 1))
print("RESULT " + json.dumps(out))
"""


OURS_N2V = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from models.deepwalk.edgelist import read_edge_arrays
from models.deepwalk.walks import CSRGraph, random_walks
path, workers, num_walks, walk_nodes = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
p, q = float(sys.argv[7]), float(sys.argv[8])
src, dst, _, names = read_edge_arrays(path, use_threads=workers > 1)
g = CSRGraph.from_edges(src, dst, len(names), undirected=True)
t0 = time.perf_counter()
walks = random_walks(g, num_walks, walk_nodes, seed=0, workers=workers, p=p, q=q)  # numba cache load / compile
out = {"first_walks": time.perf_counter() - t0, "preprocess": 0.0}
ks = []
for s in range(3):
    a = time.perf_counter()
    random_walks(g, num_walks, walk_nodes, seed=s + 1, workers=workers, p=p, q=q)
    ks.append(time.perf_counter() - a)
ret = float((walks[:, 2:] == walks[:, :-2]).mean())
out.update(kernel=sorted(ks)[1], walks=int(walks.shape[0]), nodes_per_walk=int(walks.shape[1]), return_rate=ret)
print("RESULT " + json.dumps(out))
"""

PECANPY_N2V = r"""
import json, sys, time
path, workers, num_walks, walk_length = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
mode, p, q = sys.argv[6], float(sys.argv[7]), float(sys.argv[8])
import numpy as np
from pecanpy import pecanpy
from numba_progress import ProgressBar
g = getattr(pecanpy, mode)(p=p, q=q, workers=workers, verbose=False, random_state=0)
g.read_edg(path, weighted=False, directed=False)
t0 = time.perf_counter()
g._preprocess_transition_probs()  # PreComp: every node's 2nd-order alias tables; SparseOTF: nothing
t1 = time.perf_counter()
nodes = np.array(range(g.num_nodes), dtype=np.uint32)
start = np.concatenate([nodes] * num_walks)
np.random.seed(0); np.random.shuffle(start)
move_forward = g.get_move_forward(); has_nbrs = g.get_has_nbrs()
def kernel(seed):
    with ProgressBar(total=len(start), disable=True) as bar:
        return g._random_walks(len(start), walk_length, seed, start, has_nbrs, move_forward, bar)
t2 = time.perf_counter()
mat = kernel(0)  # first call: numba compiles move_forward and the kernel
out = {"preprocess": t1 - t0, "first_walks": time.perf_counter() - t2}
ks = []
for s in range(3):
    a = time.perf_counter(); kernel(s + 1); ks.append(time.perf_counter() - a)
w = mat[:, :walk_length + 1].astype(np.int64)
ret = float((w[:, 2:] == w[:, :-2]).mean())
out.update(kernel=sorted(ks)[1], walks=int(mat.shape[0]), nodes_per_walk=int(mat.shape[1] - 1), return_rate=ret)
print("RESULT " + json.dumps(out))
"""
#: PecanPy's node2vec modes measured: on-the-fly transition probabilities on the sparse
#: graph (its advice for large sparse graphs), and precomputed alias tables (its fastest
#: walks, paid for by a preprocessing pass and memory growing with the sum of degree^2).
PECANPY_N2V_MODES = ("SparseOTF", "PreComp")


def write_graph(path: Path, nodes: int, edges: int, seed: int) -> None:
    import numpy as np

    rng = np.random.default_rng(seed)
    keys = np.zeros(0, dtype=np.int64)
    while len(keys) < edges:  # distinct undirected edges, no self-loops
        a = rng.integers(0, nodes, 2 * edges)
        b = rng.integers(0, nodes, 2 * edges)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        keys = np.unique(np.concatenate([keys, (lo * nodes + hi)[lo != hi]]))
    keys = rng.permutation(keys)[:edges]
    u, v = keys // nodes, keys % nodes
    # every node appears in the file (PecanPy numbers only the nodes it sees)
    missing = np.setdiff1d(np.arange(nodes), np.concatenate([u, v]))
    if len(missing):
        raise SystemExit(f"{len(missing)} nodes without edges; raise --edges")
    with open(path, "w") as f:
        for a, b in zip(u.tolist(), v.tolist()):
            f.write(f"{a}\t{b}\n")


def run_one(python: str, code: str, args: list[str], workers: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(workers), NUMBA_NUM_THREADS=str(workers),
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
    proc = subprocess.run([python, "-c", code, str(ROOT), *args], capture_output=True, text=True, env=env)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise SystemExit(f"{python} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")


def median_runs(python, code, args, workers, repeats):
    runs = [run_one(python, code, args, workers) for _ in range(repeats)]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pecanpy-python", default=str(ROOT / ".bench-venvs/pecanpy/bin/python"))
    ap.add_argument("--nodes", type=int, default=100_000)
    ap.add_argument("--edges", type=int, default=1_000_000)
    ap.add_argument("--num-walks", type=int, default=20)
    ap.add_argument("--walk-length", type=int, default=8,
                    help="moves per walk (PecanPy's meaning); ours walks +1 nodes")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=["ours", "pecanpy"], default=None)
    ap.add_argument("--sections", nargs="+", choices=["deepwalk", "node2vec"], default=["deepwalk", "node2vec"],
                    help="deepwalk: first-order walks, kernel and end to end; node2vec: biased walks, kernel")
    ap.add_argument("--p", type=float, default=0.5, help="node2vec's return parameter (both sides)")
    ap.add_argument("--q", type=float, default=2.0, help="node2vec's in-out parameter (both sides)")
    a = ap.parse_args()

    results: dict = {"nodes": a.nodes, "edges": a.edges, "num_walks": a.num_walks, "walk_length_moves": a.walk_length,
                     "repeats": a.repeats, "cpus": os.cpu_count(), "load_average": os.getloadavg()}
    only = a.only
    if only != "ours" and not Path(a.pecanpy_python).is_file():
        # The peer runs in its own environment; without it, measure ours and say how to add it.
        results["pecanpy"] = {"error": f"{a.pecanpy_python} not found; create it with: "
                                       "python -m venv .bench-venvs/pecanpy && .bench-venvs/pecanpy/bin/pip install "
                                       "pecanpy (or pass --pecanpy-python)"}
        print(f"# PecanPy is not measured: {results['pecanpy']['error']}", file=sys.stderr, flush=True)
        if only == "pecanpy":
            print(json.dumps(results, indent=2))
            return
        only = "ours"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "graph.edg"
        write_graph(path, a.nodes, a.edges, a.seed)
        sides = [("ours", sys.executable, OURS, a.walk_length + 1),
                 ("pecanpy", a.pecanpy_python, PECANPY, a.walk_length)]
        for w in a.workers if "deepwalk" in a.sections else []:
            for name, python, code, length in sides:
                if only and name != only:
                    continue
                args = [str(path), str(w), str(a.num_walks), str(length)]
                kern = median_runs(python, code, args + ["kernel"], w, a.repeats)
                e2e = median_runs(python, code, args + ["e2e"], w, a.repeats)
                steps = kern["walks"] * kern["nodes_per_walk"]
                results[f"{name}_w{w}"] = {
                    "kernel_s": kern["kernel"], "walks_per_s": kern["walks"] / kern["kernel"],
                    "node_steps_per_s": steps / kern["kernel"], "nodes_per_walk": kern["nodes_per_walk"],
                    "end_to_end_s": e2e["end_to_end"], "load_s": e2e["load"], "compile_s": e2e["compile"],
                    "first_walks_s": e2e["first_walks"], "corpus_s": e2e["corpus"], "vocab_build_s": e2e["vocab_build"],
                    "tokens": e2e["tokens"],
                    "vocab": e2e["vocab"],
                }
                print(f"# {name} workers={w}: {json.dumps(results[f'{name}_w{w}'])}", file=sys.stderr, flush=True)
        n2v_sides = [("ours", sys.executable, OURS_N2V, a.walk_length + 1, "-")] + [
            (f"pecanpy_{m.lower()}", a.pecanpy_python, PECANPY_N2V, a.walk_length, m) for m in PECANPY_N2V_MODES]
        for w in a.workers if "node2vec" in a.sections else []:
            for name, python, code, length, mode in n2v_sides:
                if only and not name.startswith(only):
                    continue
                args = [str(path), str(w), str(a.num_walks), str(length), mode, str(a.p), str(a.q)]
                kern = median_runs(python, code, args, w, a.repeats)
                results[f"node2vec_{name}_w{w}"] = {
                    "kernel_s": kern["kernel"], "walks_per_s": kern["walks"] / kern["kernel"],
                    "node_steps_per_s": kern["walks"] * kern["nodes_per_walk"] / kern["kernel"],
                    "nodes_per_walk": kern["nodes_per_walk"], "preprocess_s": kern["preprocess"],
                    "first_walks_s": kern["first_walks"], "return_rate": kern["return_rate"],
                }
                print(f"# node2vec {name} workers={w}: {json.dumps(results[f'node2vec_{name}_w{w}'])}",
                      file=sys.stderr, flush=True)
    for w in a.workers:
        o, p = results.get(f"ours_w{w}"), results.get(f"pecanpy_w{w}")
        if o and p:
            results[f"ratio_w{w}"] = {
                "kernel": p["kernel_s"] / o["kernel_s"], "end_to_end": p["end_to_end_s"] / o["end_to_end_s"],
                "end_to_end_with_vocab":
                    (p["end_to_end_s"] + p["vocab_build_s"]) / (o["end_to_end_s"] + o["vocab_build_s"]),
            }
    for w in a.workers:
        o = results.get(f"node2vec_ours_w{w}")
        for m in PECANPY_N2V_MODES:
            pk = results.get(f"node2vec_pecanpy_{m.lower()}_w{w}")
            if o and pk:
                results[f"node2vec_ratio_{m.lower()}_w{w}"] = {
                    "kernel": pk["kernel_s"] / o["kernel_s"],
                    "with_preprocess": (pk["kernel_s"] + pk["preprocess_s"]) / o["kernel_s"],
                }
    results["node2vec_params"] = {"p": a.p, "q": a.q}
    print(json.dumps(results, indent=2))
    if "deepwalk" in a.sections:
        print(f"\n{'':12s} {'kernel s':>9s} {'Mnode-steps/s':>14s} {'e2e s':>7s} {'load':>6s} {'compile':>7s} "
              f"{'walks':>6s} {'corpus':>7s} {'(vocab)':>8s}")
    for key, r in results.items():
        if isinstance(r, dict) and "end_to_end_s" in r:
            print(f"{key:12s} {r['kernel_s']:9.3f} {r['node_steps_per_s'] / 1e6:14.1f} {r['end_to_end_s']:7.2f} "
                  f"{r['load_s']:6.2f} {r['compile_s']:7.2f} {r['first_walks_s']:6.2f} {r['corpus_s']:7.2f} "
                  f"{r['vocab_build_s']:8.2f}")
    if any(k.startswith("node2vec_") and "kernel_s" in r for k, r in results.items() if isinstance(r, dict)):
        print(f"\nnode2vec p={a.p} q={a.q}  {'kernel s':>9s} {'Mnode-steps/s':>14s} {'preprocess s':>13s} "
              f"{'return rate':>12s}")
        for key, r in results.items():
            if key.startswith("node2vec_") and isinstance(r, dict) and "kernel_s" in r:
                print(f"{key[9:]:24s} {r['kernel_s']:9.3f} {r['node_steps_per_s'] / 1e6:14.1f} "
                      f"{r['preprocess_s']:13.2f} {r['return_rate']:12.4f}")
        for w in a.workers:
            for m in PECANPY_N2V_MODES:
                r = results.get(f"node2vec_ratio_{m.lower()}_w{w}")
                if r:
                    print(f"workers={w}: ours is {r['kernel']:.2f}x PecanPy {m}'s node2vec kernel "
                          f"({r['with_preprocess']:.2f}x counting its preprocessing)")
    for w in a.workers:
        if f"ratio_w{w}" in results:
            r = results[f"ratio_w{w}"]
            print(f"workers={w}: ours is {r['kernel']:.2f}x PecanPy's kernel, {r['end_to_end']:.2f}x end to end "
                  f"({r['end_to_end_with_vocab']:.2f}x with gensim's vocabulary build)")


if __name__ == "__main__":
    main()
