"""A simulated 3D detector that behaves like PointRCNN on KITTI where the scene is like KITTI.

Per labelled object (Car, Van as Car, Pedestrian, Cyclist; never Truck or DontCare) the detector
decides whether it is found, how good its box is and what score it gets, from the object's
conditions: ground-plane distance ``d`` (m), occluded fraction ``occ`` (of its silhouette, as
the camera sees it), truncated fraction ``trunc`` (of its projected box outside the image),
``dark`` (:func:`darkness`: how poorly it is lit and exposed) and its LIDAR points ``pts``.
Every parameter is per class (:class:`ClassModel`); :data:`POINTRCNN_LIKE`, the default, was
fitted to PointRCNN's detections on the ten KITTI train sequences of ``../shared/kitti`` by
:func:`workbench.sim.detector_fit.fit_detector` (command and residuals in that module), on the
daytime sequences of a generated world (seed 11, not the sample's)::

    P(detect) = sigmoid(base - difficulty)
    difficulty = far (d - 30)+ + farther (d - 50)+ + occlusion occ^occlusion_power
                 + truncation (trunc - 0.5)+ + DARK_WEIGHT dark
                 + POINTS_WEIGHT (1 - log10(1 + pts))+

A visible car is found 99 % of the time within 30 m, 96 % at 45 m and 58 % at 70 m
(PointRCNN: 99-100 %, 98 % and 59 % by distance bin); a largely occluded one (occluded
fraction 0.7, KITTI level 2) 93 % at 25 m and 89 % at 35 m (PointRCNN 87 % and 81 %). The
points term only matters below 9 LIDAR points (an object the LIDAR does not see), so the
detector hardly depends on the world's LIDAR density. Pedestrians and cyclists fall off much
sooner (PointRCNN finds half of the pedestrians at 20-30 m, a third of the cyclists at
30-40 m); with a tenth of KITTI's cars to fit to, their shape terms are fixed (no
``farther``, ``occlusion_power`` 1; :data:`workbench.sim.detector_fit.SPARSE_FIXED`). Van labels
are detected with the car model (PointRCNN's Car detections match 1430 of KITTI's 2001 van
labels; the devkit ignores them, so this is not fitted).

Score (a logit, as PointRCNN's): independent of the detection draw, normal with mean
``score_near - score_per_m (d - 20)+ + score_flatten_per_m (d - 50)+ - score_occlusion occ
- score_truncation (trunc - 0.5)+ - DARK_SCORE dark`` and standard deviation ``score_sd +
score_sd_per_m d``, truncated to ``[SCORE_MIN, SCORE_MAX]``: PointRCNN's released detections
start at -0.85 (its score threshold) and end near 16.4. Near cars score about 12.8, cars at
60-80 m about 2 (PointRCNN: 12.2 at 10-20 m, 2.1 at 60-80 m); occlusion lowers the score by up
to 4.8 points.

Box noise (detection minus label), growing with distance and occlusion as PointRCNN's: the
BEV centre moves by a normal error of ``lateral_sigma_m + lateral_sigma_per_m (d - 20)+ +
lateral_sigma_occlusion_m occ`` across the viewing ray and ``depth_factor`` times that along
it, and a share ``tail_prob`` of the boxes has :data:`TAIL_SCALE` times that (PointRCNN's
errors have heavier tails than a normal: 90th percentile 2.5x the median); the height 0.3x;
sizes by a log-normal factor and the yaw by a normal error, both growing beyond 20 m as the
centre's (``size_sigma*``, ``yaw_sigma*``), plus a half-turn flip with probability
``flip_prob + flip_prob_per_m (d - 35)+ + flip_prob_occlusion occ``. Median centre error: 7 cm
within 20 m, about 20 cm at 60-80 m (PointRCNN 7 and 24 cm); size 3-6 %, yaw 0.01-0.04 rad.

Duplicates (a second 3D box on a found object, ``duplicate_prob``; PointRCNN's NMS leaves
almost none: 7 on 15,538 true positives) and false positives (Poisson, ``false_positives_per_
frame`` per class, on the ground ``fp_range_m`` ahead, scores Weibull above SCORE_MIN with
``fp_score_scale`` and ``fp_score_shape``, median 0.4 as PointRCNN's) complete a frame. A
false box within reach of a labelled object (the circles around the two footprints overlap)
is dropped, as PointRCNN's NMS would; the rate is fitted after that, to PointRCNN's 2.0
background boxes per frame.

Deliberate deviations from PointRCNN (not fitted, the sample's failure modes; KITTI's train
split has no night to fit them to):

- darkness: ``DARK_WEIGHT`` 2.5 on the detection logit (a near car in the dark, darkness 0.8,
  is missed about 7 times as often as a lit one), ``DARK_SCORE`` 4 points off the score and
  ``DARK_NOISE_M`` 0.15 m more centre noise. A LIDAR detector does not see light, but the
  sample's night is there to show a camera-dependent failure;
- night doubles the false positives, an over-exposed frame (exposure > 1.5) multiplies them by
  2.5 (the exposure jump);
- objects with fewer than 9 LIDAR points (``POINTS_WEIGHT``) are harder, so a world rendered at
  a low ``--lidar-density`` loses its farthest and most occluded objects;
- the occlusion level 3 of the generated labels means *fully hidden* (no camera ray sees it),
  KITTI's means *unknown* (PointRCNN finds 69 % of those); a hidden object is found 2-5 %
  of the time (when the LIDAR, 0.8 m higher, still sees it).

Random numbers: the objects draw one fixed block (:data:`_UNIFORMS` uniforms and
:data:`_NORMALS` normals per object, in label order) from a stream of their own and the false
positives draw from a separate one (both spawned from the frame's generator), so no outcome (a
miss, a duplicate, a parameter change) shifts any other object's draws; a refit on the same
conditions (:mod:`workbench.sim.detector_fit`) sees the same noise for every candidate parameter
set.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.special import ndtr, ndtri

from tracker.boxes import BoxesCam
from tracker.geometry import footprint_radius_m, project_boxes_to_image

DETECTED_CLASSES = {"Car": "Car", "Van": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist"}
_PRIOR_HWL = {"Car": (1.52, 1.65, 4.0), "Pedestrian": (1.75, 0.62, 0.8),
              "Cyclist": (1.73, 0.6, 1.75)}

#: PointRCNN's released score range on the KITTI train split (its threshold is -0.85).
SCORE_MIN = -0.85
SCORE_MAX = 16.5
#: Knees of the distance terms (m): detection (30, 50), score (20, 50), box noise (20),
#: flips (35). PointRCNN's errors and scores hardly change within 20 m.
FAR_KNEE_M = (30.0, 50.0)
SCORE_KNEE_M = (20.0, 50.0)
NOISE_KNEE_M = 20.0
FLIP_KNEE_M = 35.0
#: Deliberate deviations (module docstring): darkness and LIDAR points.
DARK_WEIGHT = 2.5
DARK_SCORE = 4.0
DARK_NOISE_M = 0.15
POINTS_WEIGHT = 1.5
#: Noise multiplier of the heavy-tailed share of boxes.
TAIL_SCALE = 3.0
NIGHT_FP_FACTOR = 2.0
OVEREXPOSED_FP_FACTOR = 2.5


@dataclass(frozen=True)
class ClassModel:
    """The detector's parameters for one class (formulas in the module docstring; distances in
    m, angles in rad, scores in logit units, probabilities per object, rates per frame)."""

    base: float
    far: float
    farther: float
    occlusion: float
    occlusion_power: float
    truncation: float
    score_near: float
    score_per_m: float
    score_flatten_per_m: float
    score_occlusion: float
    score_truncation: float
    score_sd: float
    score_sd_per_m: float
    lateral_sigma_m: float
    lateral_sigma_per_m: float
    lateral_sigma_occlusion_m: float
    depth_factor: float
    tail_prob: float
    size_sigma: float
    size_sigma_per_m: float
    size_sigma_occlusion: float
    yaw_sigma_rad: float
    yaw_sigma_per_m: float
    yaw_sigma_occlusion: float
    flip_prob: float
    flip_prob_per_m: float
    flip_prob_occlusion: float
    duplicate_prob: float
    false_positives_per_frame: float
    fp_score_scale: float
    fp_score_shape: float
    fp_range_m: tuple[float, float]

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Fitted to PointRCNN on KITTI (see the module docstring and workbench.sim.detector_fit).
POINTRCNN_CAR = ClassModel(
    base=4.64, far=0.1008, farther=0.01447, occlusion=3.382, occlusion_power=1.373,
    truncation=6.042, score_near=12.82, score_per_m=0.2538, score_flatten_per_m=0.07303,
    score_occlusion=4.797, score_truncation=8.01, score_sd=1.723, score_sd_per_m=0.01068,
    lateral_sigma_m=0.0415, lateral_sigma_per_m=0.002077, lateral_sigma_occlusion_m=0.01895,
    depth_factor=1.679, tail_prob=0.1174, size_sigma=0.04007, size_sigma_per_m=0.0008759,
    size_sigma_occlusion=0.01053, yaw_sigma_rad=0.01283, yaw_sigma_per_m=0.001064,
    yaw_sigma_occlusion=0.009554, flip_prob=0.005707, flip_prob_per_m=0.003293,
    flip_prob_occlusion=0.03748, duplicate_prob=0.0004505, false_positives_per_frame=2.633,
    fp_score_scale=1.721, fp_score_shape=1.084, fp_range_m=(17.67, 66.46))
POINTRCNN_PEDESTRIAN = ClassModel(
    base=1.681, far=0.1517, farther=0.0, occlusion=2.718, occlusion_power=1.0, truncation=0.0,
    score_near=4.42, score_per_m=0.2824, score_flatten_per_m=0.0, score_occlusion=2.563,
    score_truncation=0.7215, score_sd=0.9147, score_sd_per_m=0.0, lateral_sigma_m=0.03453,
    lateral_sigma_per_m=0.0006575, lateral_sigma_occlusion_m=0.02718, depth_factor=1.61,
    tail_prob=0.1568, size_sigma=0.1966, size_sigma_per_m=0.0003624,
    size_sigma_occlusion=0.0005758, yaw_sigma_rad=0.1043, yaw_sigma_per_m=0.00618,
    yaw_sigma_occlusion=0.1606, flip_prob=0.01386, flip_prob_per_m=0.003292,
    flip_prob_occlusion=0.3819, duplicate_prob=0.005525, false_positives_per_frame=1.306,
    fp_score_scale=1.205, fp_score_shape=1.082, fp_range_m=(6.76, 43.86))
POINTRCNN_CYCLIST = ClassModel(
    base=3.518, far=0.708, farther=0.0, occlusion=6.048, occlusion_power=1.0, truncation=0.0,
    score_near=6.776, score_per_m=0.6558, score_flatten_per_m=0.0, score_occlusion=6.757,
    score_truncation=3.435, score_sd=1.266, score_sd_per_m=0.0, lateral_sigma_m=0.03063,
    lateral_sigma_per_m=0.00432, lateral_sigma_occlusion_m=0.05294, depth_factor=1.253,
    tail_prob=0.06258, size_sigma=0.1391, size_sigma_per_m=0.006997,
    size_sigma_occlusion=0.0005758, yaw_sigma_rad=0.057, yaw_sigma_per_m=0.001694,
    yaw_sigma_occlusion=0.1125, flip_prob=0.0, flip_prob_per_m=0.003292, flip_prob_occlusion=0.0,
    duplicate_prob=0.0, false_positives_per_frame=0.4477, fp_score_scale=1.215,
    fp_score_shape=0.9986, fp_range_m=(15.16, 67.97))


@dataclass(frozen=True)
class DetectorConfig:
    """The per-class models of the detector (Van labels are detected with the Car model)."""

    car: ClassModel = POINTRCNN_CAR
    pedestrian: ClassModel = POINTRCNN_PEDESTRIAN
    cyclist: ClassModel = POINTRCNN_CYCLIST

    @property
    def classes(self) -> tuple[str, ...]:
        return ("Car", "Pedestrian", "Cyclist")

    def model(self, cls: str) -> ClassModel:
        return getattr(self, cls.lower())

    def with_model(self, cls: str, model: ClassModel) -> DetectorConfig:
        return replace(self, **{cls.lower(): model})


POINTRCNN_LIKE = DetectorConfig()
#: Logit of P(detect) of an easy object per detected class (see :func:`difficulty`).
_BASE = {c: POINTRCNN_LIKE.model(c).base for c in POINTRCNN_LIKE.classes}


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


def _param(cls: np.ndarray, config: DetectorConfig, name: str, missing: float = np.nan
           ) -> np.ndarray:
    """(N,) parameter ``name`` of each row's class model (``missing`` for undetected classes)."""
    values = np.array([getattr(config.model(c), name) for c in config.classes] + [missing])
    return values[_class_index(cls, config)]


