"""Ego-motion from detections (tracker.egomotion): the rigid fit exactly, robustness to moving
objects on a hand-built scene, no estimate without evidence, and the estimate against the
sample world's true oxts."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.egomotion import (
    EgoMotionConfig,
    estimate_motions,
    estimate_poses,
    motions_to_poses,
    rigid_2d,
)


def _boxes(frames: np.ndarray, xz: np.ndarray) -> BoxesCam:
    n = len(frames)
    return BoxesCam.create(xyz_cam_m=np.column_stack([xz[:, 0], np.full(n, 1.6), xz[:, 1]]),
                           hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)), rotation_y_rad=np.zeros(n),
                           frame=frames, cls_name=["Car"] * n, score=np.full(n, 5.0))


def _camera_points(world_xz: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World (x, z) points seen from a camera pose T_world_from_cam."""
    X = np.column_stack([world_xz[:, 0], np.zeros(len(world_xz)), world_xz[:, 1],
                         np.ones(len(world_xz))])
    cam = (np.linalg.inv(pose) @ X.T).T
    return cam[:, [0, 2]]


def test_the_rigid_fit_recovers_a_known_motion_exactly():
    rng = np.random.default_rng(0)
    src = rng.uniform(-20, 20, (6, 2))
    yaw, t = 0.02, np.array([0.3, 1.1])
    c, s = np.cos(yaw), np.sin(yaw)
    dst = np.column_stack([c * src[:, 0] + s * src[:, 1], -s * src[:, 0] + c * src[:, 1]]) + t
    fit_yaw, fit_t = rigid_2d(src, dst)
    assert fit_yaw == pytest.approx(yaw, abs=1e-12) and fit_t == pytest.approx(t, abs=1e-12)


def test_parked_cars_give_the_motion_and_moving_ones_are_outliers():
    """Eight parked cars and four driving with the camera (the largest moving group): the
    camera drives 1 m a frame and turns 0.5 degrees a frame; the estimate follows it."""
    rng = np.random.default_rng(1)
    parked = np.column_stack([rng.choice([-6, 6], 8) + rng.normal(0, 0.3, 8),
                              rng.uniform(8, 45, 8)])
    steps = motions_to_poses(np.tile([np.radians(0.5), 0.0, 1.0], (29, 1)))
    frames, points = [], []
    for f, pose in enumerate(steps):
        seen = _camera_points(parked, pose) + rng.normal(0, 0.05, parked.shape)
        along = np.column_stack([[-3.0, 3.0, -3.0, 3.0], [10.0, 14.0, 20.0, 30.0]])  # in camera
        for xz in (seen, along):
            frames.append(np.full(len(xz), f))
            points.append(xz)
    detections = _boxes(np.concatenate(frames), np.concatenate(points))
    motions, inliers = estimate_motions(detections, len(steps))
    assert (inliers >= 6).all()
    assert np.abs(motions[:, 2] - 1.0).max() < 0.05 and np.abs(motions[:, 1]).max() < 0.05
    assert np.abs(np.degrees(motions[:, 0]) - 0.5).max() < 0.1
    poses = estimate_poses(detections, len(steps))
    assert np.linalg.norm(poses[-1][[0, 2], 3] - steps[-1][[0, 2], 3]) < 0.5   # after 28 m


def test_no_static_evidence_gives_no_estimate():
    one_car = _boxes(np.arange(10), np.column_stack([np.zeros(10), np.full(10, 20.0)]))
    assert estimate_poses(one_car, 10) is None
    assert estimate_poses(BoxesCam.empty(), 10) is None


def test_the_estimate_follows_the_sample_worlds_true_oxts():
    """Sample 0000 (about ten parked cars in view): the frame-pair translation within 0.1 m
    (median) and 0.2 m (95 %), the yaw within 0.1 / 0.3 degrees of the true oxts."""
    from tracker.sequence import Sequence
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    seq = Sequence(root, "0000", root / "detections" / "sim" / "Car")
    poses = seq.T_world_from_cam
    rel = np.linalg.inv(poses[:-1]) @ poses[1:]
    true = np.column_stack([np.arctan2(rel[:, 0, 2], rel[:, 0, 0]), rel[:, 0, 3], rel[:, 2, 3]])
    motions, _ = estimate_motions(seq.detections.of_class("Car"), seq.num_frames,
                                  EgoMotionConfig())
    error_m = np.linalg.norm(motions[:, 1:] - true[:, 1:], axis=1)
    error_deg = np.degrees(np.abs(motions[:, 0] - true[:, 0]))
    assert np.median(error_m) < 0.1 and np.percentile(error_m, 95) < 0.2
    assert np.median(error_deg) < 0.1 and np.percentile(error_deg, 95) < 0.3


def test_the_tracker_estimates_where_asked_and_only_without_oxts(tmp_path):
    """TrackerConfig.estimate_ego_motion: a sequence without oxts gets estimated poses (close
    to the true ones it lacks), one with oxts keeps them, and without the setting nothing is
    estimated; the setting needs use_ego_motion."""
    import shutil

    from tracker.config import TrackerConfig
    from tracker.costs import SequenceSensors
    from tracker.errors import ConfigError
    from tracker.sequence import Sequence
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    copy = tmp_path / "no_oxts"
    for part in ("calib", "label_02"):
        shutil.copytree(root / "training" / part, copy / "training" / part)
    shutil.copy(root / "training" / "seqmap.txt", copy / "training" / "seqmap.txt")
    dets = root / "detections" / "sim" / "Car"
    with_oxts, without = Sequence(root, "0000", dets), Sequence(copy, "0000", dets)
    on = TrackerConfig(estimate_ego_motion=True)
    assert SequenceSensors.for_tracking(without, TrackerConfig()).T_world_from_cam is None
    assert SequenceSensors.for_tracking(with_oxts, on).T_world_from_cam is \
        with_oxts.T_world_from_cam
    estimated = SequenceSensors.for_tracking(without, on).T_world_from_cam
    true = with_oxts.T_world_from_cam
    last = np.linalg.inv(true[0]) @ true[-1]            # the true last pose from frame 0
    drift = np.linalg.norm(last[[0, 2], 3] - estimated[-1][[0, 2], 3])
    assert estimated.shape == true.shape and drift < 3.0      # over about 75 m driven
    with pytest.raises(ConfigError, match="estimate_ego_motion needs use_ego_motion"):
        TrackerConfig(use_ego_motion=False, estimate_ego_motion=True)
