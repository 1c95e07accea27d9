"""``near``: two objects whose axis-aligned boxes are closer than a gap (surface to
surface; 0 when they overlap) and neither lists the other as a parent. A parent
link dropped as implausible does not count: a DiningTable listing a Chair is near it.
"""
from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

from kg.scenes.model import SceneObject


def box_gaps(objects: Sequence[SceneObject]) -> np.ndarray:
    """(n, n) surface-to-surface Euclidean distances between axis-aligned boxes
    (0 where they touch or overlap)."""
    if not objects:
        return np.zeros((0, 0))
    c = np.array([o.aabb_center for o in objects], dtype=np.float64)
    h = np.array([o.aabb_size for o in objects], dtype=np.float64) / 2
    d = np.abs(c[:, None, :] - c[None, :, :]) - h[:, None, :] - h[None, :, :]
    gaps: np.ndarray = np.sqrt((np.clip(d, 0, None) ** 2).sum(-1))
    return gaps


def near_pairs(
    objects: Sequence[SceneObject], near_gap: float, dropped: Collection[tuple[str, str]] = (),
    exclude: Collection[str] = (),
) -> list[tuple[int, int]]:
    """Index pairs (i < j, row-major) of the objects whose boxes are closer than
    ``near_gap`` and that are not parent-linked; ``dropped`` lists the (child, parent)
    links that do not count as links; objects in ``exclude`` (box outliers) are near
    nothing."""
    gaps = box_gaps(objects)
    index = {o.object_id: i for i, o in enumerate(objects)}
    linked = np.zeros(gaps.shape, dtype=bool)
    broken = set(dropped)
    for o in objects:
        for p in o.parent_ids:
            if p in index and (o.object_id, p) not in broken:
                linked[index[o.object_id], index[p]] = linked[index[p], index[o.object_id]] = True
    out = np.array([o.object_id in exclude for o in objects], dtype=bool)
    ii, jj = np.nonzero(np.triu((gaps < near_gap) & ~linked & ~out[:, None] & ~out[None, :], k=1))
    return list(zip(ii.tolist(), jj.tolist()))
