"""Fit the spatial cost model and the tracker's settings on labelled KITTI sequences.

Method (all on the train split; nothing is picked on evaluation data). The data, the counting
and the output-settings search are those of the learned model's training
(:mod:`tracker.learn`): one stack for both.

1. Data and ground-truth association: :func:`tracker.learn.data.load_sequences` (detections
   matched one-to-one to the labels by 2D IoU >= 0.5, :mod:`tracker.association`; a detection
   matched to a Car is *true*, an unmatched one *false*; detections matched to a neutral Van
   are left out of the fits). Sequences without supervision are refused there.
2. Detection model. Logistic regression of "true" on the detection features (score, image
   height, range, image side; :func:`tracker.features.detection_features`):
   ``theta_det = det_weights . psi + det_bias`` is then the log-odds of a true detection.
3. Link model. Logistic regression of "both ends are the same labelled object" on the link
   features (:class:`tracker.features.LinkFeatures`) of every candidate link of whole-sequence
   graphs (ego-motion compensated where the sequence has poses, as the tracker builds them),
   once without velocities and once with the velocities :func:`estimate_velocities` gives on
   the ground-truth tracks (the tracker's second pass sees tracker velocities, which for true
   tracks are the same). Only links between two true detections count (whether a detection is
   real is the detection model's job), and only links of gap <= :data:`LINK_FIT_MAX_GAP`.
4. Search. Every combination of :data:`GRID` (a few model scalars: detection offset, new/end
   cost, link scale, gap penalty; and the velocity span of the tracker's second pass) tracks
   the sequences once without post-processing; every output setting of the shared search
   (:data:`tracker.learn.output_settings.OUTPUT_GRID`: minimum track length, backward
   extension of track starts, smoothing; gaps filled up to the graph's longest link) is then
   counted per sequence. The fitted model is the candidate (``GRID`` x ``OUTPUT_GRID``) with
   the best devkit MOTA (2D, :mod:`tracker.metrics`) over all sequences, the first of equals in
   grid order.
5. :func:`cross_validate_choice` reports how well that *choice* generalises: for each
   held-out sequence, the candidate best on the others is scored on it, and the held-out
   counts are summed. Only the choice is validated: the two regressions of steps 2 and 3
   (15 weights) are fitted once, on all sequences. The learned model's cross-validation
   (:func:`tracker.learn.cv.cross_validate`) has the other job: it trains one model per fold.
6. :func:`cross_validate_fit` (``tracker.fit --cv K``) validates the whole fit on the learned
   model's folds (:func:`tracker.learn.data.default_folds`): per fold, steps 2-4 on the other
   folds' sequences only, then the chosen model tracks the held-out sequences, whose counts
   are summed: the figure to compare with the learned model's cross-validated MOTA.

The command line is :mod:`tracker.cli.fit`::

    python -m tracker.fit --data ../shared/kitti --dets ../shared/kitti/detections/pointrcnn/Car \\
        --out runs/spatial_car.json
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tracker.config import TrackerConfig
from tracker.costs import SpatialCostModel
from tracker.features import detection_features, link_features
from tracker.graph import GraphConfig, build_graph
from tracker.learn.data import LabelledSequence
from tracker.learn.evaluate import sequence_counts, summarise, track_sequences
from tracker.learn.output_settings import ScoredSettings, best_index, score_output_settings
from tracker.tracking import estimate_velocities

#: The fitted tracker's longest link in frames (both passes); gaps are filled up to it.
DEFAULT_MAX_GAP = 8
#: Links of at most this gap train the link model: longer skip links are rare among true links
#: and plentiful among wrong ones, and fitting on them too made the train MOTA 2 points worse;
#: longer links are governed by the extra_gap feature and the tuned gap penalty.
LINK_FIT_MAX_GAP = 3
#: Cost-model scalars (:class:`SpatialCostModel` fields) and tracker settings searched; each
#: combination tracks every sequence once (54 of them: about 2 s each on the train split).
GRID: dict[str, list[Any]] = {
    "link_scale": [0.4, 0.5, 0.6],
    "det_offset": [-0.5, -0.25, 0.0],
    "new_end_cost": [1.5, 2.0, 2.5],
    "gap_penalty": [0.5],
    "first_pass_max_gap": [DEFAULT_MAX_GAP],
    "velocity_span": [2, 4],
}
#: ``--quick``: one combination (smoke tests).
QUICK_GRID: dict[str, list[Any]] = {"link_scale": [0.5], "gap_penalty": [0.5]}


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


def fit_detection_model(sequences: Sequence[LabelledSequence]
                        ) -> tuple[tuple[float, ...], float]:
    """(det_weights, det_bias): logistic regression of detection correctness on
    :func:`tracker.features.detection_features` (neutral-matched detections left out)."""
    X = np.concatenate([detection_features(s.detections) for s in sequences])
    true = np.concatenate([s.gt_id >= 0 for s in sequences])
    use = ~np.concatenate([s.neutral for s in sequences])
    w, b = fit_logistic(X[use], true[use].astype(float))
    return tuple(float(v) for v in w), b


def link_training_set(sequences: Sequence[LabelledSequence], graph_config: GraphConfig
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(X (M, F), y (M,)) over candidate links between two true detections, with and without
    GT-track velocities. Links touching a false detection are left out: the link model says
    whether two real objects are the same one; whether they are real is the detection model's
    job, so the two terms do not count the same evidence twice."""
    xs, ys = [], []
    for s in sequences:
        graph = build_graph(s.detections, graph_config, s.sensors.T_world_from_cam)
        both = (s.gt_id[graph.link_src] >= 0) & (s.gt_id[graph.link_dst] >= 0)
        same = (s.gt_id[graph.link_src] == s.gt_id[graph.link_dst])[both]
        velocity = estimate_velocities(graph.boxes_ref, s.gt_id)
        for v in (None, velocity):
            xs.append(link_features(graph, v).matrix()[both])
            ys.append(same.astype(float))
    return np.concatenate(xs), np.concatenate(ys)


