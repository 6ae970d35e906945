"""Fit the spatial cost model and the tracker's output settings on the KITTI train split.

Method (all on the train split; nothing is picked on evaluation data):

1. Ground-truth association (:mod:`tracker.association`): detections matched one-to-one to
   the labels by 2D IoU >= 0.5; a detection matched to a Car is *true*, an unmatched one
   *false*; detections matched to a neutral Van are left out of the fits.
2. Detection model. Logistic regression of "true" on the detection features (score, image
   height, range, image side; :func:`tracker.costs.detection_features`):
   ``theta_det = det_weights . psi + det_bias`` is then the log-odds of a true detection.
3. Link model. Logistic regression of "both ends are the same labelled object" on the link
   features (:class:`tracker.costs.LinkFeatures`) of every candidate link of whole-sequence
   graphs, once without velocities and once with the velocities :func:`estimate_velocities`
   gives on the ground-truth tracks (the tracker's second pass sees tracker velocities, which
   for true tracks are the same). Only links between two true detections count (whether a
   detection is real is the detection model's job), and only links of gap <= 3.
4. A few scalars (detection offset, new/end cost, link scale, gap penalty) and the output
   settings (minimum track length, interpolation across skip links, backward extension of
   track starts, smoothing) are chosen by grid search
   on the devkit's 2D MOTA (tracker.metrics) over the train sequences; leave-one-sequence-out
   cross-validation reports how well that choice generalises: for each held-out sequence, the
   candidate with the best MOTA on the other nine is scored on it, and the held-out counts are
   summed.

The command line is :mod:`tracker.cli.fit`::

    python -m tracker.fit --data ../shared/kitti --dets ../shared/kitti/detections/pointrcnn/Car \\
        --out tracker/models/spatial_car.json
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tracker.association import match_to_ground_truth, require_supervision
from tracker.boxes import BoxesCam
from tracker.costs import SpatialCostModel, detection_features, link_features
from tracker.errors import DataError
from tracker.graph import GraphConfig, build_graph
from tracker.metrics.clear import mota
from tracker.postprocess import postprocess_with
from tracker.track import Tracker, TrackerConfig, estimate_velocities


# ------------------------------------------------------------------------------ logistic
def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-3, iterations: int = 50
                 ) -> tuple[np.ndarray, float]:
    """L2-regularised logistic regression by Newton's method: (weights (F,), bias).

    X: (M, F) features; y: (M,) 0/1 labels. The bias is not regularised.
    """
    X = np.asarray(X, np.float64)
    Xb = np.column_stack([X, np.ones(len(X))])
    beta = np.zeros(Xb.shape[1])
    ridge = np.full(Xb.shape[1], l2 * len(X))
    ridge[-1] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(Xb @ beta)))
        grad = Xb.T @ (p - y) + ridge * beta
        hess = (Xb * (p * (1 - p))[:, None]).T @ Xb + np.diag(ridge) + 1e-9 * np.eye(len(beta))
        step = np.linalg.solve(hess, grad)
        beta -= step
        if np.abs(step).max() < 1e-8:
            break
    return beta[:-1], float(beta[-1])


@dataclass(frozen=True)
class TrainSequence:
    """One train sequence reduced to what fitting needs (class-filtered, frame-sorted)."""

    name: str
    detections: BoxesCam
    gt: BoxesCam
    num_frames: int
    gt_id: np.ndarray           # (N,) matched label id per detection, -1 unmatched
    neutral: np.ndarray         # (N,) matched to a neutral-class label


def load_train(root: str | Path, dets_dir: str | Path, names: Iterable[str] | None = None,
               cls: str = "Car") -> list[TrainSequence]:
    """Sequences with labels and detections, GT-associated (see the module docstring).

    Refuses (DataError) a sequence without labels or detections, and a set of sequences
    without a single label of the class (:func:`tracker.association.require_supervision`).
    """
    from tracker.sequence import Sequence

    root, dets_dir = Path(root), Path(dets_dir)
    if names is None:
        labels = {p.stem for p in (root / "training" / "label_02").glob("*.txt")}
        names = sorted(labels & {p.stem for p in dets_dir.glob("*.txt")})
    sequences = [Sequence(root, name, dets_dir) for name in names]
    for seq in sequences:
        if not seq.detections_path.exists():      # (a folder there: the reader says so)
            raise DataError(f"{seq.detections_path}: detection file not found (sequence "
                            f"{seq.name})")
    if sequences:
        require_supervision(sequences, cls)
    out = []
    for seq in sequences:
        dets = seq.detections.of_class(cls)
        dets = dets[np.argsort(dets.frame, kind="stable")]
        gt_id, neutral = match_to_ground_truth(dets, seq.gt, cls)
        out.append(TrainSequence(seq.name, dets, seq.gt, seq.num_frames, gt_id, neutral))
    if not out:
        raise DataError(f"no sequence has both labels under {root} and detections in {dets_dir}")
    return out


def fit_detection_model(train: list[TrainSequence]) -> tuple[tuple[float, ...], float]:
    """(det_weights, det_bias): logistic regression of detection correctness on
    :func:`tracker.costs.detection_features`."""
    X = np.concatenate([detection_features(t.detections) for t in train])
    true = np.concatenate([t.gt_id >= 0 for t in train])
    use = ~np.concatenate([t.neutral for t in train])
    w, b = fit_logistic(X[use], true[use].astype(float))
    return tuple(float(v) for v in w), b


def link_training_set(train: list[TrainSequence], graph_config: GraphConfig
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(X (M, F), y (M,)) over candidate links between two true detections, with and without
    GT-track velocities. Links touching a false detection are left out: the link model says
    whether two real objects are the same one; whether they are real is the detection model's
    job, so the two terms do not count the same evidence twice."""
    xs, ys = [], []
    for t in train:
        graph = build_graph(t.detections, graph_config)
        both = (t.gt_id[graph.link_src] >= 0) & (t.gt_id[graph.link_dst] >= 0)
        same = (t.gt_id[graph.link_src] == t.gt_id[graph.link_dst])[both]
        labels = np.where(t.gt_id >= 0, t.gt_id, -1)
        velocity = estimate_velocities(graph.boxes_ref, labels)
        for v in (None, velocity):
            xs.append(link_features(graph, v).matrix()[both])
            ys.append(same.astype(float))
    return np.concatenate(xs), np.concatenate(ys)


