"""Ego-motion from the detections themselves, for sequences without oxts.

KITTI's tracking detections come without GPS/IMU here (neither ``../shared/kitti`` nor the
held-out split has oxts), so the tracker's constant-velocity residuals and the BEV / frontal
grids live in the moving camera frame. Most scenes hold static objects (parked cars), and
between two frames they all move by the inverse of the camera's motion; moving objects do not
agree on one motion. The estimate:

1. **Per frame pair (t, t+1)**, on the bird's-eye plane (camera x, z; yaw about the camera's y
   axis, the ground normal in KITTI's rectified frame): candidate correspondences are all pairs
   of detections (score >= ``min_score``) within ``gate_m`` of each other once the previous
   frame's motion is applied (a constant-velocity prediction). Each correspondence proposes a
   translation (the yaw kept from the prediction; exhaustive, one-point RANSAC): the one that
   explains the most correspondences within ``inlier_m`` (+ ``inlier_per_m`` per metre of
   range) wins, ties broken by the smaller change from the prediction. Its inliers (each
   detection once) are refitted by least squares (2D Procrustes / Kabsch), the yaw only where
   three or more agree and it changes by at most ``max_yaw_change_rad`` (1.7 degrees a
   frame, 17 degrees a second at 10 Hz).
2. **Frames without evidence** (fewer than ``min_inliers`` agreeing objects: an empty road,
   only moving traffic) keep the motion of their neighbours: the motion is interpolated
   between the frames that have it (constant velocity at the ends, none at all when no frame
   pair has evidence: then the estimate is None).
3. **Smoothing** over the window: a running median of each of (yaw, x, z) over
   ``smooth_frames`` frame pairs, which removes a single wrong consensus (e.g. a platoon of
   cars moving together taken for static objects).

The result is ``T_world_from_cam`` of :class:`tracker.sequence.Sequence` (frame 0 the world),
the same shape the oxts give, and is scored against the sample world's true oxts in the tests
(``tests/tracker/test_egomotion.py``). Measured there (frame-pair translation error, median /
95th percentile): sample 0000 (about ten parked cars in view) 0.04 / 0.09 m, yaw 0.03 /
0.13 degrees; 0001 (five to seven; 19 of 99 frame pairs without evidence) 0.28 / 0.72 m;
0002 (a sparse scene in a turn of up to 3 degrees a frame, three static cars or fewer; 64 of
99 without evidence) 1.1 / 1.7 m: the estimate is only as good as the static objects in view.

**Off in the shipped models** (``TrackerConfig.estimate_ego_motion``; ``python -m tracker.fit
--estimate-ego-motion`` fits with it). On the KITTI train split the estimate in place of the
missing oxts loses with the shipped models unchanged (learned 87.51 -> 86.51 % MOTA, spatial
84.95 -> 82.72 %) and after refitting the spatial model on it (leave-one-sequence-out CV
82.53 % against 84.67 %): PointRCNN's frame-to-frame centre noise is as large as the motion
the estimate removes (docs/experiments.md). A platoon that stays the largest consensus for longer
than the smoothing window is taken for the static world: the estimate is then the motion
relative to it, which is what the tracker saw without any estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam


@dataclass(frozen=True)
class EgoMotionConfig:
    """The estimate's settings (module docstring). Distances in metres per frame pair."""

    min_score: float = 0.0
    gate_m: float = 4.0
    inlier_m: float = 0.5
    inlier_per_m: float = 0.0
    min_inliers: int = 2
    max_yaw_change_rad: float = 0.03
    smooth_frames: int = 9


def rigid_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """(yaw, (2,) t) minimising sum |dst - (R(yaw) src + t)|^2 for (K, 2) points (x, z) with
    K >= 2 (least squares, Kabsch in 2D). Yaw is a rotation about the camera's y axis."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    # Rotation about +y in (x, z): x' = cos x + sin z, z' = -sin x + cos z.
    num = np.sum(a[:, 1] * b[:, 0] - a[:, 0] * b[:, 1])
    den = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    yaw = float(np.arctan2(num, den))
    return yaw, cd - _rotate(src.mean(axis=0)[None], yaw)[0]


def _rotate(points: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * points[:, 0] + s * points[:, 1], -s * points[:, 0] + c * points[:, 1]],
                    axis=1)


def _apply(points: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Points of frame t+1 (x, z) in frame t's camera, for motion (yaw, tx, tz)."""
    return _rotate(points, motion[0]) + motion[1:]


