"""Embedding-store I/O: export + load + most_similar of a 10,000 x 300 table vs gensim word2vec binary.

    .venv/bin/python benchmarks/embeddings_io.py [--entities 10000] [--dim 300] [--repeats 7] [--queries 200]

One run prints medians over ``--repeats`` (load/export) and ``--queries`` (most_similar, k=10).
The vectors are seeded standard-normal float32 (the timings do not depend on the values).
Store load includes the SHA-256 check against the index (``verify=True``, the default)
and is also shown without it. gensim ``most_similar`` on a fresh KeyedVectors first
builds its norms cache; the query median is over warm calls for both.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--entities", type=int, default=10_000)
    ap.add_argument("--dim", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args(argv)

    from gensim.models import KeyedVectors

    from models.store.versions import load_embeddings, write_version

    rng = np.random.default_rng(33)
    names = [f"Entity{i:05d}" for i in range(args.entities)]
    vectors = rng.standard_normal((args.entities, args.dim), dtype=np.float32)
    queries = [names[i] for i in rng.integers(0, args.entities, args.queries)]
    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        counter = iter(range(10**6))

        def export():  # a new model name each time, so every repeat really writes
            return write_version(f"bench{next(counter)}", names, ["object"] * len(names), vectors, root=tmp / "store")

        res["store_export_s"], sv = _median_time(export, args.repeats)
        model = sv.entry.model
        size = (tmp / "store" / sv.entry.path).stat().st_size
        res["store_load_s"], table = _median_time(lambda: load_embeddings(model, root=tmp / "store"), args.repeats)
        res["store_load_noverify_s"], _ = _median_time(
            lambda: load_embeddings(model, root=tmp / "store", verify=False), args.repeats)
        table.most_similar(queries[0], 10)  # builds the name index once
        t = []
        for q in queries:
            t0 = time.perf_counter()
            table.most_similar(q, 10)
            t.append(time.perf_counter() - t0)
        res["store_most_similar_s"] = statistics.median(t)

        kv0 = KeyedVectors(args.dim)
        kv0.add_vectors(names, vectors)
        w2v = tmp / "vectors.bin"
        res["gensim_save_w2v_bin_s"], _ = _median_time(lambda: kv0.save_word2vec_format(str(w2v), binary=True), args.repeats)
        res["gensim_load_w2v_bin_s"], kv = _median_time(lambda: KeyedVectors.load_word2vec_format(str(w2v), binary=True),
                                                        args.repeats)
        kv.most_similar(queries[0], topn=10)
        t = []
        for q in queries:
            t0 = time.perf_counter()
            kv.most_similar(q, topn=10)
            t.append(time.perf_counter() - t0)
        res["gensim_most_similar_s"] = statistics.median(t)
        same = [n for n, _ in table.most_similar(queries[1], 10)] == [n for n, _ in kv.most_similar(queries[1], topn=10)]

    print(f"# {args.entities} entities x {args.dim}-d float32; medians of {args.repeats} runs "
          f"(load/export) and {args.queries} queries (most_similar k=10)")
    print(f"store parquet (zstd): {size / 2**20:.1f} MiB; word2vec binary: {args.entities * (args.dim * 4 + 10) / 2**20:.1f} MiB approx")
    print(f"{'operation':<34}{'store (Parquet)':>18}{'gensim w2v bin':>18}")
    print(f"{'export / save':<34}{res['store_export_s'] * 1e3:>15.1f} ms{res['gensim_save_w2v_bin_s'] * 1e3:>15.1f} ms")
    print(f"{'load (sha256-verified)':<34}{res['store_load_s'] * 1e3:>15.1f} ms{res['gensim_load_w2v_bin_s'] * 1e3:>15.1f} ms")
    print(f"{'load (no verify)':<34}{res['store_load_noverify_s'] * 1e3:>15.1f} ms{'':>18}")
    print(f"{'most_similar k=10':<34}{res['store_most_similar_s'] * 1e3:>15.3f} ms{res['gensim_most_similar_s'] * 1e3:>15.3f} ms")
    print(f"same top-10 as gensim: {same}")
    return res


if __name__ == "__main__":
    main()
