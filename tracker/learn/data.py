"""Labelled sequences and the training windows cut from them (numpy; no torch here).

:func:`load_sequences` is the one loader of labelled data: the spatial fit
(:mod:`tracker.fit`), the training (:mod:`tracker.learn.train`) and the matching evaluation
read through it, so they refuse the same inputs (no supervision: :func:`require_supervision`).
A :class:`LabelledSequence` is one sequence's class-filtered, frame-sorted detections with their
ground-truth association (:mod:`tracker.learn.targets`), the network inputs of all its
detections (computed once, as the tracker computes them on a whole-sequence window) and its
sensors. A :class:`TrainingWindow` is ``frames`` consecutive frames of it (windows start every
``stride`` frames) without the devkit-ignored detections, with its graph, link inputs and
y_hat, in one of two link-feature settings, as the tracker's two passes see them:

- ``"none"``: no velocity estimates, links up to ``first_pass_max_gap`` (the first pass);
- ``"gt"``: velocities estimated (:func:`tracker.track.estimate_velocities`) on the
  ground-truth tracks, links up to ``graph.max_gap`` gated on the prediction (the second pass;
  for correctly tracked objects the tracker's first pass gives the same velocities, false
  detections get none);
- ``"tracker"``: the second pass with the velocities a tracker's first pass gives, no labels:
  those of the class's shipped spatial model (:func:`reference_velocities`, once per sequence),
  with the noise, the fragments and the false detections' velocities that a first pass has and
  ground-truth tracks do not.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker.association import match_to_ground_truth
from tracker.boxes import BoxesCam
from tracker.classes import tracked_class
from tracker.config import TrackerConfig
from tracker.costs import SequenceSensors
from tracker.errors import DataError
from tracker.features import link_features
from tracker.graph import DetectionGraph, GraphConfig, build_graph, velocity_in_graph
from tracker.learn.targets import devkit_ignored, ground_truth_assignment, link_labels
from tracker.nets.inputs import DetectionInputs, LinkInputs, detection_inputs, link_inputs
from tracker.sequence import Sequence
from tracker.tracking import Tracker, estimate_velocities

VELOCITY_MODES = ("none", "gt")
#: Every link-feature setting a training window can have (module docstring).
ALL_VELOCITY_MODES = ("none", "gt", "tracker")


@dataclass(frozen=True, eq=False)
class LabelledSequence:
    """One sequence ready for fitting, training or evaluation (module docstring).

    detections: (N,) class-filtered, frame-sorted; gt: all label rows; gt_id, neutral,
    ignored: (N,) association results; inputs: network inputs of all N detections; sensors:
    P2, poses (None without oxts) and image access (None without images or when not wanted).
    """

    name: str
    detections: BoxesCam
    gt: BoxesCam
    num_frames: int
    gt_id: np.ndarray
    neutral: np.ndarray
    ignored: np.ndarray
    inputs: DetectionInputs
    sensors: SequenceSensors
    root: Path
    dets_dir: Path

    @property
    def has_images(self) -> bool:
        return self.inputs.crops is not None


def load_sequences(root: str | Path, dets_dir: str | Path, names: Iterable[str] | None = None,
                   cls: str = "Car", crop_px: int | None = None, use_ego_motion: bool = True,
                   estimate_ego_motion: bool = False, bev: bool = True, frontal: bool = True,
                   context: bool = True) -> list[LabelledSequence]:
    """The labelled sequences that fitting, training and the matching evaluation learn from.

    ``names`` default to every sequence with both labels and detections; crops of ``crop_px``
    where images exist; ``estimate_ego_motion``: poses estimated from the detections where a
    sequence has no oxts (:class:`tracker.config.TrackerConfig`); ``bev`` / ``frontal`` /
    ``context`` False: no BEV / frontal-view grids or context columns (for a model without
    them). DataError (one line naming
    the file) for: a missing detection folder or file, and no supervision
    (:func:`require_supervision`), before any detections are read.
    """
    root, dets_dir = Path(root), Path(dets_dir)
    if not dets_dir.is_dir():
        raise DataError(f"{dets_dir}: detection folder not found")
    if names is None:
        labels = {p.stem for p in (root / "training" / "label_02").glob("*.txt")}
        names = sorted(labels & {p.stem for p in dets_dir.glob("*.txt")})
    sequences = [Sequence(root, name, dets_dir) for name in names]
    if not sequences:
        raise DataError(f"no sequence has both labels under {root} and detections in {dets_dir}")
    for seq in sequences:
        if not seq.detections_path.exists():      # (a folder there: the reader says so)
            raise DataError(f"{seq.detections_path}: detection file not found (sequence "
                            f"{seq.name})")
    require_supervision(sequences, cls)
    out = []
    for seq in sequences:
        dets = seq.detections.of_class(cls)
        dets = dets[np.argsort(dets.frame, kind="stable")]
        gt_id, neutral = match_to_ground_truth(dets, seq.gt, cls)
        ignored = devkit_ignored(dets, seq.gt, gt_id, neutral, seq.num_frames)
        sensors = SequenceSensors.from_sequence(seq, use_ego_motion,
                                                cls if estimate_ego_motion else None)
        inputs = detection_inputs(dets, sensors, crop_px, bev, frontal, context)
        out.append(LabelledSequence(seq.name, dets, seq.gt, seq.num_frames, gt_id, neutral,
                                    ignored, inputs, sensors, root, dets_dir))
    return out


def require_supervision(sequences: list[Sequence], cls: str) -> None:
    """Refuse to learn from sequences without ground truth (DataError naming the label file).

    Refused: a sequence without a label file, one with an empty one (not a single object,
    DontCare included), and sequences none of which labels an object of ``cls`` or its neutral
    class (some may have none: not every sequence shows a cyclist). Without this a fit or a
    training run "succeeds" on nothing: every detection counts as false, the train MOTA of an
    empty ground truth reads 100 %, and the model written tracks nothing.
    """
    known = tracked_class(cls)
    labelled = 0
    for seq in sequences:
        if not seq.sensors["labels"]:
            raise DataError(f"{seq.label_path}: label file not found: sequence {seq.name} has "
                            f"no ground truth to learn from")
        if len(seq.gt) == 0:
            raise DataError(f"{seq.label_path}: no labels: sequence {seq.name} has no ground "
                            f"truth to learn from")
        labelled += int(np.isin(seq.gt.cls, (known.name, *known.neutral)).sum())
    if labelled == 0:
        files = ", ".join(str(seq.label_path) for seq in sequences)
        names = ", ".join(seq.name for seq in sequences)
        raise DataError(f"{files}: no {known.name} labels in sequence(s) {names}: nothing to "
                        f"learn {known.name} tracking from")


@dataclass(frozen=True, eq=False)
class TrainingWindow:
    """One window of a labelled sequence (module docstring).

    rows: (N,) rows of the graph's detections in the sequence's detections; gt_id: (N,);
    y_hat: (3N + L,) int8; det_label: (N,) float32 1 true / 0 false; link_label: (L,) int8
    (:func:`tracker.learn.targets.link_labels`).
    """

    sequence: str
    frames: tuple[int, int]
    velocity: str
    rows: np.ndarray
    graph: DetectionGraph
    detections: DetectionInputs
    links: LinkInputs
    gt_id: np.ndarray
    y_hat: np.ndarray
    det_label: np.ndarray
    link_label: np.ndarray


def window_starts(num_frames: int, frames: int, stride: int) -> list[int]:
    last = max(num_frames - frames, 0)
    starts = list(range(0, last + 1, stride))
    if starts[-1] != last:
        starts.append(last)
    return starts


def first_pass_velocity(seq: LabelledSequence, model, config) -> np.ndarray:
    """(N, 3) the velocity the tracker's final pass gives each detection of ``seq`` with
    ``model`` and ``config`` (a :class:`~tracker.config.TrackerConfig`): its first pass's,
    :meth:`tracker.tracking.Tracker.first_pass_velocities`."""
    tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
    return tracker.first_pass_velocities(seq.detections, seq.num_frames,
                                         seq.sensors.T_world_from_cam, seq.sensors)


def reference_velocities(seq: LabelledSequence, config: TrackerConfig) -> np.ndarray:
    """(N, 3) per detection of ``seq``, world frame (camera without poses): the velocities of
    the first pass of the class's shipped spatial model under ``config``'s settings
    (:meth:`tracker.tracking.Tracker.first_pass_velocities`; NaN where it gives none)."""
    return first_pass_velocity(seq, _shipped_spatial_model(config.cls), config)


@functools.cache
def _shipped_spatial_model(cls: str):
    """The class's shipped spatial cost model, read once per process."""
    from tracker.model_io import default_model_path, load_model

    path = default_model_path(cls, learned=False)
    if path is None:
        raise ValueError(f"velocity mode 'tracker': no shipped spatial model for {cls}")
    return load_model(path)[0]


