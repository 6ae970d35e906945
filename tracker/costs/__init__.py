"""Costs theta of the tracking LP: the interface (:mod:`.base`) and the spatial model
(:mod:`.spatial`); the learned model lives in :mod:`.learned` (torch only for appearance
branches). The features the models see are :mod:`tracker.features`."""

from tracker.costs.base import CostContext, CostModel, Costs, SequenceSensors
from tracker.costs.spatial import SpatialCostModel

__all__ = ["CostContext", "CostModel", "Costs", "SequenceSensors", "SpatialCostModel"]
