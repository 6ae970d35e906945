"""The causal explanation of each error (the explanation columns of the analysis' error table,
workbench.analysis.explain), on real tracker runs.

The tracker, the evaluation and the association are the real ones. One run uses the shipped
model on KITTI 0005 (detections only); another a cost model that rewards swapping two cars at
one frame, so that the identity switches it causes, and their causing links, are known in
advance; a third replays saved results with a gap, which the devkit counts as FN + FRAG.
"""

from __future__ import annotations

import numpy as np
import pytest

from tracker.association import match_to_ground_truth
from tracker.costs import CostModel, Costs
from tracker.geometry import iou_2d
from tracker.graph import GraphConfig
from tracker.metrics import EvalConfig, evaluate
from tracker.sequence import Sequence
from tracker.track import Tracker, TrackerConfig
from workbench.analysis.decisions import DetectionDecisions
from workbench.analysis.errors import ErrorTable
from workbench.analysis.events import ERROR_CODES, event_ids
from workbench.analysis.explain import CAUSES
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import RunData, prepare_run

SWAP_FRAME, CAR_A, CAR_B = 234, 21, 31        # two cars of 0005 about 3.5 m apart there


def explain_errors(run: RunData) -> ErrorTable:
    """The run's error table with its explanations (no blame, no margins)."""
    return analyse_sequence(run, run.evaluation.config, blame=False, margins=False,
                            images=False).errors


@pytest.fixture(scope="module")
def seq(kitti_root) -> Sequence:
    return Sequence(kitti_root, "0005", kitti_root / "detections" / "pointrcnn" / "Car")


@pytest.fixture(scope="module")
def shipped(seq):
    run = prepare_run(seq, "Car")
    return run, explain_errors(run)


def test_every_error_event_is_explained_once_under_its_event_id(shipped):
    run, ex = shipped
    records = run.evaluation.records
    errors = records[np.isin(records.kind, ["FP", "FN", "IDS", "FRAG"])]
    assert len(ex) == len(errors) > 0
    assert np.array_equal(ex.event_id, event_ids(errors))
    assert set(ex.cause) <= set(CAUSES) and set(ex.error) <= set(ERROR_CODES)
    assert all(t.startswith(k) for t, k in zip(ex.text, ex.records.kind, strict=True))


def test_missed_objects_split_into_detector_misses_and_tracker_drops(shipped, seq):
    run, ex = shipped
    fn = ex[ex.records.kind == "FN"]
    assert {"MISS", "DROP"} <= set(fn.error)
    # Independent of the module: the tracker's own y_det of every detection, read off the
    # windows' solutions.
    y_det = np.full(len(run.detections), -1.0)
    for w in run.tracking.windows:
        frames = w.graph.detections.frame
        out = (frames >= w.output_frames[0]) & (frames < w.output_frames[1])
        y_det[w.detection_index[out]] = w.solution.y[w.graph.det_slice][out]
    near = 0
    for i in range(len(fn)):
        g, t = fn.records.gt_id[i], fn.records.frame[i]
        associated = np.flatnonzero((run.detections.frame == t) & (run.detection_gt_id == g))
        if fn.error[i] == "MISS":
            assert len(associated) == 0 and fn.cause[i] == "detector_missed"
            # No detection is the MISS's own; its nearest one overlaps it below 0.5.
            assert fn.detection[i] == -1
            if fn.nearest_det[i] >= 0:
                box = seq.gt.box2d_px[fn.records.gt_index[i]]
                here = np.flatnonzero(run.detections.frame == t)
                iou = [float(np.asarray(iou_2d(box, run.detections.box2d_px[d])).max())
                       for d in here]
                assert fn.nearest_det[i] == here[int(np.argmax(iou))] and 0 < max(iou) < 0.5
                assert f"det {fn.nearest_det[i]}," in fn.text[i]
                near += 1
        else:
            assert list(associated) == [fn.detection[i]] and fn.nearest_det[i] == -1
            assert (y_det[fn.detection[i]] == 0) == (fn.cause[i] == "dropped_by_tracker")
            assert f"det {fn.detection[i]} " in fn.text[i]
    assert near > 5
    drops = fn[fn.cause == "dropped_by_tracker"]
    assert len(drops) and np.all(drops.det_lp == 0) and np.isfinite(drops.det_theta).all()
    assert all("theta_det" in t and "reduced cost" in t for t in drops.text)


