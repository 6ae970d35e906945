"""Detection graph of a window: candidate links, the variable layout y and the constraints A y = 0.

The model is the flow formulation of Frossard & Urtasun (deep structured tracking by detection).
Every detection j has four kinds of binary variables::

    y = [ y_det (N) | y_link (L) | y_new (N) | y_end (N) ]       (3N + L variables)

and two flow-conservation constraints (2N rows of ``A``)::

    row j       (in):   y_new_j + sum_{l: dst_l = j} y_link_l - y_det_j = 0
    row N + j   (out):  y_end_j + sum_{l: src_l = j} y_link_l - y_det_j = 0

Negating the "out" rows makes every column hold at most one +1 and one -1: ``A`` is then the
incidence matrix of a directed graph (source -> in_j -> out_j -> in_k ... -> sink), hence totally
unimodular, and the LP relaxation of the tracking problem has integral optima. Skip links
(``t -> t + k`` for ``k <= max_gap``) are more arcs of the same network, so this stays true.

Candidate links join detections of frames ``t`` and ``t + k`` (``1 <= k <= max_gap``) of the same
class whose ground-plane (x, z) centre distance is below a speed bound,
``gate_base_m + max_speed_mps * frame_dt_s * k``. When per-frame poses are given, centres are
first expressed in the camera frame of the window's first frame (ego-motion compensation), so
the bound applies to the objects' own motion; without poses it applies to the motion relative
to the ego car, which is why the default speed bound is generous (on the KITTI train split,
99.9 % of true links move less than 3.1 m per frame relative to the camera, the fastest 4.8 m
at a gap of one frame: inside the default gate of 2 m + 3 m per frame).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tracker.boxes import BoxesCam
from tracker.errors import check_bool, check_int, check_number
from tracker.geometry import transform_boxes

if TYPE_CHECKING:
    import scipy.sparse as sp


#: The longest link any setting may ask for, frames (10 s at KITTI's 10 Hz; the shipped models
#: use 8): a window's candidate links grow linearly with the longest gap.
MAX_GAP_FRAMES = 100


@dataclass(frozen=True)
class GraphConfig:
    """How candidate links are generated. Each setting has a range, checked when the config is
    made (a ConfigError names the setting), wide around every value a fit has chosen and narrow
    enough that no value makes the graph absurdly large.

    max_gap:        longest link in frames (1 = consecutive frames only; K > 1 adds skip links);
                    1..:data:`MAX_GAP_FRAMES`.
    max_speed_mps:  speed bound of the gate, metres per second (relative to the ego car when no
                    poses are given); (0, 150] (two cars passing at 270 km/h each way).
    gate_base_m:    slack added to the gate radius, metres (detector noise); [0, 50].
    frame_dt_s:     time between frames (KITTI: 0.1 s); (0, 10].
    match_class:    only link detections of the same class.
    max_residual_mpf: when velocity estimates are given, a link with a prediction must land
                    within ``gate_base_m + max_residual_mpf * gap`` metres of the predicted
                    position (on the train split 99 % of true links land within 0.55 m after
                    one frame and 1.5 m after eight); (0, 50].
    """

    max_gap: int = 1
    max_speed_mps: float = 30.0
    gate_base_m: float = 2.0
    frame_dt_s: float = 0.1
    match_class: bool = True
    max_residual_mpf: float = 0.5

    def __post_init__(self) -> None:
        check_int("graph.max_gap", self.max_gap, 1, MAX_GAP_FRAMES)
        check_number("graph.max_speed_mps", self.max_speed_mps, positive=True, maximum=150)
        check_number("graph.gate_base_m", self.gate_base_m, 0, maximum=50)
        check_number("graph.frame_dt_s", self.frame_dt_s, positive=True, maximum=10)
        check_bool("graph.match_class", self.match_class)
        check_number("graph.max_residual_mpf", self.max_residual_mpf, positive=True,
                     maximum=50)

    def gate_radius_m(self, gap: np.ndarray | int) -> np.ndarray:
        """Gate radius in metres for a link spanning ``gap`` frames."""
        return self.gate_base_m + self.max_speed_mps * self.frame_dt_s * np.asarray(gap)


@dataclass(frozen=True, eq=False)
class DetectionGraph:
    """The tracking graph of one window (see the module docstring for the layout of y and A).

    Attributes (N detections, L candidate links):
        detections:  BoxesCam (N rows), sorted by frame (stable), in each frame's camera frame.
        boxes_ref:   the same boxes expressed in the camera frame of ``reference_frame`` (equal
                     to ``detections`` when no poses were given); link features use these.
        reference_frame: frame index whose camera frame ``boxes_ref`` is in (-1 without poses).
        link_src:    (L,) int64 index of the earlier detection of each link.
        link_dst:    (L,) int64 index of the later detection.
        link_gap:    (L,) int64 frame difference dst - src (>= 1).
        A:           (2N, 3N + L) scipy.sparse CSR float64 constraint matrix, A y = 0; built on
                     first access (the min-cost flow never needs it, and building it for every
                     intermediate graph of a window took ~5 % of the tracking time).
    """

    detections: BoxesCam
    boxes_ref: BoxesCam
    reference_frame: int
    link_src: np.ndarray
    link_dst: np.ndarray
    link_gap: np.ndarray

    @functools.cached_property
    def A(self) -> sp.csr_matrix:
        return constraint_matrix(self.n_det, self.link_src, self.link_dst)

    @property
    def n_det(self) -> int:
        return len(self.detections)

    @property
    def n_link(self) -> int:
        return len(self.link_src)

    @property
    def n_variables(self) -> int:
        return 3 * self.n_det + self.n_link

    @property
    def n_constraints(self) -> int:
        return 2 * self.n_det

    @property
    def det_slice(self) -> slice:
        return slice(0, self.n_det)

    @property
    def link_slice(self) -> slice:
        return slice(self.n_det, self.n_det + self.n_link)

    @property
    def new_slice(self) -> slice:
        return slice(self.n_det + self.n_link, 2 * self.n_det + self.n_link)

    @property
    def end_slice(self) -> slice:
        return slice(2 * self.n_det + self.n_link, 3 * self.n_det + self.n_link)

    def with_links(self, keep: np.ndarray) -> DetectionGraph:
        """The same detections with only the links selected by ``keep`` ((L,) bool or index)."""
        src, dst, gap = self.link_src[keep], self.link_dst[keep], self.link_gap[keep]
        return DetectionGraph(detections=self.detections, boxes_ref=self.boxes_ref,
                              reference_frame=self.reference_frame, link_src=src, link_dst=dst,
                              link_gap=gap)


def build_graph(detections: BoxesCam, config: GraphConfig = GraphConfig(),
                T_world_from_cam: np.ndarray | None = None,
                velocity_mpf: np.ndarray | None = None) -> DetectionGraph:
    """Build the detection graph of a window.

    Args:
        detections: the window's detections (any order; the graph keeps them frame-sorted).
        config: gating.
        T_world_from_cam: optional (F, 4, 4) per-frame poses indexed by frame number (the row
            for frame t maps camera-t coordinates to the world). Frames of the detections must be
            < F. None: no ego-motion compensation.
        velocity_mpf: optional (N, 3) velocity per detection in the reference frame of the
            graph (see ``boxes_ref``), metres per frame, NaN where unknown, **in the frame-sorted
            order** of ``detections`` (what a previous graph of the same detections had). An
            earlier detection with an estimate is then linked only near its predicted position,
            and every link with an estimate at either end must pass the residual gate of the
            mean end velocity (``max_residual_mpf``): most long skip-link candidates go.

    Returns:
        A :class:`DetectionGraph`; links ordered by (gap, src, dst). Time and memory grow with
        N x (detections per frame) x max_gap, never with N x N.
    """
    order = np.argsort(detections.frame, kind="stable")
    dets = detections[order]
    n = len(dets)
    boxes_ref, reference = dets, -1
    if T_world_from_cam is not None and n:
        poses = np.asarray(T_world_from_cam, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or dets.frame.max() >= len(poses):
            raise ValueError(f"T_world_from_cam must be (F, 4, 4) covering frame "
                             f"{int(dets.frame.max())}, got shape {poses.shape}")
        reference = int(dets.frame[0])
        T_ref_from_cam = np.linalg.inv(poses[reference])[None] @ poses[dets.frame]
        boxes_ref = transform_boxes(dets, T_ref_from_cam)

    src, dst, gap = _candidate_links(boxes_ref, config, velocity_mpf)
    if velocity_mpf is not None and len(src):
        keep = _velocity_gate(boxes_ref, src, dst, gap, np.asarray(velocity_mpf), config)
        src, dst, gap = src[keep], dst[keep], gap[keep]
    return DetectionGraph(detections=dets, boxes_ref=boxes_ref, reference_frame=reference,
                          link_src=src, link_dst=dst, link_gap=gap)


def _candidate_links(boxes: BoxesCam, config: GraphConfig,
                     velocity_mpf: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gated (src, dst, gap) pairs, ordered by (gap, src, dst). ``boxes`` must be frame-sorted.

    For each gap k, every detection of frame t is paired with the detections of frame t + k
    (a contiguous block of the frame-sorted rows), all pairs of all frames at once, and the
    pairs outside the gate are dropped: work and memory grow with N times the detections per
    frame, never with N x N. An earlier detection with a velocity estimate is gated around its
    predicted position with the small residual gate, one without around its position with the
    speed gate.
    """
    n = len(boxes)
    empty = np.zeros(0, np.int64)
    if n == 0 or config.max_gap < 1:
        return empty, empty, empty
    frame = boxes.frame
    first_frame = int(frame[0])
    bounds = np.searchsorted(frame, np.arange(first_frame, int(frame[-1]) + config.max_gap + 2))
    # Separate contiguous x and z columns: gathering them per pair is the bulk of the work,
    # and 1-D gathers (and repeats for the source side) are several times faster than rows.
    x, z = (np.ascontiguousarray(boxes.xyz_cam_m[:, i]) for i in (0, 2))
    if velocity_mpf is not None:
        has_velocity = np.isfinite(velocity_mpf).all(axis=1)
        step_x, step_z = (np.where(has_velocity, velocity_mpf[:, i], 0.0) for i in (0, 2))
    same_class = None
    if config.match_class:
        _, same_class = np.unique(boxes.cls, return_inverse=True)
        if same_class.max(initial=0) == 0:      # one class (the tracker's case): nothing to do
            same_class = None
    parts = []
    for k in range(1, config.max_gap + 1):
        target = frame - first_frame + k
        lo, hi = bounds[target], bounds[target + 1]
        count = hi - lo
        src = np.repeat(np.arange(n), count)
        offset = np.arange(len(src)) - np.repeat(np.cumsum(count) - count, count)
        dst = np.repeat(lo, count) + offset
        # Per pair: (dst - src) - k * step_src, squared distance against radius_src ** 2.
        dx = x[dst] - np.repeat(x, count)
        dz = z[dst] - np.repeat(z, count)
        if velocity_mpf is None:           # no steps to subtract, one radius for all
            keep = dx * dx + dz * dz <= config.gate_radius_m(k) ** 2
        else:
            radius = np.where(has_velocity, config.gate_base_m + config.max_residual_mpf * k,
                              config.gate_radius_m(k))
            dx -= np.repeat(k * step_x, count)
            dz -= np.repeat(k * step_z, count)
            keep = dx * dx + dz * dz <= np.repeat(radius**2, count)
        if same_class is not None:
            keep &= same_class[src] == same_class[dst]
        parts.append((src[keep], dst[keep], np.full(int(keep.sum()), k, np.int64)))
    src, dst, gap = (np.concatenate(p) for p in zip(*parts, strict=True))
    return src, dst, gap


