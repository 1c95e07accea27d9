"""What the agent sees from a cell: box ray casting with the occlusion rules.

Two casters with the same meaning (pixel-centre rays, the rules of
``nav_eval.sight.occlusion``, a near plane at ``camera.NEAR``):

- :func:`cast_view_exact`, the reference: a plain numpy per-pixel ray/box slab
  test of every box, then, per target, the nearest entry depth of the boxes that
  may hide it (0.15-0.3 s a view at 300x300 on the busy 2-core machine).
- :func:`cast_scene`, the fast one: a numba kernel, pixel-major over image tiles
  (each box is binned to the tiles its clipped projection's bounding rectangle
  covers), per-pixel depth-sorted hit list, then the occlusion walk; all views of
  a scene in one call, optionally at a lower ``render_size`` (area fractions are
  fractions of the image, pixel counts are scaled to ``image_size``).

A target is visible at a pixel when the ray hits it and no box that may hide it
(``hide[t, o]``, not ignored for this camera) has a strictly smaller entry depth.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numba as nb
import numpy as np

from nav_eval.sight.boxes import SceneBoxes
from nav_eval.sight.camera import NEAR, CameraSpec, camera_rays, eye_positions, view_basis
from nav_eval.sight.occlusion import hide_matrix, ignored_by_camera


@dataclass(frozen=True)
class ViewHits:
    """One view: per box, visible pixel count and bbox (row0, row1, col0, col1) at ``size``."""

    size: int
    counts: np.ndarray  # (N,) int64
    bbox: np.ndarray  # (N, 4) int64, -1 where counts == 0

    def area_fraction(self) -> np.ndarray:
        b = self.bbox
        area = (b[:, 1] - b[:, 0] + 1) * (b[:, 3] - b[:, 2] + 1)
        return np.where(self.counts > 0, area / float(self.size * self.size), 0.0)


@dataclass(frozen=True)
class SceneSight:
    """All views of a scene: ``counts[c, v, n]`` and ``bbox[c, v, n, 4]`` at ``render_size``."""

    render_size: int
    image_size: int
    counts: np.ndarray  # (C, V, N) int32
    bbox: np.ndarray  # (C, V, N, 4) int16
    overflow: int  # pixels whose hit list overflowed (farthest hits dropped)
    #: (N, N) ``blocked[t, o]``: target pixels (all views) whose nearest hiding box was o.
    blocked: np.ndarray | None = None
    #: (C, N) boxes ignored at each cell (the camera rule).
    ignored: np.ndarray | None = None

    def area_fraction(self) -> np.ndarray:
        b = self.bbox.astype(np.int64)
        area = (b[..., 1] - b[..., 0] + 1) * (b[..., 3] - b[..., 2] + 1)
        return np.where(self.counts > 0, area / float(self.render_size ** 2), 0.0)

    def visible_pixels(self) -> np.ndarray:
        """Pixel counts scaled to ``image_size`` (exact when render_size == image_size)."""
        scale = (self.image_size / self.render_size) ** 2
        return np.rint(self.counts * scale).astype(np.int64)


def candidate_mask(boxes: SceneBoxes, query_types: Iterable[str]) -> np.ndarray:
    q = set(query_types)
    return np.array([t in q for t in boxes.object_type], dtype=bool)


def scene_eyes(boxes: SceneBoxes, cells_xz: np.ndarray, cam: CameraSpec) -> np.ndarray:
    return eye_positions(cells_xz, boxes.floor_top(), cam.eye_above_floor_top)


# --------------------------------------------------------------------------- exact


def _apply(vectors: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``vectors @ matrix.T`` without BLAS (threaded BLAS on a (P, 3) array is slow on a busy machine)."""
    out: np.ndarray = vectors[:, 0:1] * matrix[:, 0] + vectors[:, 1:2] * matrix[:, 1] + vectors[:, 2:3] * matrix[:, 2]
    return out


