"""Geometry: corners, projection against real KITTI labels, IoU properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.boxes import BoxesCam
from tracker.calib import load_calib
from tracker.geometry import (
    bev_corners,
    convex_intersection_area,
    corners_cam,
    iou_2d,
    iou_3d,
    iou_bev,
    project_boxes_to_image,
    truncation_fraction,
)
from tracker.kitti import load_tracking_file


def make_box(x=0.0, y=1.5, z=10.0, h=1.5, w=1.6, l=4.0, ry=0.0) -> BoxesCam:
    return BoxesCam.create(xyz_cam_m=[[x, y, z]], hwl_m=[[h, w, l]], rotation_y_rad=[ry])


box_strategy = st.tuples(
    st.floats(-20, 20), st.floats(-2, 2), st.floats(-20, 20),
    st.floats(0.3, 4), st.floats(0.3, 4), st.floats(0.3, 8), st.floats(-np.pi, np.pi),
).map(lambda t: make_box(*t))


def test_corner_layout_matches_the_docstring():
    c = corners_cam(make_box(x=1, y=2, z=3, h=1, w=2, l=4))[0]
    assert np.allclose(c[0], [3, 2, 4]) and np.allclose(c[2], [-1, 2, 2])
    assert np.allclose(c[4], [3, 1, 4])              # top: y - h (y points down)
    assert np.allclose(c[:4].mean(0), [1, 2, 3])     # bottom centre = location


def test_rotation_turns_the_heading_from_x_towards_minus_z():
    c = corners_cam(make_box(x=0, z=0, l=4, w=2, ry=np.pi / 2))[0]
    front = c[[0, 1]].mean(0)
    assert np.allclose(front, [0, 0 + 1.5, -2], atol=1e-9)


def test_bev_footprint_area_is_l_times_w():
    b = BoxesCam.create(xyz_cam_m=[[0, 0, 0], [5, 0, 5]], hwl_m=[[1, 2, 4], [1, 1, 3]],
                        rotation_y_rad=[0.3, -2.0])
    quad = bev_corners(b)
    area = 0.5 * np.abs(np.sum(quad[:, :, 0] * np.roll(quad[:, :, 1], -1, 1)
                               - np.roll(quad[:, :, 0], -1, 1) * quad[:, :, 1], axis=1))
    assert np.allclose(area, [8, 3])


@pytest.mark.parametrize("seq", ["0001", "0016"])
def test_projection_reproduces_labelled_2d_boxes(kitti_root, seq):
    labels = load_tracking_file(kitti_root / "projection_check/training/label_02" / f"{seq}.txt")
    calib = load_calib(kitti_root / "training/calib" / f"{seq}.txt")
    cars = labels[np.isin(labels.cls, ["Car", "Van"])]
    assert len(cars) >= 10
    box2d, visible = project_boxes_to_image(cars, calib.P2)
    assert visible.all()
    ious = np.diag(iou_2d(box2d, cars.box2d_px))
    # Every box, not a median: the worst measured are 0.965 (0001) and 0.877 (0016, a car cut
    # by the image border whose label box is the annotator's, not a projection).
    assert ious.min() >= 0.85 and np.median(ious) >= 0.95


def test_box_partly_behind_the_camera_projects_to_a_clipped_hull():
    calib_P = np.array([[721.5, 0, 609.6, 0], [0, 721.5, 172.9, 0], [0, 0, 1, 0]])
    box = make_box(x=-2.5, z=1.0, l=6.0, ry=np.pi / 2)          # spans z in [-2, 4]
    box2d, visible = project_boxes_to_image(box, calib_P)
    assert visible[0] and box2d[0, 0] == 0.0                  # runs off the left border
    behind = make_box(z=-5.0)
    _, visible = project_boxes_to_image(behind, calib_P)
    assert not visible[0]
    assert truncation_fraction(behind, calib_P)[0] == 1.0
    assert truncation_fraction(make_box(z=30.0), calib_P)[0] == 0.0
    assert 0.2 < truncation_fraction(box, calib_P)[0] < 1.0


def test_iou_2d_matches_hand_computed_values():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [10, 0, 20, 10], [0, 0, 10, 10]])
    assert np.allclose(iou_2d(a, b), [[50 / 150, 0.0, 1.0]])


def test_iou_3d_matches_hand_computed_values():
    a = make_box(x=0, y=0, z=0, h=2, w=2, l=2)
    shifted = make_box(x=1, y=0, z=0, h=2, w=2, l=2)        # half overlap in x
    lower = make_box(x=0, y=1, z=0, h=2, w=2, l=2)          # half overlap in height
    assert np.isclose(iou_bev(a, shifted)[0, 0], 2 / 6)
    assert np.isclose(iou_3d(a, shifted)[0, 0], 4 / 12)
    assert np.isclose(iou_3d(a, lower)[0, 0], 4 / 12)
    rotated = make_box(x=0, y=0, z=0, h=2, w=2, l=2, ry=np.pi / 4)
    octagon = 8 * (np.sqrt(2) - 1)                          # square / 45 deg square overlap
    assert np.isclose(iou_bev(a, rotated)[0, 0], octagon / (8 - octagon))


@settings(max_examples=150, deadline=None)
@given(box_strategy, box_strategy)
def test_iou_is_symmetric_and_bounded(a, b):
    for iou in (iou_bev, iou_3d):
        ab, ba = iou(a, b)[0, 0], iou(b, a)[0, 0]
        assert 0.0 <= ab <= 1.0
        assert np.isclose(ab, ba, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(box_strategy)
def test_identical_boxes_have_iou_one(a):
    assert np.isclose(iou_3d(a, a)[0, 0], 1.0)
    assert np.isclose(iou_bev(a, a)[0, 0], 1.0)


@settings(max_examples=100, deadline=None)
@given(box_strategy, st.floats(0.1, 30))
def test_disjoint_boxes_have_iou_zero(a, gap):
    far = a.replace(xyz_cam_m=a.xyz_cam_m + [a.hwl_m[0].max() * 2 + gap, 0, 0])
    assert iou_3d(a, far)[0, 0] == 0.0 and iou_bev(a, far)[0, 0] == 0.0
    above = a.replace(xyz_cam_m=a.xyz_cam_m - [0, a.hwl_m[0, 0] + gap, 0])
    assert iou_3d(a, above)[0, 0] == 0.0


@settings(max_examples=100, deadline=None)
@given(box_strategy, box_strategy, st.floats(-np.pi, np.pi), st.floats(-50, 50),
       st.floats(-50, 50), st.floats(-3, 3))
def test_iou_is_invariant_under_a_joint_rigid_motion(a, b, angle, tx, tz, ty):
    """Rotating both boxes about the vertical axis and translating them keeps the IoU."""
    c, s = np.cos(angle), np.sin(angle)

    def move(box: BoxesCam) -> BoxesCam:
        x, y, z = box.xyz_cam_m.T
        # rotation_y by `angle` maps (x, z) -> (c x + s z, -s x + c z)
        xyz = np.stack([c * x + s * z + tx, y + ty, -s * x + c * z + tz], axis=1)
        return box.replace(xyz_cam_m=xyz, rotation_y_rad=box.rotation_y_rad + angle)

    for iou in (iou_bev, iou_3d):
        assert np.isclose(iou(a, b)[0, 0], iou(move(a), move(b))[0, 0], atol=1e-7)


def test_convex_intersection_of_nested_squares():
    big = np.array([[[0, 0], [4, 0], [4, 4], [0, 4]]], float)
    small = np.array([[[1, 1], [2, 1], [2, 2], [1, 2]]], float)
    assert np.isclose(convex_intersection_area(big.copy(), small.copy())[0], 1.0)
    clockwise = big[:, ::-1].copy()
    assert np.isclose(convex_intersection_area(clockwise, small.copy())[0], 1.0)


def test_iou_matrix_shape_and_values_for_many_boxes():
    rng = np.random.default_rng(0)
    n, m = 30, 20
    a = BoxesCam.create(xyz_cam_m=rng.uniform(-10, 10, (n, 3)), hwl_m=rng.uniform(1, 4, (n, 3)),
                        rotation_y_rad=rng.uniform(-3, 3, n))
    b = BoxesCam.create(xyz_cam_m=rng.uniform(-10, 10, (m, 3)), hwl_m=rng.uniform(1, 4, (m, 3)),
                        rotation_y_rad=rng.uniform(-3, 3, m))
    full = iou_3d(a, b)
    assert full.shape == (n, m)
    for i, j in [(0, 0), (5, 7), (29, 19)]:
        assert np.isclose(full[i, j], iou_3d(a[i], b[j])[0, 0])


def test_bev_corners_are_the_bottom_corners_to_the_last_bit():
    rng = np.random.default_rng(0)
    n = 2000
    boxes = BoxesCam.create(xyz_cam_m=rng.normal(0, 30, (n, 3)), hwl_m=rng.uniform(0.3, 9, (n, 3)),
                            rotation_y_rad=np.r_[rng.uniform(-7, 7, n - 4), 0, np.pi / 2, -np.pi,
                                                 np.pi])
    np.testing.assert_array_equal(bev_corners(boxes), corners_cam(boxes)[:, :4][:, :, [0, 2]])


def test_parallel_sides_are_clipped_like_the_others_in_a_mixed_batch():
    """Pairs with parallel sides (redone separately) give the same area alone and in a batch."""
    rng = np.random.default_rng(1)
    n = 300
    yaw = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-3, 3, n))
    a = make_boxes(rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), yaw)
    b = make_boxes(rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), np.where(yaw == 0, 0.0, -yaw))
    pa, pb = bev_corners(a), bev_corners(b)
    batch = convex_intersection_area(pa, pb)
    alone = np.array([convex_intersection_area(pa[i:i + 1], pb[i:i + 1])[0] for i in range(n)])
    np.testing.assert_array_equal(batch, alone)
    # Axis-aligned pairs (all sides parallel): the overlap is a rectangle.
    aligned = yaw == 0
    dx, dz = np.abs(a.xyz_cam_m - b.xyz_cam_m)[:, [0, 2]].T
    rectangle = np.clip(4.0 - dx, 0, None) * np.clip(1.6 - dz, 0, None)
    assert aligned.sum() > 100 and (rectangle[aligned] > 0).sum() > 20
    np.testing.assert_allclose(batch[aligned], rectangle[aligned], atol=1e-9)
    np.testing.assert_allclose(convex_intersection_area(pa, pa), 4.0 * 1.6, rtol=1e-12)


def make_boxes(x: np.ndarray, z: np.ndarray, ry: np.ndarray) -> BoxesCam:
    n = len(x)
    return BoxesCam.create(xyz_cam_m=np.column_stack([x, np.full(n, 1.5), z]),
                           hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)), rotation_y_rad=ry)


KERNEL_RULE = """
import sys
import numpy as np
from tracker import geometry
geometry.KERNEL_MIN_PAIRS = 1000
rng = np.random.default_rng(0)
def batch(k):
    return rng.uniform(-1, 1, (k, 4, 2)), rng.uniform(-1, 1, (k, 4, 2))
