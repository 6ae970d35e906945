"""A generated world read back for the detector's fit: its conditions, redrawn detections, records.

The measurement is :mod:`workbench.analysis.detector_records` (one function for any labels and
detections); this module adds what only a generated world has: its per-object conditions
(``sim_truth/00NN.csv``: occluded fraction, LIDAR points, darkness) and lighting
(``scenes.json``), from which the detector can be *redrawn* with candidate parameters without
rendering again (:func:`redetect`: the same random streams as the generator, so the default
parameters reproduce the world's own detection files). :func:`measure_world` gives the records
of a generated world (its detection files, or redrawn), :func:`measure_kitti` the reference's
(PointRCNN on the KITTI train split); :mod:`workbench.sim.detector_fit` fits the detector to
the one on the other.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.calib import load_calib
from tracker.classes import tracked_class
from tracker.geometry import KITTI_IMAGE_WH
from tracker.kitti import load_detections, load_tracking_file
from workbench.analysis.detector_records import DetectionRecords, measure_folder, measure_sequence
from workbench.sim import detector
from workbench.sim.detector import DetectorConfig
from workbench.sim.world import IMU_HEIGHT_M

#: The lighting conditions of ``scenes.json`` that count as daytime (like KITTI's train split).
DAYTIME = ("day", "overcast")
_TRUTH_FLOATS = ("distance_m", "occluded_fraction", "truncation", "luminance", "darkness")
_TRUTH_INTS = ("frame", "track_id", "occlusion", "lidar_points", "detected")


@dataclass(frozen=True, eq=False)
class WorldSequence:
    """One generated sequence with everything the detector needs to be redrawn.

    labels: all label rows (DontCare included), frame-sorted as in the file. objects: the
    non-DontCare rows in the same order, and truth: their ``sim_truth`` columns (name -> (N,)
    array, row i = objects row i). exposure: (F,) camera gain per frame.
    """

    root: Path
    name: str
    seed: int
    lighting: str
    night: bool
    exposure: np.ndarray
    labels: BoxesCam
    objects: BoxesCam
    truth: dict[str, np.ndarray]
    P2: np.ndarray
    T_cam_from_imu: np.ndarray
    n_frames: int

    @property
    def index(self) -> int:
        return int(self.name)


def _read_truth(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out: dict[str, np.ndarray] = {"type": np.array([r["type"] for r in rows], dtype="<U16")}
    for key in _TRUTH_FLOATS:
        out[key] = np.array([float(r[key]) for r in rows], np.float64)
    for key in _TRUTH_INTS:
        out[key] = np.array([int(r[key]) for r in rows], np.int64)
    return out


def load_world(root: str | Path, lightings: Sequence[str] | None = DAYTIME
               ) -> list[WorldSequence]:
    """The sequences of a generated world whose lighting is in ``lightings`` (None: all).

    Raises ValueError when ``sim_truth`` does not line up with the labels (not a generated
    world, or one written by another generator version).
    """
    root = Path(root)
    seed = int(json.loads((root / "generator_config.json").read_text())["seed"])
    scenes = json.loads((root / "scenes.json").read_text())["sequences"]
    out = []
    for entry in scenes:
        if lightings is not None and entry["lighting"] not in lightings:
            continue
        name = entry["sequence"]
        labels = load_tracking_file(root / "training" / "label_02" / f"{name}.txt")
        objects = labels[~labels.is_dontcare]
        truth = _read_truth(root / "sim_truth" / f"{name}.csv")
        if not (np.array_equal(truth["frame"], objects.frame)
                and np.array_equal(truth["track_id"], objects.track_id)):
            raise ValueError(f"{root / 'sim_truth' / name}.csv does not line up with the "
                             f"labels of sequence {name}")
        calib = load_calib(root / "training" / "calib" / f"{name}.txt")
        out.append(WorldSequence(
            root, name, seed, entry["lighting"], entry["lighting"] == "night",
            np.asarray(entry["exposure"], np.float64), labels, objects, truth, calib.P2,
            np.linalg.inv(calib.T_imu_from_cam), int(entry["num_frames"])))
    return out


def _ground_point_cam(T_cam_from_imu: np.ndarray):
    """The generator's ground under the ego (flat, no pitch or roll: the IMU is
    IMU_HEIGHT_M above it), as a function of ego-relative (forward, left) in metres."""
    def ground(forward_m: np.ndarray, left_m: np.ndarray) -> np.ndarray:
        p = np.stack([forward_m, left_m, np.full_like(forward_m, -IMU_HEIGHT_M)], axis=1)
        return p @ T_cam_from_imu[:3, :3].T + T_cam_from_imu[:3, 3]
    return ground


def redetect(seq: WorldSequence, config: DetectorConfig = detector.POINTRCNN_LIKE) -> BoxesCam:
    """All detections of a generated sequence redrawn with ``config`` from its labels and
    conditions, with the generator's random streams (component 3 of
    :func:`workbench.sim.generate._rng`): the generator's own config gives its files back
    (up to the files' rounding)."""
    from workbench.sim.generate import GenerateConfig, _rng

    gen = GenerateConfig(seed=seq.seed)
    ground = _ground_point_cam(seq.T_cam_from_imu)
    t = seq.truth
    bounds = np.searchsorted(seq.objects.frame, np.arange(seq.n_frames + 1))
    parts = []
    for f in range(seq.n_frames):
        rows = slice(bounds[f], bounds[f + 1])
        dets, _ = detector.detect_with_conditions(
            f, seq.objects[rows], t["occluded_fraction"][rows], t["darkness"][rows],
            t["lidar_points"][rows], seq.night, float(seq.exposure[f]), ground, seq.P2,
            KITTI_IMAGE_WH, _rng(gen, seq.index, 3, f), config)
        parts.append(dets)
    return BoxesCam.concatenate(parts)


def measure_world(seqs: Sequence[WorldSequence], cls: str = "Car",
                  config: DetectorConfig | None = None) -> DetectionRecords:
    """Records of ``cls`` on generated sequences: their own detection files
    (``detections/sim/{cls}``) when ``config`` is None, else :func:`redetect` with it."""
    parts = []
    for seq in seqs:
        if config is None:
            dets = load_detections(seq.root / "detections" / "sim" / tracked_class(cls).name
                                   / f"{seq.name}.txt")
        else:
            dets = redetect(seq, config)
        parts.append(measure_sequence(seq.labels, dets, seq.n_frames, seq.P2, cls))
    return DetectionRecords.concatenate(parts)


def measure_kitti(root: str | Path, cls: str = "Car", names: Sequence[str] | None = None,
                  detector_name: str = "pointrcnn") -> DetectionRecords:
    """Records of ``cls`` on the labelled sequences of a KITTI root (default: every sequence
    with a label file; ten on ``../shared/kitti``) with the detections of
    ``root/detections/{detector_name}/{cls}``."""
    root = Path(root)
    if names is None:
        names = sorted(p.stem for p in (root / "training" / "label_02").glob("*.txt"))
    return measure_folder(root, root / "detections" / detector_name / tracked_class(cls).name,
                          names, cls)
