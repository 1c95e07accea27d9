"""Sight on hand-made scenes: camera axes, occlusion rules, the fast caster = the exact one."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from kg.vocabulary import query_types
from nav_eval.sight.boxes import SceneBoxes, make_boxes, obb_from_corners
from nav_eval.sight.camera import CameraSpec, camera_rays, view_basis
from nav_eval.sight.occlusion import ancestors, footprint_contains, hide_matrix, ignored_by_camera
from nav_eval.sight.raycast import SceneSight, ViewHits, candidate_mask, cast_scene, cast_view_exact, scene_eyes

QUERY = list(query_types())
CAM = CameraSpec()
EYE_Y = 1.576  # the Floor box's top is at y = 0

#: (id, type, center, size, parents, openable, is_open)
Obj = tuple[str, str, Sequence[float], Sequence[float], tuple[str, ...], bool, bool]


def scene(*objs: Obj) -> SceneBoxes:
    """objs: (id, type, center, size, parents, openable, is_open); a Floor box is added first."""
    rows: list[Obj] = [("Floor|0", "Floor", (0, -0.05, 0), (40, 0.1, 40), (), False, False), *objs]
    return make_boxes(
        object_id=[r[0] for r in rows], object_type=[r[1] for r in rows],
        aabb_center=np.array([r[2] for r in rows], float), aabb_size=np.array([r[3] for r in rows], float),
        parent_ids=[r[4] for r in rows], openable=[r[5] for r in rows], is_open=[r[6] for r in rows],
    )


def obj(oid: str, typ: str, center: Sequence[float], size: Sequence[float], parents: Sequence[str] = (),
        openable: bool = False, is_open: bool = False) -> Obj:
    return (oid, typ, center, size, tuple(parents), openable, is_open)


def both(boxes: SceneBoxes, cell: tuple[float, float] = (0.0, 0.0), view: int = 0) -> tuple[ViewHits, SceneSight]:
    """(exact, fast) hits of one view; asserts the two casters agree pixel for pixel."""
    cand = candidate_mask(boxes, QUERY)
    cells = np.array([cell])
    eye = scene_eyes(boxes, cells, CAM)[0]
    exact = cast_view_exact(boxes, eye, CAM.yaws[view], CAM, cand)
    fast = cast_scene(boxes, cells, CAM, cand)
    np.testing.assert_array_equal(fast.counts[0, view], exact.counts)
    vis = exact.counts > 0
    np.testing.assert_array_equal(fast.bbox[0, view][vis], exact.bbox[vis])
    return exact, fast


def index(boxes: SceneBoxes, oid: str) -> int:
    return boxes.object_id.index(oid)


def test_eye_and_axes() -> None:
    b = scene()
    assert b.floor_top() == pytest.approx(0.0)
    eye = scene_eyes(b, np.array([[1.0, 2.0]]), CAM)[0]
    np.testing.assert_allclose(eye, [1.0, EYE_Y, 2.0])
    m = view_basis(0)
    np.testing.assert_allclose(m[:, 2], [0, 0, 1])  # yaw 0 looks +z
    np.testing.assert_allclose(m[:, 0], [1, 0, 0])  # right = +x
    m = view_basis(90)
    np.testing.assert_allclose(m[:, 2], [1, 0, 0], atol=1e-12)  # yaw 90 looks +x
    np.testing.assert_allclose(m[:, 0], [0, 0, -1], atol=1e-12)
    rays = camera_rays(300, CAM.tan_half)
    assert rays[0, 0] < 0 and rays[0, 1] > 0  # top-left pixel looks left and up
    assert np.abs(rays[:, :2]).max() < np.tan(np.radians(60))


def test_object_seen_only_in_the_view_facing_it() -> None:
    b = scene(obj("TV|x", "Television", (3.0, EYE_Y, 0.0), (0.1, 0.6, 1.0)))
    t = index(b, "TV|x")
    sight = cast_scene(b, np.array([[0.0, 0.0]]), CAM, candidate_mask(b, QUERY))
    seen = sight.counts[0, :, t] > 0
    assert seen.tolist() == [False, True, False, False]  # yaw 90 looks +x
    r0, r1, c0, c1 = sight.bbox[0, 1, t]
    assert abs((r0 + r1) / 2 - 149.5) <= 1 and abs((c0 + c1) / 2 - 149.5) <= 1  # centred
    both(b, view=1)


def test_box_behind_a_wall_is_hidden() -> None:
    tv = obj("TV|x", "Television", (0.0, EYE_Y, 4.0), (1.0, 0.6, 0.1))
    wall = obj("Wall|x", "Wall", (0.0, 1.5, 2.0), (6.0, 3.0, 0.2))
    exact, _ = both(scene(tv, wall))
    assert exact.counts[index(scene(tv, wall), "TV|x")] == 0
    exact, _ = both(scene(tv))
    assert exact.counts[1] > 0
    # A wall with a gap: only part of the screen shows, and the wall itself is no target.
    left = obj("Wall|l", "Wall", (-1.6, 1.5, 2.0), (3.0, 3.0, 0.2))
    b = scene(tv, left)
    exact, _ = both(b)
    assert 0 < exact.counts[index(b, "TV|x")] < both(scene(tv))[0].counts[1]
    assert exact.counts[index(b, "Wall|l")] == 0  # Wall is not a query type


def test_small_far_object_under_threshold_near_one_passes() -> None:
    # A 30 cm ball: ~3 px across at 8 m, ~43 px at 0.6 m (the 120 degree lens is wide).
    far = scene(obj("BasketBall|far", "BasketBall", (0.0, EYE_Y, 8.0), (0.3, 0.3, 0.3)))
    near = scene(obj("BasketBall|near", "BasketBall", (0.0, EYE_Y, 0.6), (0.3, 0.3, 0.3)))
    ef, _ = both(far)
    en, _ = both(near)
    assert 0 < ef.area_fraction()[1] < 0.01
    assert en.area_fraction()[1] > 0.01
    assert 0 < ef.counts[1] < en.counts[1]


def _fridge_scene(is_open: bool, egg_parents: Sequence[str] = ("Fridge|x",)) -> SceneBoxes:
    return scene(
        obj("Fridge|x", "Fridge", (0.0, 0.9, 2.0), (0.8, 1.8, 0.8), openable=True, is_open=is_open),
        obj("Egg|x", "Egg", (0.0, 1.0, 1.9), (0.06, 0.08, 0.06), parents=egg_parents),
    )


def test_egg_in_closed_fridge_hidden_open_fridge_visible() -> None:
    b = _fridge_scene(is_open=False)
    exact, _ = both(b)
    assert exact.counts[index(b, "Egg|x")] == 0
    assert exact.counts[index(b, "Fridge|x")] > 0
    b = _fridge_scene(is_open=True)
    exact, _ = both(b)
    assert exact.counts[index(b, "Egg|x")] > 0
    # Transitively: an egg in a bowl in the closed fridge is hidden too.
    b = scene(
        obj("Fridge|x", "Fridge", (0.0, 0.9, 2.0), (0.8, 1.8, 0.8), openable=True, is_open=False),
        obj("Bowl|x", "Bowl", (0.0, 0.98, 1.9), (0.2, 0.08, 0.2), parents=("Fridge|x",)),
        obj("Egg|x", "Egg", (0.0, 1.0, 1.9), (0.06, 0.08, 0.06), parents=("Bowl|x", "Fridge|x")),
    )
    exact, _ = both(b)
    assert exact.counts[index(b, "Egg|x")] == 0 and exact.counts[index(b, "Bowl|x")] == 0


def test_centre_rule_without_parent_link() -> None:
    # A sink whose centre lies inside the closed cabinet below it (no link): not hidden.
    b = _fridge_scene(is_open=False, egg_parents=())
    exact, _ = both(b)
    assert exact.counts[index(b, "Egg|x")] > 0


def test_book_on_shelf_not_hidden_by_the_shelf_box() -> None:
    shelf = obj("Shelf|x", "Shelf", (0.0, 1.2, 2.0), (1.0, 0.4, 0.4))
    book = obj("Book|x", "Book", (0.0, 1.25, 2.0), (0.2, 0.25, 0.15), parents=("Shelf|x",), openable=True)
    b = scene(shelf, book)
    exact, _ = both(b)
    assert exact.counts[index(b, "Book|x")] > 0
    assert exact.counts[index(b, "Shelf|x")] > 0
    # The shelf's pixels in front of the book stay the shelf's: it is hit first.
    # Without the link, the centre rule alone keeps the book visible.
    b2 = scene(shelf, obj("Book|x", "Book", (0.0, 1.25, 2.0), (0.2, 0.25, 0.15)))
    assert both(b2)[0].counts[index(b2, "Book|x")] == exact.counts[index(b, "Book|x")]
    # A book behind a closed drawer it is not in (centre outside, no link) is hidden.
    b3 = scene(obj("Drawer|x", "Drawer", (0.0, 1.2, 1.0), (2.0, 1.0, 0.1), openable=True),
               obj("Book|y", "Book", (0.0, 1.25, 2.0), (0.2, 0.25, 0.15)))
    assert both(b3)[0].counts[index(b3, "Book|y")] == 0


def test_camera_inside_a_big_box_ignores_it() -> None:
    counter = obj("CounterTop|x", "CounterTop", (0.0, 0.9, 1.0), (6.0, 0.1, 6.0))
    tv = obj("TV|x", "Television", (0.0, 0.5, 3.0), (1.0, 0.6, 0.1))  # below the counter's top
    b = scene(counter, tv)
    eye = scene_eyes(b, np.array([[0.0, 0.0]]), CAM)
    ign = ignored_by_camera(b, eye)[0]
    assert ign[index(b, "CounterTop|x")] and ign[index(b, "Floor|0")] and not ign[index(b, "TV|x")]
    exact, _ = both(b)
    assert exact.counts[index(b, "CounterTop|x")] == 0  # ignored as target
    assert exact.counts[index(b, "TV|x")] > 0  # and as occluder
    # From a cell outside its footprint the counter occludes and is seen.
    exact, _ = both(b, cell=(0.0, -3.5))
    assert exact.counts[index(b, "CounterTop|x")] > 0
    assert exact.counts[index(b, "TV|x")] == 0


def test_camera_point_inside_box_and_oriented_footprint() -> None:
    rot = np.radians(45)
    ax = np.array([[np.cos(rot), 0, -np.sin(rot)], [0, 1, 0], [np.sin(rot), 0, np.cos(rot)]])
    half = np.array([1.0, 0.5, 0.1])
    corners = []
    for c in [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]:
        s = (np.array([c[0], c[2], c[1]]) * 2 - 1)  # e0 = axis 0, e1 = axis 2, e2 = axis 1 (y)
        corners.append(np.array([2.0, 1.0, 2.0]) + (s * half[[0, 1, 2]]) @ ax)
    center, axes, h = obb_from_corners(np.array(corners))
    np.testing.assert_allclose(center, [2.0, 1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(sorted(h), sorted(half), atol=1e-12)
    b = make_boxes(["W|x"], ["Window"], center[None], np.ones((1, 3)),
                   obb_corners=[np.ravel(corners)], use_obb=True)
    inside = footprint_contains(b, np.array([[2.0, 2.0], [2.6, 2.6], [2.6, 1.4], [3.0, 3.0]]))[:, 0]
    # The long axis runs along (1, 0, -1): the thin diagonal slab only, not its AABB.
    assert inside.tolist() == [True, False, True, False]


def test_ancestors_never_through_floor_and_cycle_safe() -> None:
    b = scene(
        obj("Cabinet|c", "Cabinet", (3.0, 0.4, 3.0), (0.5, 0.8, 0.5), openable=True),
        obj("Chair|c", "Chair", (1.0, 0.5, 2.0), (0.5, 1.0, 0.5), parents=("DiningTable|t",)),
        obj("DiningTable|t", "DiningTable", (1.0, 0.4, 3.0), (1.5, 0.8, 1.0), parents=("Chair|c", "Floor|0")),
        obj("Apple|a", "Apple", (1.0, 0.85, 3.0), (0.1, 0.1, 0.1), parents=("DiningTable|t", "Nowhere|?")),
    )
    # Broken links: the Floor lists the closed cabinet as parent; table and chair list each other.
    b = make_boxes(b.object_id, b.object_type, b.center, b.half * 2,
                   parent_ids=[("Cabinet|c",)] + list(b.parent_ids[1:]), openable=b.openable, is_open=b.is_open)
    anc = ancestors(b)

    def names(i: str) -> set[str]:
        return {b.object_id[j] for j in anc[index(b, i)]}

    assert names("Apple|a") == {"DiningTable|t", "Chair|c", "Floor|0"}
    assert "Cabinet|c" not in names("Apple|a")
    assert names("Floor|0") == set()
    h = hide_matrix(b)
    a, cab, chair = index(b, "Apple|a"), index(b, "Cabinet|c"), index(b, "Chair|c")
    assert h[a, cab]  # the closed cabinet is no container of the apple: it may hide it
    assert not h[a, chair]  # the broken Chair link exempts the chair
    assert not h[a, a]
    both(b, cell=(1.0, 0.0))


def test_lower_render_size_scales_pixels() -> None:
    b = scene(obj("TV|x", "Television", (0.0, EYE_Y, 1.5), (1.0, 0.6, 0.1)))
    cand = candidate_mask(b, QUERY)
    full = cast_scene(b, np.array([[0.0, 0.0]]), CAM, cand)
    half = cast_scene(b, np.array([[0.0, 0.0]]), CAM, cand, render_size=150)
    t = index(b, "TV|x")
    assert full.visible_pixels()[0, 0, t] == pytest.approx(half.visible_pixels()[0, 0, t], rel=0.1)
    assert full.area_fraction()[0, 0, t] == pytest.approx(half.area_fraction()[0, 0, t], rel=0.1)
    assert isinstance(cast_view_exact(b, np.array([0, EYE_Y, 0.0]), 0.0, CAM, cand, size=60), ViewHits)


def test_fast_equals_exact_on_random_oriented_boxes_and_tilted_cameras() -> None:
    rng = np.random.default_rng(5)
    n = 25
    types = [QUERY[i] for i in rng.integers(0, len(QUERY), n)]
    centers = np.c_[rng.uniform(-4, 4, n), rng.uniform(0.2, 2.5, n), rng.uniform(-4, 4, n)]
    sizes = rng.uniform(0.05, 1.2, (n, 3))
    corners = []
    for c, s in zip(centers, sizes):  # yaw-rotated boxes, AI2-THOR corner order
        a = rng.uniform(0, np.pi)
        e0, e1, e2 = s[0] * np.array([np.cos(a), 0, -np.sin(a)]), s[2] * np.array([np.sin(a), 0, np.cos(a)]), \
            np.array([0, s[1], 0])
        c0 = c - (e0 + e1 + e2) / 2
        corners.append(np.ravel([c0, c0 + e0, c0 + e0 + e1, c0 + e1, c0 + e2, c0 + e0 + e2, c0 + e0 + e1 + e2,
                                 c0 + e1 + e2]))
    parents = [(f"o{rng.integers(0, n)}",) if rng.random() < 0.3 else () for _ in range(n)]
    b = make_boxes([f"o{i}" for i in range(n)], types, centers, sizes, parents, rng.random(n) < 0.3,
                   rng.random(n) < 0.3, corners, use_obb=True)
    cam = CameraSpec(horizon_deg=30.0, views=3)  # yaws 0 / 120 / 240, looking down
    cand = candidate_mask(b, QUERY)
    eyes = np.array([[0.3, 1.5, -0.2], [2.1, 1.2, 1.7]])
    fast = cast_scene(b, eyes[:, [0, 2]], cam, cand, render_size=80, eyes=eyes)
    seen = 0
    for c in range(len(eyes)):
        for v, yaw in enumerate(cam.yaws):
            ex = cast_view_exact(b, eyes[c], yaw, cam, cand, size=80)
            np.testing.assert_array_equal(fast.counts[c, v], ex.counts)
            vis = ex.counts > 0
            np.testing.assert_array_equal(fast.bbox[c, v][vis], ex.bbox[vis])
            seen += int(vis.sum())
    assert seen > 5


def test_nearest_box_buffer_shows_the_wall_in_front() -> None:
    from nav_eval.sight.raycast import nearest_box_buffer

    b = scene(obj("TV|x", "Television", (0.0, EYE_Y, 4.0), (1.0, 0.6, 0.1)),
              obj("Wall|x", "Wall", (0.0, 1.5, 2.0), (6.0, 3.0, 0.2)))
    buf = nearest_box_buffer(b, np.array([0.0, EYE_Y, 0.0]), 0.0, CAM, size=60)
    assert buf[30, 30] == index(b, "Wall|x")
    assert (buf == index(b, "Floor|0")).sum() == 0  # the Floor is ignored (camera above it)
    assert buf[0, 0] == -1  # top-left looks over the wall


def test_a_closed_lid_does_not_hide_what_rests_on_it() -> None:
    # Toilet is openable and closed in the dump, but ToiletPaper sits *on* it; a
    # closed Fridge really encloses its Egg.
    b = scene(
        obj("Toilet|x", "Toilet", (0.0, 0.4, 2.0), (0.5, 0.8, 0.7), openable=True, is_open=False),
        obj("ToiletPaper|x", "ToiletPaper", (0.0, 0.75, 2.4), (0.1, 0.1, 0.1), parents=("Toilet|x",)),
        obj("Fridge|x", "Fridge", (2.0, 0.9, 2.0), (0.8, 1.8, 0.8), openable=True, is_open=False),
        obj("Egg|x", "Egg", (2.0, 1.0, 2.5), (0.06, 0.08, 0.06), parents=("Fridge|x",)),
    )
    h = hide_matrix(b)
    assert not h[index(b, "ToiletPaper|x"), index(b, "Toilet|x")]
    assert h[index(b, "Egg|x"), index(b, "Fridge|x")]
