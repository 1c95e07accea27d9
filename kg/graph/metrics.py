"""The KG's ``summary.json`` (node, edge and degree counts) and its headline ``metrics.json``."""
from __future__ import annotations

from typing import Any

import numpy as np

from kg.graph.model import KnowledgeGraph
from kg.vocabulary import LP_SPLITS


def _summary(d: np.ndarray) -> dict[str, int | float]:
    if not len(d):
        return {}
    return {"min": int(d.min()), "median": float(np.median(d)), "mean": round(float(d.mean()), 6), "max": int(d.max())}


def kg_metrics(kg: KnowledgeGraph) -> dict[str, Any]:
    """Nodes by kind, edges by relation / split / kind pair, degree summaries and the
    ten highest-degree entities, plus the KG's ``source`` and ``info``."""
    deg = kg.degrees()
    kinds = np.asarray(kg.kinds, dtype=object)
    rel = kg.triples[:, 1]
    by_rel = {name: int((rel == i).sum()) for i, name in enumerate(kg.relations)}
    by_rel_split = {
        name: {sp: int(((rel == i) & (kg.split == sp)).sum()) for sp in LP_SPLITS}
        for i, name in enumerate(kg.relations)
    }
    head_kind = kinds[kg.triples[:, 0]] if len(kg.triples) else np.array([], dtype=object)
    tail_kind = kinds[kg.triples[:, 2]] if len(kg.triples) else np.array([], dtype=object)
    pair: dict[str, int] = {}
    for hk, tk in zip(head_kind.tolist(), tail_kind.tolist()):
        pair[f"{hk}->{tk}"] = pair.get(f"{hk}->{tk}", 0) + 1
    top = np.lexsort((np.arange(len(deg)), -deg))[:10]
    isolated = int((deg == 0).sum())
    return {
        "source": kg.source,
        **kg.info,
        "nodes": {
            "total": len(kg.entities),
            "by_kind": {k: int((kinds == k).sum()) for k in sorted(set(kg.kinds))},
            "isolated": isolated,
        },
        "edges": {
            "total": int(len(kg.triples)),
            "by_relation": by_rel,
            "by_split": {sp: int((kg.split == sp).sum()) for sp in LP_SPLITS},
            "by_relation_split": by_rel_split,
            "by_kind_pair": dict(sorted(pair.items())),
        },
        "degree": {
            **_summary(deg),
            "by_kind": {k: _summary(deg[kinds == k]) for k in sorted(set(kg.kinds))},
            "top": [[kg.entities[i], int(deg[i])] for i in top.tolist()],
        },
    }


def kg_headline(summary: dict[str, Any]) -> dict[str, Any]:
    """The numbers of summary.json worth a column in ``dvc metrics show``."""
    edges, nodes = summary.get("edges", {}), summary.get("nodes", {})
    out: dict[str, Any] = {"nodes": nodes.get("total"), "triples": edges.get("total")}
    out.update({f"{split}_triples": n for split, n in edges.get("by_split", {}).items()})
    out["mean_degree"] = summary.get("degree", {}).get("mean")
    return out
