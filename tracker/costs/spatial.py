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
The few remaining scalars are chosen on the train split (:mod:`tracker.learn.spatial_fit`).

Bounded by construction: every feature saturates (:mod:`tracker.features`: the limits lie far
beyond the range of the KITTI train split, so they change nothing there), so theta is bounded
whatever one detection says; the solver clips theta once more (:data:`tracker.solve.THETA_LIMIT`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs.base import CostContext, CostModel, Costs
from tracker.errors import ConfigError, check_keys, check_number
from tracker.features import (
    DET_FEATURE_NAMES,
    LINK_FEATURE_NAMES,
    LinkFeatures,
    detection_features,
    link_features,
)
from tracker.graph import DetectionGraph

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
