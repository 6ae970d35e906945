"""The spatial fit: its search, leave-one-sequence-out selection and the fitting command."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from tracker.cli.fit import main
from tracker.config import TrackerConfig
from tracker.costs import SpatialCostModel
from tracker.graph import GraphConfig
from tracker.learn.output_settings import OUTPUT_GRID, ScoredSettings
from tracker.learn.spatial_fit import QUICK_GRID, cross_validate_choice, search
from tracker.metrics.clear import MotCounts
from tracker.model_io import load_model

N_OUTPUT = math.prod(len(v) for v in OUTPUT_GRID.values())      # candidates per setting


def counts(fn: int, fp: int = 0, ids: int = 0, n_gt: int = 100) -> MotCounts:
    """Devkit counts of a sequence with ``n_gt`` GT boxes over 10 frames, all matches IoU 1."""
    return MotCounts(tp=n_gt - fn, tp_ignored=0, fp=fp, fp_ignored=0, fn=fn, fn_ignored=0,
                     ids=ids, frag=0, n_gt=n_gt, n_frames=10, n_mt=0, n_pt=0, n_ml=0,
                     n_trajectories=1, n_trajectories_ignored=0,
                     motp_terms=np.ones(n_gt - fn), modp_terms=np.ones(10))


def scored(**per_sequence: MotCounts) -> ScoredSettings:
    return ScoredSettings(TrackerConfig(), per_sequence)


def test_mota_sums_counts_before_dividing():
    s = scored(a=counts(10, 5, 1, 100), b=counts(0, 0, 0, 300))
    assert s.mota() == pytest.approx(1 - 16 / 400)
    assert s.mota(["b"]) == 1.0 and s.mota(["a"]) == pytest.approx(1 - 16 / 100)


def test_leave_one_out_picks_on_the_other_sequences():
    # Candidate a is best on s1 and s2, b is best on s3 alone. Holding out s3, a wins on
    # s1 + s2 and is scored on s3 (20 FN): the CV figure is worse than the best-per-sequence.
    a = scored(s1=counts(0), s2=counts(0), s3=counts(20))
    b = scored(s1=counts(30), s2=counts(30), s3=counts(0))
    cv = cross_validate_choice([a, b], ["s1", "s2", "s3"])
    assert cv["picks"] == {"s1": 0, "s2": 0, "s3": 0}
    assert cv["fn"] == 20 and cv["mota"] == pytest.approx(1 - 20 / 300)
    # Now b is better on s2 + s3 (5 FN against 20): holding out s1 picks b, scored 30 FN.
    b = scored(s1=counts(30), s2=counts(5), s3=counts(0))
    cv = cross_validate_choice([a, b], ["s1", "s2", "s3"])
    assert cv["picks"] == {"s1": 1, "s2": 0, "s3": 0}
    assert cv["fn"] == 30 + 0 + 20


def test_search_fills_gaps_up_to_the_graphs_longest_link(kitti_root):
    """Every candidate of the spatial search has the shared output grid, with the gaps filled
    up to the longest link of its graph (here 5, not the default 8)."""
    from tracker.learn.data import load_sequences

    sequences = load_sequences(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car",
                               ["0003"])
    config = TrackerConfig(graph=GraphConfig(max_gap=5), first_pass_max_gap=5)
    seen = []
    candidates = search(sequences, SpatialCostModel(), config, QUICK_GRID,
                        progress=lambda done, total: seen.append((done, total)))
    assert seen == [(1, 1)]
    assert {c.tracker.postprocess.interpolate_max_gap for c in candidates} == {5}
    keys = list(OUTPUT_GRID)
    assert [tuple(getattr(c.tracker.postprocess, k) for k in keys) for c in candidates] == \
        list(itertools.product(*OUTPUT_GRID.values()))
    assert all(c.model.link_scale == 0.5 and c.tracker.graph.max_gap == 5 for c in candidates)


def test_fit_cli_writes_a_loadable_model(kitti_root, tmp_path, capsys):
    out = tmp_path / "runs" / "model.json"
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    assert main(["--data", str(kitti_root), "--dets", str(dets), "--out", str(out),
                 "--seqs", "0003,0017", "--quick"]) == 0
    model, config = load_model(out)
    assert model.det_weights[0] > 0           # higher detector scores are more often right
    assert config is not None and config.cls == "Car"
    assert config.postprocess.interpolate_max_gap == config.graph.max_gap
    notes = json.loads(out.read_text())["notes"]
    assert notes["fitted_on"] == ["0003", "0017"] and notes["candidates"] == N_OUTPUT
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    # A few lines, not one per candidate (the progress bar is on stderr); the last says where.
    assert len(lines) == 4 and lines[-1] == f"wrote {out}", lines
    assert "leave-one-sequence-out" in lines[1] and lines[2].startswith("chosen: ")
    assert "fit Car" in captured.err and "1/1" in captured.err
    # The train MOTA in the notes is what the written model really scores on those sequences:
    # track them with the file's model and settings and evaluate independently.
    from tracker.metrics import EvalConfig, evaluate
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker

    seqs = [Sequence(kitti_root, name, dets) for name in ("0003", "0017")]
    tracker = Tracker(model, config)
    ev = evaluate({s.name: s.gt for s in seqs},
                  {s.name: tracker.track_sequence(s).tracks for s in seqs},
                  {s.name: s.num_frames for s in seqs}, EvalConfig(cls="car"))
    assert notes["train_mota"] == pytest.approx(ev.total.mota, abs=1e-12)
    assert notes["train_ids"] == ev.total.ids and notes["train_fp"] == ev.total.fp