def test_false_positives_name_their_track_its_length_and_mean_score(shipped):
    run, ex = shipped
    fp = ex[ex.records.kind == "FP"]
    assert len(fp)
    track_of_detection = DetectionDecisions.from_run(run).track_id
    for i in range(len(fp)):
        track = fp.records.track_id[i]
        rows = run.tracks.track_id == track
        assert fp.track_length[i] == rows.sum()
        assert fp.track_mean_score[i] == pytest.approx(run.tracks.score[rows].mean())
        assert f"FP track {track} ({rows.sum()} boxes" in fp.text[i]
        # A box with no detection behind it was filled in by post-processing.
        behind = np.flatnonzero((run.detections.frame == fp.records.frame[i])
                                & (track_of_detection == track))
        assert (fp.cause[i] == "filled_box") == (len(behind) == 0)
        assert fp.detection[i] == (behind[0] if len(behind) else -1)


def test_a_true_detection_whose_output_box_moved_off_its_object_is_a_smoothed_box(shipped, seq):
    """Move one matched track box (as the output smoothing might) until it misses its object:
    the FP it becomes names the detection's IoU and the box's, cause ``smoothed_box``."""
    from dataclasses import replace

    run, _ = shipped
    tp = run.evaluation.records[run.evaluation.records.kind == "TP"]
    decisions = DetectionDecisions.from_run(run)
    behind = decisions.detection_of_track_rows(len(run.tracks))
    i = next(i for i in range(len(tp)) if behind[tp.result_index[i]] >= 0)
    row, g = int(tp.result_index[i]), int(tp.gt_id[i])
    box = run.tracks.box2d_px.copy()
    box[row] += 0.45 * (box[row, 2] - box[row, 0]) * np.array([1.0, 0.0, 1.0, 0.0])
    tracks = run.tracks.replace(box2d_px=box)
    evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracks}, {seq.name: seq.num_frames},
                          run.evaluation.config)
    ex = explain_errors(replace(run, tracks=tracks, evaluation=evaluation))
    r = ex.records
    moved = ex[(r.kind == "FP") & (r.frame == tp.frame[i]) & (r.track_id == tp.track_id[i])]
    assert len(moved) == 1 and moved.cause[0] == "smoothed_box" and moved.other_gt_id[0] == g
    assert moved.det_iou[0] >= 0.5 and f"shows gt {g}" in moved.text[0]
    assert "smoothing moved the track's box to IoU 0." in moved.text[0]


class SwapCostModel(CostModel):
    """Oracle costs (from the GT association), except at one frame, where links between two
    cars are rewarded and their own links penalised (but kept as candidates): the LP swaps the
    cars' tracks there."""

    def __init__(self, seq: Sequence, frame: int, a: int, b: int):
        self.gt, self.frame, self.pair = seq.gt, frame, (a, b)

    def costs(self, graph, context) -> Costs:
        gid, _ = match_to_ground_truth(graph.detections, self.gt, "Car")
        src, dst = gid[graph.link_src], gid[graph.link_dst]
        same = (src == dst) & (src >= 0)
        theta_link = np.where(same, 3.0, -3.0)
        at = graph.detections.frame[graph.link_dst] == self.frame
        both = np.isin(src, self.pair) & np.isin(dst, self.pair)
        theta_link[at & both & ~same] = 6.0
        theta_link[at & both & same] = -4.0        # above new + end (-5): stays a candidate
        return Costs(np.where(gid >= 0, 2.0, -2.0), theta_link, -2.5, -2.5)


