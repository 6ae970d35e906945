"""One sequence's run, prepared once for the replay and the report.

:func:`prepare_run` runs the tracker (or loads saved results), evaluates the tracks against the
ground truth with the devkit's semantics and associates every detection with the label it
shows (:mod:`tracker.association`). Only tables are read; sensors stay on disk.

The checks the replay, the report and the batch make of a user's inputs before any work live
here too, so the three say the same thing: a ``--data`` that does not exist or is not a dataset
root (:func:`check_data_root`), a ``--dets`` or ``--results`` that does not exist or lacks a
sequence's file (:func:`check_detections_folder`, :func:`check_results`), and a run with no
detection (or result) of its class (:func:`check_class_present`), which would otherwise be
scored as every object missed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracker.association import match_to_ground_truth
from tracker.boxes import BoxesCam
from tracker.classes import TRACKED_CLASSES, kitti_class
from tracker.config import TrackerConfig
from tracker.costs import CostModel, SequenceSensors
from tracker.domain import DomainCheck
from tracker.errors import DataError
from tracker.kitti import load_tracking_file
from tracker.metrics import EvalConfig, Evaluation, evaluate
from tracker.model_io import (
    ModelChoice,
    check_model_domain,
    choose_model,
    default_model_path,
    detector_of,
    effective_config,
)
from tracker.outputs import load_manifest, settings_record
from tracker.sequence import Sequence, class_presence
from tracker.tracking import Tracker, TrackingOutput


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
    choice:     which model ran and why (:class:`tracker.model_io.ModelChoice`; None for
                saved results).
    domain:     whether this sequence's detections fit that model
                (:func:`tracker.model_io.check_model_domain`; None for saved results).
    settings:   what made the tracks (:func:`tracker.outputs.settings_record`: model path,
                SHA-256, tracker settings); for saved results their manifest's, None without.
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
    choice: ModelChoice | None = None
    domain: DomainCheck | None = None
    settings: dict | None = None

    def model_record(self) -> dict[str, Any]:
        """What made the tracks, JSON-ready, for the recording and ``metrics.json``:
        ``model_path``, ``model_sha256``, ``tracker`` (:attr:`settings`; None each without),
        ``model_choice`` (:meth:`tracker.model_io.ModelChoice.line`) and ``domain_check``
        (:meth:`tracker.domain.DomainCheck.to_dict`), None for saved results."""
        settings = self.settings or {}
        return {"model_path": settings.get("model_path"),
                "model_sha256": settings.get("model_sha256"),
                "tracker": settings.get("tracker"),
                "model_choice": self.choice.line() if self.choice is not None else None,
                "domain_check": self.domain.to_dict() if self.domain is not None else None}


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


def check_data_root(root: str | Path, option: str = "--data") -> list[str]:
    """The sequences of the dataset root a user named (:func:`tracker.sequence.list_sequences`),
    or a DataError that says what is wrong with the folder itself: no such folder (a typo such
    as ``../shared/kiti``), not a folder, or no ``training/calib/*.txt`` (a KITTI root is the
    folder holding ``training/``; the hint names it when ``training/`` itself was given).

    Without this check a typo reads as an empty dataset ("sequence 0000 not found ...
    available: none"), which sends the user looking for a missing sequence instead of a
    misspelt path.
    """
    from tracker.sequence import list_sequences

    root = Path(root)
    if not root.exists():
        raise DataError(f"{option} {root}: no such folder")
    if not root.is_dir():
        raise DataError(f"{option} {root}: not a folder (expected a dataset root holding "
                        f"training/)")
    available = list_sequences(root)
    if not available:
        hint = (f"; pass {root.parent}, the folder holding training/"
                if root.name in ("training", "testing") else
                " (expected a dataset root holding training/calib, training/label_02, ...)")
        raise DataError(f"{option} {root}: no sequences (no training/calib/*.txt){hint}")
    return available


def check_detections_folder(dets: Path | None, names: list[str], option: str = "--dets"
                            ) -> None:
    """DataError naming ``dets`` (the ``--dets`` a user gave) when it does not exist, or is a
    folder without the detection file ``NAME.txt`` of one of the sequences ``names``. None:
    the data's default folder (:func:`default_detections`), nothing to check."""
    if dets is None:
        return
    dets = Path(dets)
    if not dets.exists():
        raise DataError(f"{option} {dets}: no such folder")
    if dets.is_dir():
        missing = [n for n in names if not (dets / f"{n}.txt").is_file()]
        if missing:
            raise DataError(f"{option} {dets}: no detection file {missing[0]}.txt (sequence "
                            f"{missing[0]})")


def check_class_present(tables: dict[str, BoxesCam], cls: str, where: Path | None,
                        what: str = "detection", option: str = "--dets",
                        counted: tuple[str, ...] | None = None, empty_ok: bool = False
                        ) -> dict[str, int]:
    """Per sequence the number of rows of class ``cls`` in ``tables`` (every row of each
    sequence's detection or result file, as read from ``where``); DataError when the whole run
    has none: :func:`tracker.sequence.class_presence`, the check ``tracker.track`` makes."""
    return class_presence({name: t.class_counts() for name, t in tables.items()}, cls, where,
                          what, option, counted, empty_ok).per_sequence


def check_results(results: Path | None, names: list[str], cls: str,
                  option: str = "--results") -> None:
    """DataError naming ``results`` (saved tracks: a folder of ``NAME.txt`` or one file) when
    it does not exist, lacks the file of one of the sequences ``names``, or holds tracks of
    other classes only.

    The class check applies where no manifest names the run's class (a folder that
    ``tracker.track`` did not write): there :func:`tracker.metrics.io.results_settings` has
    already refused a contradicting ``--cls``. Result rows of the class's neutral neighbour
    count (Car results may say Van, as the evaluation loads them); empty files are no
    contradiction (a run may track nothing).
    """
    if results is None:
        return
    results = Path(results)
    if not results.exists():
        raise DataError(f"{option} {results}: no such file or folder")
    if results.is_dir():
        missing = [n for n in names if not (results / f"{n}.txt").is_file()]
        if missing:
            raise DataError(f"{option} {results}: no result file {missing[0]}.txt (sequence "
                            f"{missing[0]})")
        paths = {n: results / f"{n}.txt" for n in names}
    else:
        paths = {names[0] if len(names) == 1 else results.stem: results}
    folder = results if results.is_dir() else results.parent
    tracked = load_manifest(folder).get("tracker")
    if isinstance(tracked, dict) and isinstance(tracked.get("cls"), str):
        return
    config = eval_config_for(cls)
    check_class_present({n: load_tracking_file(p) for n, p in paths.items()}, cls, results,
                        "result", option,
                        counted=config.loaded_types if config is not None else None,
                        empty_ok=True)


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
    tracking, config, cost_model, choice, domain, settings = (None,) * 6
    if results is not None:
        manifest = load_manifest(results if results.is_dir() else results.parent)
        if manifest:
            settings = {k: manifest.get(k) for k in ("model_path", "model_sha256", "tracker")}
        path = results / f"{seq.name}.txt" if results.is_dir() else results
        tracks = load_tracking_file(path)
        # The result types the evaluation loads for this class (Car also takes Van).
        types = eval_config.loaded_types if eval_config is not None else (name.lower(),)
        tracks = tracks[np.isin(np.char.lower(tracks.cls), types)]
        detections = seq.detections.of_class(name)
    else:
        if model is None and default_model_path(name) is None:
            raise DataError(f"no default cost model for class {name!r}: pass --model PATH")
        # The choice python -m tracker.track makes, and its domain check on this sequence.
        choice = choose_model(name, model, seq.detections.of_class(name),
                              SequenceSensors.from_sequence(seq), detector_of(seq, name))
        config = effective_config(choice, name, {"solver": solver, "window": window,
                                                 "overlap": overlap})
        domain = check_model_domain(choice, name, [seq])
        cost_model = choice.model
        settings = settings_record(choice.path, config)
        tracking = Tracker(cost_model, config).track_sequence(seq)
        tracks, detections = tracking.tracks, tracking.detections
    evaluation = None
    gt_ids = np.full(len(detections), -1, dtype=np.int64)
    if seq.sensors["labels"] and eval_config is not None:
        evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracks}, {seq.name: seq.num_frames},
                              eval_config)
        gt_ids, _ = match_to_ground_truth(detections, seq.gt, name)
    return RunData(seq, name, tracks, detections, tracking, config, evaluation, gt_ids,
                   cost_model, choice, domain, settings)
