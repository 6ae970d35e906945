"""Network inputs of a window, computed with numpy once per detection (never per pixel x link).

Per detection (N rows, frame-sorted like the graph's detections):

- ``features`` (N, F_det) float32, named by :data:`NET_DET_FEATURE_NAMES`: the spatial model's
  detection features (score, image height, range, image side) plus the 3D box size, the height
  of its bottom below the camera, and its largest 2D IoU with a higher-scoring detection of the
  same frame (duplicates of one object are a common false positive of the detector).
- ``bev``: the cells of the 180 x 200 BEV occupancy grid (:class:`tracker.features.BevGrid`)
  that the box's footprint covers in its own camera frame, as flat indices ``row * cols + col``
  (a :class:`Ragged` list). A fully connected layer on a 0/1 grid is the sum of the weight
  columns of the occupied cells, so the networks take these index lists (``nn.EmbeddingBag``)
  instead of 36 000-wide dense vectors: the same function, a few dozen cells per box. None when
  not asked for (a model without BEV branches).
- ``frontal``: the cells of the 124 x 37 frontal-view grid (:func:`tracker.features.frontal_view`)
  covered by the projected box, flat ``row * 124 + col``; None without a projection matrix.
- ``crops``: (N, 3, S, S) uint8 RGB appearance crops (:func:`tracker.features.appearance_crops`,
  channels first; the nets scale them to [0, 1]), None without images; a detection whose frame
  has no image gets an all-zero crop.

Per link (L rows): ``src`` / ``dst`` rows, the spatial link features (:class:`LinkFeatures`,
(L, 10) float32), and the earlier box's BEV cells drawn in the later box's camera frame after
ego-motion compensation. Those depend on the pair of frames only, so they are computed once per
(earlier detection, later frame): ``bev_src`` holds one list per such pair and ``bev_src_row``
(L,) says which one a link uses. Without poses (``T_world_from_cam`` None) the earlier box's
own-frame cells are used (identity ego motion) and ``bev_src`` is None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs.base import SequenceSensors
from tracker.features import (
    DET_FEATURE_NAMES,
    FRONTAL_WH,
    BevGrid,
    LinkFeatures,
    appearance_crops,
    detection_features,
    frontal_view,
)
from tracker.geometry import bev_corners, in_footprint, pairwise_iou_2d, transform_boxes
from tracker.graph import DetectionGraph

NET_DET_FEATURE_NAMES = (*DET_FEATURE_NAMES, "log_height_m", "log_width_m", "log_length_m",
                         "bottom_y_m", "overlap_higher_score")
#: Frame offsets of the context features (:func:`neighbour_context`).
CONTEXT_OFFSETS = (-2, -1, 1, 2)
#: A neighbour farther than this (ground-plane centre distance, metres) is no neighbour.
CONTEXT_MAX_M = 5.0
#: The detection net's context features (a model with ``NetConfig.det_context``): per frame
#: offset, the distance to the nearest detection there (a fraction of CONTEXT_MAX_M, 1 when
#: none is nearer) and its score less the detection's own (0 when none).
NET_DET_CONTEXT_NAMES = tuple(f"{kind}_{'m' if d < 0 else 'p'}{abs(d)}"
                              for d in CONTEXT_OFFSETS for kind in ("neighbour_dist",
                                                                    "neighbour_score"))
BEV_GRID = BevGrid()
BEV_CELLS = BEV_GRID.rows * BEV_GRID.cols
FRONTAL_CELLS = FRONTAL_WH[0] * FRONTAL_WH[1]
#: Side of the appearance crop the default (small) trunk sees; VGG16 takes 224.
DEFAULT_CROP_PX = 64


@dataclass(frozen=True, eq=False)
class Ragged:
    """N variable-length lists of int64 (CSR): list i is ``values[offsets[i]:offsets[i+1]]``."""

    values: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @classmethod
    def from_mask(cls, rows: np.ndarray, values: np.ndarray, n: int) -> Ragged:
        """Lists from (row, value) pairs sorted by row (rows in [0, n))."""
        counts = np.bincount(rows, minlength=n)
        return cls(values.astype(np.int64), np.concatenate([[0], np.cumsum(counts)]))

    def take(self, index: np.ndarray) -> Ragged:
        """The lists ``index`` (any order, repeats allowed)."""
        index = np.asarray(index, np.int64)
        counts = (self.offsets[1:] - self.offsets[:-1])[index]
        starts = self.offsets[:-1][index]
        offsets = np.concatenate([[0], np.cumsum(counts)])
        flat = np.repeat(starts - offsets[:-1], counts) + np.arange(offsets[-1])
        return Ragged(self.values[flat], offsets)

    @classmethod
    def concatenate(cls, parts: list[Ragged]) -> Ragged:
        if not parts:
            return cls(np.zeros(0, np.int64), np.zeros(1, np.int64))
        shifts = np.cumsum([0] + [p.offsets[-1] for p in parts[:-1]])
        offsets = np.concatenate([[0]] + [p.offsets[1:] + s for p, s in zip(parts, shifts,
                                                                              strict=True)])
        return cls(np.concatenate([p.values for p in parts]), offsets)


@dataclass(frozen=True, eq=False)
class DetectionInputs:
    """Per-detection network inputs (module docstring); N rows."""

    features: np.ndarray
    bev: Ragged | None
    frontal: Ragged | None
    crops: np.ndarray | None

    def __len__(self) -> int:
        return len(self.features)

    def take(self, index: np.ndarray) -> DetectionInputs:
        return DetectionInputs(self.features[index],
                               None if self.bev is None else self.bev.take(index),
                               None if self.frontal is None else self.frontal.take(index),
                               None if self.crops is None else self.crops[index])

    @classmethod
    def concatenate(cls, parts: list[DetectionInputs]) -> DetectionInputs:
        """Rows of several windows stacked (a batch); optional inputs kept when all have them."""
        def grids(name: str) -> Ragged | None:
            if any(getattr(p, name) is None for p in parts):
                return None
            return Ragged.concatenate([getattr(p, name) for p in parts])

        crops = None if any(p.crops is None for p in parts) else \
            np.concatenate([p.crops for p in parts])
        return cls(np.concatenate([p.features for p in parts]), grids("bev"), grids("frontal"),
                   crops)


@dataclass(frozen=True, eq=False)
class LinkInputs:
    """Per-link network inputs (module docstring); L rows."""

    src: np.ndarray
    dst: np.ndarray
    features: np.ndarray
    bev_src: Ragged | None
    bev_src_row: np.ndarray | None

    def __len__(self) -> int:
        return len(self.src)

    @classmethod
    def concatenate(cls, parts: list[LinkInputs], det_counts: list[int]) -> LinkInputs:
        """Links of several windows; ``det_counts`` the detections of each window (row shift)."""
        shift = np.cumsum([0, *det_counts[:-1]])
        src = np.concatenate([p.src + s for p, s in zip(parts, shift, strict=True)])
        dst = np.concatenate([p.dst + s for p, s in zip(parts, shift, strict=True)])
        feats = np.concatenate([p.features for p in parts])
        # A window without links has nothing to draw: it fits either kind of batch.
        with_links = [p for p in parts if len(p)]
        if not with_links or all(p.bev_src is None for p in with_links):
            return cls(src, dst, feats, None, None)
        if any(p.bev_src is None for p in with_links):
            raise ValueError("cannot batch windows with and without ego-compensated BEV pairs")
        parts = [p if p.bev_src is not None else
                 cls(p.src, p.dst, p.features, Ragged(np.zeros(0, np.int64),
                                                      np.zeros(1, np.int64)),
                     np.zeros(0, np.int64)) for p in parts]
        row_shift = np.cumsum([0] + [len(p.bev_src) for p in parts[:-1]])
        rows = np.concatenate([p.bev_src_row + s for p, s in zip(parts, row_shift,
                                                                   strict=True)])
        return cls(src, dst, feats, Ragged.concatenate([p.bev_src for p in parts]), rows)


# --------------------------------------------------------------------------------- grids
def footprint_cells(boxes: BoxesCam, grid: BevGrid = BEV_GRID) -> Ragged:
    """BEV cells under each box's footprint (cell centres inside; the cells
    :func:`tracker.features.bev_occupancy` sets), as flat indices, all boxes at once."""
    n = len(boxes)
    corners_px = grid.to_pixels(bev_corners(boxes))
    lo = np.clip(np.floor(corners_px.min(axis=1)).astype(np.int64), 0, [grid.cols, grid.rows])
    hi = np.clip(np.ceil(corners_px.max(axis=1)).astype(np.int64), 0, [grid.cols, grid.rows])
    width = hi[:, 0] - lo[:, 0]
    count = width * (hi[:, 1] - lo[:, 1])
    box = np.repeat(np.arange(n), count)
    local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    safe_width = np.maximum(width, 1)[box]
    col = lo[box, 0] + local % safe_width
    row = lo[box, 1] + local // safe_width
    # The same arithmetic as bev_occupancy, so the two agree cell for cell.
    dx = grid.x_min_m + (col + 0.5) * grid.cell_m - boxes.xyz_cam_m[box, 0]
    dz = grid.z_max_m - (row + 0.5) * grid.cell_m - boxes.xyz_cam_m[box, 2]
    inside = in_footprint(dx, dz, boxes.rotation_y_rad[box], boxes.hwl_m[box, 2],
                          boxes.hwl_m[box, 1])
    return Ragged.from_mask(box[inside], row[inside] * grid.cols + col[inside], n)


def frontal_cells(boxes: BoxesCam, P2: np.ndarray, chunk: int = 512) -> Ragged:
    """Frontal-view cells (:func:`tracker.features.frontal_view`) of each box, flat indices."""
    rows, values = [], []
    for start in range(0, len(boxes), chunk):
        grids = frontal_view(boxes[start:start + chunk], P2)
        box, r, c = np.nonzero(grids)
        rows.append(box + start)
        values.append(r * FRONTAL_WH[0] + c)
    if not rows:
        return Ragged(np.zeros(0, np.int64), np.zeros(len(boxes) + 1, np.int64))
    return Ragged.from_mask(np.concatenate(rows), np.concatenate(values), len(boxes))


# ---------------------------------------------------------------------------- detections
def frame_pairs(frame: np.ndarray, offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (a, b) of rows with ``frame[b] == frame[a] + offset`` (a itself included
    when ``offset`` is 0), grouped by a in order; ``frame`` sorted."""
    start = np.searchsorted(frame, frame + offset, side="left")
    count = np.searchsorted(frame, frame + offset, side="right") - start
    a = np.repeat(np.arange(len(frame)), count)
    b = np.repeat(start, count) + np.arange(int(count.sum())) - np.repeat(np.cumsum(count)
                                                                          - count, count)
    return a, b


