"""Builders of relation tables (the columns of ``data/relations/relations.parquet``) for kg tests."""
from __future__ import annotations

import numpy as np
import pandas as pd


def random_table(n_types: int = 60, n_scenes: int = 20, seed: int = 0) -> pd.DataFrame:
    """Kitchen train scenes FloorPlan1.. with 40 random on/in/near rows each (near in
    both directions) and every type in_room Kitchen once; rows summed per
    (head, relation, tail, scene)."""
    rng = np.random.default_rng(seed)
    types = [f"T{i:02d}" for i in range(n_types)]
    specs = []
    for s in range(n_scenes):
        scene = f"FloorPlan{s + 1}"
        for _ in range(40):
            a, b = rng.choice(n_types, 2, replace=False)
            rel = ["on", "in", "near"][rng.integers(3)]
            c = int(rng.integers(1, 4))
            specs.append((types[a], rel, types[b], scene, c))
            if rel == "near":
                specs.append((types[b], rel, types[a], scene, c))
        for t in range(n_types):
            specs.append((types[t], "in_room", "Kitchen", scene, 1))
    df = pd.DataFrame(specs, columns=["head", "relation", "tail", "scene", "count"])
    df = df.groupby(["head", "relation", "tail", "scene"], as_index=False)["count"].sum()
    return df.assign(room_type="Kitchen", split="train")
