"""The costs theta of the tracking LP and the one interface every cost model implements.

A cost model maps a :class:`~tracker.graph.DetectionGraph` (plus per-window context) to
:class:`Costs`: ``theta_det`` per detection, ``theta_link`` per candidate link, and one
``theta_new`` / ``theta_end`` shared by all detections. Inference maximises ``theta . y``, so
positive theta rewards a variable and negative theta penalises it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from tracker.boxes import BoxesCam
from tracker.features import LinkFeatures
from tracker.graph import DetectionGraph


@dataclass(frozen=True, eq=False)
class Costs:
    """theta of every variable of a graph (N detections, L links).

    theta_det: (N,) float64; theta_link: (L,) float64; theta_new, theta_end: float (per
    detection, the same for all).
    link_parts: optional additive parts of theta_link by name, each (L,) float64 (a learned
    model's branch contributions: geometry, BEV, frontal view, appearance, bias), for display;
    empty for models that have no such decomposition.
    """

    theta_det: np.ndarray
    theta_link: np.ndarray
    theta_new: float
    theta_end: float
    link_parts: Mapping[str, np.ndarray] = field(default_factory=dict)

    def with_links(self, keep: np.ndarray) -> Costs:
        """The costs of a graph reduced by :meth:`DetectionGraph.with_links` with ``keep``."""
        return Costs(self.theta_det, self.theta_link[keep], self.theta_new, self.theta_end,
                     {name: part[keep] for name, part in self.link_parts.items()})

    def dominated_links(self) -> np.ndarray:
        """(L,) bool: links worth less than ending one track and starting another.

        Replacing such a link by an end and a new strictly improves any solution, so no optimum
        uses it, and removing it from the graph changes no optimal assignment.
        """
        return self.theta_link < self.theta_new + self.theta_end

    def vector(self) -> np.ndarray:
        """(3N + L,) theta aligned with y = [det | link | new | end]."""
        n = len(self.theta_det)
        return np.concatenate([
            np.asarray(self.theta_det, np.float64), np.asarray(self.theta_link, np.float64),
            np.full(n, float(self.theta_new)), np.full(n, float(self.theta_end)),
        ])


@dataclass(frozen=True, eq=False)
class SequenceSensors:
    """What a sequence offers a cost model beyond its boxes (the appearance / view inputs).

    P2: (3, 4) projection of rectified camera coordinates into image_02 pixels, or None.
    T_world_from_cam: (F, 4, 4) per-frame camera poses (oxts, or estimated from the detections
        where asked), or None without them (or when ego-motion compensation is off): pairs of
        boxes are then drawn without ego motion.
    image: ``image(frame) -> (375, 1242, 3) uint8 RGB`` or None when the frame has no image;
        None when the sequence has no images at all.
    """

    P2: np.ndarray | None = None
    T_world_from_cam: np.ndarray | None = None
    image: Callable[[int], np.ndarray | None] | None = None

    @classmethod
    def from_sequence(cls, seq, use_ego_motion: bool = True,
                      estimate_from: str | None = None) -> SequenceSensors:
        """The sensors of a :class:`tracker.sequence.Sequence` (images read lazily per frame).

        ``estimate_from``: a class name: without oxts, the poses are estimated from the
        sequence's detections of that class (:func:`tracker.egomotion.estimate_poses`)."""
        def image(frame: int) -> np.ndarray | None:
            return seq.frame(frame).image()

        has_images = bool(seq.sensors.get("image_02", False))
        poses = seq.T_world_from_cam if use_ego_motion else None
        if poses is None and use_ego_motion and estimate_from is not None:
            from tracker.egomotion import estimate_poses

            poses = estimate_poses(seq.detections.of_class(estimate_from), seq.num_frames)
        return cls(P2=seq.calib.P2, T_world_from_cam=poses,
                   image=image if has_images else None)

    @classmethod
    def for_tracking(cls, seq, config) -> SequenceSensors:
        """The sensors as the tracker uses them under ``config`` (a
        :class:`~tracker.config.TrackerConfig`: its ego-motion settings)."""
        return cls.from_sequence(seq, config.use_ego_motion,
                                 config.cls if config.estimate_ego_motion else None)


@dataclass(frozen=True, eq=False)
class CostContext:
    """What a cost model may use beyond the graph.

    velocity_mpf: (N, 3) per-detection velocity estimate in the graph's reference frame
        (``graph.boxes_ref``), metres per frame; NaN rows where unknown. None: no estimates.
    link_features: the spatial features of the graph's links for this velocity (computed once
        by the tracker, which keeps them for inspection), or None: compute them.
    link_feature_bounds: the same with ``iou_bev`` at its cheap upper bound
        (:func:`tracker.features.link_features` with ``iou_upper_bound=True``), for
        :meth:`CostModel.surely_dominated`; or None.
    sensors: the sequence's calibration, poses and images (:class:`SequenceSensors`), or None
        (boxes only). The spatial model ignores it; the learned model runs the branches whose
        inputs are there.
    """

    velocity_mpf: np.ndarray | None = None
    link_features: LinkFeatures | None = None
    link_feature_bounds: LinkFeatures | None = None
    sensors: SequenceSensors | None = None


class CostModel(ABC):
    """Anything that turns a graph into costs.

    ``costs`` is required. ``missing_inputs`` says what a model needs beyond boxes and the data
    lack (default: nothing). ``surely_dominated`` is the optional pruning hook: links the model can
    tell cheaply, before the exact link features exist, to be dominated
    (:meth:`Costs.dominated_links`); the tracker drops them first. The default rules out none.
    """

    @abstractmethod
    def costs(self, graph: DetectionGraph, context: CostContext) -> Costs:
        """theta of every variable of ``graph``."""

    def surely_dominated(self, graph: DetectionGraph, context: CostContext) -> np.ndarray:
        """(L,) bool: links certainly worth less than an end plus a new (default: none)."""
        return np.zeros(graph.n_link, dtype=bool)

    def missing_inputs(self, detections: BoxesCam, sensors: SequenceSensors | None
                       ) -> list[str]:
        """What this model needs and the data lack, in words (empty: it runs as trained; the
        default needs nothing beyond boxes)."""
        return []