def overlap_with_higher_score(boxes: BoxesCam) -> np.ndarray:
    """(N,) largest 2D IoU of each box with a higher-scoring box of the same frame (0 if none).

    ``boxes`` frame-sorted; pairs are formed within frames only (N x per-frame count work).
    """
    n = len(boxes)
    out = np.zeros(n)
    if n < 2:
        return out
    a, b = frame_pairs(boxes.frame)
    higher = boxes.score[b] > boxes.score[a]
    a, b = a[higher], b[higher]
    iou = pairwise_iou_2d(boxes.box2d_px[a], boxes.box2d_px[b])
    np.maximum.at(out, a, iou)
    return out


def neighbour_context(boxes: BoxesCam) -> np.ndarray:
    """(N, 2 x len(CONTEXT_OFFSETS)) the support of each detection in the frames around it
    (named by :data:`NET_DET_CONTEXT_NAMES`): for each offset d, the ground-plane distance to
    the nearest detection of frame t + d over :data:`CONTEXT_MAX_M` (1 where none is within
    it) and that detection's score less this one's (clipped to +-10; 0 where none). A true
    object is seen again in the next frames, an isolated false positive is not. Camera
    frames, no ego-motion compensation (the nearest neighbour of a car seen from a moving car
    is still the same car within a few metres at 10 Hz). ``boxes`` frame-sorted."""
    n = len(boxes)
    out = np.zeros((n, 2 * len(CONTEXT_OFFSETS)))
    out[:, 0::2] = 1.0
    if n < 2:
        return out
    frame, xz = boxes.frame, boxes.xyz_cam_m[:, [0, 2]]
    for k, offset in enumerate(CONTEXT_OFFSETS):
        a, b = frame_pairs(frame, offset)                       # grouped by detection
        if not len(a):
            continue
        first = np.flatnonzero(np.r_[True, a[1:] != a[:-1]])
        has, c = a[first], np.diff(np.r_[first, len(a)])
        dist = np.hypot(*(xz[a] - xz[b]).T)
        nearest = np.minimum.reduceat(dist, first)
        # the nearest one's row: the first pair of each group at its minimum
        at = np.flatnonzero(dist == np.repeat(nearest, c))
        _, pick = np.unique(a[at], return_index=True)
        near = nearest < CONTEXT_MAX_M
        rows = has[near]
        out[rows, 2 * k] = nearest[near] / CONTEXT_MAX_M
        out[rows, 2 * k + 1] = np.clip(boxes.score[b[at[pick]][near]] - boxes.score[rows],
                                       -10.0, 10.0)
    return out


