"""Box geometry: corners, frame changes, projection into image_02, BEV footprints and IoU.

Corner order of :func:`corners_cam` (camera frame, y down; the box seen from above, heading
along +x' of the box frame)::

        top (y - h)             bottom (y, on the ground)
        4 ------- 5              0 ------- 1        front = +x' (length l / 2)
        |         |              |         |        left  = +z' (width w / 2)
        7 ------- 6              3 ------- 2

    0: (+l/2, 0, +w/2)  1: (+l/2, 0, -w/2)  2: (-l/2, 0, -w/2)  3: (-l/2, 0, +w/2)
    4..7: the same x', z' with y' = -h.

The BEV footprint is the bottom face (corners 0-3) on the x-z plane. All IoU functions return an
(N, M) float64 matrix in [0, 1].
"""

from __future__ import annotations

import sys

import numpy as np

from tracker.boxes import BoxesCam

KITTI_IMAGE_WH = (1242, 375)

_SIGN_X = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=np.float64)
_SIGN_Z = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float64)
_IS_TOP = np.array([0, 0, 0, 0, 1, 1, 1, 1], dtype=np.float64)
#: The 12 edges of a box as pairs of corner indices (bottom ring, top ring, pillars).
BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])


def rotation_y(angle_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about the camera y axis (KITTI's rotation_y convention)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.zeros((len(np.atleast_1d(angle_rad)), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return R


def corners_cam(boxes: BoxesCam) -> np.ndarray:
    """(N, 8, 3) box corners in the camera frame, in the order drawn in the module docstring."""
    h, w, l = boxes.hwl_m.T
    local = np.stack([
        _SIGN_X[None] * l[:, None] / 2,
        -_IS_TOP[None] * h[:, None],
        _SIGN_Z[None] * w[:, None] / 2,
    ], axis=-1)                                                     # (N, 8, 3)
    R = rotation_y(boxes.rotation_y_rad)
    return np.einsum("nij,nkj->nki", R, local) + boxes.xyz_cam_m[:, None, :]


def bev_corners(boxes: BoxesCam) -> np.ndarray:
    """(N, 4, 2) footprint corners (x, z) on the ground plane, counter-clockwise in (x, z).

    Corners 0-3 of :func:`corners_cam` (the same values to the last bit), computed in 2D:
    x = cos * x' + sin * z', z = -sin * x' + cos * z' about the centre; ten times faster than
    the 3D rotation of all eight corners, and the link features need this for every window.
    """
    length, width = boxes.hwl_m[:, 2], boxes.hwl_m[:, 1]
    c, s = np.cos(boxes.rotation_y_rad)[:, None], np.sin(boxes.rotation_y_rad)[:, None]
    local_x = _SIGN_X[None, :4] * length[:, None] / 2
    local_z = _SIGN_Z[None, :4] * width[:, None] / 2
    x = c * local_x + s * local_z + boxes.xyz_cam_m[:, 0:1]
    z = -s * local_x + c * local_z + boxes.xyz_cam_m[:, 2:3]
    return np.stack([x, z], axis=-1)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to (..., 3) points, keeping their float dtype.

    Written per coordinate: numpy's matmul of an (N, 3) array by a 3 x 3 matrix is 10-25x
    slower (about 30 ms for a 120k-point scan, 1 ms this way).
    """
    dtype = points.dtype if np.issubdtype(points.dtype, np.floating) else np.float64
    R, t = T[:3, :3].astype(dtype), T[:3, 3].astype(dtype)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.stack([R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)], axis=-1)


def transform_boxes(boxes: BoxesCam, T_to_from_cam: np.ndarray) -> BoxesCam:
    """Boxes moved into another camera frame, e.g. ego-motion compensation between frames.

    ``T_to_from_cam``: one (4, 4) transform for all boxes or (N, 4, 4), one per box. The heading
    turns with the transform's rotation about the vertical (y) axis; the small pitch and roll of
    the ego car between frames are ignored for it (roads are nearly flat). Sizes are unchanged.
    """
    T = np.broadcast_to(T_to_from_cam, (len(boxes), 4, 4))
    xyz = np.einsum("nij,nj->ni", T[:, :3, :3], boxes.xyz_cam_m) + T[:, :3, 3]
    # R_y(a) has R[0, 0] = cos a and R[0, 2] = sin a; it adds a to rotation_y.
    yaw = np.arctan2(T[:, 0, 2], T[:, 0, 0])
    return boxes.replace(xyz_cam_m=xyz, rotation_y_rad=boxes.rotation_y_rad + yaw)


def project_to_image(P: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (..., 3) camera points with a (3, 4) matrix: ((..., 2) pixels, (...,) depth).

    Points with depth <= 0 get NaN pixels.
    """
    homog = points_cam @ P[:, :3].T + P[:, 3]
    depth = homog[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = homog[..., :2] / depth[..., None]
    uv[depth <= 0] = np.nan
    return uv, depth


def projected_hull(boxes: BoxesCam, P: np.ndarray, near_m: float = 0.1
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Unclipped 2D hull (N, 4) x1, y1, x2, y2 of each projected box, and (N,) in-front flags.

    Edges crossing the near plane (z = near_m) are cut there, so boxes partly behind the camera
    still get a correct hull; rows entirely behind it are NaN.
    """
    n = len(boxes)
    corners = corners_cam(boxes)
    a, b = corners[:, BOX_EDGES[:, 0]], corners[:, BOX_EDGES[:, 1]]   # (N, 12, 3)
    za, zb = a[..., 2], b[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((near_m - za) / (zb - za), 0.0, 1.0)
    cut = a + t[..., None] * (b - a)
    # Each edge contributes its endpoints in front of the near plane and its crossing point.
    crosses = (za < near_m) != (zb < near_m)
    pts = np.concatenate([a, b, cut], axis=1)                           # (N, 36, 3)
    keep = np.concatenate([za >= near_m, zb >= near_m, crosses], axis=1)
    pts[..., 2] = np.maximum(pts[..., 2], near_m)
    uv, _ = project_to_image(P, pts)
    uv = np.where(keep[..., None], uv, np.nan)
    in_front = keep.any(axis=1)
    hull = np.full((n, 4), np.nan)
    hull[in_front, :2] = np.nanmin(uv[in_front], axis=1)
    hull[in_front, 2:] = np.nanmax(uv[in_front], axis=1)
    return hull, in_front


def project_boxes_to_image(
    boxes: BoxesCam, P: np.ndarray, image_wh: tuple[int, int] = KITTI_IMAGE_WH,
    near_m: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """2D hull of each projected 3D box, clipped to the image (how KITTI labels' boxes are made).

    Returns ``box2d_px`` (N, 4) x1, y1, x2, y2 and ``visible`` (N,) bool (some part in front of
    the camera and inside the image); invisible rows are zeros.
    """
    hull, in_front = projected_hull(boxes, P, near_m)
    box2d = _clip_to_image(hull, image_wh)
    visible = in_front & (box2d[:, 2] > box2d[:, 0]) & (box2d[:, 3] > box2d[:, 1])
    box2d[~visible] = 0.0
    return box2d, visible


def _clip_to_image(xyxy: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    W, H = image_wh
    out = xyxy.copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, W - 1)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, H - 1)
    return out


def truncation_fraction(boxes: BoxesCam, P: np.ndarray,
                        image_wh: tuple[int, int] = KITTI_IMAGE_WH) -> np.ndarray:
    """(N,) fraction of the unclipped projected hull's area outside the image (1 if unseen)."""
    hull, in_front = projected_hull(boxes, P)
    area_full = _area(np.nan_to_num(hull))
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = 1.0 - _area(_clip_to_image(np.nan_to_num(hull), image_wh)) / area_full
    frac[~in_front | ~(area_full > 0)] = 1.0
    return np.clip(frac, 0.0, 1.0)


def _area(xyxy: np.ndarray) -> np.ndarray:
    return np.clip(xyxy[:, 2] - xyxy[:, 0], 0, None) * np.clip(xyxy[:, 3] - xyxy[:, 1], 0, None)


# ---------------------------------------------------------------------------------------- IoU
def iou_2d(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """(N, M) IoU of image boxes x1, y1, x2, y2 (continuous coordinates, as the KITTI devkit)."""
    a = np.asarray(a_xyxy, np.float64).reshape(-1, 4)
    b = np.asarray(b_xyxy, np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    union = _area(a)[:, None] + _area(b)[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


_CHUNK_PAIRS = 4096      # (4, 4, K) temporaries of 128 kB stay in cache: faster than 16384
#: The compiled kernel (tracker.kernels) takes over once this process's pairs, the current batch
#: included, reach this many (where numba is installed). Loading it costs a fixed time per process
#: (numba's import and the cached machine code: 0.9-1.3 s of CPU) and then saves 0.2-0.7 us per pair
#: (0.63-1.03 us in numpy, 0.32-0.41 us compiled, on the 108,753 pairs the tracker clips on KITTI
#: 0020), so it pays for itself after 1.8-4.1 M pairs (three runs of ``python -m benchmarks.iou`` on
#: the 2-core machine at load 2.4-2.9; the one recorded in benchmarks/results/iou.json: 3.0 M).
#: Counting the pairs done so far is the ski-rental rule: a run that stays below the break-even
#: never pays the load (the KITTI train split clips about 0.66 M pairs), and a longer one pays at
#: most about twice the best choice made in hindsight; a single batch beyond it loads the kernel at
#: once.
KERNEL_MIN_PAIRS = 3_000_000


class _PairCount:
    """Pairs this process computed with numpy (the rule of :data:`KERNEL_MIN_PAIRS`: the cost
    it weighs, an import, is per process too)."""

    numpy_pairs = 0


def convex_intersection_area(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(K,) intersection areas of K pairs of convex quadrilaterals P[k], Q[k], each (K, 4, 2).

    The numpy code (:func:`convex_intersection_area_numpy`), or once the process's work has
    passed :data:`KERNEL_MIN_PAIRS` pairs and where numba is installed, the compiled loop of
    :mod:`tracker.kernels`: bitwise the same areas, about 1.5 times faster per pair.
    """
    # Once the kernel is loaded, it serves every batch.
    if _PairCount.numpy_pairs + len(P) >= KERNEL_MIN_PAIRS or "tracker.kernels" in sys.modules:
        kernel = _kernel()
        if kernel is not None:
            out = kernel(np.ascontiguousarray(P, np.float64), np.ascontiguousarray(Q, np.float64))
            special = np.flatnonzero(np.isnan(out))     # parallel edges: numpy's special case
            if len(special):
                out[special] = convex_intersection_area_numpy(P[special], Q[special])
            return out
    _PairCount.numpy_pairs += len(P)
    return convex_intersection_area_numpy(P, Q)


def _kernel():
    """tracker.kernels.convex_intersection_area, or None without numba."""
    try:
        from tracker.kernels import convex_intersection_area as kernel
    except ImportError:
        return None
    return kernel


def convex_intersection_area_numpy(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(K,) intersection areas of K pairs of convex quadrilaterals P[k], Q[k], each (K, 4, 2).

    Green's theorem: twice the area of P & Q is the sum of cross(start, end) over the pieces of
    P's edges inside Q and of Q's edges inside P (both counter-clockwise). Each edge is clipped
    against the other polygon's four half-planes (Cyrus-Beck), all pairs at once, no sorting.
    An edge shared by both boundaries is counted once (from P, when both run the same way), so
    identical footprints give their full area and boxes touching side by side give 0.
    Arrays are laid out (vertex, pair): numpy reduces over short leading axes much faster.
    """
    if len(P) > _CHUNK_PAIRS:      # bound the (4, 4, K) temporaries (about 1 kB per pair)
        return np.concatenate([convex_intersection_area_numpy(P[i:i + _CHUNK_PAIRS],
                                                              Q[i:i + _CHUNK_PAIRS])
                               for i in range(0, len(P), _CHUNK_PAIRS)])
    if len(P) == 0:
        return np.zeros(0)
    px, py = _counter_clockwise(P[..., 0].T, P[..., 1].T)
    qx, qy = _counter_clockwise(Q[..., 0].T, Q[..., 1].T)
    twice = (_edges_inside_area(px, py, qx, qy, keep_shared=True)
             + _edges_inside_area(qx, qy, px, py, keep_shared=False))
    return np.clip(0.5 * twice, 0.0, None)


#: Index of each vertex's successor around a quadrilateral (np.roll(x, -1, axis=0), cheaper).
_NEXT = np.array([1, 2, 3, 0])


def _counter_clockwise(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reverse the vertex order of the clockwise ones among (4, K) polygons."""
    x, y = np.ascontiguousarray(x), np.ascontiguousarray(y)
    clockwise = (x * y[_NEXT] - x[_NEXT] * y).sum(axis=0) < 0
    return np.where(clockwise, x[::-1], x), np.where(clockwise, y[::-1], y)


def _edges_inside_area(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray,
                       keep_shared: bool) -> np.ndarray:
    """(K,) sum of cross(start, end) over the parts of a's edges inside b; a, b (4, K), CCW."""
    dx, dy = ax[_NEXT] - ax, ay[_NEXT] - ay                                  # a's edges i
    ex, ey = bx[_NEXT] - bx, by[_NEXT] - by                                  # b's edges j
    # Point a_i + t d_i is inside half-plane j when n0 + t n1 >= 0; arrays (i, j, K).
    n0 = ex[None] * (ay[:, None] - by[None]) - ey[None] * (ax[:, None] - bx[None])
    n1 = ex[None] * dy[:, None] - ey[None] * dx[:, None]
    len_e2 = (ex * ex + ey * ey)[None]
    parallel = n1 * n1 <= 1e-24 * (dx * dx + dy * dy)[:, None] * len_e2
    with np.errstate(divide="ignore", invalid="ignore"):
        root = -n0 / n1
    # Edges parallel to a side of the other polygon are rare (about 0.1 % of the tracker's
    # pairs), so every pair is clipped as if it had none, and the pairs that have one are
    # clipped again with the parallel cases: a third less work, the same values.
    t_lo = np.where(n1 > 0, root, 0.0).max(axis=1).clip(0.0, None)
    t_hi = np.where(n1 < 0, root, 1.0).min(axis=1).clip(None, 1.0)
    inside = t_hi > t_lo
    special = np.flatnonzero(parallel.any(axis=(0, 1)))
    if len(special):
        sub = (..., special)
        scale = 1.0 + np.abs(ax[sub]).max(axis=0) + np.abs(ay[sub]).max(axis=0)
        on_line = n0[sub] * n0[sub] <= 1e-18 * len_e2[sub] * scale**2
        same_direction = (dx[:, None, special] * ex[None, :, special]
                          + dy[:, None, special] * ey[None, :, special]) > 0
        parallel_inside = np.where(on_line, keep_shared & same_direction, n0[sub] > 0)
        crossing = ~parallel[sub]
        t_lo[sub] = np.where(crossing & (n1[sub] > 0), root[sub], 0.0).max(axis=1).clip(0.0, None)
        t_hi[sub] = np.where(crossing & (n1[sub] < 0), root[sub], 1.0).min(axis=1).clip(None, 1.0)
        inside[sub] = (np.where(parallel[sub], parallel_inside, True).all(axis=1)
                       & (t_hi[sub] > t_lo[sub]))
    x0, y0 = ax + t_lo * dx, ay + t_lo * dy
    x1, y1 = ax + t_hi * dx, ay + t_hi * dy
    return np.where(inside, x0 * y1 - x1 * y0, 0.0).sum(axis=0)


def footprint_radius_m(boxes: BoxesCam) -> np.ndarray:
    """(N,) radius of the circle around each footprint, sqrt(w^2 + l^2) / 2.

    The one overlap prefilter of the project: two footprints can only overlap when their
    centres are closer than the sum of their radii, so every pairwise overlap computation
    clips only those pairs (most pairs of a frame, most candidate links).
    """
    return np.hypot(boxes.hwl_m[:, 1], boxes.hwl_m[:, 2]) / 2


def _candidate_pairs(a: BoxesCam, b: BoxesCam) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) whose footprints' circumscribed circles overlap (others have zero overlap)."""
    ra, rb = footprint_radius_m(a), footprint_radius_m(b)
    ca, cb = a.xyz_cam_m[:, [0, 2]], b.xyz_cam_m[:, [0, 2]]
    d2 = ((ca[:, None, :] - cb[None, :, :]) ** 2).sum(-1)
    return np.nonzero(d2 < (ra[:, None] + rb[None, :]) ** 2)


def bev_overlap_area(a: BoxesCam, b: BoxesCam) -> np.ndarray:
    """(N, M) footprint intersection areas in m^2."""
    out = np.zeros((len(a), len(b)))
    i, j = _candidate_pairs(a, b)
    if len(i):
        out[i, j] = convex_intersection_area(bev_corners(a)[i], bev_corners(b)[j])
    return out


def iou_bev(a: BoxesCam, b: BoxesCam) -> np.ndarray:
    """(N, M) IoU of the rotated ground footprints (l x w rectangles on the x-z plane)."""
    inter = bev_overlap_area(a, b)
    area_a = a.hwl_m[:, 1] * a.hwl_m[:, 2]
    area_b = b.hwl_m[:, 1] * b.hwl_m[:, 2]
    union = area_a[:, None] + area_b[None, :] - inter
    return np.clip(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0), 0.0, 1.0)


def iou_3d(a: BoxesCam, b: BoxesCam) -> np.ndarray:
    """(N, M) 3D IoU: footprint overlap x height overlap / union of volumes (AB3DMOT's IoU3D).

    The matrix form of :func:`pairwise_iou_3d` (same values, identical boxes give exactly 1),
    evaluated only on the pairs that pass the footprint prefilter (the others are 0).
    """
    out = np.zeros((len(a), len(b)))
    i, j = _candidate_pairs(a, b)
    if len(i):
        out[i, j] = pairwise_iou_3d(a, b, i, j)
    return out


def pairwise_iou_2d(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """(P,) IoU of image-box pairs a[k], b[k], each (P, 4) x1 y1 x2 y2 (no P x P matrix).

    The same operations in the same order as the KITTI devkit's ``boxoverlap`` (inter / (a + b
    - inter)), so the metrics' IoU is bit-identical to the devkit's.
    """
    inter = intersection_2d(a_xyxy, b_xyxy)
    area_a = (a_xyxy[:, 2] - a_xyxy[:, 0]) * (a_xyxy[:, 3] - a_xyxy[:, 1])
    area_b = (b_xyxy[:, 2] - b_xyxy[:, 0]) * (b_xyxy[:, 3] - b_xyxy[:, 1])
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inter > 0, inter / union, 0.0)


def intersection_2d(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """(P,) overlap areas of image-box pairs a[k], b[k] (0 where they do not overlap)."""
    iw = np.minimum(a_xyxy[:, 2], b_xyxy[:, 2]) - np.maximum(a_xyxy[:, 0], b_xyxy[:, 0])
    ih = np.minimum(a_xyxy[:, 3], b_xyxy[:, 3]) - np.maximum(a_xyxy[:, 1], b_xyxy[:, 1])
    return np.where((iw > 0) & (ih > 0), iw * ih, 0.0)


def pairwise_iou_bev(corners_a: np.ndarray, corners_b: np.ndarray, area_a: np.ndarray,
                     area_b: np.ndarray) -> np.ndarray:
    """(K,) IoU of K pairs of footprints (K, 4, 2) with areas (K,), no K x K matrix.

    Callers pass only pairs that passed the :func:`footprint_radius_m` prefilter.
    """
    inter = convex_intersection_area(corners_a, corners_b)
    union = area_a + area_b - inter
    return np.clip(inter / np.maximum(union, 1e-12), 0.0, 1.0)


def pairwise_iou_3d(a: BoxesCam, b: BoxesCam, pair_a: np.ndarray, pair_b: np.ndarray
                    ) -> np.ndarray:
    """(P,) 3D IoU of the box pairs a[pair_a[k]], b[pair_b[k]] (AB3DMOT's IoU3D).

    Footprint overlap times height overlap over the union of volumes; heights span
    [y - h, y] in the camera frame (y down, y = bottom). Identical boxes give exactly 1 (the
    polygon clipping alone leaves them an ulp or so below; the KITTI devkit's clipper crashes
    on them).
    """
    radius_a, radius_b = footprint_radius_m(a)[pair_a], footprint_radius_m(b)[pair_b]
    xz_a, xz_b = a.xyz_cam_m[pair_a][:, [0, 2]], b.xyz_cam_m[pair_b][:, [0, 2]]
    near = ((xz_a - xz_b) ** 2).sum(axis=1) < (radius_a + radius_b) ** 2
    inter_bev = np.zeros(len(pair_a))
    if near.any():
        inter_bev[near] = convex_intersection_area(bev_corners(a)[pair_a[near]],
                                                   bev_corners(b)[pair_b[near]])
    ya, yb = a.xyz_cam_m[pair_a, 1], b.xyz_cam_m[pair_b, 1]
    top = np.maximum(ya - a.hwl_m[pair_a, 0], yb - b.hwl_m[pair_b, 0])
    bottom = np.minimum(ya, yb)
    inter = inter_bev * np.clip(bottom - top, 0.0, None)
    union = a.volume_m3[pair_a] + b.volume_m3[pair_b] - inter
    iou = np.clip(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0), 0.0, 1.0)
    same = ((a.xyz_cam_m[pair_a] == b.xyz_cam_m[pair_b]).all(axis=1)
            & (a.hwl_m[pair_a] == b.hwl_m[pair_b]).all(axis=1)
            & (a.rotation_y_rad[pair_a] == b.rotation_y_rad[pair_b])
            & (a.volume_m3[pair_a] > 0))
    iou[same] = 1.0
    return iou


# ------------------------------------------------------------------------------- inside
def in_footprint(dx_m: np.ndarray, dz_m: np.ndarray, rotation_y_rad: float, length_m: float,
                 width_m: float, margin_m: float = 0.0) -> np.ndarray:
    """Bool mask of ground-plane offsets (dx, dz) from a box's centre that lie in its footprint
    (grown by ``margin_m``). The box's length runs along (cos ry, -sin ry) in (x, z), its
    width along (sin ry, cos ry); the one point-in-box test of the project."""
    c, s = np.cos(rotation_y_rad), np.sin(rotation_y_rad)
    along = dx_m * c - dz_m * s
    across = dx_m * s + dz_m * c
    return (np.abs(along) <= length_m / 2 + margin_m) & (np.abs(across) <= width_m / 2 + margin_m)


def points_in_boxes(points_cam: np.ndarray, boxes: BoxesCam, margin_m: float = 0.0,
                    above_ground_m: float = 0.0) -> np.ndarray:
    """(P,) index of the box each camera-frame point (P, 3) falls in, -1 outside all.

    Inside = within the footprint (:func:`in_footprint`, grown by ``margin_m``) and between
    ``above_ground_m`` over the bottom (y) and the top (y - h, raised by ``margin_m``). Where
    boxes overlap the later box wins. One pass per box over the points (boxes are few).
    """
    out = np.full(len(points_cam), -1, dtype=np.int64)
    for i in range(len(boxes)):
        d = points_cam - boxes.xyz_cam_m[i]
        h, w, l = boxes.hwl_m[i]
        inside = (in_footprint(d[:, 0], d[:, 2], boxes.rotation_y_rad[i], l, w, margin_m)
                  & (d[:, 1] <= -above_ground_m) & (d[:, 1] >= -h - margin_m))
        out[inside] = i
    return out
