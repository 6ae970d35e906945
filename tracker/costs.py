"""Costs theta of the tracking LP, behind one small interface, and the default spatial model.

A cost model maps a :class:`~tracker.graph.DetectionGraph` (plus per-sequence context) to
:class:`Costs`: ``theta_det`` per detection, ``theta_link`` per candidate link, and one
``theta_new`` / ``theta_end`` shared by all detections. Inference maximises ``theta . y``, so
positive theta rewards a variable and negative theta penalises it.

The default :class:`SpatialCostModel` needs detections only (no images, no LIDAR)::

    theta_det  = det_scale * score + det_bias + det_offset        (log-odds that a detection is
                                                                   a true object, + an offset)
    theta_link = link_scale * log sigmoid(w . phi + b) + link_offset - gap_penalty * (gap - 1)
    theta_new  = theta_end = -new_end_cost

``det_scale, det_bias`` come from a logistic regression of detection correctness on the score,
``w, b`` from a logistic regression of link correctness on the link features phi
(:class:`LinkFeatures`); the few remaining scalars are chosen on the train split
(:mod:`tracker.fit`). With ``link_scale = 1, link_offset = 0`` this is the MAP formulation of
Zhang, Li & Nevatia (2008): log-odds per detection, log link likelihood per link.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import bev_corners, convex_intersection_area
from tracker.graph import DetectionGraph


@dataclass(frozen=True, eq=False)
class Costs:
    """theta of every variable of a graph (N detections, L links).

    theta_det: (N,) float64; theta_link: (L,) float64; theta_new, theta_end: float (per
    detection, the same for all).
    """

    theta_det: np.ndarray
    theta_link: np.ndarray
    theta_new: float
    theta_end: float

    def vector(self) -> np.ndarray:
        """(3N + L,) theta aligned with y = [det | link | new | end]."""
        n = len(self.theta_det)
        return np.concatenate([
            np.asarray(self.theta_det, np.float64), np.asarray(self.theta_link, np.float64),
            np.full(n, float(self.theta_new)), np.full(n, float(self.theta_end)),
        ])


@dataclass(frozen=True, eq=False)
class CostContext:
    """What a cost model may use beyond the graph.

    velocity_mpf: (N, 3) per-detection velocity estimate in the graph's reference frame
        (``graph.boxes_ref``), metres per frame; NaN rows where unknown. None: no estimates.
    sequence: the :class:`tracker.kitti.Sequence` (images, LIDAR for learned models), or None.
    """

    velocity_mpf: np.ndarray | None = None
    sequence: Any = None


class CostModel(Protocol):
    """Anything that turns a graph into costs."""

    def costs(self, graph: DetectionGraph, context: CostContext) -> Costs: ...


# ------------------------------------------------------------------------------ features
LINK_FEATURE_NAMES = ("residual_mpf", "log_residual", "iou_bev", "log_volume_ratio",
                      "yaw_difference_rad", "extra_gap", "no_prediction", "no_prediction_residual")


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
    """

    distance_m: np.ndarray
    residual_m: np.ndarray
    has_prediction: np.ndarray
    iou_bev: np.ndarray
    log_volume_ratio: np.ndarray
    yaw_difference_rad: np.ndarray
    gap: np.ndarray

    def matrix(self) -> np.ndarray:
        """(L, F) design matrix, columns named by :data:`LINK_FEATURE_NAMES`."""
        rate = self.residual_m / self.gap
        no_pred = (~self.has_prediction).astype(np.float64)
        return np.column_stack([rate, np.log(0.05 + rate), self.iou_bev, self.log_volume_ratio,
                                self.yaw_difference_rad, self.gap - 1.0, no_pred,
                                no_pred * rate])


def link_features(graph: DetectionGraph, velocity_mpf: np.ndarray | None = None
                  ) -> LinkFeatures:
    """Features of every link of ``graph`` (see :class:`LinkFeatures`).

    velocity_mpf: (N, 3) velocity per detection in ``graph.boxes_ref``, metres per frame, NaN
    where unknown. The predicted displacement of a link is ``gap`` times the mean of the
    available end velocities.
    """
    boxes = graph.boxes_ref
    src, dst, gap = graph.link_src, graph.link_dst, graph.link_gap
    gapf = gap.astype(np.float64)
    delta = boxes.xyz_cam_m[dst] - boxes.xyz_cam_m[src]
    displacement = np.zeros_like(delta)
    has = np.zeros(len(src), bool)
    if velocity_mpf is not None and len(src):
        v = np.stack([velocity_mpf[src], velocity_mpf[dst]])                 # (2, L, 3)
        known = np.isfinite(v).all(axis=2)
        count = known.sum(axis=0)
        has = count > 0
        mean_v = np.where(known[..., None], v, 0.0).sum(axis=0) / np.maximum(count, 1)[:, None]
        displacement = mean_v * gapf[:, None]
    residual = delta - displacement
    predicted_src = boxes[src].replace(xyz_cam_m=boxes.xyz_cam_m[src] + displacement)
    return LinkFeatures(
        distance_m=np.hypot(delta[:, 0], delta[:, 2]),
        residual_m=np.hypot(residual[:, 0], residual[:, 2]),
        has_prediction=has,
        iou_bev=pairwise_iou_bev(predicted_src, boxes[dst]),
        log_volume_ratio=np.abs(np.log(boxes.volume_m3[src] / boxes.volume_m3[dst])),
        yaw_difference_rad=yaw_difference(boxes.rotation_y_rad[src], boxes.rotation_y_rad[dst]),
        gap=gap,
    )