loaded = []
for k in [int(v) for v in sys.argv[1:]]:
    areas = geometry.convex_intersection_area(*batch(k))
    assert areas.shape == (k,)
    loaded.append("tracker.kernels" in sys.modules)
print(loaded)
"""


@pytest.mark.parametrize(("batches", "loaded"), [
    ((400, 500), [False, False]),                    # below the break-even: never loaded
    ((400, 500, 200), [False, False, True]),         # the run's total crosses it
    ((1500,), [True]),                               # one batch beyond it: at once
    ((1200, 10), [True, True]),                      # once loaded, it serves every batch
])
def test_the_kernel_loads_only_once_the_runs_work_repays_it(batches, loaded):
    """The ski-rental rule of tracker.geometry.KERNEL_MIN_PAIRS, in fresh processes."""
    pytest.importorskip("numba")
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", KERNEL_RULE, *map(str, batches)],
                         capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == str(loaded)


def test_the_compiled_kernel_gives_the_numpy_areas_bit_for_bit():
    """tracker.kernels (numba) against the numpy code on random footprints, both orientations,
    identical, touching and axis-aligned pairs (parallel sides go back to the numpy code)."""
    pytest.importorskip("numba")
    from tracker.geometry import convex_intersection_area_numpy
    from tracker.kernels import convex_intersection_area as kernel

    rng = np.random.default_rng(7)
    n = 20_500
    yaw = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-4, 4, n))
    a = make_boxes(rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), yaw)
    b = make_boxes(rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(-4, 4, n))
    pa, pb = bev_corners(a), bev_corners(b)
    pb[:50] = pa[:50]                                  # identical footprints
    pb[50:100] = pa[50:100] + [4.0, 0.0]               # touching end to end
    pa[100:400] = pa[100:400, ::-1]                    # clockwise ones
    expected = convex_intersection_area_numpy(pa, pb)
    compiled = kernel(pa, pb)
    parallel = np.isnan(compiled)
    assert 0 < parallel.sum() < n // 2 and (expected[~parallel] > 0).sum() > n // 4
    assert np.array_equal(compiled[~parallel], expected[~parallel])
    # The public function: kernel for the batch, numpy for the parallel pairs, same bits.
    assert np.array_equal(convex_intersection_area(pa, pb), expected)
