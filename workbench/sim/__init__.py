"""Simulated KITTI-format world: scenario (``world``), meshes and ray casting (``scene``,
``lidar``), OpenCV-side shading (``camera``), labels (``labels``) and a detector model
(``detector``). Orchestrated by :mod:`workbench.generate`."""
