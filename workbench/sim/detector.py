"""A simulated 3D detector (PointRCNN-like output) whose errors follow the scene's conditions.

Per labelled object (Car, Van as Car, Pedestrian, Cyclist; never Truck or DontCare) a
*difficulty* combines distance beyond 20 m, the occluded fraction, darkness or overexposure of the
object (its light and the camera's exposure, not its paint), truncation and how few LIDAR points
hit it::

    difficulty = 0.05 (d - 20)+ + 3.5 occ^1.3 + 2.5 dark + 1.5 (trunc - 0.3)+
                 + 0.8 (2 - log10(1 + pts))+
    P(detect) = sigmoid(base - difficulty)        base 4.5 (Car), 3.2 (Pedestrian, Cyclist)

A detection's position noise (sigma 0.05 m + 0.006 m per m of distance + 0.4 m x occ + 0.15 m x
dark, 1.5x along the viewing ray), size noise and yaw noise (with occasional 180 degree flips)
grow with the same conditions. Its score is an unnormalised logit in about [-3, 10] that falls
with the box error and the difficulty, so that higher scores mean more likely correct. False
positives (a Poisson number per frame, more at night and when over-exposed) and duplicates have
low scores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import project_boxes_to_image

DETECTED_CLASSES = {"Car": "Car", "Van": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist"}
_BASE = {"Car": 4.5, "Pedestrian": 3.2, "Cyclist": 3.2}
_PRIOR_HWL = {"Car": (1.52, 1.65, 4.0), "Pedestrian": (1.75, 0.62, 0.8),
              "Cyclist": (1.73, 0.6, 1.75)}


@dataclass(frozen=True)
class DetectorConfig:
    """False-positive rate per frame (day; doubled at night) and duplicate probability."""

    false_positives_per_frame: float = 0.6
    duplicate_prob: float = 0.04


def darkness(exposure_level: np.ndarray, noise_sigma: float = 2.0) -> np.ndarray:
    """(N,) in [0, 1]: how poorly an object is lit and exposed, from the tone-mapped level a
    mid-grey surface gets on its pixels (:attr:`RenderOutput.actor_exposure`; 0.55-0.75 by
    day, about 0.2 at night): dark below 0.45, washed out above 0.85, worse with more sensor
    noise (8-bit sigma beyond the daytime 2); 1 = unseen. Paint colour plays no part (a black
    car by day is not dark)."""
    lum = np.nan_to_num(exposure_level, nan=0.0)
    dark = np.clip((0.45 - lum) / 0.35, 0.0, 1.0)
    over = np.clip((lum - 0.85) / 0.1, 0.0, 1.0)
    return np.clip(np.maximum(dark, over) + 0.04 * max(noise_sigma - 2.0, 0.0), 0.0, 1.0)


def difficulty(distance_m: np.ndarray, occluded_fraction: np.ndarray, dark: np.ndarray,
               truncation: np.ndarray, lidar_points: np.ndarray) -> np.ndarray:
    """(N,) detection difficulty (see the module docstring)."""
    return (0.05 * np.clip(distance_m - 20.0, 0, None)
            + 3.5 * np.clip(occluded_fraction, 0, 1) ** 1.3 + 2.5 * dark
            + 1.5 * np.clip(truncation - 0.3, 0, None)
            + 0.8 * np.clip(2.0 - np.log10(1.0 + lidar_points), 0, None))


def _alpha(boxes_xyz: np.ndarray, ry: np.ndarray) -> np.ndarray:
    a = ry - np.arctan2(boxes_xyz[:, 0], boxes_xyz[:, 2])
    return np.arctan2(np.sin(a), np.cos(a))


def detect(frame: int, labels: BoxesCam, occluded_fraction: np.ndarray,
           exposure_level: np.ndarray,
           lidar_points: np.ndarray, night: bool, exposure: float, noise_sigma: float,
           ground_point_cam, P2: np.ndarray, image_wh: tuple[int, int],
           rng: np.random.Generator, config: DetectorConfig = DetectorConfig()
           ) -> tuple[BoxesCam, np.ndarray]:
    """Detections of ``frame``.

    ``labels`` are the frame's object rows (no DontCare); ``occluded_fraction``,
    ``exposure_level`` (see :func:`darkness`), ``lidar_points`` (N,) per label row.
    ``ground_point_cam(forward_m, left_m)`` maps ego-relative ground positions to the camera
    frame (for false positives). Returns the detections (random
    order is avoided: true positives in label order, then duplicates, then false positives) and
    (N,) bool ``detected`` per label row.
    """
    n = len(labels)
    # Draw a fixed number of random numbers per object so streams do not shift with outcomes.
    u_detect = rng.random(n)
    noise = rng.standard_normal((n, 8))
    u_flip = rng.random(n)
    u_dup = rng.random(n)
    score_noise = rng.standard_normal(n)
    cls = np.array([DETECTED_CLASSES.get(c, "") for c in labels.cls])
    dark = darkness(exposure_level, noise_sigma)
    occ = np.nan_to_num(occluded_fraction, nan=1.0)
    diff = difficulty(labels.distance_m, occ, dark, labels.truncation, lidar_points)
    base = np.array([_BASE.get(c, -np.inf) for c in cls])
    p_detect = 1.0 / (1.0 + np.exp(-(base - diff)))
    detected = (u_detect < p_detect) & (cls != "")

    dist = labels.distance_m
    sigma = 0.05 + 0.006 * dist + 0.4 * occ + 0.15 * dark
    xyz = labels.xyz_cam_m.copy()
    ray = xyz[:, [0, 2]] / np.maximum(np.linalg.norm(xyz[:, [0, 2]], axis=1), 1e-6)[:, None]
    normal = np.stack([-ray[:, 1], ray[:, 0]], axis=1)
    offset = (ray * (1.5 * sigma * noise[:, 0])[:, None]
              + normal * (sigma * noise[:, 1])[:, None])
    xyz[:, [0, 2]] += offset
    xyz[:, 1] += 0.3 * sigma * noise[:, 2]
    size_sigma = 0.03 + 0.08 * occ + 0.002 * dist
    hwl = labels.hwl_m * np.exp(size_sigma[:, None] * noise[:, 3:6])
    yaw_sigma = 0.03 + 0.25 * occ + 0.003 * dist + 0.1 * dark
    ry = labels.rotation_y_rad + yaw_sigma * noise[:, 6]
    ry = ry + np.pi * (u_flip < 0.03 + 0.1 * occ)
    ry = np.arctan2(np.sin(ry), np.cos(ry))
    error_m = np.linalg.norm(offset, axis=1)
    quality = np.exp(-0.5 * (error_m / (0.25 + 0.1 * labels.hwl_m[:, 2])) ** 2)
    score = -1.5 + 9.0 * quality - 0.9 * diff + 0.8 * score_noise
    tp = BoxesCam.create(xyz_cam_m=xyz, hwl_m=hwl, rotation_y_rad=ry, frame=labels.frame,
                         cls_name=np.where(cls == "", "Car", cls),
                         alpha_rad=_alpha(xyz, ry), score=np.clip(score, -3.0, 10.0))
    keep = detected
    dup = detected & (u_dup < config.duplicate_prob)
    dup_boxes = tp[dup]
    if len(dup_boxes):
        shift = rng.normal(0.0, 0.5, (len(dup_boxes), 2))
        moved = dup_boxes.xyz_cam_m.copy()
        moved[:, [0, 2]] += shift
        dup_boxes = dup_boxes.replace(xyz_cam_m=moved,
                                      score=np.clip(dup_boxes.score - 4.0, -3.0, 10.0))

    # False positives on the ground in front of the ego.
    rate = config.false_positives_per_frame * (2.0 if night else 1.0) * (
        1.0 + 1.5 * (exposure > 1.5))
    count = int(rng.poisson(rate))
    forward = rng.uniform(6.0, 60.0, count)
    left = forward * np.tan(rng.uniform(-0.6, 0.6, count))
    fp_cls = rng.choice(["Car", "Pedestrian", "Cyclist"], count, p=[0.7, 0.2, 0.1])
    prior = np.array([_PRIOR_HWL[c] for c in fp_cls]).reshape(-1, 3)
    fp_hwl = prior * np.exp(rng.normal(0.0, 0.08, (count, 3)))
    fp_xyz = ground_point_cam(forward, left).reshape(-1, 3)
    fp_ry = rng.uniform(-np.pi, np.pi, count)
    fp_score = np.clip(rng.normal(-0.5, 1.3, count), -3.0, 10.0)
    fps = BoxesCam.create(xyz_cam_m=fp_xyz, hwl_m=fp_hwl, rotation_y_rad=fp_ry,
                          frame=frame, cls_name=fp_cls,
                          alpha_rad=_alpha(fp_xyz, fp_ry), score=fp_score)
    detections = BoxesCam.concatenate([tp[keep], dup_boxes, fps])
    if len(detections):
        box2d, visible = project_boxes_to_image(detections, P2, image_wh)
        detections = detections.replace(box2d_px=box2d)[visible]
    return detections, detected