def fit_cost_model(train: list[TrainSequence], graph_config: GraphConfig,
                   base: SpatialCostModel | None = None) -> SpatialCostModel:
    """Steps 2 and 3 of the module docstring; the tuned scalars are kept from ``base``."""
    base = SpatialCostModel() if base is None else base
    det_weights, det_bias = fit_detection_model(train)
    X, y = link_training_set(train, graph_config)
    weights, bias = fit_logistic(X, y)
    return replace(base, det_weights=det_weights, det_bias=det_bias,
                   link_weights=tuple(float(w) for w in weights), link_bias=bias)


# ---------------------------------------------------------------------------- evaluation
def track_all(train: list[TrainSequence], model: SpatialCostModel, config: TrackerConfig
              ) -> dict[str, BoxesCam]:
    """Raw tracks (no post-processing) per sequence."""
    tracker = Tracker(model, config.without_postprocessing())
    return {t.name: tracker.track_detections(t.detections, t.num_frames).tracks for t in train}


def evaluate_counts(train: list[TrainSequence], tracks: dict[str, BoxesCam],
                    cls: str = "car") -> dict[str, Any]:
    """Per-sequence devkit counts (tracker.metrics ``MotCounts``)."""
    from tracker.metrics import EvalConfig, evaluate

    ev = evaluate({t.name: t.gt for t in train}, tracks, {t.name: t.num_frames for t in train},
                  EvalConfig(cls=cls.lower(), mode="2d"))
    return ev.counts


