"""The output post-processing settings of a model, chosen on labelled sequences (numpy only).

One grid and one search serve both fits: the spatial model's (:mod:`tracker.learn.spatial_fit`)
and the learned model's (:mod:`tracker.learn.train`). The sequences are tracked once without
post-processing; every combination of :data:`OUTPUT_GRID` then post-processes those raw tracks
(:func:`tracker.postprocess.postprocess_tracks`) and is counted per sequence by the devkit
(2D). The choice is the candidate with the best MOTA of the summed counts; of equally good
ones the first in grid order (itertools.product over the keys as listed), so the simpler
settings win a tie. Gaps are always filled up to the graph's longest link
(``postprocess.interpolate_max_gap = graph.max_gap``; every CV fold chose that when 0 and 4
were on offer too), and the remaining post-processing setting, ``min_track_score``, keeps its
given value.

Counting each candidate per sequence lets a caller choose on any subset of the sequences
without tracking again (the spatial fit's leave-one-sequence-out selection does).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from tracker.boxes import BoxesCam
from tracker.config import TrackerConfig
from tracker.costs import CostModel
from tracker.learn.data import LabelledSequence
from tracker.learn.evaluate import sequence_counts, summarise, track_sequences
from tracker.metrics.clear import MotCounts
from tracker.postprocess import postprocess_tracks

#: Post-processing settings searched (:class:`tracker.postprocess.PostprocessConfig` fields):
#: 2 x 3 x 2 = 12 candidates, about
#: 0.1 s each on the 10 KITTI train sequences (post-processing and counting, no tracking).
#: Smoothing stops at 1 frame: 2 was never the best on the Car train split (spatial or learned
#: model), and offered to the spatial fit it raised the train MOTA of Pedestrian (44.55 ->
#: 45.01 %) but lowered its leave-one-sequence-out MOTA (39.33 -> 38.58 %; Cyclist 52.05 ->
#: 51.66 %): a choice that does not carry over to unseen sequences.
OUTPUT_GRID: dict[str, tuple[int, ...]] = {
    "min_track_length": (1, 3),
    "extend_start_frames": (0, 1, 2),
    "smooth_frames": (0, 1),
}


@dataclass(frozen=True, eq=False)
class ScoredSettings:
    """Tracker settings and the devkit counts (2D) of their tracks, per sequence name."""

    tracker: TrackerConfig
    counts: dict[str, MotCounts]

    def mota(self, names: Iterable[str] | None = None) -> float:
        """MOTA (a fraction; -inf without GT) of the summed counts of ``names`` (default all)."""
        names = self.counts if names is None else names
        return summarise(self.counts[n] for n in names)["mota"]


def output_candidates(tracker: TrackerConfig) -> list[TrackerConfig]:
    """``tracker`` with every combination of :data:`OUTPUT_GRID`, gaps filled up to
    ``tracker.graph.max_gap``; in grid order (module docstring)."""
    filled = replace(tracker.postprocess, interpolate_max_gap=tracker.graph.max_gap)
    keys = list(OUTPUT_GRID)
    return [replace(tracker, postprocess=replace(filled, **dict(zip(keys, values, strict=True))))
            for values in itertools.product(*(OUTPUT_GRID[k] for k in keys))]


def score_output_settings(sequences: Sequence[LabelledSequence], raw: dict[str, BoxesCam],
                          tracker: TrackerConfig) -> list[ScoredSettings]:
    """Every :func:`output_candidates` of ``tracker`` applied to ``raw`` (the tracks of each
    sequence, by name, without post-processing) and counted per sequence; grid order."""
    frames = {s.name: s.num_frames for s in sequences}
    out = []
    for candidate in output_candidates(tracker):
        tracks = {n: postprocess_tracks(raw[n], candidate.postprocess, frames[n]) for n in frames}
        out.append(ScoredSettings(candidate, sequence_counts(sequences, tracks, tracker.cls)))
    return out


def best_index(scored: Sequence[ScoredSettings], names: Iterable[str] | None = None) -> int:
    """Index of the first of the best MOTA over ``names`` (default: every sequence)."""
    names = None if names is None else list(names)
    return int(np.argmax([s.mota(names) for s in scored]))


def choose_output_settings(model: CostModel, sequences: Sequence[LabelledSequence],
                           tracker: TrackerConfig) -> TrackerConfig:
    """``tracker`` with the output settings best on ``sequences`` (module docstring): tracked
    once with ``model`` without post-processing, then every candidate scored."""
    raw = track_sequences(model, sequences, tracker.without_postprocessing())
    scored = score_output_settings(sequences, raw, tracker)
    return scored[best_index(scored)].tracker
