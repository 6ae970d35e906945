"""Costs theta of the tracking LP: the interface (:mod:`.base`) and the spatial model
(:mod:`.spatial`); the learned model lives in :mod:`.learned` (torch only for appearance
branches)."""

from tracker.costs.base import CostContext, CostModel, Costs, SequenceSensors
from tracker.costs.spatial import (
    DET_FEATURE_NAMES,
    LINK_FEATURE_NAMES,
    LinkFeatures,
    SpatialCostModel,
    detection_features,
    link_features,
    with_exact_iou,
    yaw_difference,
)

__all__ = ["DET_FEATURE_NAMES", "LINK_FEATURE_NAMES", "CostContext", "CostModel", "Costs",
           "LinkFeatures", "SequenceSensors", "SpatialCostModel", "detection_features",
           "link_features", "with_exact_iou", "yaw_difference"]
