"""The output-settings search both fits use (tracker.learn.output_settings)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from tracker.config import TrackerConfig
from tracker.graph import GraphConfig
from tracker.learn.output_settings import (
    OUTPUT_GRID,
    ScoredSettings,
    best_index,
    choose_output_settings,
    output_candidates,
)
from tracker.metrics.clear import MotCounts
from tracker.postprocess import PostprocessConfig


def counts(fn: int, n_gt: int = 100) -> MotCounts:
    return MotCounts(tp=n_gt - fn, tp_ignored=0, fp=0, fp_ignored=0, fn=fn, fn_ignored=0,
                     ids=0, frag=0, n_gt=n_gt, n_frames=10, n_mt=0, n_pt=0, n_ml=0,
                     n_trajectories=1, n_trajectories_ignored=0,
                     motp_terms=np.ones(n_gt - fn), modp_terms=np.ones(10))


def test_candidates_are_the_grid_with_gaps_filled_up_to_the_longest_link():
    base = TrackerConfig(graph=GraphConfig(max_gap=5), velocity_span=4,
                         postprocess=PostprocessConfig(min_track_score=-3.0))
    candidates = output_candidates(base)
    keys = list(OUTPUT_GRID)
    assert [tuple(getattr(c.postprocess, k) for k in keys) for c in candidates] == \
        list(itertools.product(*OUTPUT_GRID.values()))
    for c in candidates:       # only the searched settings and the gap filling change
        assert c.postprocess.interpolate_max_gap == 5
        assert c.postprocess.min_track_score == -3.0
        assert replace(c, postprocess=base.postprocess) == base


def test_best_index_takes_the_first_of_the_best_on_the_names_asked():
    grid = [ScoredSettings(TrackerConfig(), {"a": counts(a), "b": counts(b)})
            for a, b in ((10, 0), (0, 10), (0, 5), (5, 0))]
    assert best_index(grid) == 2                      # 5 FN in all; tie with 3: first wins
    assert best_index(grid, ["a"]) == 1               # 0 FN on a: 1 and 2 tie, 1 first
    assert best_index(grid, ["b"]) == 0


@pytest.mark.slow
def test_the_choice_is_the_best_of_the_grid_tracked_independently(kitti_root):
    """choose_output_settings post-processes one raw tracking per candidate; here every
    candidate's full settings track the sequences (Tracker.track_sequence, as the command
    does) and the devkit scores them: the choice is the first of the best."""
    from tracker.learn.data import load_sequences
    from tracker.metrics import EvalConfig, evaluate
    from tracker.model_io import load_model
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker

    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    names = ["0003", "0017"]
    model, shipped = load_model("tracker/models/spatial_car.json")
    base = shipped.without_postprocessing()
    chosen = choose_output_settings(model, load_sequences(kitti_root, dets, names), base)
    seqs = [Sequence(kitti_root, n, dets) for n in names]

    def mota(config: TrackerConfig) -> float:
        tracker = Tracker(model, config)
        return evaluate({s.name: s.gt for s in seqs},
                        {s.name: tracker.track_sequence(s).tracks for s in seqs},
                        {s.name: s.num_frames for s in seqs}, EvalConfig(cls="car")).total.mota

    scores = [mota(c) for c in output_candidates(base)]
    assert len(set(scores)) > 1                       # the grid matters on these sequences
    assert chosen == output_candidates(base)[scores.index(max(scores))]
    assert chosen.postprocess.interpolate_max_gap == shipped.graph.max_gap
