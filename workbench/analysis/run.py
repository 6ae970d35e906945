"""One sequence's run, prepared once for the replay and the report.

:func:`prepare_run` runs the tracker (or loads saved results), evaluates the tracks against the
ground truth with the devkit's semantics and associates every detection with the label it
shows (:mod:`tracker.association`). Only tables are read; sensors stay on disk.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker.association import match_to_ground_truth
from tracker.boxes import BoxesCam
from tracker.classes import TRACKED_CLASSES, kitti_class
from tracker.costs import CostModel, SequenceSensors
from tracker.errors import DataError
from tracker.kitti import load_tracking_file
from tracker.metrics import EvalConfig, Evaluation, evaluate
from tracker.model_io import choose_model, default_model_path
from tracker.sequence import Sequence
from tracker.track import Tracker, TrackerConfig, TrackingOutput


@dataclass(frozen=True, eq=False)
class RunData:
    """Everything the analysis needs about one sequence's run.

    sequence:   the sequence (sensors read lazily).
    cls:        the tracked class, KITTI spelling.
    tracks:     the tracks (frame-sorted BoxesCam with track ids).
    detections: the class-filtered, frame-sorted detections (what the tracker saw).
    tracking:   the tracker's output with its window records (None for saved ``--results``).
    config:     the tracker settings that ran (None for saved results).
    evaluation: metrics against the ground truth (None without labels of the class).
    detection_gt_id: (N,) GT id each detection matches by 2D IoU >= 0.5, or -1.
    model:      the cost model that ran (None for saved results): blame and margins re-solve
                its windows with it.
    model_note: why the default (learned) model was not used, or None.
    """

    sequence: Sequence
    cls: str
    tracks: BoxesCam
    detections: BoxesCam
    tracking: TrackingOutput | None
    config: TrackerConfig | None
    evaluation: Evaluation | None
    detection_gt_id: np.ndarray
    model: CostModel | None = None
    model_note: str | None = None


#: Detectors whose folders ``ROOT/detections/NAME/CLS`` are found without ``--dets``, in order:
#: the simulated detector of the sample world, then the PointRCNN detections of real KITTI.
DEFAULT_DETECTORS = ("sim", "pointrcnn")


def default_detections(root: Path, cls: str) -> Path | None:
    """``ROOT/detections/{sim,pointrcnn}/CLS``, the first that exists, or None."""
    for detector in DEFAULT_DETECTORS:
        folder = Path(root) / "detections" / detector / cls
        if folder.is_dir():
            return folder
    return None


def eval_config_for(cls: str) -> EvalConfig | None:
    """The devkit evaluation of a class (Car, Pedestrian, Cyclist), None for other classes."""
    return EvalConfig(cls=cls) if cls.lower() in TRACKED_CLASSES else None


def prepare_run(seq: Sequence, cls: str, results: Path | None = None, model: Path | None = None,
                solver: str | None = None, window: int | None = None,
                overlap: int | None = None) -> RunData:
    """Run (or load) the tracker and the evaluation for one sequence.

    ``results``: a folder of saved result files (or one file) to replay instead of tracking.
    ``model``: a model file (default: the class's shipped model). ``solver``, ``window``,
    ``overlap``: override the model's fitted settings (None keeps them, as tracker.track does).
    """
    name = kitti_class(cls)
    if name is None:
        raise DataError(f"unknown class {cls!r}")
    eval_config = eval_config_for(name)
    tracking, config, cost_model, note = None, None, None, None
    if results is not None:
        path = results / f"{seq.name}.txt" if results.is_dir() else results
        tracks = load_tracking_file(path)
        # The result types the evaluation loads for this class (Car also takes Van).
        types = eval_config.loaded_types if eval_config is not None else (name.lower(),)
        tracks = tracks[np.isin(np.char.lower(tracks.cls), types)]
        detections = seq.detections.of_class(name)
    else:
        if model is None and default_model_path(name) is None:
            raise DataError(f"no default cost model for class {name!r}: pass --model PATH")
        choice = choose_model(name, model, seq.detections.of_class(name),
                              SequenceSensors.from_sequence(seq))
        cost_model, fitted, note = choice.model, choice.config, choice.note
        config = fitted if fitted is not None else TrackerConfig()
        overrides = {"solver": solver, "window": window, "overlap": overlap}
        config = replace(config, cls=name,
                         **{k: v for k, v in overrides.items() if v is not None})
        tracking = Tracker(cost_model, config).track_sequence(seq)
        tracks, detections = tracking.tracks, tracking.detections
    evaluation = None
    gt_ids = np.full(len(detections), -1, dtype=np.int64)
    if seq.sensors["labels"] and eval_config is not None:
        evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracks}, {seq.name: seq.num_frames},
                              eval_config)
        gt_ids, _ = match_to_ground_truth(detections, seq.gt, name)
    return RunData(seq, name, tracks, detections, tracking, config, evaluation, gt_ids,
                   cost_model, note)
