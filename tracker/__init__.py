"""Tracker core: KITTI data, 3D box geometry, detection graph, exact LP / min-cost-flow inference,
costs, learning and devkit-exact metrics. Never imports rerun or matplotlib."""

__version__ = "0.1.0"
