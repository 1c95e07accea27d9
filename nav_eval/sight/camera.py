"""Pinhole camera in Unity axes (y up; yaw 0 looks along +z, yaw 90 along +x;
a positive horizon looks down, as in AI2-THOR)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kg.params import default_of
from nav_eval.sight.config import SightConfig

#: Hits closer than this (metres along the view axis) are clipped (a near plane).
NEAR = 0.01


@dataclass(frozen=True)
class CameraSpec:
    """The camera of the ``sight`` section (:meth:`SightConfig.camera`; the defaults are SightConfig's)."""

    image_size: int = int(default_of(SightConfig, "image_size"))
    fov_deg: float = float(default_of(SightConfig, "fov_deg"))
    horizon_deg: float = float(default_of(SightConfig, "horizon_deg"))
    eye_above_floor_top: float = float(default_of(SightConfig, "eye_above_floor_top"))
    views: int = int(default_of(SightConfig, "views"))

    @property
    def yaws(self) -> np.ndarray:
        return np.arange(self.views, dtype=np.float64) * (360.0 / self.views)

    @property
    def tan_half(self) -> float:
        return float(np.tan(np.radians(self.fov_deg) / 2.0))


def view_basis(yaw_deg: float, horizon_deg: float = 0.0) -> np.ndarray:
    """(3, 3) matrix whose columns are the camera's right, up, forward in world coordinates."""
    th, h = np.radians(yaw_deg), np.radians(horizon_deg)
    pitch = np.array([[1, 0, 0], [0, np.cos(h), -np.sin(h)], [0, np.sin(h), np.cos(h)]])
    yaw = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    m: np.ndarray = yaw @ pitch
    # Exact zeros for the axis-aligned views (yaw multiple of 90, horizon 0).
    m[np.abs(m) < 1e-12] = 0.0
    return m


def pixel_tangents(size: int, tan_half: float) -> np.ndarray:
    """(size,) image-plane coordinate of pixel centres (z = 1), left->right; rows use the negation (top->bottom)."""
    return (2.0 * (np.arange(size) + 0.5) / size - 1.0) * tan_half


def camera_rays(size: int, tan_half: float) -> np.ndarray:
    """(size*size, 3) ray directions in camera coordinates with unit forward component,
    row-major from the top-left pixel (so the ray parameter is the depth)."""
    t = pixel_tangents(size, tan_half)
    u, v = np.meshgrid(t, -t)  # v: top row looks up
    return np.stack([u.ravel(), v.ravel(), np.ones(size * size)], axis=1)


def eye_positions(cells_xz: np.ndarray, floor_top: float, eye_above: float) -> np.ndarray:
    """(C, 3) eyes at the cells' (x, z), ``eye_above`` metres above the Floor box's top."""
    xz = np.asarray(cells_xz, dtype=np.float64).reshape(-1, 2)
    return np.stack([xz[:, 0], np.full(len(xz), floor_top + eye_above), xz[:, 1]], axis=1)
