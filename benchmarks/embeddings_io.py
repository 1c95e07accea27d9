"""Embedding-store I/O: save + load + most_similar of a 10,000 x 300 table vs gensim word2vec binary.

    .venv/bin/python benchmarks/embeddings_io.py [--entities 10000] [--dim 300] [--repeats 15] [--queries 200]

Both sides do the same work in the same process, interleaved (store, gensim, store,
gensim, ...) so that a busy machine slows both alike; each save writes a new file
(the store: a new version in a fresh store; gensim: a new path), deleted after it
was timed; the figures are medians over ``--repeats`` (save/load) and ``--queries``
(most_similar, k=10). The vectors are seeded standard-normal float32 (the timings do
not depend on the values).

* store save = ``write_version``: validation (finite, unique names), the content
  version id (SHA-256 of the content, on a second thread while the file is written),
  the Parquet file (models.store.parquet), the version's record, the rename into
  place and the index update.
* store load = ``load_embeddings`` (``verify=True``, the default): index lookup, one
  read of the file, decoding, validation, and the content check: the decoded
  content's SHA-256 must be the version id it is stored under; shown without the
  check too.
* gensim: ``save_word2vec_format(binary=True)`` / ``load_word2vec_format(binary=True)``.

``most_similar`` medians are over warm calls on both sides (each builds its unit
vectors on the first query).
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--entities", type=int, default=10_000)
    ap.add_argument("--dim", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args(argv)

    from gensim.models import KeyedVectors

    from models.store.versions import load_embeddings, write_version

    rng = np.random.default_rng(33)
    names = [f"Entity{i:05d}" for i in range(args.entities)]
    kinds = ["object"] * len(names)
    vectors = rng.standard_normal((args.entities, args.dim), dtype=np.float32)
    queries = [names[i] for i in rng.integers(0, args.entities, args.queries)]
    times: dict[str, list[float]] = {k: [] for k in ("store_save_s", "gensim_save_w2v_bin_s", "store_load_s",
                                                     "store_load_noverify_s", "gensim_load_w2v_bin_s")}
    kv0 = KeyedVectors(args.dim)
    kv0.add_vectors(names, vectors)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for i in range(args.repeats):  # saves, interleaved; each output removed once timed
            seconds, _ = _timed(lambda: write_version("bench", names, kinds, vectors, root=tmp / f"s{i}"))  # noqa: B023
            times["store_save_s"].append(seconds)
            shutil.rmtree(tmp / f"s{i}")
            path = tmp / f"g{i}.bin"
            seconds, _ = _timed(lambda: kv0.save_word2vec_format(str(path), binary=True))  # noqa: B023
            times["gensim_save_w2v_bin_s"].append(seconds)
            path.unlink()
        sv = write_version("bench", names, kinds, vectors, root=tmp / "store")
        size = (tmp / "store" / sv.entry.path).stat().st_size
        w2v = tmp / "vectors.bin"
        kv0.save_word2vec_format(str(w2v), binary=True)
        table: Any = None
        kv: Any = None
        for _ in range(args.repeats):  # loads, interleaved
            seconds, table = _timed(lambda: load_embeddings("bench", root=tmp / "store"))
            times["store_load_s"].append(seconds)
            seconds, kv = _timed(lambda: KeyedVectors.load_word2vec_format(str(w2v), binary=True))
            times["gensim_load_w2v_bin_s"].append(seconds)
            seconds, _ = _timed(lambda: load_embeddings("bench", root=tmp / "store", verify=False))
            times["store_load_noverify_s"].append(seconds)
        w2v_size = w2v.stat().st_size
    res = {k: statistics.median(v) for k, v in times.items()}

    table.most_similar(queries[0], 10)  # builds the unit vectors and the name index once
    kv.most_similar(queries[0], topn=10)  # builds gensim's norms once
    store_q, gensim_q = [], []
    for q in queries:
        store_q.append(_timed(lambda: table.most_similar(q, 10))[0])  # noqa: B023
        gensim_q.append(_timed(lambda: kv.most_similar(q, topn=10))[0])  # noqa: B023
    res["store_most_similar_s"] = statistics.median(store_q)
    res["gensim_most_similar_s"] = statistics.median(gensim_q)
    same = [n for n, _ in table.most_similar(queries[1], 10)] == [n for n, _ in kv.most_similar(queries[1], topn=10)]

    def ms(key: str, digits: int = 1) -> str:
        return f"{res[key] * 1e3:>12.{digits}f} ms"

    def ratio(store: str, gensim: str) -> str:
        return f"{res[gensim] / res[store]:>8.2f}x"

    print(f"# {args.entities} entities x {args.dim}-d float32; medians of {args.repeats} interleaved runs "
          f"(save/load) and {args.queries} queries (most_similar k=10)")
    print(f"# store Parquet (uncompressed): {size / 2**20:.1f} MiB; word2vec binary: {w2v_size / 2**20:.1f} MiB")
    print(f"{'operation':<30}{'store':>15}{'gensim w2v bin':>18}{'gensim/store':>13}")
    print(f"{'save':<30}{ms('store_save_s')}{ms('gensim_save_w2v_bin_s'):>18}"
          f"{ratio('store_save_s', 'gensim_save_w2v_bin_s'):>13}")
    print(f"{'load (content-verified)':<30}{ms('store_load_s')}{ms('gensim_load_w2v_bin_s'):>18}"
          f"{ratio('store_load_s', 'gensim_load_w2v_bin_s'):>13}")
    print(f"{'load (no check)':<30}{ms('store_load_noverify_s')}")
    print(f"{'most_similar k=10':<30}{ms('store_most_similar_s', 3)}{ms('gensim_most_similar_s', 3):>18}"
          f"{ratio('store_most_similar_s', 'gensim_most_similar_s'):>13}")
    print(f"same top-10 as gensim: {same}")
    print(json.dumps({k: round(v, 6) for k, v in res.items()}))
    return res


if __name__ == "__main__":
    main()