def fit_cost_model(sequences: Sequence[LabelledSequence], graph_config: GraphConfig,
                   base: SpatialCostModel | None = None) -> SpatialCostModel:
    """Steps 2 and 3 of the module docstring; the tuned scalars are kept from ``base``."""
    base = SpatialCostModel() if base is None else base
    det_weights, det_bias = fit_detection_model(sequences)
    X, y = link_training_set(sequences, graph_config)
    weights, bias = fit_logistic(X, y)
    return replace(base, det_weights=det_weights, det_bias=det_bias,
                   link_weights=tuple(float(w) for w in weights), link_bias=bias)


# -------------------------------------------------------------------------------- search
@dataclass(frozen=True, eq=False)
class Candidate(ScoredSettings):
    """One point of the search: the cost model, the tracker settings and the per-sequence
    devkit counts of its tracks."""

    model: SpatialCostModel


def search(sequences: Sequence[LabelledSequence], model: SpatialCostModel,
           config: TrackerConfig, grid: dict[str, list[Any]],
           progress: Callable[[int, int], None] | None = None) -> list[Candidate]:
    """Every combination of ``grid`` (model or tracker fields) x every output setting
    (:func:`tracker.learn.output_settings.score_output_settings`), in grid order (module
    docstring, step 4). ``progress(done, total)`` is called after each ``grid`` combination."""
    model_fields = set(SpatialCostModel.__dataclass_fields__)
    keys = list(grid)
    combinations = list(itertools.product(*(grid[k] for k in keys)))
    candidates = []
    for done, values in enumerate(combinations, start=1):
        change = dict(zip(keys, values, strict=True))
        m = replace(model, **{k: v for k, v in change.items() if k in model_fields})
        c = replace(config, **{k: v for k, v in change.items() if k not in model_fields})
        raw = track_sequences(m, sequences, c.without_postprocessing())
        candidates += [Candidate(s.tracker, s.counts, m)
                       for s in score_output_settings(sequences, raw, c)]
        if progress is not None:
            progress(done, len(combinations))
    return candidates


def cross_validate_choice(candidates: Sequence[ScoredSettings], names: Sequence[str]
                          ) -> dict[str, Any]:
    """Leave-one-sequence-out validation of choosing among fixed ``candidates`` (nothing is
    trained per fold): for each name, the candidate best on the other names
    (:func:`best_index`) is scored on it.

    Returns :func:`tracker.learn.evaluate.summarise` of the summed held-out counts, plus
    ``picks``: {held-out name: index of the candidate chosen without it}.
    """
    held_out, picks = [], {}
    for name in names:
        picks[name] = best_index(candidates, [n for n in names if n != name])
        held_out.append(candidates[picks[name]].counts[name])
    return {**summarise(held_out), "picks": picks}


def cross_validate_fit(sequences: Sequence[LabelledSequence], folds: Sequence[Sequence[str]],
                       config: TrackerConfig, grid: dict[str, list[Any]],
                       progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Step 6 of the module docstring: the whole fit validated on ``folds`` (lists of sequence
    names). Returns :func:`tracker.learn.evaluate.summarise` of the summed held-out counts,
    plus ``folds`` (the names) and ``per_fold`` (each fold's summary). ``progress(done,
    total)`` counts grid combinations over all folds."""
    per_fold, held_counts = [], []
    total = len(folds) * math.prod(len(values) for values in grid.values())
    for i, held_names in enumerate(folds):
        rest = [s for s in sequences if s.name not in held_names]
        held = [s for s in sequences if s.name in held_names]
        model = fit_cost_model(rest, replace(config.graph, max_gap=LINK_FIT_MAX_GAP))
        done = i * total // len(folds)
        candidates = search(rest, model, config, grid, progress=None if progress is None
                            else lambda k, _, done=done: progress(done + k, total))
        best = candidates[best_index(candidates)]
        counts = sequence_counts(held, track_sequences(best.model, held, best.tracker),
                                 config.cls)
        per_fold.append(summarise(counts.values()))
        held_counts += list(counts.values())
    return {**summarise(held_counts), "folds": [list(f) for f in folds], "per_fold": per_fold}