def make_window(seq: LabelledSequence, first: int, stop: int, velocity: str,
                config: TrackerConfig, tracker_velocity: np.ndarray | None = None
                ) -> TrainingWindow | None:
    """The window of frames [first, stop) (None with fewer than two detections);
    ``tracker_velocity``: mode ``"tracker"``'s velocities of the sequence
    (:func:`reference_velocities`)."""
    frame = seq.detections.frame
    rows = np.flatnonzero((frame >= first) & (frame < stop) & ~seq.ignored)
    if len(rows) < 2:
        return None
    dets = seq.detections[rows]
    poses = seq.sensors.T_world_from_cam
    first_config: GraphConfig = replace(config.graph, max_gap=min(config.first_pass_max_gap,
                                                                  config.graph.max_gap))
    gt_id = seq.gt_id[rows]
    if velocity == "none":
        graph = build_graph(dets, first_config, poses)
        v = None
    elif velocity == "gt":
        base = build_graph(dets, first_config, poses)
        v = estimate_velocities(base.boxes_ref, np.where(gt_id >= 0, gt_id, -1),
                                config.velocity_span)
        graph = build_graph(dets, config.graph, poses, v)
    elif velocity == "tracker":
        # The window graph's reference is its first frame (rows are frame-sorted).
        v = velocity_in_graph(np.asarray(tracker_velocity, np.float64)[rows], poses,
                              int(dets.frame[0]))
        graph = build_graph(dets, config.graph, poses, v)
    else:
        raise ValueError(f"unknown velocity mode {velocity!r} (one of {ALL_VELOCITY_MODES})")
    features = link_features(graph, v)
    return TrainingWindow(
        sequence=seq.name, frames=(first, stop), velocity=velocity, rows=rows, graph=graph,
        detections=seq.inputs.take(rows), links=link_inputs(graph, features, poses),
        gt_id=gt_id, y_hat=ground_truth_assignment(graph, gt_id),
        det_label=(gt_id >= 0).astype(np.float32), link_label=link_labels(graph, gt_id))


