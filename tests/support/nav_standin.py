"""A simple stand-in visibility table, for tests and benchmarks only.

Not the `visibility` stage and never a stage output: it has no occlusion at all.
Each object's box is projected as seen from every reachable cell with the
reference camera (4 views, 120° field of view, 300×300): the view containing the
direction to the object's centre gets the fraction of the image covered by the
box's apparent width × height (clipped to the frame). Enough to exercise the
policy, the tasks and the stage on the real scene geometry in seconds, where
casting the real table would take a minute.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd


def standin_visibility(objects: pd.DataFrame, reachable: pd.DataFrame, query_types: Iterable[str],
                       fov_deg: float = 120.0, image: int = 300) -> pd.DataFrame:
    """Rows of the visibility table's schema (docs/CONTRACTS.md) for the query types' objects."""
    qset = set(query_types)
    half = np.tan(np.radians(fov_deg) / 2.0)
    frames = []
    cells_by_scene = {k: g[["x", "z"]].to_numpy() for k, g in reachable.groupby("scene", sort=False)}
    for scene, o in objects.groupby("scene", sort=False):
        o = o[o["object_type"].isin(qset)]
        cells = cells_by_scene.get(scene)
        if cells is None or len(o) == 0:
            continue
        ox, oz = o["aabb_cx"].to_numpy(), o["aabb_cz"].to_numpy()
        sx, sy, sz = o["aabb_sx"].to_numpy(), o["aabb_sy"].to_numpy(), o["aabb_sz"].to_numpy()
        dx = ox[None, :] - cells[:, 0:1]
        dz = oz[None, :] - cells[:, 1:2]
        d = np.maximum(np.hypot(dx, dz), 0.3)
        width = np.maximum(sx, sz)[None, :] / (2.0 * half * d)
        height = sy[None, :] / (2.0 * half * d)
        frac = np.clip(width, 0, 1) * np.clip(height, 0, 1)
        yaw = (np.degrees(np.arctan2(dx, dz)) + 360.0) % 360.0
        view = (np.rint(yaw / 90.0).astype(int) % 4).astype(np.int8)
        px = np.rint(frac * image * image).astype(np.int64)
        ci, oi = np.nonzero(px > 0)
        frames.append(pd.DataFrame({
            "scene": scene, "cell": ci.astype(np.int32), "view": view[ci, oi],
            "object_id": o["object_id"].to_numpy()[oi], "object_type": o["object_type"].to_numpy()[oi],
            "area_fraction": frac[ci, oi].astype(np.float32), "visible_pixels": px[ci, oi].astype(np.int32),
        }))
    out = pd.concat(frames, ignore_index=True)
    return out.sort_values(["scene", "cell", "view", "object_id"], kind="stable").reset_index(drop=True)