def net_detection_features(boxes: BoxesCam, context: bool = True) -> np.ndarray:
    """(N, F_det + F_context) float32 detection features named by :data:`NET_DET_FEATURE_NAMES`
    then, with ``context``, :data:`NET_DET_CONTEXT_NAMES` (a model without ``det_context``
    reads the first F_det columns only; leaving the context out saves ~25 us a detection)."""
    base = detection_features(boxes)
    extra = np.column_stack([np.log(boxes.hwl_m), boxes.xyz_cam_m[:, 1],
                             overlap_with_higher_score(boxes)])
    parts = [base, extra, neighbour_context(boxes)] if context else [base, extra]
    return np.concatenate(parts, axis=1).astype(np.float32)


def detection_inputs(boxes: BoxesCam, sensors: SequenceSensors | None, crop_px: int | None,
                     bev: bool = True, frontal: bool = True, context: bool = True
                     ) -> DetectionInputs:
    """Inputs of frame-sorted detections. ``crop_px`` None: no crops even with images;
    ``bev`` / ``frontal`` / ``context`` False: skip those grids or the context columns (a
    model without those branches, or without ``det_context``)."""
    P2 = sensors.P2 if sensors is not None else None
    front = frontal_cells(boxes, P2) if P2 is not None and frontal else None
    crops = None
    if crop_px and sensors is not None and sensors.image is not None and P2 is not None:
        crops = np.zeros((len(boxes), 3, crop_px, crop_px), np.uint8)
        for f in np.unique(boxes.frame):
            rows = np.flatnonzero(boxes.frame == f)
            image = sensors.image(int(f))
            if image is not None:
                crops[rows] = appearance_crops(image, boxes[rows], P2, size=crop_px
                                               ).transpose(0, 3, 1, 2)
    return DetectionInputs(net_detection_features(boxes, context),
                           footprint_cells(boxes) if bev else None, front, crops)


# --------------------------------------------------------------------------------- links
def link_inputs(graph: DetectionGraph, features: LinkFeatures,
                T_world_from_cam: np.ndarray | None, bev: bool = True) -> LinkInputs:
    """Inputs of the graph's links (module docstring); ``features`` the graph's link features;
    ``bev`` False: no BEV pair cells (a model without the BEV branch)."""
    src, dst = graph.link_src, graph.link_dst
    matrix = np.ascontiguousarray(features.columns().T, np.float32)     # (L, F), one copy
    if T_world_from_cam is None or len(src) == 0 or not bev:
        return LinkInputs(src, dst, matrix, None, None)
    dets = graph.detections
    dst_frame = dets.frame[dst]
    pairs, row = np.unique(np.stack([src, dst_frame], axis=1), axis=0, return_inverse=True)
    a = dets[pairs[:, 0]]
    poses = np.asarray(T_world_from_cam, np.float64)
    T_b_from_a = np.linalg.inv(poses[pairs[:, 1]]) @ poses[a.frame]
    cells = footprint_cells(transform_boxes(a, T_b_from_a))
    return LinkInputs(src, dst, matrix, cells, row.reshape(-1).astype(np.int64))
