"""The seeded link-prediction split of a KG's unique triples."""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from kg.vocabulary import LP_SPLITS


def link_prediction_split(
    heads: np.ndarray,
    relations: np.ndarray,
    tails: np.ndarray,
    valid_fraction: float,
    test_fraction: float,
    seed: int,
    symmetric: Iterable[int] = (),
) -> np.ndarray:
    """Seeded train/valid/test labels for unique triples given as id arrays.

    Triples are grouped first: (r, min(h, t), max(h, t)) for the ``symmetric``
    relation ids, so both directions of a pair share a split; (r, h, t) otherwise.
    Groups are sorted, permuted by ``seed``, and the first ``round(test_fraction * G)``
    go to test, the next ``round(valid_fraction * G)`` to valid. Then, in permuted
    order, a held-out group whose head, tail or relation has no train triple yet is
    moved to train, so every entity and relation is trainable (held-out fractions may
    end a little lower).
    """
    h = np.asarray(heads, dtype=np.int64)
    r = np.asarray(relations, dtype=np.int64)
    t = np.asarray(tails, dtype=np.int64)
    sym = np.isin(r, np.fromiter(symmetric, dtype=np.int64))
    a = np.where(sym, np.minimum(h, t), h)
    b = np.where(sym, np.maximum(h, t), t)
    keys = np.stack([r, a, b], axis=1)
    uniq, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    n_groups = len(uniq)
    rng = np.random.default_rng(seed)
    order = rng.permutation(n_groups)
    n_test = int(round(test_fraction * n_groups))
    n_valid = int(round(valid_fraction * n_groups))
    label = np.zeros(n_groups, dtype=np.int8)  # 0 train, 1 valid, 2 test
    label[order[:n_test]] = 2
    label[order[n_test:n_test + n_valid]] = 1

    members: list[list[int]] = [[] for _ in range(n_groups)]
    for i, g in enumerate(group.tolist()):
        members[g].append(i)
    train_rows = label[group] == 0
    ent_seen = np.zeros(int(max(h.max(initial=-1), t.max(initial=-1))) + 1, dtype=bool)
    rel_seen = np.zeros(int(r.max(initial=-1)) + 1, dtype=bool)
    ent_seen[h[train_rows]] = True
    ent_seen[t[train_rows]] = True
    rel_seen[r[train_rows]] = True
    for g in order[: n_test + n_valid].tolist():
        rows = members[g]
        if all(ent_seen[h[i]] and ent_seen[t[i]] and rel_seen[r[i]] for i in rows):
            continue
        label[g] = 0
        for i in rows:
            ent_seen[h[i]] = ent_seen[t[i]] = rel_seen[r[i]] = True
    labels: np.ndarray = np.asarray(LP_SPLITS, dtype=object)[label[group]]
    return labels