def mota_of(counts: Iterable[Any]) -> tuple[float, int, int, int, int]:
    """(MOTA, IDS, FP, FN, n_gt) of summed counts (MOTA by :func:`tracker.metrics.mota`)."""
    counts = list(counts)
    fn, fp, ids, n_gt = (sum(getattr(c, k) for c in counts) for k in ("fn", "fp", "ids", "n_gt"))
    return mota(fn, fp, ids, n_gt), ids, fp, fn, n_gt


@dataclass(frozen=True)
class Candidate:
    model: SpatialCostModel
    config: TrackerConfig
    counts: dict[str, Any]

    def mota(self, names: Iterable[str]) -> float:
        return mota_of(self.counts[n] for n in names)[0]


def search(train: list[TrainSequence], model: SpatialCostModel, config: TrackerConfig,
           grid: dict[str, list[Any]], post_grid: dict[str, list[Any]], log=print
           ) -> list[Candidate]:
    """Evaluate every combination of ``grid`` (model / tracker fields) x ``post_grid``."""
    model_fields = set(SpatialCostModel.__dataclass_fields__)
    candidates = []
    keys = list(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        change = dict(zip(keys, values, strict=True))
        m = replace(model, **{k: v for k, v in change.items() if k in model_fields})
        c = replace(config, **{k: v for k, v in change.items() if k not in model_fields})
        raw = track_all(train, m, c)
        frames = {t.name: t.num_frames for t in train}
        for post in itertools.product(*post_grid.values()):
            pchange = dict(zip(post_grid, post, strict=True))
            pc = replace(c, **pchange)
            tracks = {n: postprocess_with(b, pc, frames[n]) for n, b in raw.items()}
            cand = Candidate(m, pc, evaluate_counts(train, tracks, config.cls))
            candidates.append(cand)
            mota, ids, fp, fn, _ = mota_of(cand.counts.values())
            log(f"  {change} {pchange}: MOTA {100 * mota:.2f} IDS {ids} FP {fp} FN {fn}")
    return candidates


def cross_validate(candidates: list[Candidate], names: list[str]) -> dict[str, Any]:
    """Leave-one-sequence-out: pick on the other sequences, score on the held-out one."""
    held_out, picks = [], {}
    for name in names:
        others = [n for n in names if n != name]
        best = max(candidates, key=lambda c: c.mota(others))
        held_out.append(best.counts[name])
        picks[name] = candidates.index(best)
    mota, ids, fp, fn, n_gt = mota_of(held_out)
    return {"mota": mota, "ids": ids, "fp": fp, "fn": fn, "n_gt": n_gt, "picks": picks}


DEFAULT_MAX_GAP = 8
#: Links of at most this gap train the link model: longer skip links are rare among true links
#: and plentiful among wrong ones, and fitting on them too made the train MOTA 2 points worse;
#: longer links are governed by the extra_gap feature and the tuned gap penalty.
LINK_FIT_MAX_GAP = 3
GRID: dict[str, list[Any]] = {
    "link_scale": [0.4, 0.5, 0.6],
    "det_offset": [-0.5, -0.25, 0.0],
    "new_end_cost": [1.5, 2.0, 2.5],
    "gap_penalty": [0.5],
    "first_pass_max_gap": [DEFAULT_MAX_GAP],
    "velocity_span": [2, 4],
}
POST_GRID: dict[str, list[Any]] = {
    "min_track_length": [1, 3], "interpolate_max_gap": [DEFAULT_MAX_GAP],
    "min_track_score": [-1e9], "extend_start_frames": [0, 1, 2], "smooth_frames": [0, 1],
}
QUICK_GRID: dict[str, list[Any]] = {"link_scale": [0.5], "gap_penalty": [0.5]}
QUICK_POST_GRID: dict[str, list[Any]] = {"min_track_length": [1], "interpolate_max_gap": [0, 8],
                                         "min_track_score": [-1e9], "extend_start_frames": [0]}


if __name__ == "__main__":      # python -m tracker.fit: the command is tracker.cli.fit
    from tracker.cli.fit import main

    sys.exit(main())
