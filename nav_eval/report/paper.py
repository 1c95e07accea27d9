"""The paper's own results ("Learning Embeddings that Capture Spatial Semantics for
Indoor Navigation", Table 1) and which of its rows an agent of ours corresponds to.
"""
from __future__ import annotations

#: The paper's Table 1 (all 30 scenes per room type, its own Unity simulator):
#: room type -> embedding -> (SR, SPL, SPL l<10, SPL 10<=l<20, SPL l>=20 or None).
PAPER_TABLE1: dict[str, dict[str, tuple[float, float, float, float, float | None]]] = {
    "Kitchen": {
        "Graph Embedding": (0.992, 0.639, 0.644, 0.642, 0.644),
        "RoboCSE": (0.960, 0.624, 0.650, 0.643, 0.867),
        "FastText": (0.983, 0.615, 0.626, 0.624, 0.573),
        "Word2Vec": (0.984, 0.626, 0.633, 0.649, 0.581),
    },
    "LivingRoom": {
        "Graph Embedding": (0.919, 0.692, 0.777, 0.698, 0.693),
        "RoboCSE": (0.942, 0.686, 0.766, 0.692, 0.614),
        "FastText": (0.908, 0.682, 0.774, 0.727, 0.619),
        "Word2Vec": (0.908, 0.666, 0.793, 0.708, 0.596),
    },
    "Bedroom": {
        "Graph Embedding": (0.954, 0.678, 0.739, 0.631, 0.659),
        "RoboCSE": (0.966, 0.681, 0.731, 0.628, 0.690),
        "FastText": (0.960, 0.686, 0.738, 0.657, 0.544),
        "Word2Vec": (0.956, 0.662, 0.720, 0.624, 0.576),
    },
    "Bathroom": {
        "Graph Embedding": (0.997, 0.694, 0.692, 0.733, None),
        "RoboCSE": (0.994, 0.692, 0.693, 0.716, None),
        "FastText": (0.994, 0.688, 0.692, 0.690, None),
        "Word2Vec": (0.998, 0.701, 0.697, 0.743, None),
    },
}


def paper_counterpart(agent: str) -> str | None:
    """The paper's row an agent of ours corresponds to (by name), if any."""
    a = agent.lower()
    if "robocse" in a or "analogy" in a:
        return "RoboCSE"
    if "graph" in a or "deepwalk" in a:
        return "Graph Embedding"
    if "fasttext" in a:
        return "FastText"
    if "word2vec" in a or "w2v" in a:
        return "Word2Vec"
    return None