@pytest.fixture(scope="module")
def swapped(seq):
    config = TrackerConfig(cls="Car", solver="lp", window=0, two_pass=False,
                           graph=GraphConfig(max_gap=1))
    tracking = Tracker(SwapCostModel(seq, SWAP_FRAME, CAR_A, CAR_B), config).track_sequence(seq)
    evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracking.tracks},
                          {seq.name: seq.num_frames}, EvalConfig())
    gt_ids, _ = match_to_ground_truth(tracking.detections, seq.gt, "Car")
    run = RunData(seq, "Car", tracking.tracks, tracking.detections, tracking, config,
                  evaluation, gt_ids)
    return run, explain_errors(run)


def test_an_identity_switch_names_the_wrong_link_and_the_link_the_object_needed(swapped):
    run, ex = swapped
    for victim, other in ((CAR_A, CAR_B), (CAR_B, CAR_A)):
        r = ex.records
        row = np.flatnonzero((r.kind == "IDS") & (r.gt_id == victim))
        assert len(row) == 1, f"expected one IDS of gt {victim}"
        e = ex[row]
        assert e.records.frame[0] == SWAP_FRAME and e.cause[0] == "wrong_link"
        # The causing link: chosen, into the new track's detection, from the other car.
        assert e.link_lp[0] == 1 and e.link_dst[0] == e.detection[0]
        assert run.detection_gt_id[e.link_src[0]] == other == e.link_src_gt_id[0]
        assert e.link_src_frame[0] == SWAP_FRAME - 1 and e.link_score[0] == 6.0
        # The link the object needed: its own, a candidate the LP rejected.
        assert e.needed_is_candidate[0] and e.needed_lp[0] == 0 and e.needed_score[0] == -4.0
        assert run.detection_gt_id[e.needed_src[0]] == victim == run.detection_gt_id[
            e.needed_dst[0]]
        assert e.needed_reduced_cost[0] < 0
        text = e.text[0]
        assert text.startswith(f"IDS gt {victim}: track {e.records.previous_track_id[0]} -> "
                               f"{e.records.track_id[0]}")
        for piece in (f"det {e.link_src[0]}", f"gt {other}", f"det {e.needed_src[0]}",
                      "score 6.00", "score -4.00", "LP 1", "LP 0"):
            assert piece in text, piece
        # The devkit also counts a FRAG for a direct switch; that one is no "FN + FRAG".
        frag = ex[(r.kind == "FRAG") & (r.gt_id == victim) & (r.frame == SWAP_FRAME)]
        assert len(frag) == 1 and not frag.counted_as_frag[0] and frag.gap_frames[0] == 0
        assert "the devkit counts both" in frag.text[0]


def test_a_track_change_across_a_gap_is_worded_as_fn_plus_frag(seq, tmp_path):
    """Saved results: car 21's track loses it for one frame and comes back as another id."""
    cars = seq.gt[seq.gt.cls == "Car"]
    frames = np.unique(cars.frame[cars.track_id == CAR_A])
    gap, after = frames[10], frames[11:]
    keep = ~((cars.track_id == CAR_A) & (cars.frame == gap))
    ids = np.where((cars.track_id == CAR_A) & np.isin(cars.frame, after), 999, cars.track_id)
    results = cars.replace(track_id=ids, score=np.ones(len(cars)))[keep]
    evaluation = evaluate({seq.name: seq.gt}, {seq.name: results}, {seq.name: seq.num_frames})
    gt_ids, _ = match_to_ground_truth(seq.detections[seq.detections.cls == "Car"], seq.gt)
    dets = seq.detections[seq.detections.cls == "Car"]
    run = RunData(seq, "Car", results, dets, None, None, evaluation, gt_ids)
    ex = explain_errors(run)
    r = ex.records
    assert not np.any((r.kind == "IDS") & (r.gt_id == CAR_A))
    frag = ex[(r.kind == "FRAG") & (r.gt_id == CAR_A)]
    assert len(frag) == 1 and frag.records.frame[0] == after[0] and frag.counted_as_frag[0]
    assert frag.last_track_id[0] == CAR_A and frag.records.track_id[0] == 999
    assert frag.gap_frames[0] == 1
    assert "counted as FN + FRAG, not IDS" in frag.text[0]
    fn = ex[(r.kind == "FN") & (r.gt_id == CAR_A)]
    assert list(fn.records.frame) == [gap]
