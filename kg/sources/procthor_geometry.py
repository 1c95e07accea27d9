"""Floor-plan geometry of ProcTHOR houses: polygons, the reachable lattice, boxes
turned about y (all in the (x, z) plane of AI2-THOR, y up)."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from kg.scenes.model import Vec3

#: A blocker's footprint: (centre x, centre z, half size x, half size z, yaw in degrees).
Footprint = tuple[float, float, float, float, float]


def polygon_area(poly: np.ndarray) -> float:
    """Area of a simple polygon (M, 2) by the shoelace formula."""
    x, z = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule; ``points`` (N, 2), ``poly`` (M, 2)."""
    x, z = points[:, 0:1], points[:, 1:2]
    x1, z1 = poly[:, 0][None, :], poly[:, 1][None, :]
    x2, z2 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    crosses = (z1 > z) != (z2 > z)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x1 + (z - z1) * (x2 - x1) / (z2 - z1)
    inside: np.ndarray = (crosses & (x < xi)).sum(axis=1) % 2 == 1
    return inside


def distance_to_polygon_edges(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 2) to the nearest edge of the closed polygon (M, 2)."""
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    p = points[:, None, :]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    d = p - (a + t[..., None] * ab)
    dist: np.ndarray = np.sqrt((d * d).sum(-1)).min(axis=1)
    return dist


def rasterise_floor(poly: np.ndarray, blockers: list[Footprint], grid_size: float, agent_radius: float) -> np.ndarray:
    """Reachable (x, z) lattice points, row-major (z then x ascending): the points of
    the ``grid_size`` lattice inside ``poly``, at least ``agent_radius`` from its
    edges and outside every blocker grown by ``agent_radius``.

    ``blockers``: (cx, cz, half_x, half_z, yaw_deg) rotated footprints."""
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    xs = np.arange(math.ceil(lo[0] / grid_size), math.floor(hi[0] / grid_size) + 1) * grid_size
    zs = np.arange(math.ceil(lo[1] / grid_size), math.floor(hi[1] / grid_size) + 1) * grid_size
    if not len(xs) or not len(zs):
        return np.zeros((0, 2))
    gz, gx = np.meshgrid(zs, xs, indexing="ij")
    pts = np.stack([gx.ravel(), gz.ravel()], axis=1)
    keep = points_in_polygon(pts, poly) & (distance_to_polygon_edges(pts, poly) >= agent_radius)
    for cx, cz, hx, hz, yaw in blockers:
        th = math.radians(yaw)
        dx, dz = pts[:, 0] - cx, pts[:, 1] - cz
        # into the object's frame (Unity yaw: clockwise seen from above)
        u = dx * math.cos(th) - dz * math.sin(th)
        v = dx * math.sin(th) + dz * math.cos(th)
        keep &= ~((np.abs(u) < hx + agent_radius) & (np.abs(v) < hz + agent_radius))
    return np.round(pts[keep], 6)


def rotated_box(center: Sequence[float], size: Sequence[float], yaw_deg: float) -> tuple[Vec3, tuple[Vec3, ...]]:
    """Axis-aligned size and the 8 corners of a box of ``size`` centred at ``center``,
    turned by ``yaw_deg`` about y."""
    th = math.radians(yaw_deg)
    c, s = abs(math.cos(th)), abs(math.sin(th))
    sx, sy, sz = size
    aabb: Vec3 = (c * sx + s * sz, sy, s * sx + c * sz)
    cos, sin = math.cos(th), math.sin(th)
    corners: list[Vec3] = []
    for ux in (-0.5, 0.5):
        for uy in (-0.5, 0.5):
            for uz in (-0.5, 0.5):
                lx, lz = ux * sx, uz * sz
                corners.append((center[0] + lx * cos + lz * sin, center[1] + uy * sy, center[2] - lx * sin + lz * cos))
    return aabb, tuple(corners)
