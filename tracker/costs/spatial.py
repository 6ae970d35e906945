"""The spatial cost model: theta from the detector score and box geometry alone.

The default :class:`SpatialCostModel` needs detections only (no images, no LIDAR)::

    theta_det  = det_weights . psi + det_bias + det_offset        (log-odds that a detection is
                                                                   a true object, + an offset)
    theta_link = link_scale * (w . phi + b) + link_offset - gap_penalty * (gap - 1)
    theta_new  = theta_end = -new_end_cost

``det_weights, det_bias`` come from a logistic regression of detection correctness on the
detection features psi (:func:`detection_features`: the score, and the image height and range
that tell how far the score can be trusted); ``w, b`` from a logistic regression of "same
object" on the link features phi (:class:`LinkFeatures`), over candidate links between two true
detections. So theta_det is the log-odds that a detection is real and theta_link a scaled
log-odds that two real detections are one object: a consistent link rewards a chain, which is
what lets a track carry a weak detection, while a detection's own evidence is counted once, in
theta_det. (Scoring links by the log-likelihood log sigmoid(.) <= 0 instead, as in the MAP
formulation of Zhang, Li & Nevatia 2008, scored lower on the train split, by about a point when
we compared them: links can then only cost, so a weak detection is never worth keeping.)
The few remaining scalars are chosen on the train split (:mod:`tracker.fit`).

Bounded by construction: every feature saturates (the limits below lie far beyond the range of
the KITTI train split, so they change nothing there), so theta is bounded whatever one
detection says; the solver clips theta once more (:data:`tracker.solve.THETA_LIMIT`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs.base import CostContext, CostModel, Costs
from tracker.errors import ConfigError, check_keys, check_number
from tracker.geometry import bev_corners, footprint_radius_m, pairwise_iou_bev
from tracker.graph import DetectionGraph, mean_end_velocity

# ------------------------------------------------------------------------------ features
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


# --------------------------------------------------------------------------- spatial model
NO_CONTEXT = CostContext()      # no velocity estimates, features computed on demand
#: The largest magnitude of a weight, bias or cost of the spatial model: the solver clips theta
#: at :data:`tracker.solve.THETA_LIMIT` (also 1e3), so larger values could only saturate it
#: (fitted values are below 10).
MAX_ABS_WEIGHT = 1e3


@dataclass(frozen=True)
class SpatialCostModel(CostModel):
    """The default cost model: detector score and box geometry only (module docstring).

    det_weights, det_bias: logistic model of P(true object | detection features).
    det_offset:           added to theta_det (trades false positives against misses).
    link_weights:         logistic weights over :data:`LINK_FEATURE_NAMES`.
    link_bias:            logistic bias.
    link_scale:           multiplies the link log-odds.
    link_offset:          added to theta_link.
    gap_penalty:          subtracted per skipped frame of a skip link.
    new_end_cost:         -theta_new = -theta_end.

    Ranges (checked when made, from a model file too): every weight, bias and offset within
    +-:data:`MAX_ABS_WEIGHT`; ``link_scale``, ``gap_penalty`` and ``new_end_cost`` in
    [0, MAX_ABS_WEIGHT] (a negative one would reward the unlikely: links against the link
    model, skipping frames, splitting every track).
    """

    det_weights: tuple[float, ...] = (0.75, 0.0, 0.0, 0.0, 0.0)
    det_bias: float = -2.5
    det_offset: float = 0.0
    link_weights: tuple[float, ...] = field(
        default=(-3.0, -1.0, 2.0, -2.0, -2.0, -0.5, 0.0, 1.0, 0.0, 0.0))
    link_bias: float = 2.0
    link_scale: float = 1.0
    link_offset: float = 0.0
    gap_penalty: float = 0.5
    new_end_cost: float = 2.0

    def __post_init__(self) -> None:
        if len(self.det_weights) != len(DET_FEATURE_NAMES):
            raise ValueError(f"det_weights needs {len(DET_FEATURE_NAMES)} values "
                             f"({', '.join(DET_FEATURE_NAMES)}), got {len(self.det_weights)}")
        if len(self.link_weights) != len(LINK_FEATURE_NAMES):
            raise ValueError(f"link_weights needs {len(LINK_FEATURE_NAMES)} values "
                             f"({', '.join(LINK_FEATURE_NAMES)}), got {len(self.link_weights)}")
        for name in ("det_weights", "link_weights"):
            for i, value in enumerate(getattr(self, name)):
                check_number(f"{name}[{i}]", value, -MAX_ABS_WEIGHT, maximum=MAX_ABS_WEIGHT)
        for name in ("det_bias", "det_offset", "link_bias", "link_offset"):
            check_number(name, getattr(self, name), -MAX_ABS_WEIGHT, maximum=MAX_ABS_WEIGHT)
        for name in ("link_scale", "gap_penalty", "new_end_cost"):
            check_number(name, getattr(self, name), 0, maximum=MAX_ABS_WEIGHT)

    def detection_log_odds(self, boxes: BoxesCam) -> np.ndarray:
        """(N,) fitted log-odds that each detection is a true object."""
        return detection_features(boxes) @ np.asarray(self.det_weights) + self.det_bias

    def link_logit(self, features: LinkFeatures) -> np.ndarray:
        """(L,) fitted log-odds that a link joins two detections of one object."""
        # w @ (F, L): the tracker's hot path; no (L, F) copy (five times the cost of the product).
        return np.asarray(self.link_weights) @ features.columns() + self.link_bias

    def costs_from_features(self, graph: DetectionGraph, features: LinkFeatures) -> Costs:
        theta_link = (self.link_scale * self.link_logit(features) + self.link_offset
                      - self.gap_penalty * (features.gap - 1))
        theta_det = self.detection_log_odds(graph.detections) + self.det_offset
        return Costs(theta_det=theta_det, theta_link=theta_link, theta_new=-self.new_end_cost,
                     theta_end=-self.new_end_cost)

    def surely_dominated(self, graph: DetectionGraph, context: CostContext = NO_CONTEXT
                         ) -> np.ndarray:
        """(L,) bool: links whose theta is certainly below theta_new + theta_end (never used by
        an optimum, see :meth:`Costs.dominated_links`), found without the costly BEV IoU.

        theta_link is linear in the IoU feature, so evaluating it at the IoU's upper bound (or
        at 0 when its weight is negative) bounds it from above. Lets the tracker drop most long
        skip-link candidates before their exact features are computed.
        """
        bound = context.link_feature_bounds
        if bound is None:
            bound = link_features(graph, context.velocity_mpf, iou_upper_bound=True)
        weight = self.link_scale * self.link_weights[LINK_FEATURE_NAMES.index("iou_bev")]
        if weight < 0:
            bound = replace(bound, iou_bev=np.zeros_like(bound.iou_bev))
        upper = self.costs_from_features(graph, bound)
        return upper.dominated_links()

    def costs(self, graph: DetectionGraph, context: CostContext = NO_CONTEXT) -> Costs:
        """Costs of ``graph``; uses ``context.velocity_mpf`` for the link prediction if given."""
        features = context.link_features
        if features is None:
            features = link_features(graph, context.velocity_mpf)
        return self.costs_from_features(graph, features)

    # ---------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["det_weights"] = list(self.det_weights)
        out["det_feature_names"] = list(DET_FEATURE_NAMES)
        out["link_weights"] = list(self.link_weights)
        out["link_feature_names"] = list(LINK_FEATURE_NAMES)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SpatialCostModel:
        if not isinstance(data, dict):
            raise ConfigError(f"cost model must be an object ({{...}}), got "
                              f"{type(data).__name__}")
        for key, expected in (("det_feature_names", DET_FEATURE_NAMES),
                              ("link_feature_names", LINK_FEATURE_NAMES)):
            names = data.get(key)
            if names is not None and tuple(names) != expected:
                raise ValueError(f"model {key} {names} differ from {expected}")
        values = check_keys("cost model", data, {f.name for f in fields(cls)},
                            ignored={"det_feature_names", "link_feature_names"})
        for key in ("det_weights", "link_weights"):
            if key in values:
                if not isinstance(values[key], (list, tuple)):
                    raise ConfigError(f"{key} must be a list of numbers, got {values[key]!r}")
                values[key] = tuple(values[key])
        return cls(**values)