def _velocity_gate(boxes: BoxesCam, src: np.ndarray, dst: np.ndarray, gap: np.ndarray,
                   velocity_mpf: np.ndarray, config: GraphConfig) -> np.ndarray:
    """(L,) bool: links without an estimate at either end, or predicted within the gate."""
    mean_v, known = mean_end_velocity(velocity_mpf, src, dst)
    residual = boxes.xyz_cam_m[dst] - boxes.xyz_cam_m[src] - mean_v * gap[:, None]
    near = np.hypot(residual[:, 0], residual[:, 2]) <= \
        config.gate_base_m + config.max_residual_mpf * gap
    return ~known | near


def velocity_in_world(velocity_mpf: np.ndarray, T_world_from_cam: np.ndarray | None,
                      reference_frame: int) -> np.ndarray:
    """(N, 3) velocities of a graph's frame (``reference_frame``'s camera, see
    :class:`DetectionGraph`) turned into the world frame of the poses (a rotation; unchanged
    without poses, ``reference_frame`` -1)."""
    if T_world_from_cam is None or reference_frame < 0:
        return velocity_mpf
    return velocity_mpf @ np.asarray(T_world_from_cam, np.float64)[reference_frame, :3, :3].T


def velocity_in_graph(velocity_world: np.ndarray, T_world_from_cam: np.ndarray | None,
                      reference_frame: int) -> np.ndarray:
    """The inverse of :func:`velocity_in_world`: world-frame velocities in the frame of a graph
    whose reference is ``reference_frame`` (-1: none)."""
    if T_world_from_cam is None or reference_frame < 0:
        return velocity_world
    return velocity_world @ np.asarray(T_world_from_cam, np.float64)[reference_frame, :3, :3]


