"""Automatic tags: every error event of a run (FP, FN, IDS, FRAG) tagged from its conditions.

Rules (thresholds in :class:`AutoTagConfig`, each a command-line flag of ``annotate auto``);
an event gets every tag whose rule holds, and ``other`` when none does:

==========================  ===================================================================
occlusion                   the GT's KITTI occlusion level >= ``occlusion_min`` (2: largely)
truncation                  the GT's truncation >= ``truncation_min`` (fractions, or levels 1-2)
distance                    ground-plane distance >= ``distance_min_m``
lighting                    mean grey level in the image box <= ``dark_max`` (needs image_02)
detector-miss               FN, and no detection the tracker saw overlaps the GT box with 2D
                            IoU >= ``detection_iou`` (needs the run's detections)
detector-false-positive     FP, and its best IoU with any GT box of the frame < ``fp_gt_iou_max``
association                 IDS or FRAG
==========================  ===================================================================

The note says which rule fired with the measured value, and the event's conditions
(:func:`workbench.analysis.conditions.describe_conditions`). Events are keyed by the shared id
(:func:`workbench.analysis.events.event_ids`), as the report's ``errors.csv`` and the replay
key them; the evaluation is :func:`tracker.metrics.evaluate_dirs`, the one ``tracker.evaluate``
runs. :func:`event_tags` is the pure rule table; :func:`auto_annotations` gathers its inputs.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tracker.errors import ConfigError, DataError, check_int
from workbench.annotate.records import Annotation

if TYPE_CHECKING:          # numpy and the evaluation (scipy) are imported when a run is tagged:
    import numpy as np  # the command line builds AutoTagConfig for its --help

    from tracker.metrics import ErrorRecords
    from tracker.sequence import Sequence


@dataclass(frozen=True)
class AutoTagConfig:
    """Thresholds of the rules in the module docstring, each checked against
    :data:`THRESHOLD_RANGES` when built (a NaN threshold would make its rule silently never
    fire; a negative IoU always fire)."""

    occlusion_min: int = 2
    truncation_min: float = 0.3
    distance_min_m: float = 40.0
    dark_max: float = 50.0
    detection_iou: float = 0.5
    fp_gt_iou_max: float = 0.1

    def __post_init__(self) -> None:
        for name, (lo, hi) in THRESHOLD_RANGES.items():
            value = getattr(self, name)
            if name == "occlusion_min":
                check_int(f"field {name}", value)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                    or not math.isfinite(value) or not lo <= value <= hi:
                raise ConfigError(f"field {name}: must be a finite number in [{lo:g}, {hi:g}], "
                                  f"got {value!r}")


#: Inclusive range of each threshold: KITTI occlusion levels 0-3, truncation a fraction or
#: KITTI tracking's levels 0-2, a distance in metres (finite), a grey level 0-255, IoUs 0-1.
THRESHOLD_RANGES = {"occlusion_min": (0, 3), "truncation_min": (0.0, 2.0),
                    "distance_min_m": (0.0, 1e6), "dark_max": (0.0, 255.0),
                    "detection_iou": (0.0, 1.0), "fp_gt_iou_max": (0.0, 1.0)}
#: The ``annotate auto`` option of each threshold: field -> (option, type, meaning).
THRESHOLD_OPTIONS = {
    "occlusion_min": ("--occlusion-min", int, "KITTI occlusion level"),
    "truncation_min": ("--truncation-min", float, "truncation"),
    "distance_min_m": ("--distance-min", float, "metres"),
    "dark_max": ("--dark-max", float, "mean grey level"),
    "detection_iou": ("--det-iou", float, "a GT box with no detection this close is a "
                                          "detector miss"),
    "fp_gt_iou_max": ("--fp-iou-max", float, "an FP this far from every GT box is a detector "
                                            "false positive"),
}


def event_tags(records: ErrorRecords, brightness: np.ndarray, detection_iou: np.ndarray,
               config: AutoTagConfig = AutoTagConfig()) -> list[tuple[int, str, str]]:
    """(row, tag, reason) for every error row of ``records`` (other kinds are skipped).

    ``brightness`` (K,): grey level of the event's image box, NaN without an image;
    ``detection_iou`` (K,): for FN rows the best 2D IoU of a detection with the GT box (NaN
    when the detections are unknown); unused for other kinds.
    """
    import numpy as np

    from workbench.analysis.events import ERROR_KINDS

    out = []
    for i in range(len(records)):
        kind = str(records.kind[i])
        if kind not in ERROR_KINDS:
            continue
        tags = []
        occlusion, truncation = int(records.occlusion[i]), float(records.truncation[i])
        if occlusion >= config.occlusion_min:
            tags.append(("occlusion", f"occlusion {occlusion} >= {config.occlusion_min}"))
        if truncation >= config.truncation_min:
            tags.append(("truncation", f"truncation {truncation:.2f} >= "
                                       f"{config.truncation_min:g}"))
        if records.distance_m[i] >= config.distance_min_m:
            tags.append(("distance", f"distance {records.distance_m[i]:.1f} m >= "
                                     f"{config.distance_min_m:g} m"))
        if np.isfinite(brightness[i]) and brightness[i] <= config.dark_max:
            tags.append(("lighting", f"brightness {brightness[i]:.0f} <= {config.dark_max:g}"))
        if kind == "FN" and np.isfinite(detection_iou[i]) \
                and detection_iou[i] < config.detection_iou:
            tags.append(("detector-miss", f"best detection IoU {detection_iou[i]:.2f} < "
                                          f"{config.detection_iou:g}"))
        if kind == "FP" and records.iou[i] < config.fp_gt_iou_max:
            tags.append(("detector-false-positive", f"best GT IoU {records.iou[i]:.2f} < "
                                                    f"{config.fp_gt_iou_max:g}"))
        if kind in ("IDS", "FRAG"):
            tags.append(("association", f"{kind} event"))
        if not tags:
            tags.append(("other", "no rule matched"))
        out += [(i, tag, reason) for tag, reason in tags]
    return out


@dataclass(frozen=True)
class RunInfo:
    """What a results folder says about its run (``config.json`` of ``tracker.track``)."""

    results: Path
    cls: str
    dets: Path | None
    model: str | None
    min_score: float | None

    @classmethod
    def read(cls, results: Path, cls_name: str | None, dets: Path | None) -> RunInfo:
        from tracker.outputs import load_manifest

        config = load_manifest(results)
        tracker_config = config.get("tracker") or {}
        name = cls_name or tracker_config.get("cls") or "Car"
        if dets is None and config.get("dets"):
            dets = Path(config["dets"])
        return cls(results.resolve(), name, dets.resolve() if dets is not None else None,
                   config.get("model_path"), tracker_config.get("min_score"))


def auto_annotations(data_root: Path, results: Path, config: AutoTagConfig = AutoTagConfig(),
                     cls: str | None = None, dets: Path | None = None,
                     seqs: list[str] | None = None) -> tuple[list[Annotation], list[str], int]:
    """Automatic tags of every error event of the run in ``results``.

    Returns (annotations, the sequences evaluated, the number of error events). ``cls`` and
    ``dets`` default to the run's ``config.json``; ``seqs`` to every sequence with both a
    result file and a label file.
    """
    import numpy as np

    from tracker.geometry import iou_2d
    from tracker.kitti import load_detections
    from tracker.metrics import EvalConfig, evaluate, load_result_dirs
    from tracker.sequence import Sequence
    from workbench.analysis.conditions import describe_conditions
    from workbench.analysis.errors import error_events, event_boxes
    from workbench.analysis.events import event_ids

    root = Path(data_root).expanduser().resolve()
    results = Path(results).expanduser()
    if not results.is_dir():
        raise DataError(f"--results {results}: not a folder of result files")
    run = RunInfo.read(results, cls, dets)
    labelled = {p.stem for p in (root / "training" / "label_02").glob("*.txt")}
    if seqs is None:
        seqs = sorted({p.stem for p in results.glob("*.txt")} & labelled)
        if not seqs:
            raise DataError(f"--results {results}: no result file of a labelled sequence of "
                            f"{root}")
    try:
        eval_config = EvalConfig(cls=run.cls)
    except ValueError as exc:
        raise DataError(f"class {run.cls!r}: {exc}") from None
    gt, tracks, num_frames = load_result_dirs(root, results, seqs)
    evaluation = evaluate(gt, tracks, num_frames, eval_config)
    records = error_events(evaluation.records)
    ids = event_ids(records)
    brightness = np.full(len(records), np.nan)
    detection_iou = np.full(len(records), np.nan)
    for seq in seqs:
        rows = np.nonzero(records.sequence == seq)[0]
        if not len(rows):
            continue
        box2d = event_boxes(records[rows], gt[seq], tracks[seq]).box2d_px
        _brightness(Sequence(root, seq), records.frame[rows], box2d, brightness, rows)
        if run.dets is not None:
            det_file = run.dets / f"{seq}.txt" if run.dets.is_dir() else run.dets
            if det_file.is_file():
                detections = load_detections(det_file)
                keep = detections.is_class(run.cls)
                if run.min_score is not None:
                    keep &= detections.score >= run.min_score
                detections = detections[keep]
                for r, box in zip(rows, box2d, strict=True):
                    if records.kind[r] == "FN":
                        in_frame = detections.box2d_px[detections.frame == records.frame[r]]
                        detection_iou[r] = iou_2d(box[None], in_frame).max(initial=0.0)
    tags = event_tags(records, brightness, detection_iou, config)
    annotations = []
    for i, tag, reason in tags:
        conditions = describe_conditions(int(records.occlusion[i]), float(records.truncation[i]),
                                         float(records.distance_m[i]), float(brightness[i]),
                                         float(records.iou[i]))
        annotations.append(Annotation(
            data_root=str(root), seq=str(records.sequence[i]), frame=int(records.frame[i]),
            target="event", event_id=str(ids[i]), tag=tag, note=f"{reason} | {conditions}",
            source="auto", results=str(run.results), model=run.model,
            dets=str(run.dets) if run.dets is not None else None))
    return annotations, list(seqs), len(records)


def _brightness(sequence: Sequence, frames: np.ndarray, box2d: np.ndarray, out: np.ndarray,
                rows: np.ndarray) -> None:
    """Mean grey level of each event's image box, reading each frame's image once."""
    import cv2
    import numpy as np

    from workbench.analysis.conditions import box_brightness

    for frame in np.unique(frames):
        path = sequence.image_path(int(frame))
        if path is None or not path.is_file():
            continue
        image = sequence.frame(int(frame)).image()
        integral = cv2.integral(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
        here = frames == frame
        out[rows[here]] = box_brightness(integral, box2d[here])
