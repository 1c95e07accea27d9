"""Object boxes of one scene, as plain arrays (the input of the sight casters).

A box is a centre, three unit axes (rows of ``axes[b]``, world coordinates) and
half sizes along them: an axis-aligned box has the identity as axes; an oriented
box (AI2-THOR ``objectOrientedBoundingBox.cornerPoints``) its own. Boxes carry
what the occlusion rules need: ids, types, parent ids, openable / is_open.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kg.errors import InputError
from kg.vocabulary import FLOOR_TYPE


@dataclass(frozen=True)
class SceneBoxes:
    object_id: tuple[str, ...]
    object_type: tuple[str, ...]
    #: (N, 3) box centres.
    center: np.ndarray
    #: (N, 3) half sizes along the box axes.
    half: np.ndarray
    #: (N, 3, 3) ``axes[b, k]`` = unit world vector of box b's local axis k.
    axes: np.ndarray
    #: parentReceptacles ids per box (may be empty).
    parent_ids: tuple[tuple[str, ...], ...]
    openable: np.ndarray
    is_open: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.object_id)
        if not (len(self.object_type) == len(self.parent_ids) == n):
            raise ValueError("object_id, object_type and parent_ids must have one entry per box")
        for name, shape in (("center", (n, 3)), ("half", (n, 3)), ("axes", (n, 3, 3)),
                            ("openable", (n,)), ("is_open", (n,))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {np.shape(getattr(self, name))}")

    def __len__(self) -> int:
        return len(self.object_id)

    @property
    def corners(self) -> np.ndarray:
        """(N, 8, 3) corners (bit k of the corner index = + along axis k)."""
        signs = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64) * 2 - 1
        offs = np.einsum("ck,nk,nkd->ncd", signs, self.half, self.axes)
        corners: np.ndarray = self.center[:, None, :] + offs
        return corners

    def floor_top(self) -> float:
        """Top (max y) of the Floor object's box: the agent stands on it."""
        idx = [i for i, t in enumerate(self.object_type) if t == FLOOR_TYPE]
        if not idx:
            raise InputError(f"no {FLOOR_TYPE} object among the scene's boxes: the eye height is measured from its top")
        return float(max(np.abs(self.axes[i, :, 1]) @ self.half[i] + self.center[i, 1] for i in idx))


def obb_from_corners(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, unit axes (3, 3) and half sizes of an AI2-THOR oriented box.

    AI2-THOR orders ``cornerPoints`` as c0, c0+e0, c0+e0+e1, c0+e1 and the same
    four + e2 (checked on the 2,803 oriented boxes of the iTHOR dump).
    """
    c = np.asarray(corners, dtype=np.float64).reshape(8, 3)
    edges = np.stack([c[1] - c[0], c[3] - c[0], c[4] - c[0]])
    lengths = np.linalg.norm(edges, axis=1)
    safe = np.where(lengths > 1e-9, lengths, 1.0)
    axes = edges / safe[:, None]
    # Degenerate (flat) edges: complete the frame so the axes stay orthonormal.
    if np.any(lengths <= 1e-9):
        q, _ = np.linalg.qr(np.where(lengths[:, None] > 1e-9, axes, np.eye(3)).T)
        axes = q.T
    return c.mean(axis=0), axes, lengths / 2.0


def make_boxes(
    object_id: Sequence[str],
    object_type: Sequence[str],
    aabb_center: np.ndarray,
    aabb_size: np.ndarray,
    parent_ids: Iterable[Sequence[str] | None] | None = None,
    openable: Sequence[bool] | np.ndarray | None = None,
    is_open: Sequence[bool] | np.ndarray | None = None,
    obb_corners: Sequence[Any] | None = None,
    use_obb: bool = False,
) -> SceneBoxes:
    """Boxes from plain arrays; with ``use_obb`` an object with 24 corner values gets its oriented box."""
    n = len(object_id)
    center = np.asarray(aabb_center, dtype=np.float64).reshape(n, 3).copy()
    half = np.asarray(aabb_size, dtype=np.float64).reshape(n, 3) / 2.0
    axes = np.repeat(np.eye(3)[None], n, axis=0)
    if use_obb and obb_corners is not None:
        for i, cs in enumerate(obb_corners):
            if cs is None or len(cs) != 24:
                continue
            center[i], axes[i], half[i] = obb_from_corners(np.asarray(cs, dtype=np.float64))
    parents = tuple(tuple(p) if p is not None else () for p in (parent_ids or [None] * n))
    return SceneBoxes(
        object_id=tuple(object_id),
        object_type=tuple(object_type),
        center=center,
        half=half,
        axes=axes,
        parent_ids=parents,
        openable=np.asarray(openable if openable is not None else np.zeros(n, bool), dtype=bool),
        is_open=np.asarray(is_open if is_open is not None else np.zeros(n, bool), dtype=bool),
    )


def boxes_from_frame(frame: Any, use_obb: bool = False) -> SceneBoxes:
    """Boxes of one scene from its rows of ``objects.parquet`` (a pandas DataFrame)."""
    return make_boxes(
        object_id=list(frame["object_id"]),
        object_type=list(frame["object_type"]),
        aabb_center=frame[["aabb_cx", "aabb_cy", "aabb_cz"]].to_numpy(np.float64),
        aabb_size=frame[["aabb_sx", "aabb_sy", "aabb_sz"]].to_numpy(np.float64),
        parent_ids=[list(p) if p is not None else [] for p in frame["parent_ids"]],
        openable=frame["openable"].to_numpy(bool),
        is_open=frame["is_open"].to_numpy(bool),
        obb_corners=list(frame["obb_corners"]) if "obb_corners" in frame else None,
        use_obb=use_obb,
    )