def _class_index(cls: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """(N,) index of each row's class in ``config.classes`` (its length for other classes)."""
    cls = np.asarray(cls)
    out = np.full(cls.shape, len(config.classes), np.int64)
    for k, c in enumerate(config.classes):
        out[cls == c] = k
    return out


def difficulty(distance_m: np.ndarray, occluded_fraction: np.ndarray, dark: np.ndarray,
               truncation: np.ndarray, lidar_points: np.ndarray, cls: str | np.ndarray = "Car",
               config: DetectorConfig = POINTRCNN_LIKE) -> np.ndarray:
    """(N,) detection difficulty (module docstring): ``P(detect) = sigmoid(base - difficulty)``.

    Conditions as (N,) arrays (distance m, fractions in [0, 1], points count); ``cls`` a
    detected class name (``DETECTED_CLASSES`` values) or (N,) of them.
    """
    d = np.asarray(distance_m, np.float64)
    cls = np.broadcast_to(np.asarray(cls), d.shape)
    occ = np.clip(np.nan_to_num(np.asarray(occluded_fraction, np.float64), nan=1.0), 0, 1)
    p = {name: _param(cls, config, name) for name in
         ("far", "farther", "occlusion", "occlusion_power", "truncation")}
    return (p["far"] * np.clip(d - FAR_KNEE_M[0], 0, None)
            + p["farther"] * np.clip(d - FAR_KNEE_M[1], 0, None)
            + p["occlusion"] * occ ** p["occlusion_power"]
            + p["truncation"] * np.clip(np.asarray(truncation, np.float64) - 0.5, 0, None)
            + DARK_WEIGHT * np.asarray(dark, np.float64)
            + POINTS_WEIGHT * np.clip(1.0 - np.log10(1.0 + np.asarray(lidar_points, float)),
                                      0, None))


def detection_probability(distance_m, occluded_fraction, dark, truncation, lidar_points,
                          cls, config: DetectorConfig = POINTRCNN_LIKE) -> np.ndarray:
    """(N,) P(detect); 0 for rows whose class is not detected (``cls`` "")."""
    cls = np.broadcast_to(np.asarray(cls), np.shape(distance_m))
    z = _param(cls, config, "base", -np.inf) - difficulty(
        distance_m, occluded_fraction, dark, truncation, lidar_points, cls, config)
    with np.errstate(over="ignore", invalid="ignore"):
        return np.nan_to_num(1.0 / (1.0 + np.exp(-z)), nan=0.0)


def score_mean_sd(distance_m, occluded_fraction, dark, truncation, cls,
                  config: DetectorConfig = POINTRCNN_LIKE) -> tuple[np.ndarray, np.ndarray]:
    """(N,) mean and (N,) standard deviation of a true detection's score before truncation to
    [SCORE_MIN, SCORE_MAX] (module docstring)."""
    d = np.asarray(distance_m, np.float64)
    cls = np.broadcast_to(np.asarray(cls), d.shape)
    occ = np.clip(np.nan_to_num(np.asarray(occluded_fraction, np.float64), nan=1.0), 0, 1)
    p = {name: _param(cls, config, name, 0.0) for name in
         ("score_near", "score_per_m", "score_flatten_per_m", "score_occlusion",
          "score_truncation", "score_sd", "score_sd_per_m")}
    mean = (p["score_near"] - p["score_per_m"] * np.clip(d - SCORE_KNEE_M[0], 0, None)
            + p["score_flatten_per_m"] * np.clip(d - SCORE_KNEE_M[1], 0, None)
            - p["score_occlusion"] * occ
            - p["score_truncation"] * np.clip(np.asarray(truncation, float) - 0.5, 0, None)
            - DARK_SCORE * np.asarray(dark, np.float64))
    return mean, np.maximum(p["score_sd"] + p["score_sd_per_m"] * d, 0.05)


@dataclass(frozen=True, eq=False)
class BoxNoise:
    """Per object (N,): the standard deviations of a true detection's box noise (module
    docstring) before the heavy tail: ``lateral_m`` across the viewing ray (``depth_factor``
    times that along it, 0.3 times that in height), ``size`` of the log size factors, ``yaw_rad``;
    ``tail_prob`` of :data:`TAIL_SCALE` times the centre noise and ``flip_prob`` of a half
    turn."""

    lateral_m: np.ndarray
    depth_factor: np.ndarray
    tail_prob: np.ndarray
    size: np.ndarray
    yaw_rad: np.ndarray
    flip_prob: np.ndarray


def box_noise(distance_m, occluded_fraction, dark, cls,
              config: DetectorConfig = POINTRCNN_LIKE) -> BoxNoise:
    """The box noise of objects at ``distance_m`` with their occluded fraction, darkness and
    detected class (N,) each (0 for rows whose class is not detected)."""
    d = np.asarray(distance_m, np.float64)
    cls = np.broadcast_to(np.asarray(cls), d.shape)
    occ = np.clip(np.nan_to_num(np.asarray(occluded_fraction, np.float64), nan=1.0), 0, 1)
    index = _class_index(cls, config)

    def param(name: str) -> np.ndarray:
        values = np.array([getattr(config.model(c), name) for c in config.classes] + [0.0])
        return values[index]

    beyond = np.clip(d - NOISE_KNEE_M, 0, None)
    return BoxNoise(
        lateral_m=(param("lateral_sigma_m") + param("lateral_sigma_per_m") * beyond
                   + param("lateral_sigma_occlusion_m") * occ
                   + DARK_NOISE_M * np.asarray(dark, np.float64)),
        depth_factor=param("depth_factor"), tail_prob=param("tail_prob"),
        size=np.maximum(param("size_sigma") + param("size_sigma_per_m") * beyond
                        + param("size_sigma_occlusion") * occ, 0.0),
        yaw_rad=np.maximum(param("yaw_sigma_rad") + param("yaw_sigma_per_m") * beyond
                           + param("yaw_sigma_occlusion") * occ, 0.0),
        flip_prob=np.clip(param("flip_prob") + param("flip_prob_per_m")
                          * np.clip(d - FLIP_KNEE_M, 0, None)
                          + param("flip_prob_occlusion") * occ, 0.0, 1.0))


def truncated_normal(mean: np.ndarray, sd: np.ndarray, u: np.ndarray,
                     lo: float = SCORE_MIN, hi: float = SCORE_MAX) -> np.ndarray:
    """(N,) draws of normals truncated to [lo, hi] by the inverse CDF of uniforms ``u``."""
    a, b = ndtr((lo - mean) / sd), ndtr((hi - mean) / sd)
    q = np.clip(a + u * (b - a), 1e-12, 1 - 1e-12)
    return np.clip(mean + sd * ndtri(q), lo, hi)


def _alpha(boxes_xyz: np.ndarray, ry: np.ndarray) -> np.ndarray:
    a = ry - np.arctan2(boxes_xyz[:, 0], boxes_xyz[:, 2])
    return np.arctan2(np.sin(a), np.cos(a))


#: Columns of each object's random block (fixed, whatever the outcomes).
_UNIFORMS = ("detect", "score", "flip", "tail", "duplicate", "duplicate_score")
_NORMALS = ("depth", "lateral", "height", "size_h", "size_w", "size_l", "yaw", "dup_x", "dup_z")


def detect(frame: int, labels: BoxesCam, occluded_fraction: np.ndarray,
           exposure_level: np.ndarray,
           lidar_points: np.ndarray, night: bool, exposure: float, noise_sigma: float,
           ground_point_cam, P2: np.ndarray, image_wh: tuple[int, int],
           rng: np.random.Generator, config: DetectorConfig = POINTRCNN_LIKE
           ) -> tuple[BoxesCam, np.ndarray]:
    """Detections of ``frame``.

    ``labels`` are the frame's object rows (no DontCare); ``occluded_fraction``,
    ``exposure_level`` (see :func:`darkness`), ``lidar_points`` (N,) per label row.
    ``ground_point_cam(forward_m, left_m)`` maps ego-relative ground positions to the camera
    frame (for false positives). Returns the detections (random
    order is avoided: true positives in label order, then duplicates, then false positives) and
    (N,) bool ``detected`` per label row.
    """
    return detect_with_conditions(
        frame, labels, occluded_fraction, darkness(exposure_level, noise_sigma), lidar_points,
        night, exposure, ground_point_cam, P2, image_wh, rng, config)


def detect_with_conditions(frame: int, labels: BoxesCam, occluded_fraction: np.ndarray,
                           dark: np.ndarray, lidar_points: np.ndarray, night: bool,
                           exposure: float, ground_point_cam: Callable, P2: np.ndarray,
                           image_wh: tuple[int, int], rng: np.random.Generator,
                           config: DetectorConfig = POINTRCNN_LIKE
                           ) -> tuple[BoxesCam, np.ndarray]:
    """:func:`detect` with the darkness of each object given (what ``sim_truth`` records), so
    that a generated world's detections can be redrawn from its labels and conditions alone
    (:mod:`workbench.sim.calibration`); the same ``rng`` gives the same detections."""
    n = len(labels)
    objects_rng, fp_rng = rng.spawn(2)
    # One fixed block of draws per object (in label order), so streams never shift with
    # outcomes or parameters.
    u = dict(zip(_UNIFORMS, objects_rng.random((len(_UNIFORMS), n)), strict=True))
    z = dict(zip(_NORMALS, objects_rng.standard_normal((len(_NORMALS), n)), strict=True))
    cls = np.array([DETECTED_CLASSES.get(c, "") for c in labels.cls], dtype="<U16")
    occ = np.clip(np.nan_to_num(occluded_fraction, nan=1.0), 0.0, 1.0)
    dark = np.asarray(dark, np.float64)
    dist = labels.distance_m
    trunc = labels.truncation
    p_detect = detection_probability(dist, occ, dark, trunc, lidar_points, cls, config)
    detected = (u["detect"] < p_detect) & (cls != "")

    noise = box_noise(dist, occ, dark, cls, config)
    sigma = np.where(u["tail"] < noise.tail_prob, TAIL_SCALE, 1.0) * noise.lateral_m
    xyz = labels.xyz_cam_m.copy()
    ray = xyz[:, [0, 2]] / np.maximum(np.linalg.norm(xyz[:, [0, 2]], axis=1), 1e-6)[:, None]
    normal = np.stack([-ray[:, 1], ray[:, 0]], axis=1)
    offset = (ray * (noise.depth_factor * sigma * z["depth"])[:, None]
              + normal * (sigma * z["lateral"])[:, None])
    xyz[:, [0, 2]] += offset
    xyz[:, 1] += 0.3 * sigma * z["height"]
    hwl = labels.hwl_m * np.exp(noise.size[:, None]
                                * np.stack([z["size_h"], z["size_w"], z["size_l"]], axis=1))
    flip = u["flip"] < noise.flip_prob
    ry = labels.rotation_y_rad + noise.yaw_rad * z["yaw"] + np.pi * flip
    ry = np.arctan2(np.sin(ry), np.cos(ry))
    mean, sd = score_mean_sd(dist, occ, dark, trunc, cls, config)
    score = truncated_normal(mean, sd, u["score"])
    tp = BoxesCam.create(xyz_cam_m=xyz, hwl_m=hwl, rotation_y_rad=ry, frame=labels.frame,
                         cls_name=np.where(cls == "", "Car", cls),
                         alpha_rad=_alpha(xyz, ry), score=score)

    dup = detected & (u["duplicate"] < _param(cls, config, "duplicate_prob", 0.0))
    dup_boxes = tp[dup]
    if len(dup_boxes):
        moved = dup_boxes.xyz_cam_m.copy()
        moved[:, 0] += 0.5 * z["dup_x"][dup]
        moved[:, 2] += 0.5 * z["dup_z"][dup]
        # A duplicate scores about 4 below its object's box (few in PointRCNN to fit it to).
        dup_score = truncated_normal(score[dup] - 4.0, np.full(len(dup_boxes), 1.0),
                                     u["duplicate_score"][dup])
        dup_boxes = dup_boxes.replace(xyz_cam_m=moved, score=dup_score,
                                      alpha_rad=_alpha(moved, dup_boxes.rotation_y_rad))

    fps = _false_positives(frame, night, exposure, ground_point_cam, fp_rng, config)
    if len(fps) and n:
        # PointRCNN's false positives are not on objects (its NMS keeps one box per object:
        # 7 3D duplicates on the KITTI train split): a false box that could touch a labelled
        # object (the circles around the two footprints overlap) is dropped.
        gap = np.linalg.norm(fps.xyz_cam_m[:, None, [0, 2]] - labels.xyz_cam_m[None, :, [0, 2]],
                             axis=-1)
        reach = footprint_radius_m(fps)[:, None] + footprint_radius_m(labels)[None, :]
        fps = fps[~(gap < reach).any(axis=1)]
    detections = BoxesCam.concatenate([tp[detected], dup_boxes, fps])
    if len(detections):
        box2d, visible = project_boxes_to_image(detections, P2, image_wh)
        detections = detections.replace(box2d_px=box2d)[visible]
    return detections, detected


def _false_positives(frame: int, night: bool, exposure: float, ground_point_cam: Callable,
                     rng: np.random.Generator, config: DetectorConfig) -> BoxesCam:
    """False positives on the ground ahead, per class from its own stream: a Poisson count
    (more at night and when over-exposed), a distance ``fp_range_m`` ahead within the camera's
    view, a prior-sized box facing any way, a Weibull score above :data:`SCORE_MIN`."""
    factor = (NIGHT_FP_FACTOR if night else 1.0) * (OVEREXPOSED_FP_FACTOR if exposure > 1.5
                                                      else 1.0)
    columns: dict[str, list[np.ndarray]] = {k: [] for k in ("cls", "xyz", "hwl", "ry", "score")}
    for c, stream in zip(config.classes, rng.spawn(len(config.classes)), strict=True):
        m = config.model(c)
        count = int(stream.poisson(m.false_positives_per_frame * factor))
        forward = stream.uniform(*m.fp_range_m, count)
        left = forward * np.tan(stream.uniform(-0.6, 0.6, count))
        columns["cls"].append(np.full(count, c, dtype="<U16"))
        columns["hwl"].append(np.asarray(_PRIOR_HWL[c]) * np.exp(stream.normal(0.0, 0.08,
                                                                               (count, 3))))
        columns["xyz"].append(np.asarray(ground_point_cam(forward, left)).reshape(-1, 3))
        columns["ry"].append(stream.uniform(-np.pi, np.pi, count))
        columns["score"].append(SCORE_MIN + m.fp_score_scale * (
            -np.log1p(-stream.random(count))) ** (1.0 / m.fp_score_shape))
    xyz, ry = np.concatenate(columns["xyz"]), np.concatenate(columns["ry"])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.concatenate(columns["hwl"]),
                           rotation_y_rad=ry, frame=frame, cls_name=np.concatenate(columns["cls"]),
                           alpha_rad=_alpha(xyz, ry),
                           score=np.minimum(np.concatenate(columns["score"]), SCORE_MAX))
