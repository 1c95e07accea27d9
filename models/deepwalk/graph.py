"""The graph DeepWalk walks on, built from the knowledge graph's triples."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from kg.vocabulary import LP_SPLITS
from models.deepwalk.walks import CSRGraph


def kg_walk_graph(kg: Any, splits: Sequence[str] = LP_SPLITS) -> CSRGraph:
    """Undirected, relation-merged graph of the KG's triples in ``splits``.

    ``kg`` is a :class:`kg.graph.KnowledgeGraph` (anything with its ``triples`` (n, 3)
    id array, ``split``, ``weight`` and ``num_entities``).

    A pair linked by several relations (or both directions of ``near``) becomes one
    edge whose weight is the sum of the triples' instance counts.
    """
    mask = np.isin(kg.split, list(splits))
    t = kg.triples[mask]
    return CSRGraph.from_edges(t[:, 0], t[:, 2], kg.num_entities, weights=kg.weight[mask], undirected=True)