def frame_pair_motion(prev: np.ndarray, curr: np.ndarray, guess: np.ndarray,
                      config: EgoMotionConfig) -> tuple[np.ndarray, int]:
    """(yaw, tx, tz) mapping frame t+1's camera into frame t's, and its inlier count, from the
    (N, 2) and (M, 2) BEV centres of frames t and t+1; ``guess``: the previous motion."""
    predicted = _apply(curr, guess)
    d = np.linalg.norm(prev[:, None, :] - predicted[None, :, :], axis=2)
    i, j = np.nonzero(d <= config.gate_m)
    if len(i) < config.min_inliers:
        return guess, 0
    # Tolerance grows with range: far boxes are placed less precisely.
    tol = config.inlier_m + config.inlier_per_m * np.linalg.norm(prev[i], axis=1)
    # One correspondence proposes a translation (the yaw kept from the guess): every
    # proposal is scored against all correspondences at once.
    proposals = prev[i] - predicted[j]                                  # (K, 2)
    residual = np.linalg.norm(proposals[:, None, :] - proposals[None, :, :], axis=2)
    support = (residual <= tol[None, :]).sum(axis=1)
    change = np.abs(proposals).sum(axis=1)
    best = int(np.lexsort((change, -support))[0])
    motion = guess + np.array([0.0, *proposals[best]])
    inliers = _inliers(prev, curr, i, j, motion, tol)
    if len(inliers) < config.min_inliers:
        return guess, 0
    # Refit on the inliers: the yaw too where enough objects constrain it, within the
    # largest yaw change a car makes in one frame.
    yaw, tx, tz = _fit(curr[j[inliers]], prev[i[inliers]])
    if len(inliers) >= 3 and abs(yaw - guess[0]) <= config.max_yaw_change_rad:
        refined = np.array([yaw, tx, tz])
    else:
        moved = _rotate(curr[j[inliers]], guess[0])
        refined = np.array([guess[0], *(prev[i[inliers]] - moved).mean(axis=0)])
    return refined, len(inliers)


def _fit(src: np.ndarray, dst: np.ndarray) -> tuple[float, float, float]:
    yaw, t = rigid_2d(src, dst)
    return yaw, float(t[0]), float(t[1])


def _inliers(prev, curr, i, j, motion, tol) -> np.ndarray:
    """Indices into (i, j) of correspondences within ``tol`` (per correspondence) under
    ``motion``, each detection used once (closest first)."""
    residual = np.linalg.norm(prev[i] - _apply(curr[j], motion), axis=1)
    order = np.argsort(residual, kind="stable")
    order = order[residual[order] <= tol]
    used_i, used_j, keep = set(), set(), []
    for k in order.tolist():
        if i[k] not in used_i and j[k] not in used_j:
            used_i.add(i[k])
            used_j.add(j[k])
            keep.append(k)
    return np.asarray(keep, dtype=np.int64)


def estimate_motions(detections: BoxesCam, num_frames: int,
                     config: EgoMotionConfig | None = None
                     ) -> tuple[np.ndarray, np.ndarray] | None:
    """((F-1, 3) motions (yaw, tx, tz) of frame t+1's camera in frame t's, (F-1,) inlier
    counts) after filling and smoothing (module docstring); None when no frame pair has
    evidence."""
    config = config or EgoMotionConfig()
    keep = detections.score >= config.min_score
    order = np.argsort(detections.frame[keep], kind="stable")
    frames = detections.frame[keep][order]
    centres = detections.xyz_cam_m[keep][order][:, [0, 2]]
    by_frame = np.split(centres, np.searchsorted(frames, np.arange(1, num_frames)))
    motions = np.zeros((max(num_frames - 1, 0), 3))
    inliers = np.zeros(len(motions), dtype=np.int64)
    guess = np.zeros(3)
    for t in range(len(motions)):
        motion, n = frame_pair_motion(by_frame[t], by_frame[t + 1], guess, config)
        motions[t], inliers[t] = motion, n
        if n:
            guess = motion
    have = inliers >= config.min_inliers
    if not have.any():
        return None
    steps = np.arange(len(motions))
    for k in range(3):       # frames without evidence: their neighbours' motion
        motions[:, k] = np.interp(steps, steps[have], motions[have, k])
    return _running_median(motions, config.smooth_frames), inliers


def _running_median(values: np.ndarray, width: int) -> np.ndarray:
    if width <= 1 or len(values) < 2:
        return values
    half = width // 2
    padded = np.pad(values, ((half, half), (0, 0)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, width, axis=0)
    return np.median(windows, axis=-1)


def motions_to_poses(motions: np.ndarray) -> np.ndarray:
    """(F, 4, 4) ``T_world_from_cam`` (frame 0 the world) from (F-1, 3) frame-pair motions."""
    poses = np.tile(np.eye(4), (len(motions) + 1, 1, 1))
    for t, (yaw, tx, tz) in enumerate(motions):
        c, s = np.cos(yaw), np.sin(yaw)
        step = np.array([[c, 0, s, tx], [0, 1, 0, 0], [-s, 0, c, tz], [0, 0, 0, 1]])
        poses[t + 1] = poses[t] @ step
    return poses


def estimate_poses(detections: BoxesCam, num_frames: int,
                   config: EgoMotionConfig | None = None) -> np.ndarray | None:
    """(F, 4, 4) estimated ``T_world_from_cam`` of a sequence's frames from its detections
    (module docstring), or None when no frame pair holds enough static evidence."""
    estimate = estimate_motions(detections, num_frames, config)
    return None if estimate is None else motions_to_poses(estimate[0])