def mean_end_velocity(velocity_mpf: np.ndarray, src: np.ndarray, dst: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Per link, the mean of the known end velocities (L, 3) (0 where none) and (L,) known."""
    # Known / zeroed per detection first, then gathered per link (L >> N).
    known = np.isfinite(velocity_mpf).all(axis=1)
    zeroed = np.where(known[:, None], velocity_mpf, 0.0)
    count = known[src].astype(np.int64) + known[dst]
    mean_v = (zeroed[src] + zeroed[dst]) / np.maximum(count, 1)[:, None]
    return mean_v, count > 0


def constraint_matrix(n_det: int, link_src: np.ndarray, link_dst: np.ndarray) -> sp.csr_matrix:
    """The (2N, 3N + L) CSR flow-conservation matrix of the module docstring."""
    import scipy.sparse as sp  # 0.13 s to import: only the LP and the learning need A

    n, n_link = n_det, len(link_src)
    det = np.arange(n)
    links = n + np.arange(n_link)
    rows = np.concatenate([det, n + det, link_dst, n + link_src, det, n + det])
    cols = np.concatenate([det, det, links, links, n + n_link + det, 2 * n + n_link + det])
    vals = np.concatenate([-np.ones(2 * n), np.ones(2 * n_link), np.ones(2 * n)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * n, 3 * n + n_link))


def tracks_from_solution(graph: DetectionGraph, y: np.ndarray) -> np.ndarray:
    """(N,) int64 track label per detection (0..T-1 in order of first frame), -1 if unselected.

    ``y`` must be an integral feasible solution: every selected detection then has at most one
    selected incoming and one selected outgoing link, so tracks are the chains of selected links.
    """
    n = graph.n_det
    y = np.asarray(y)
    selected = y[graph.det_slice] > 0
    used = y[graph.link_slice] > 0
    nxt = np.full(n, -1, np.int64)
    nxt[graph.link_src[used]] = graph.link_dst[used]
    has_prev = np.zeros(n, bool)
    has_prev[graph.link_dst[used]] = True
    label = np.full(n, -1, np.int64)
    starts = np.flatnonzero(selected & ~has_prev)     # frame-sorted detections: first-frame order
    # Walk all chains in lock-step: one vectorised step per frame of the longest track.
    current = starts.copy()
    ids = np.arange(len(starts))
    while len(current):
        label[current] = ids
        current = nxt[current]
        alive = current >= 0
        current, ids = current[alive], ids[alive]
    return label
