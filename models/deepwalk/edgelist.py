"""Edge-list files (PecanPy's tab-separated ``.edg``: ``u v [w]`` per line) as CSR graphs."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from kg.errors import InputError
from models.deepwalk.walks import CSRGraph


def read_edge_arrays(path: str | Path, weighted: bool = False, use_threads: bool = True,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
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
        raise InputError(f"{path}: cannot read edge list ({e})") from None
    if table.num_columns < ncols:
        raise InputError(
            f"{path}: expected {ncols} tab-separated columns (u v{' w' if weighted else ''}), got {table.num_columns}"
        )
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


def read_edgelist(path: str | Path, weighted: bool = False, use_threads: bool = True) -> tuple[CSRGraph, np.ndarray]:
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
