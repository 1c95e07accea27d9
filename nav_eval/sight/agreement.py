"""Agreement of the fast caster with the exact 300x300 reference on sampled real views."""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from kg import vocabulary
from nav_eval.sight.boxes import SceneBoxes, boxes_from_frame
from nav_eval.sight.occlusion import hide_matrix
from nav_eval.sight.raycast import candidate_mask, cast_scene, cast_view_exact, scene_eyes
from nav_eval.sight.table import SightParams


@dataclass(frozen=True)
class Agreement:
    render_size: int
    views: list[tuple[str, int, int]]  # (scene, cell, view)
    jaccard_threshold: np.ndarray  # per view: sets with area fraction > threshold
    jaccard_seen: np.ndarray  # per view: sets with >= 1 visible pixel
    area_abs_diff: np.ndarray  # per (view, object seen by either) |fast - exact| area fraction
    identical_views: int  # views whose pixel counts and bboxes match exactly
    threshold: float
    nonempty_threshold: np.ndarray  # per view: either set above threshold non-empty

    def summary(self) -> dict[str, Any]:
        return {
            "render_size": self.render_size,
            "views": len(self.views),
            "threshold": self.threshold,
            "mean_jaccard_threshold": float(self.jaccard_threshold.mean()),
            "min_jaccard_threshold": float(self.jaccard_threshold.min()),
            "views_with_objects_above_threshold": int(self.nonempty_threshold.sum()),
            "mean_jaccard_threshold_those_views": float(self.jaccard_threshold[self.nonempty_threshold].mean())
            if self.nonempty_threshold.any() else 1.0,
            "mean_jaccard_seen": float(self.jaccard_seen.mean()),
            "min_jaccard_seen": float(self.jaccard_seen.min()),
            "area_mean_abs_diff": float(self.area_abs_diff.mean()) if len(self.area_abs_diff) else 0.0,
            "area_max_abs_diff": float(self.area_abs_diff.max()) if len(self.area_abs_diff) else 0.0,
            "identical_views": self.identical_views,
        }


def _jaccard(a: set[int], b: set[int]) -> float:
    return 1.0 if not a and not b else len(a & b) / len(a | b)


def sample_views(reachable: pd.DataFrame, n: int, seed: int, views_per_cell: int = 4,
                 scenes: Iterable[str] | None = None) -> list[tuple[str, int, int]]:
    """``n`` distinct (scene, cell, view) drawn uniformly from all views, sorted."""
    r = reachable if scenes is None else reachable[reachable["scene"].isin(set(scenes))]
    counts = r.groupby("scene", sort=True).size()
    names, sizes = list(counts.index), counts.to_numpy() * views_per_cell
    flat = np.random.default_rng(seed).choice(int(sizes.sum()), size=min(n, int(sizes.sum())), replace=False)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    out = []
    for f in np.sort(flat):
        s = int(np.searchsorted(starts, f, side="right") - 1)
        cell, view = divmod(int(f - starts[s]), views_per_cell)
        out.append((names[s], cell, view))
    return out


def agreement(objects: pd.DataFrame, reachable: pd.DataFrame, params: SightParams,
              views: list[tuple[str, int, int]], threshold: float = 0.01,
              query_types: Iterable[str] | None = None) -> Agreement:
    """Fast caster (``params.render_size``) against the exact reference (``camera.image_size``)."""
    query = list(query_types) if query_types is not None else list(vocabulary.query_types())
    cam = params.camera
    jt, js, diffs, same, nonempty = [], [], [], 0, []
    by_obj = dict(tuple(objects.groupby("scene", sort=False)))
    by_cell = dict(tuple(reachable.groupby("scene", sort=False)))
    cache: dict[str, tuple[SceneBoxes, np.ndarray, np.ndarray]] = {}
    for scene, cell, view in views:
        if scene not in cache:
            g = by_obj[scene].sort_values("object_id", kind="stable").reset_index(drop=True)
            boxes = boxes_from_frame(g, use_obb=params.use_obb)
            cache = {scene: (boxes, candidate_mask(boxes, query), hide_matrix(boxes))}
        boxes, cand, hide = cache[scene]
        xz = by_cell[scene][["x", "z"]].to_numpy(np.float64)[cell:cell + 1]
        fast = cast_scene(boxes, xz, cam, cand, render_size=params.render_size)
        exact = cast_view_exact(boxes, scene_eyes(boxes, xz, cam)[0], cam.yaws[view], cam, cand, hide)
        fa, ea = fast.area_fraction()[0, view], exact.area_fraction()
        fc, ec = fast.counts[0, view], exact.counts
        a, b = set(np.flatnonzero(fa > threshold).tolist()), set(np.flatnonzero(ea > threshold).tolist())
        jt.append(_jaccard(a, b))
        nonempty.append(bool(a | b))
        js.append(_jaccard(set(np.flatnonzero(fc > 0).tolist()), set(np.flatnonzero(ec > 0).tolist())))
        either = (fc > 0) | (ec > 0)
        diffs.append(np.abs(fa - ea)[either])
        if params.render_size == cam.image_size and np.array_equal(fc, ec) and np.array_equal(
                np.where(fc[:, None] > 0, fast.bbox[0, view], -1), exact.bbox):
            same += 1
    return Agreement(
        render_size=params.render_size, views=list(views), jaccard_threshold=np.array(jt),
        jaccard_seen=np.array(js), area_abs_diff=np.concatenate(diffs) if diffs else np.zeros(0),
        identical_views=same, threshold=threshold, nonempty_threshold=np.array(nonempty, dtype=bool),
    )
