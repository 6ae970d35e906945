"""Features of detections and links: the one place that computes what the cost models see.

- box features (:func:`detection_features`, :class:`LinkFeatures` / :func:`link_features`): the
  detector score and box geometry of every detection and candidate link, the inputs of the
  spatial model (:mod:`tracker.costs.spatial`) and of the networks' geometry branches
  (:mod:`tracker.nets.inputs`); every one saturates at a limit far beyond the KITTI train
  split's range, so theta stays bounded whatever one detection says;
- the network input grids, which the detection net and the match net consume and the
  workbench displays:

  - appearance: the image_02 crop of the projected 3D box, resized to 224 x 224. The crop window
    is the *unclipped* projected hull, so a box cut by the image border keeps its scale: the
    part outside the image is padded with ``pad_value``, never stretched.
  - BEV occupancy: a 180 x 200 bird's-eye-view grid with the rotated footprint of a detection.
    For a pair (a at frame t, b at frame t'), both footprints are drawn in the camera frame of
    the later frame t' after ego-motion compensation with the oxts poses, so a stationary
    object occupies the same cells whatever the ego car did between t and t'.
  - frontal view: the 1242 x 375 image plane scaled by 1/10 to 124 x 37, with the region
    covered by the projected 3D box (convex hull of its 8 projected corners).

All functions are batched over boxes. OpenCV is imported by the two functions that draw with
it (crops, frontal view), not by this module: the tracker's network inputs import it, and a
model with geometry branches only should not pay cv2's import (~20 ms) at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import (
    KITTI_IMAGE_WH,
    bev_corners,
    corners_cam,
    footprint_radius_m,
    in_footprint,
    pairwise_iou_bev,
    project_to_image,
    projected_hull,
    transform_boxes,
)
from tracker.graph import DetectionGraph, mean_end_velocity

# ------------------------------------------------------------------------- box features
DET_FEATURE_NAMES = ("score", "negative_score", "log_height_px", "range_10m", "at_image_side")
IMAGE_WIDTH_PX = 1242.0
#: Saturation of the features (train split: scores <= 16.4, image heights <= 375 px, ranges
#: <= 80 m, residuals <= 10 m per frame, |log volume ratio| <= 3).
SCORE_LIMIT = 100.0             # the score feature is clipped to [-SCORE_LIMIT, SCORE_LIMIT]
MAX_HEIGHT_PX = 1e4             # image box height, pixels (clipped to [1, MAX_HEIGHT_PX])
MAX_RANGE_M = 1000.0            # ground range, metres
MAX_RATE_MPF = 100.0            # residual per frame of gap, metres per frame
MAX_LOG_VOLUME_RATIO = 20.0
_MIN_VOLUME_M3 = 1e-12          # keeps the volume ratio finite for degenerate boxes


def detection_features(boxes: BoxesCam) -> np.ndarray:
    """(N, 5) detection features, columns named by :data:`DET_FEATURE_NAMES`.

    score (the detector's logit), min(score, 0), log of the 2D box height in pixels, ground
    range in units of 10 m, and 1 where the 2D box touches the left or right image side.
    """
    score = np.clip(np.asarray(boxes.score, np.float64), -SCORE_LIMIT, SCORE_LIMIT)
    height = np.clip(boxes.height_px, 1.0, MAX_HEIGHT_PX)
    side = (boxes.box2d_px[:, 0] < 5.0) | (boxes.box2d_px[:, 2] > IMAGE_WIDTH_PX - 6.0)
    return np.column_stack([score, np.minimum(score, 0.0), np.log(height),
                            np.minimum(boxes.distance_m, MAX_RANGE_M) / 10.0,
                            side.astype(np.float64)])


LINK_FEATURE_NAMES = ("residual_mpf", "log_residual", "iou_bev", "log_volume_ratio",
                      "yaw_difference_rad", "extra_gap", "no_prediction", "no_prediction_residual",
                      "range_10m", "residual_x_range")


@dataclass(frozen=True, eq=False)
class LinkFeatures:
    """Spatial features of every candidate link (L rows), in the graph's reference frame.

    distance_m:           (L,) ground-plane (x, z) distance between the two box centres.
    residual_m:           (L,) ground-plane distance after a constant-velocity prediction
                          (= distance_m where neither end has a velocity estimate).
    has_prediction:       (L,) bool, some velocity estimate was used.
    iou_bev:              (L,) BEV IoU of the later box and the predicted earlier box.
    log_volume_ratio:     (L,) |log(volume_src / volume_dst)|.
    yaw_difference_rad:   (L,) heading difference modulo pi, in [0, pi/2].
    gap:                  (L,) int64 frames spanned.
    range_m:              (L,) mean ground range of the two boxes from their cameras (LIDAR
                          detections get noisier with range).
    """

    distance_m: np.ndarray
    residual_m: np.ndarray
    has_prediction: np.ndarray
    iou_bev: np.ndarray
    log_volume_ratio: np.ndarray
    yaw_difference_rad: np.ndarray
    gap: np.ndarray
    range_m: np.ndarray

    def with_links(self, keep: np.ndarray) -> LinkFeatures:
        """The rows of the links selected by ``keep``."""
        return LinkFeatures(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})

    def columns(self) -> np.ndarray:
        """(F, L) features, one row per name of :data:`LINK_FEATURE_NAMES` (saturated: the
        rate at :data:`MAX_RATE_MPF`, the range at :data:`MAX_RANGE_M`)."""
        rate = np.minimum(self.residual_m / self.gap, MAX_RATE_MPF)
        no_pred = (~self.has_prediction).astype(np.float64)
        range_10m = np.minimum(self.range_m, MAX_RANGE_M) / 10.0
        return np.array([rate, np.log(0.05 + rate), self.iou_bev, self.log_volume_ratio,
                         self.yaw_difference_rad, self.gap - 1.0, no_pred, no_pred * rate,
                         range_10m, rate * range_10m])

    def matrix(self) -> np.ndarray:
        """(L, F) design matrix (:meth:`columns` transposed, C-contiguous), for fitting."""
        return np.ascontiguousarray(self.columns().T)


def link_features(graph: DetectionGraph, velocity_mpf: np.ndarray | None = None,
                  iou_upper_bound: bool = False) -> LinkFeatures:
    """Features of every link of ``graph`` (see :class:`LinkFeatures`).

    velocity_mpf: (N, 3) velocity per detection in ``graph.boxes_ref``, metres per frame, NaN
    where unknown. The predicted displacement of a link is ``gap`` times the mean of the
    available end velocities.
    iou_upper_bound: skip the polygon clipping and report 1 for every pair whose footprints
    may overlap (0 for the others, which is exact): a cheap upper bound of ``iou_bev``.
    """
    boxes = graph.boxes_ref
    src, dst, gap = graph.link_src, graph.link_dst, graph.link_gap
    # Ground-plane (x, z) columns only, gathered one at a time (faster than (L, 3) rows).
    x, z = (np.ascontiguousarray(boxes.xyz_cam_m[:, i]) for i in (0, 2))
    delta_x, delta_z = x[dst] - x[src], z[dst] - z[src]
    displacement, has = _predicted_displacement(graph, velocity_mpf)
    residual_m = np.hypot(delta_x - displacement[:, 0], delta_z - displacement[:, 2])
    return LinkFeatures(
        distance_m=np.hypot(delta_x, delta_z),
        residual_m=residual_m,
        has_prediction=has,
        iou_bev=_may_overlap(graph, residual_m).astype(np.float64) if iou_upper_bound
        else _link_iou_bev(graph, displacement, residual_m),
        log_volume_ratio=_log_volume_ratio(boxes.volume_m3, src, dst),
        yaw_difference_rad=yaw_difference(boxes.rotation_y_rad[src], boxes.rotation_y_rad[dst]),
        gap=gap,
        range_m=(graph.detections.distance_m[src] + graph.detections.distance_m[dst]) / 2,
    )


def _log_volume_ratio(volume_m3: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(L,) |log(volume_src / volume_dst)|, saturated at :data:`MAX_LOG_VOLUME_RATIO`."""
    volume = np.maximum(volume_m3, _MIN_VOLUME_M3)
    return np.minimum(np.abs(np.log(volume[src] / volume[dst])), MAX_LOG_VOLUME_RATIO)


def with_exact_iou(bounds: LinkFeatures, graph: DetectionGraph,
                   velocity_mpf: np.ndarray | None = None) -> LinkFeatures:
    """``link_features(graph, velocity_mpf)``, given the upper-bound features of the same links.

    ``bounds`` must be ``link_features(g, velocity_mpf, iou_upper_bound=True)`` of a graph ``g``
    restricted to ``graph``'s links (``with_links``): every feature but the IoU is computed per
    link, so only the IoU is left to compute, and the result is the same to the last bit.
    """
    displacement, _ = _predicted_displacement(graph, velocity_mpf)
    return replace(bounds, iou_bev=_link_iou_bev(graph, displacement, bounds.residual_m))


def _predicted_displacement(graph: DetectionGraph, velocity_mpf: np.ndarray | None
                            ) -> tuple[np.ndarray, np.ndarray]:
    """(L, 3) predicted displacement of each link (0 without an estimate) and (L,) bool has."""
    src, dst = graph.link_src, graph.link_dst
    if velocity_mpf is None or len(src) == 0:
        return np.zeros((len(src), 3)), np.zeros(len(src), bool)
    mean_v, has = mean_end_velocity(velocity_mpf, src, dst)
    return mean_v * graph.link_gap.astype(np.float64)[:, None], has


def _may_overlap(graph: DetectionGraph, residual_m: np.ndarray) -> np.ndarray:
    """(L,) bool: the circumscribed circles of the link's (predicted) footprints meet."""
    reach = footprint_radius_m(graph.boxes_ref)
    return residual_m < reach[graph.link_src] + reach[graph.link_dst]


def _link_iou_bev(graph: DetectionGraph, displacement: np.ndarray, residual_m: np.ndarray
                  ) -> np.ndarray:
    """(L,) BEV IoU of the later box and the earlier box moved by ``displacement`` (L, 3)."""
    boxes, src, dst = graph.boxes_ref, graph.link_src, graph.link_dst
    # Footprints are computed once per detection; the earlier box is moved by the predicted
    # displacement (a translation) before the overlap is measured.
    corners = bev_corners(boxes)                                               # (N, 4, 2)
    footprint_area = boxes.hwl_m[:, 1] * boxes.hwl_m[:, 2]
    # Only pairs whose circles meet can overlap (a third of the links): the others have IoU
    # exactly 0, so their corners are not even gathered.
    near = np.flatnonzero(_may_overlap(graph, residual_m))
    a, b = src[near], dst[near]
    iou = np.zeros(len(src))
    iou[near] = pairwise_iou_bev(corners[a] + displacement[near][:, None, [0, 2]], corners[b],
                                 footprint_area[a], footprint_area[b])
    return iou


def yaw_difference(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    """Heading difference modulo pi (detectors confuse front and back), in [0, pi/2]."""
    d = np.mod(np.asarray(a_rad) - np.asarray(b_rad), np.pi)
    return np.minimum(d, np.pi - d)


# ------------------------------------------------------------------ network input grids
CROP_SIZE = 224
FRONTAL_WH = (124, 37)


@dataclass(frozen=True)
class BevGrid:
    """Bird's-eye-view raster in a camera frame: rows along z (forward), columns along x (right).

    Defaults: 180 rows x 200 columns at 0.4 m, covering z in [0, 72) m and x in [-40, 40) m.
    Row 0 is the far edge (z = z_max), so an image of the grid shows forward as up.
    """

    rows: int = 180
    cols: int = 200
    cell_m: float = 0.4
    x_min_m: float = -40.0

    @property
    def z_max_m(self) -> float:
        return self.rows * self.cell_m

    def to_pixels(self, xz: np.ndarray) -> np.ndarray:
        """(..., 2) ground-plane x, z in metres -> (..., 2) continuous (column, row)."""
        col = (xz[..., 0] - self.x_min_m) / self.cell_m
        row = (self.z_max_m - xz[..., 1]) / self.cell_m
        return np.stack([col, row], axis=-1)


# ------------------------------------------------------------------------------- appearance
def appearance_crops(image: np.ndarray, boxes: BoxesCam, P: np.ndarray, size: int = CROP_SIZE,
                     pad_value: int = 0) -> np.ndarray:
    """(N, size, size, 3) uint8 crops of the projected 3D boxes in an (H, W, 3) image.

    The window is the projected hull of the box without clipping to the image; one affine warp
    maps it onto the output square, pixels outside the image become ``pad_value``. Boxes behind
    the camera give an all-pad crop.
    """
    import cv2

    out = np.full((len(boxes), size, size, 3), pad_value, dtype=np.uint8)
    hull, in_front = projected_hull(boxes, P)
    for i in np.nonzero(in_front)[0]:
        x1, y1, x2, y2 = hull[i]
        sx, sy = size / max(x2 - x1, 1e-6), size / max(y2 - y1, 1e-6)
        M = np.array([[sx, 0.0, -x1 * sx], [0.0, sy, -y1 * sy]])
        out[i] = cv2.warpAffine(image, M, (size, size), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=(pad_value,) * 3)
    return out


# ------------------------------------------------------------------------------------- BEV
def bev_occupancy(boxes: BoxesCam, grid: BevGrid = BevGrid()) -> np.ndarray:
    """(N, rows, cols) uint8 grids, 1 inside each box's rotated footprint (cell centres)."""
    out = np.zeros((len(boxes), grid.rows, grid.cols), dtype=np.uint8)
    # Only the cells under each footprint's bounding rectangle are tested (cell centres).
    corners_px = grid.to_pixels(bev_corners(boxes))                       # (N, 4, 2) col, row
    lo = np.clip(np.floor(corners_px.min(axis=1)).astype(int), 0, [grid.cols, grid.rows])
    hi = np.clip(np.ceil(corners_px.max(axis=1)).astype(int), 0, [grid.cols, grid.rows])
    for i in range(len(boxes)):
        cols = np.arange(lo[i, 0], hi[i, 0])
        rows = np.arange(lo[i, 1], hi[i, 1])
        dx = grid.x_min_m + (cols[None, :] + 0.5) * grid.cell_m - boxes.xyz_cam_m[i, 0]
        dz = grid.z_max_m - (rows[:, None] + 0.5) * grid.cell_m - boxes.xyz_cam_m[i, 2]
        h, w, l = boxes.hwl_m[i]
        inside = in_footprint(dx, dz, boxes.rotation_y_rad[i], l, w)
        out[i, lo[i, 1]:hi[i, 1], lo[i, 0]:hi[i, 0]] = inside
    return out


def pair_bev_occupancy(a: BoxesCam, b: BoxesCam, T_camb_from_cama: np.ndarray | None = None,
                       grid: BevGrid = BevGrid()) -> np.ndarray:
    """(N, 2, rows, cols) BEV grids of pairs (a[i], b[i]) in b's camera frame.

    ``T_camb_from_cama``: (4, 4) or (N, 4, 4) transform from a's frame to b's frame (from the
    oxts poses: inv(T_world_from_cam[t_b]) @ T_world_from_cam[t_a]); None = no ego motion.
    """
    if T_camb_from_cama is not None:
        a = transform_boxes(a, T_camb_from_cama)
    return np.stack([bev_occupancy(a, grid), bev_occupancy(b, grid)], axis=1)


# ---------------------------------------------------------------------------- frontal view
def frontal_view(boxes: BoxesCam, P: np.ndarray, image_wh: tuple[int, int] = KITTI_IMAGE_WH,
                 out_wh: tuple[int, int] = FRONTAL_WH) -> np.ndarray:
    """(N, out_h, out_w) uint8 grids of the image plane, 1 where the projected box covers it."""
    import cv2

    out_w, out_h = out_wh
    out = np.zeros((len(boxes), out_h, out_w), dtype=np.uint8)
    scale = np.array([out_w / image_wh[0], out_h / image_wh[1]])
    corners = corners_cam(boxes)
    shift = 4
    for i in range(len(boxes)):
        front = corners[i, corners[i, :, 2] > 0.1]
        if len(front) < 3:
            continue
        uv, _ = project_to_image(P, front)
        hull = cv2.convexHull(np.round((uv * scale - 0.5) * (1 << shift)).astype(np.int32))
        cv2.fillConvexPoly(out[i], hull, 1, lineType=cv2.LINE_8, shift=shift)
    return out
