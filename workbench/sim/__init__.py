"""Simulated KITTI-format world: scenario (``world``), meshes and ray casting (``scene``,
``lidar``), OpenCV-side shading (``camera``), labels (``labels``) and a detector model
(``detector``, fitted to PointRCNN by ``detector_fit`` on a world read back by
``calibration``), orchestrated by :mod:`.generate`; the bundled sample is :mod:`.sample_data`;
the commands are in :mod:`.cli`."""