def make_windows(sequences: list[LabelledSequence], frames: int, stride: int,
                 config: TrackerConfig, velocity_modes: tuple[str, ...] = VELOCITY_MODES
                 ) -> list[TrainingWindow]:
    """Every window of every sequence in every velocity mode (sequence, start, mode order)."""
    out = []
    for seq in sequences:
        tracker_velocity = reference_velocities(seq, config) if "tracker" in velocity_modes \
            else None
        for first in window_starts(seq.num_frames, frames, stride):
            for mode in velocity_modes:
                w = make_window(seq, first, min(first + frames, seq.num_frames), mode, config,
                                tracker_velocity)
                if w is not None:
                    out.append(w)
    return out


def default_folds(sequences: list[LabelledSequence], k: int) -> list[list[str]]:
    """``k`` folds of sequence names, balanced by frame count (largest first, each to the
    fold with the fewest frames so far; ties to the lower fold)."""
    k = max(1, min(k, len(sequences)))
    folds: list[list[str]] = [[] for _ in range(k)]
    frames = [0] * k
    for seq in sorted(sequences, key=lambda s: (-s.num_frames, s.name)):
        i = int(np.argmin(frames))
        folds[i].append(seq.name)
        frames[i] += seq.num_frames
    return [sorted(f) for f in folds]