def pairwise_iou_bev(a: BoxesCam, b: BoxesCam) -> np.ndarray:
    """(K,) BEV IoU of row pairs a[k], b[k] (no K x K matrix)."""
    if len(a) == 0:
        return np.zeros(0)
    inter = convex_intersection_area(bev_corners(a), bev_corners(b))
    union = a.hwl_m[:, 1] * a.hwl_m[:, 2] + b.hwl_m[:, 1] * b.hwl_m[:, 2] - inter
    return np.clip(inter / np.maximum(union, 1e-12), 0.0, 1.0)


def yaw_difference(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    """Heading difference modulo pi (detectors confuse front and back), in [0, pi/2]."""
    d = np.mod(np.asarray(a_rad) - np.asarray(b_rad), np.pi)
    return np.minimum(d, np.pi - d)


def log_sigmoid(x: np.ndarray) -> np.ndarray:
    """log(1 / (1 + exp(-x))), stable for large |x|."""
    return -np.logaddexp(0.0, -x)


# --------------------------------------------------------------------------- spatial model
@dataclass(frozen=True)
class SpatialCostModel:
    """The default cost model: detector score and box geometry only (module docstring).

    det_scale, det_bias:  logistic model of P(true object | score), per unit of score.
    det_offset:           added to theta_det (trades false positives against misses).
    link_weights:         logistic weights over :data:`LINK_FEATURE_NAMES`.
    link_bias:            logistic bias.
    link_scale:           multiplies the link log-likelihood.
    link_offset:          added to theta_link.
    gap_penalty:          subtracted per skipped frame of a skip link.
    new_end_cost:         -theta_new = -theta_end.
    """

    det_scale: float = 1.0
    det_bias: float = 0.0
    det_offset: float = 0.0
    link_weights: tuple[float, ...] = field(
        default=(-3.0, -1.0, 2.0, -2.0, -2.0, -0.5, 0.0, 1.0))
    link_bias: float = 2.0
    link_scale: float = 1.0
    link_offset: float = 0.0
    gap_penalty: float = 0.5
    new_end_cost: float = 2.0

    def __post_init__(self) -> None:
        if len(self.link_weights) != len(LINK_FEATURE_NAMES):
            raise ValueError(f"link_weights needs {len(LINK_FEATURE_NAMES)} values "
                             f"({', '.join(LINK_FEATURE_NAMES)}), got {len(self.link_weights)}")
        values = [self.det_scale, self.det_bias, self.det_offset, *self.link_weights,
                  self.link_bias, self.link_scale, self.link_offset, self.gap_penalty,
                  self.new_end_cost]
        if not np.isfinite(values).all():
            raise ValueError("SpatialCostModel parameters must be finite")

    def detection_log_odds(self, score: np.ndarray) -> np.ndarray:
        """(N,) fitted log-odds that a detection with this score is a true object."""
        return self.det_scale * np.asarray(score, np.float64) + self.det_bias

    def link_logit(self, features: LinkFeatures) -> np.ndarray:
        """(L,) fitted log-odds that a link joins two detections of one object."""
        return features.matrix() @ np.asarray(self.link_weights) + self.link_bias

    def costs_from_features(self, graph: DetectionGraph, features: LinkFeatures) -> Costs:
        theta_link = (self.link_scale * log_sigmoid(self.link_logit(features)) + self.link_offset
                      - self.gap_penalty * (features.gap - 1))
        theta_det = self.detection_log_odds(graph.detections.score) + self.det_offset
        return Costs(theta_det=theta_det, theta_link=theta_link, theta_new=-self.new_end_cost,
                     theta_end=-self.new_end_cost)

    def costs(self, graph: DetectionGraph, context: CostContext = CostContext()) -> Costs:
        """Costs of ``graph``; uses ``context.velocity_mpf`` for the link prediction if given."""
        return self.costs_from_features(graph, link_features(graph, context.velocity_mpf))

    # ---------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["link_weights"] = list(self.link_weights)
        out["link_feature_names"] = list(LINK_FEATURE_NAMES)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SpatialCostModel:
        names = data.get("link_feature_names")
        if names is not None and tuple(names) != LINK_FEATURE_NAMES:
            raise ValueError(f"model link features {names} differ from {LINK_FEATURE_NAMES}")
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        if "link_weights" in values:
            values["link_weights"] = tuple(float(w) for w in values["link_weights"])
        return cls(**values)

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> SpatialCostModel:
        data = json.loads(Path(path).read_text())
        return cls.from_dict(data.get("cost_model", data))
