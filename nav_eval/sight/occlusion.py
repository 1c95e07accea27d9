"""The occlusion rules the iTHOR data forces: which box may hide which.

- A box never hides an object whose centre lies inside it, nor one it is a
  (transitive) parent of; parent links are never followed *through* the Floor
  (the dump has a Floor listing closed Cabinets as parents).
- Except a closed openable parent (transitively): it hides what is in it. Openable
  types whose closed state encloses nothing (:data:`OPENABLE_NOT_ENCLOSING`: a
  Toilet's lid, a Laptop, a Book, blinds, shower doors) do not.
- A box whose footprint contains the camera's (x, z), or that contains the
  camera point, is ignored, as occluder and as target.
"""
from __future__ import annotations

import numpy as np

from kg.vocabulary import FLOOR_TYPE
from nav_eval.sight.boxes import SceneBoxes


def ancestors(boxes: SceneBoxes) -> list[frozenset[int]]:
    """Transitive parents (box indices) of every box; cycle safe; the Floor is a
    parent but its own parent links are not followed. Unknown ids are skipped."""
    index = {oid: i for i, oid in enumerate(boxes.object_id)}
    direct = [[index[p] for p in ps if p in index and index[p] != i] for i, ps in enumerate(boxes.parent_ids)]
    is_floor = [t == FLOOR_TYPE for t in boxes.object_type]
    out: list[frozenset[int]] = []
    for i in range(len(boxes)):
        seen: set[int] = set()
        stack = [] if is_floor[i] else list(direct[i])
        while stack:
            p = stack.pop()
            if p in seen or p == i:
                continue
            seen.add(p)
            if not is_floor[p]:
                stack.extend(direct[p])
        out.append(frozenset(seen))
    return out


def contains_points(boxes: SceneBoxes, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(M, N) bool: point m lies inside (or on) box n."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    local = np.einsum("nkd,mnd->mnk", boxes.axes, p[:, None, :] - boxes.center[None])
    inside: np.ndarray = np.all(np.abs(local) <= boxes.half[None] + tol, axis=2)
    return inside


def footprint_contains(boxes: SceneBoxes, xz: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(M, N) bool: the vertical line through (x, z) meets box n (its footprint contains the point)."""
    xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
    p = np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], axis=1)
    o = np.einsum("nkd,mnd->mnk", boxes.axes, p[:, None, :] - boxes.center[None])  # (M, N, 3)
    d = boxes.axes[:, :, 1]  # (N, 3): the world up vector in box coordinates
    h = boxes.half[None]
    flat = np.abs(d) < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, d))[None]
        t1 = (-h - o) * inv
        t2 = (h - o) * inv
    lo = np.where(flat[None], -np.inf, np.minimum(t1, t2)).max(axis=2)
    hi = np.where(flat[None], np.inf, np.maximum(t1, t2)).min(axis=2)
    inside_flat = np.all(~flat[None] | (np.abs(o) <= h + tol), axis=2)
    meets: np.ndarray = inside_flat & (lo <= hi + tol)
    return meets


def ignored_by_camera(boxes: SceneBoxes, eyes: np.ndarray) -> np.ndarray:
    """(M, N) bool: box n is ignored (occluder and target) for a camera at eyes[m]."""
    eyes = np.asarray(eyes, dtype=np.float64).reshape(-1, 3)
    ignored: np.ndarray = footprint_contains(boxes, eyes[:, [0, 2]]) | contains_points(boxes, eyes)
    return ignored


OPENABLE_NOT_ENCLOSING = frozenset({"Toilet", "Laptop", "Book", "Blinds", "ShowerDoor", "ShowerCurtain"})


def hide_matrix(boxes: SceneBoxes) -> np.ndarray:
    """(N, N) bool ``H[t, o]``: box o may hide box t (before the camera rule)."""
    n = len(boxes)
    anc = ancestors(boxes)
    is_anc = np.zeros((n, n), dtype=bool)
    for t, a in enumerate(anc):
        if a:
            is_anc[t, list(a)] = True
    holds_centre = contains_points(boxes, boxes.center)  # [t, o]: centre of t inside o
    # A closed container hides what is in it. Openable things whose "closed" state
    # encloses nothing (a Toilet's lid, a Laptop, a Book, blinds and shower doors)
    # do not hide what rests on them: 43 objects sit on a closed Toilet.
    lid = np.array([t in OPENABLE_NOT_ENCLOSING for t in boxes.object_type], dtype=bool)
    closed = boxes.openable & ~boxes.is_open & ~lid
    h = ~(holds_centre | is_anc)
    h |= is_anc & closed[None, :]
    np.fill_diagonal(h, False)
    return h