def _entry_depths(boxes: SceneBoxes, idx: np.ndarray, eye: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(len(idx), P) entry depth of each ray into each box (inf on a miss): the slab test.

    A ray direction component of 0 gets the inverse 1e300 (a slab the ray runs
    parallel to: the interval is all or nothing, by the sign of the offsets)."""
    out = np.full((len(idx), len(rays)), np.inf)
    cache: dict[bytes, np.ndarray] = {}
    for row, b in enumerate(idx):
        ax, h = boxes.axes[b], boxes.half[b]
        key = ax.tobytes()
        if key not in cache:  # all axis-aligned boxes share one frame
            d = _apply(rays, ax)  # (P, 3) ray directions in the box frame
            with np.errstate(divide="ignore"):
                cache[key] = np.ascontiguousarray(np.where(np.abs(d) < 1e-12, 1e300, 1.0 / np.where(d == 0, 1.0, d)).T)
        inv = cache[key]  # (3, P)
        o = ax @ (eye - boxes.center[b])  # (3,) eye in the box frame
        t1 = (-h - o)[:, None] * inv
        t2 = (h - o)[:, None] * inv
        lo = np.minimum(t1, t2)
        hi = np.maximum(t1, t2)
        tin = np.maximum(np.maximum(lo[0], lo[1]), np.maximum(lo[2], NEAR))
        tout = np.minimum(np.minimum(hi[0], hi[1]), hi[2])
        out[row] = np.where(tin <= tout, tin, np.inf)
    return out


def cast_view_exact(
    boxes: SceneBoxes,
    eye: np.ndarray,
    yaw_deg: float,
    cam: CameraSpec,
    candidates: np.ndarray,
    hide: np.ndarray | None = None,
    size: int | None = None,
) -> ViewHits:
    """Reference per-pixel ray cast of one view (every ray against every box)."""
    size = size or cam.image_size
    hide = hide_matrix(boxes) if hide is None else hide
    eye = np.asarray(eye, dtype=np.float64)
    n = len(boxes)
    active = ~ignored_by_camera(boxes, eye[None])[0]
    basis = view_basis(yaw_deg, cam.horizon_deg)
    rays = _apply(camera_rays(size, cam.tan_half), basis)
    # Boxes wholly behind the near plane cannot be hit (rays have unit forward component).
    ahead = ((boxes.corners - eye) @ basis[:, 2]).max(axis=1) >= NEAR
    idx = np.flatnonzero(active & ahead)
    depth = _entry_depths(boxes, idx, eye, rays)
    pos = {b: r for r, b in enumerate(idx)}
    counts = np.zeros(n, dtype=np.int64)
    bbox = np.full((n, 4), -1, dtype=np.int64)
    for t in idx[candidates[idx]]:
        dt = depth[pos[t]]
        if not np.isfinite(dt).any():
            continue
        pix = np.flatnonzero(np.isfinite(dt))  # rays that hit the target
        occ = np.asarray([pos[o] for o in idx if hide[t, o]], dtype=np.int64)
        front = depth[np.ix_(occ, pix)].min(axis=0) if len(occ) else np.full(len(pix), np.inf)
        vis = pix[~(front < dt[pix])]
        if len(vis):
            rr, cc = np.divmod(vis, size)
            counts[t] = len(vis)
            bbox[t] = rr.min(), rr.max(), cc.min(), cc.max()
    return ViewHits(size=size, counts=counts, bbox=bbox)


def nearest_box_buffer(boxes: SceneBoxes, eye: np.ndarray, yaw_deg: float, cam: CameraSpec,
                       size: int | None = None) -> np.ndarray:
    """(size, size) index of the nearest box each pixel ray enters (-1: none), boxes the
    camera rule ignores left out: a picture of the scene as the casters see it."""
    size = size or cam.image_size
    eye = np.asarray(eye, dtype=np.float64)
    idx = np.flatnonzero(~ignored_by_camera(boxes, eye[None])[0])
    rays = _apply(camera_rays(size, cam.tan_half), view_basis(yaw_deg, cam.horizon_deg))
    depth = _entry_depths(boxes, idx, eye, rays)
    if not len(idx):
        return np.full((size, size), -1, dtype=np.int64)
    near = depth.argmin(axis=0)
    return np.where(np.isfinite(depth.min(axis=0)), idx[near], -1).reshape(size, size)


# --------------------------------------------------------------------------- fast


@nb.njit(cache=True, nogil=True)
def pixel_tangents_nb(size: int, tan_half: float) -> np.ndarray:
    out = np.empty(size)
    for j in range(size):
        out[j] = (2.0 * (j + 0.5) / size - 1.0) * tan_half
    return out

@nb.njit(cache=True, nogil=True, fastmath=False)
def _view(eye: np.ndarray, m: np.ndarray, center: np.ndarray, axes: np.ndarray, half: np.ndarray,
          active: np.ndarray, cand: np.ndarray, hide: np.ndarray, size: int, tan_half: float, near: float,
          tile: int, max_hits: int, counts: np.ndarray, bbox: np.ndarray, scratch_d: np.ndarray,
          scratch_i: np.ndarray, blocked: np.ndarray) -> int:
    """One view into ``counts``/``bbox`` (and ``blocked``); returns the overflowed pixels."""
    n = center.shape[0]
    tg = pixel_tangents_nb(size, tan_half)
    # Per box: ray-direction transform A (box axes . camera basis), origin in box frame, pixel rect.
    a_mat = np.zeros((n, 3, 3))
    o_box = np.zeros((n, 3))
    rect = np.full((n, 4), -1, np.int64)  # r0, r1, c0, c1
    for b in range(n):
        if not active[b]:
            continue
        for k in range(3):
            for j in range(3):
                s = 0.0
                for w in range(3):
                    s += axes[b, k, w] * m[w, j]
                a_mat[b, k, j] = s
            s = 0.0
            for w in range(3):
                s += axes[b, k, w] * (eye[w] - center[b, w])
            o_box[b, k] = s
        # Corners in camera coordinates.
        q = np.zeros((8, 3))
        for c in range(8):
            for j in range(3):
                s = 0.0
                for w in range(3):
                    p = center[b, w]
                    for k in range(3):
                        sg = 1.0 if (c >> k) & 1 else -1.0
                        p += sg * half[b, k] * axes[b, k, w]
                    s += m[w, j] * (p - eye[w])
                q[c, j] = s
        umin = 1e30
        umax = -1e30
        vmin = 1e30
        vmax = -1e30
        npts = 0
        for c in range(8):
            if q[c, 2] >= near:
                u = q[c, 0] / q[c, 2]
                v = q[c, 1] / q[c, 2]
                umin = min(umin, u)
                umax = max(umax, u)
                vmin = min(vmin, v)
                vmax = max(vmax, v)
                npts += 1
            # Edges to higher-numbered neighbours crossing the near plane.
            for k in range(3):
                c2 = c | (1 << k)
                if c2 == c:
                    continue
                z1 = q[c, 2] - near
                z2 = q[c2, 2] - near
                if (z1 < 0.0) != (z2 < 0.0):
                    t = z1 / (z1 - z2)
                    x = q[c, 0] + t * (q[c2, 0] - q[c, 0])
                    y = q[c, 1] + t * (q[c2, 1] - q[c, 1])
                    u = x / near
                    v = y / near
                    umin = min(umin, u)
                    umax = max(umax, u)
                    vmin = min(vmin, v)
                    vmax = max(vmax, v)
                    npts += 1
        if npts == 0:
            continue
        # Pixel centre coordinate of column j is tg[j]; of row i is -tg[i].
        sc = size / (2.0 * tan_half)
        c0 = int(np.floor((umin + tan_half) * sc - 0.5)) - 1
        c1 = int(np.ceil((umax + tan_half) * sc - 0.5)) + 1
        r0 = int(np.floor((tan_half - vmax) * sc - 0.5)) - 1
        r1 = int(np.ceil((tan_half - vmin) * sc - 0.5)) + 1
        c0 = max(c0, 0)
        r0 = max(r0, 0)
        c1 = min(c1, size - 1)
        r1 = min(r1, size - 1)
        if c0 > c1 or r0 > r1:
            continue
        rect[b, 0] = r0
        rect[b, 1] = r1
        rect[b, 2] = c0
        rect[b, 3] = c1
    # Bin boxes to tiles.
    nt = (size + tile - 1) // tile
    tcount = np.zeros(nt * nt + 1, np.int64)
    for b in range(n):
        if rect[b, 0] < 0:
            continue
        for ti in range(rect[b, 0] // tile, rect[b, 1] // tile + 1):
            for tj in range(rect[b, 2] // tile, rect[b, 3] // tile + 1):
                tcount[ti * nt + tj + 1] += 1
    for t in range(nt * nt):
        tcount[t + 1] += tcount[t]
    tlist = np.empty(tcount[nt * nt], np.int64)
    fill = tcount[:-1].copy()
    for b in range(n):  # ascending box order within each tile
        if rect[b, 0] < 0:
            continue
        for ti in range(rect[b, 0] // tile, rect[b, 1] // tile + 1):
            for tj in range(rect[b, 2] // tile, rect[b, 3] // tile + 1):
                tlist[fill[ti * nt + tj]] = b
                fill[ti * nt + tj] += 1
    overflow = 0
    for ti in range(nt):
        for tj in range(nt):
            s0 = tcount[ti * nt + tj]
            s1 = tcount[ti * nt + tj + 1]
            if s0 == s1:
                continue
            for i in range(ti * tile, min((ti + 1) * tile, size)):
                dv = -tg[i]
                for j in range(tj * tile, min((tj + 1) * tile, size)):
                    du = tg[j]
                    nh = 0
                    for e in range(s0, s1):
                        b = tlist[e]
                        if i < rect[b, 0] or i > rect[b, 1] or j < rect[b, 2] or j > rect[b, 3]:
                            continue
                        tin = near
                        tout = np.inf
                        hit = True
                        for k in range(3):
                            dk = a_mat[b, k, 0] * du + a_mat[b, k, 1] * dv + a_mat[b, k, 2]
                            ok = o_box[b, k]
                            hk = half[b, k]
                            if abs(dk) < 1e-12:
                                if abs(ok) > hk:
                                    hit = False
                                    break
                                continue
                            t1 = (-hk - ok) / dk
                            t2 = (hk - ok) / dk
                            if t1 > t2:
                                t1, t2 = t2, t1
                            if t1 > tin:
                                tin = t1
                            if t2 < tout:
                                tout = t2
                            if tin > tout:
                                hit = False
                                break
                        if not hit:
                            continue
                        # Insert (tin, b) into the sorted hit list (stable: equal depths keep box order).
                        if nh == max_hits:
                            overflow += 1
                            if tin >= scratch_d[nh - 1]:
                                continue
                            nh -= 1
                        p = nh
                        while p > 0 and scratch_d[p - 1] > tin:
                            scratch_d[p] = scratch_d[p - 1]
                            scratch_i[p] = scratch_i[p - 1]
                            p -= 1
                        scratch_d[p] = tin
                        scratch_i[p] = b
                        nh += 1
                    # Occlusion walk: layer k is visible when no nearer layer may hide it.
                    for k in range(nh):
                        t = scratch_i[k]
                        if not cand[t]:
                            continue
                        vis = True
                        for jj in range(k):
                            if hide[t, scratch_i[jj]] and scratch_d[jj] < scratch_d[k]:
                                vis = False
                                blocked[t, scratch_i[jj]] += 1  # the nearest box hiding t here
                                break
                        if vis:
                            if counts[t] == 0:
                                bbox[t, 0] = i
                                bbox[t, 1] = i
                                bbox[t, 2] = j
                                bbox[t, 3] = j
                            else:
                                if i < bbox[t, 0]:
                                    bbox[t, 0] = i
                                if i > bbox[t, 1]:
                                    bbox[t, 1] = i
                                if j < bbox[t, 2]:
                                    bbox[t, 2] = j
                                if j > bbox[t, 3]:
                                    bbox[t, 3] = j
                            counts[t] += 1
    return overflow

@nb.njit(cache=True, nogil=True)
def _scene(eyes: np.ndarray, bases: np.ndarray, center: np.ndarray, axes: np.ndarray, half: np.ndarray,
           ignored: np.ndarray, cand: np.ndarray, hide: np.ndarray, size: int, tan_half: float, near: float,
           tile: int, max_hits: int, counts: np.ndarray, bbox: np.ndarray, blocked: np.ndarray) -> int:
    """Every view of every cell (:func:`_view` per view); returns the overflowed pixels."""
    n_cells, n_views = counts.shape[0], counts.shape[1]
    scratch_d = np.empty(max_hits + 1)
    scratch_i = np.empty(max_hits + 1, np.int64)
    overflow = 0
    n = center.shape[0]
    c_tmp = np.zeros(n, np.int64)
    b_tmp = np.zeros((n, 4), np.int64)
    for c in range(n_cells):
        active = ~ignored[c]
        for v in range(n_views):
            c_tmp[:] = 0
            b_tmp[:] = -1
            overflow += _view(eyes[c], bases[v], center, axes, half, active, cand, hide, size, tan_half,
                              near, tile, max_hits, c_tmp, b_tmp, scratch_d, scratch_i, blocked)
            for b in range(n):
                counts[c, v, b] = c_tmp[b]
                for k in range(4):
                    bbox[c, v, b, k] = b_tmp[b, k]
    return overflow


def cast_scene(
    boxes: SceneBoxes,
    cells_xz: np.ndarray,
    cam: CameraSpec,
    candidates: np.ndarray,
    render_size: int | None = None,
    tile: int = 16,
    max_hits: int = 32,
    eyes: np.ndarray | None = None,
) -> SceneSight:
    """Fast cast of every view (``cam.views`` yaws) of every cell of a scene.

    ``eyes`` (C, 3) replaces the eyes made from the cells and the Floor's top."""
    size = int(render_size or cam.image_size)
    eyes = scene_eyes(boxes, cells_xz, cam) if eyes is None else np.asarray(eyes, dtype=np.float64).reshape(-1, 3)
    ignored = ignored_by_camera(boxes, eyes)
    hide = hide_matrix(boxes).astype(np.uint8)
    bases = np.stack([view_basis(y, cam.horizon_deg) for y in cam.yaws])
    n = len(boxes)
    counts = np.zeros((len(eyes), cam.views, n), dtype=np.int32)
    bbox = np.full((len(eyes), cam.views, n, 4), -1, dtype=np.int16)
    blocked = np.zeros((n, n), dtype=np.int64)
    overflow = _scene(
        eyes, bases, np.ascontiguousarray(boxes.center), np.ascontiguousarray(boxes.axes),
        np.ascontiguousarray(boxes.half), ignored, np.asarray(candidates, dtype=np.bool_), hide,
        size, cam.tan_half, NEAR, int(tile), int(max_hits), counts, bbox, blocked,
    )
    return SceneSight(render_size=size, image_size=cam.image_size, counts=counts, bbox=bbox,
                      overflow=int(overflow), blocked=blocked, ignored=ignored)
