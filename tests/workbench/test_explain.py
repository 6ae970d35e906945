"""The causal explanation of each error (the explanation columns of the analysis' error table,
workbench.analysis.explain), on real tracker runs.

The tracker, the evaluation and the association are the real ones. One run uses the shipped
model on KITTI 0005 (detections only); another a cost model that rewards swapping two cars at
one frame, so that the identity switches it causes, and their causing links, are known in
advance; a third replays saved results with a gap, which the devkit counts as FN + FRAG.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.workbench.tiny_runs import PLAIN, TinyWorld, event, explained, with_tracks
from tracker.association import match_to_ground_truth
from tracker.config import TrackerConfig
from tracker.costs import CostModel, Costs
from tracker.geometry import iou_2d
from tracker.graph import GraphConfig
from tracker.metrics import EvalConfig, evaluate
from tracker.postprocess import PostprocessConfig
from tracker.sequence import Sequence
from tracker.solve import solve_theta
from tracker.tracking import Tracker
from workbench.analysis.blame import candidate_graphs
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


# ---------------------------------------------------------------- one hand-built run per cause
# Each test builds the situation its cause names in a tiny world (tests/workbench/tiny_runs.py:
# cars in lanes, hand-picked detections, every theta scripted), runs the real tracker,
# evaluation and analysis, and reads the event's short line (the replay's log) and full text.
def one_line(e: ErrorTable, cause: str) -> str:
    """The event's line, checked to name its cause and stay short."""
    assert e.cause[0] == cause, (e.cause[0], e.text[0])
    line = str(e.line[0])
    assert f"[{cause}]" in line and len(line) <= 180, line
    return line


def lanes(tmp_path, n: int = 8) -> TinyWorld:
    """Cars A (left lane) and B (right lane) in every frame, 15 m ahead, 2.4 m apart."""
    world = TinyWorld(tmp_path, n)
    world.car("A", -1.2, 15.0)
    world.car("B", 1.2, 15.0)
    return world


def test_cause_detector_missed_and_gap(tmp_path):
    """No detection of A at frame 3; a skip link carries its track over the frame (no
    interpolation): an FN the detector missed, then a FRAG of the same track resuming."""
    world = lanes(tmp_path)
    world.detect("A", skip=(3,))
    world.detect("B")
    run = world.run(config=replace(PLAIN, graph=GraphConfig(max_gap=2)))
    table = explained(run)
    miss = event(table, "FN", 3, gt_id=1)
    line = one_line(miss, "detector_missed")
    assert miss.error[0] == "MISS" and miss.detection[0] == -1
    # The nearest detection is B's (its box lies 2.4 m to the side: no overlap).
    assert miss.nearest_det[0] == -1 and "no detection overlaps it" in line
    frag = event(table, "FRAG", 4, gt_id=1)
    line = one_line(frag, "gap")
    assert frag.records.track_id[0] == frag.last_track_id[0]
    assert f"det {world.det(run, 'A2')} -> det {world.det(run, 'A4')}" in line
    assert "no box at frame 3" in line and "had no box at frame 3" in frag.text[0]


def test_cause_detector_missed_names_the_nearest_detection(tmp_path):
    world = lanes(tmp_path)
    world.detect("A", skip=(3,))
    world.detect("A", frames=[3], label="loose", dx_m=1.1)      # overlaps A below 0.5
    world.detect("B")
    run = world.run({"loose3": -5.0})
    miss = event(explained(run), "FN", 3, gt_id=1)
    line = one_line(miss, "detector_missed")
    loose = world.det(run, "loose3")
    iou = float(iou_2d(run.detections.box2d_px[loose], world.gt_box("A", 3).box2d_px)[0, 0])
    assert 0.1 < iou < 0.5 and miss.nearest_det[0] == loose and miss.detection[0] == -1
    assert f"nearest det {loose}, IoU {iou:.2f}" in line


def test_cause_dropped_by_tracker_with_its_flip_margin(tmp_path):
    """A's detection at frame 3 scores -6: the LP leaves it out and bridges the frame with a
    skip link. The line names the detection and how far theta_det must rise to keep it; the
    amount is checked by re-solving with theta_det raised a little less and a little more."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    run = world.run({"A3": -6.0}, replace(PLAIN, graph=GraphConfig(max_gap=2)))
    drop = event(explained(run), "FN", 3, gt_id=1)
    line = one_line(drop, "dropped_by_tracker")
    d = world.det(run, "A3")
    assert drop.error[0] == "DROP" and drop.detection[0] == d and drop.det_lp[0] == 0
    margin = float(drop.margin[0])
    assert f"det {d} dropped by the tracker (theta_det -6.00, needs +{margin:.2f})" in line
    window = candidate_graphs(run, run.model)[0]
    g, theta = window.graph, window.theta.copy()
    j = int(np.flatnonzero(window.detection_index == d)[0])
    for delta, kept in ((margin - 0.05, False), (margin + 0.05, True)):
        moved = theta.copy()
        moved[g.det_slice.start + j] += delta
        assert (solve_theta(g, moved, "lp").y[g.det_slice][j] > 0.5) == kept, delta


def test_cause_dropped_by_postprocess(tmp_path):
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B", frames=[0, 1])
    run = world.run(config=replace(PLAIN, postprocess=PostprocessConfig(min_track_length=3)))
    drop = event(explained(run), "FN", 1, gt_id=2)
    line = one_line(drop, "dropped_by_postprocess")
    assert drop.error[0] == "DROP" and f"det {world.det(run, 'B1')} was in track" in line


def test_cause_no_candidate_link(tmp_path):
    """A unseen for 3 frames, links at most 2 frames long: its new track's FRAG is FN + FRAG
    and the link it needed was no candidate (too long)."""
    world = lanes(tmp_path, 10)
    world.detect("A", skip=(3, 4, 5))
    world.detect("B")
    run = world.run(config=replace(PLAIN, graph=GraphConfig(max_gap=2)))
    frag = event(explained(run), "FRAG", 6, gt_id=1)
    line = one_line(frag, "no_candidate_link")
    a2, a6 = world.det(run, "A2"), world.det(run, "A6")
    assert f"the link det {a2} -> det {a6} was no candidate" in line
    assert "spans 4 frames, more than the maximum gap of 2" in frag.text[0]
    assert frag.counted_as_frag[0] and not frag.needed_is_candidate[0]


def test_cause_rejected_link_with_its_flip_margin(tmp_path):
    """A's own link 2 -> 3 scores -2 (a candidate), while A's track is paid more to go on to a
    false detection beside it: the LP starts a new track on A at frame 3, an IDS and its FRAG
    twin, both ``rejected_link`` with the rise the link needed (checked by re-solving)."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    world.false_detections("x", -4.2, 15.0 + 0.5 * 3, [3])
    run = world.run({"x3": 3.0, ("A2", "x3"): 4.0, ("A2", "A3"): -2.0})
    table = explained(run)
    a2, a3 = world.det(run, "A2"), world.det(run, "A3")
    for kind in ("IDS", "FRAG"):
        e = event(table, kind, 3, gt_id=1)
        line = one_line(e, "rejected_link")
        assert (e.needed_src[0], e.needed_dst[0]) == (a2, a3) and e.needed_lp[0] == 0
        margin = float(e.needed_margin[0])
        assert 0 < margin < 10
        assert f"track {e.records.track_id[0]} starts at det {a3}; the link det {a2} -> det " \
               f"{a3} was rejected (score -2.00, needs +{margin:.2f})" in line
    # The margin is the rise that makes the LP take the link.
    window = candidate_graphs(run, run.model)[0]
    g = window.graph
    local = {int(r): i for i, r in enumerate(window.detection_index)}
    k = int(np.flatnonzero((g.link_src == local[a2]) & (g.link_dst == local[a3]))[0])
    for delta, taken in ((margin - 0.05, False), (margin + 0.05, True)):
        theta = window.theta.copy()
        theta[g.link_slice.start + k] += delta
        assert (solve_theta(g, theta, "lp").y[g.link_slice][k] > 0.5) == taken, delta


def test_cause_wrong_link(tmp_path):
    """The cars' tracks swap at frame 3: each IDS names the chosen link from the other car."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    run = world.run({("A2", "B3"): 6.0, ("B2", "A3"): 6.0, ("A2", "A3"): -4.0,
                     ("B2", "B3"): -4.0})
    table = explained(run)
    for victim, other in (("A", "B"), ("B", "A")):
        e = event(table, "IDS", 3, gt_id=world.cars[victim][0])
        line = one_line(e, "wrong_link")
        src, dst = world.det(run, f"{other}2"), world.det(run, f"{victim}3")
        assert f"chosen link det {src} (gt {world.cars[other][0]}) -> det {dst}, score 6.00" \
            in line
        assert np.isfinite(e.margin[0]) and f"flip margin {e.margin[0]:.2f}" in e.text[0]


def test_cause_competing_track_tells_both_tracks_and_the_flip(tmp_path):
    """A has a second, shifted detection at frames 2-5 that forms a second track beside A's.
    At frame 4 the LP swaps them (A's own detection goes to the second track): the IDS and its
    FRAG twin are ``competing_track``; the text names both tracks' boxes at frame 3, both links
    into A's detection at frame 4 with their scores, what the first track took instead, and how
    far the rejected link's score must rise (checked by re-solving)."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("A", frames=range(2, 6), label="a", dx_m=0.3)
    world.detect("B")
    theta = {f"a{f}": 3.0 for f in range(2, 6)}
    theta.update({("a2", "a3"): 3.0, ("a3", "a4"): 1.0, ("a4", "a5"): 3.0,
                  ("A3", "a4"): 5.0, ("a3", "A4"): 5.0})
    run = world.run(theta)
    table = explained(run)
    ids = event(table, "IDS", 4, gt_id=1)
    first, second = int(ids.last_track_id[0]), int(ids.records.track_id[0])
    a3, a4, big3, big4 = (world.det(run, n) for n in ("a3", "a4", "A3", "A4"))
    margin = float(ids.needed_margin[0])
    for kind in ("IDS", "FRAG"):
        e = event(table, kind, 4, gt_id=1)
        line = one_line(e, "competing_track")
        assert f"tracks {first}, {second} both on gt 1 at frame 3" in line
        assert f"link det {a3} -> det {big4} (5.00) chosen over {big3} -> {big4} (3.00); " \
               f"flips at {margin:.2f}" in line
        text = e.text[0]
        assert f"at frame 3 gt 1 had track {first} (det {big3}, IoU 1.00, matched)" in text
        assert f"track {second} (det {a3}, IoU " in text and "unmatched" in text
        assert f"not to track {first} by det {big3} (frame 3) -> det {big4} (score 3.00" in text
        assert f"track {first} went on from det {big3} to det {a4} (a second detection of " \
               f"gt 1, IoU " in text
        assert (e.last_track_det[0], e.track_det_at_last[0]) == (big3, a3)
    window = candidate_graphs(run, run.model)[0]
    g = window.graph
    local = {int(r): i for i, r in enumerate(window.detection_index)}
    k = int(np.flatnonzero((g.link_src == local[big3]) & (g.link_dst == local[big4]))[0])
    for delta, taken in ((margin - 0.05, False), (margin + 0.05, True)):
        theta_k = window.theta.copy()
        theta_k[g.link_slice.start + k] += delta
        assert (solve_theta(g, theta_k, "lp").y[g.link_slice][k] > 0.5) == taken, delta


def test_cause_competing_track_started_on_a_second_detection(tmp_path):
    """A keeps its own detection at frame 4 (the link it needs is chosen), but a second,
    shifted detection of A starts a track of its own there, and A's box at frame 4 is moved off
    the car (as the output smoothing can): the evaluator matches the new track, an IDS whose
    cause is two tracks on one object, not a rejected link (the link was chosen)."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("A", frames=range(4, 8), label="a", dx_m=0.3)
    world.detect("B")
    theta = {f"a{f}": 3.0 for f in range(4, 8)}
    theta.update({(f"a{f}", f"a{f + 1}"): 3.0 for f in range(4, 7)})
    theta.update({("A3", "a4"): -3.0})
    run = world.run(theta)
    a4, big3, big4 = (world.det(run, n) for n in ("a4", "A3", "A4"))
    tracks = run.tracks
    first = int(tracks.track_id[np.flatnonzero(tracks.frame == 3)][0])   # (A alone at 3)
    row = int(np.flatnonzero((tracks.frame == 4) & (tracks.track_id == first))[0])
    boxes = tracks.box2d_px.copy()
    width = boxes[row, 2] - boxes[row, 0]
    boxes[row, [0, 2]] += 0.7 * width                # A's box at 4 overlaps the car below 0.5
    table = explained(with_tracks(run, tracks.replace(box2d_px=boxes)))
    ids = event(table, "IDS", 4, gt_id=1)
    second = int(ids.records.track_id[0])
    assert int(ids.last_track_id[0]) == first and second != first
    line = one_line(ids, "competing_track")
    assert f"track {first} kept gt 1 (det {big4}) but a second detection, det {a4}, started " \
           f"track {second}, whose box won" in line
    text = ids.text[0]
    assert f"track {first} kept gt 1 by the link det {big3} (frame 3) -> det {big4}" in text
    assert f"track {second} started at det {a4} (LP y_new 1, theta_det 3.00)" in text
    assert "rejected" not in text and bool(ids.needed_lp[0] == 1.0)


def test_cause_false_detection_and_loose_box(tmp_path):
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    world.false_detections("F", 6.0, 30.0, range(1, 5))
    world.detect("A", frames=range(1, 5), label="l", dx_m=1.1)
    theta = {name: 3.0 for name in world.names if name[0] in "Fl"}
    theta.update({(f"{c}{f}", f"{c}{f + 1}"): 3.0 for c in "Fl" for f in range(1, 4)})
    run = world.run(theta)
    table = explained(run)
    fp = table[table.records.kind == "FP"]
    false = fp[np.isin(fp.detection, [world.det(run, f"F{f}") for f in range(1, 5)])]
    loose = fp[np.isin(fp.detection, [world.det(run, f"l{f}") for f in range(1, 5)])]
    assert len(false) == len(loose) == 4
    for i in range(4):
        line = one_line(false[i:i + 1], "false_detection")
        assert f"follows det {false.detection[i]}, which shows no object" in line
        line = one_line(loose[i:i + 1], "loose_box")
        assert f"det {loose.detection[i]} overlaps gt 1 at IoU " in line
        assert loose.other_gt_id[i] == 1 and 0.1 < loose.det_iou[i] < 0.5


def test_cause_duplicate_track(tmp_path):
    """A's track skips its detection at frame 3 (a skip link, interpolated), and that slightly
    shifted detection makes a track of its own: the evaluator matches the interpolated box, so
    the lone track's box is a duplicate of A's."""
    world = lanes(tmp_path)
    world.detect("A", skip=(3,))
    world.detect("A", frames=[3], dx_m=0.15)
    world.detect("B")
    run = world.run({"A3": 6.0, ("A2", "A3"): -4.5, ("A3", "A4"): -4.5, ("A2", "A4"): 3.0},
                    replace(PLAIN, graph=GraphConfig(max_gap=2),
                            postprocess=PostprocessConfig(interpolate_max_gap=2)))
    table = explained(run)
    a3 = world.det(run, "A3")
    fp = table[(table.records.kind == "FP") & (table.detection == a3)]
    line = one_line(fp, "duplicate_track")
    owner = int(run.evaluation.records.track_id[
        (run.evaluation.records.kind == "TP") & (run.evaluation.records.frame == 3)
        & (run.evaluation.records.gt_id == 1)][0])
    assert f"det {a3} shows gt 1, matched to track {owner}" in line


def test_cause_filled_box(tmp_path):
    """A long track's start is extended one frame back, where its car is not yet: an FP on a
    box post-processing made (no detection behind it)."""
    world = TinyWorld(tmp_path, 10)
    world.car("A", -1.2, 15.0)
    world.car("C", 1.2, 20.0, frames=range(3, 10))
    world.detect("A")
    world.detect("C")
    run = world.run(config=replace(PLAIN, postprocess=PostprocessConfig(extend_start_frames=1)))
    fp = event(explained(run), "FP", 2)
    line = one_line(fp, "filled_box")
    assert fp.detection[0] == -1 and "a box post-processing made" in line


def test_causes_smoothed_box_and_track_unmatched(tmp_path):
    """A's track box at frame 3 moved off its object (as the smoothing might): its FP still
    has A's detection behind it (``smoothed_box``), and A's FN names that detection's track,
    matched to nothing (``track_unmatched``)."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    run = world.run()
    row = int(np.flatnonzero((run.tracks.frame == 3) & (run.tracks.track_id == run.tracks.track_id[
        run.tracks.frame == 0][0]))[0])
    box = run.tracks.box2d_px.copy()
    box[row] += 0.45 * (box[row, 2] - box[row, 0]) * np.array([-1.0, 0.0, -1.0, 0.0])
    moved = with_tracks(run, run.tracks.replace(box2d_px=box))
    table = explained(moved)
    a3 = world.det(run, "A3")
    fp = event(table, "FP", 3)
    line = one_line(fp, "smoothed_box")
    assert fp.detection[0] == a3 and f"det {a3} shows gt 1 (IoU 1.00), the smoothed box" in line
    fn = event(table, "FN", 3, gt_id=1)
    line = one_line(fn, "track_unmatched")
    assert f"det {a3} is in track {run.tracks.track_id[row]}, matched to no object" in line


def test_cause_tracked_as_other_gt(tmp_path):
    """B has no detection at frame 3; A's track box there is moved onto B (by hand): the
    evaluator matches it to B, so A's FN names its detection's track, matched to B."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B", skip=(3,))
    run = world.run()
    a3 = world.det(run, "A3")
    row = int(np.flatnonzero((run.tracks.frame == 3)
                             & (np.abs(run.tracks.box2d_px - run.detections.box2d_px[a3])
                                .max(axis=1) < 1e-6))[0])
    box = run.tracks.box2d_px.copy()
    box[row] = world.gt_box("B", 3).box2d_px[0]
    table = explained(with_tracks(run, run.tracks.replace(box2d_px=box)))
    fn = event(table, "FN", 3, gt_id=1)
    line = one_line(fn, "tracked_as_other_gt")
    assert f"det {a3} is in track {run.tracks.track_id[row]}, matched to gt 2 here" in line


def test_cause_unmatched_box(tmp_path):
    """A 3D evaluation: A's track box at frame 3 pushed 4 m deeper keeps its image box, so its
    detection still shows A (3D association) and the 2D box overlaps A, but the 3D evaluator
    matches it to nothing."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    run = world.run()
    a3 = world.det(run, "A3")
    row = int(np.flatnonzero((run.tracks.frame == 3)
                             & (np.abs(run.tracks.box2d_px - run.detections.box2d_px[a3])
                                .max(axis=1) < 1e-6))[0])
    xyz = run.tracks.xyz_cam_m.copy()
    xyz[row, 2] += 4.0
    table = explained(with_tracks(run, run.tracks.replace(xyz_cam_m=xyz), mode="3d"))
    fp = event(table, "FP", 3)
    line = one_line(fp, "unmatched_box")
    assert fp.detection[0] == a3 and f"det {a3} shows gt 1, the evaluator did not match it" \
        in line


def test_cause_no_tracker_record(tmp_path):
    """Saved results (no tracker run): A's boxes with frame 3 missing."""
    world = lanes(tmp_path)
    world.detect("A")
    world.detect("B")
    seq = world.sequence()
    results = seq.gt[(seq.gt.track_id == 1) & (seq.gt.frame != 3)]
    results = results.replace(score=np.ones(len(results)))
    evaluation = evaluate({seq.name: seq.gt}, {seq.name: results}, {seq.name: seq.num_frames})
    gt_ids, _ = match_to_ground_truth(seq.detections, seq.gt, "Car")
    run = RunData(seq, "Car", results, seq.detections, None, None, evaluation, gt_ids)
    table = explained(run, margins=False)
    assert set(table.cause) == {"no_tracker_record"}
    fn = event(table, "FN", 3, gt_id=1)
    assert f"det {world.det(run, 'A3')} existed" in one_line(fn, "no_tracker_record")
    one_line(event(table, "FRAG", 4, gt_id=1), "no_tracker_record")


def test_every_cause_has_a_hand_built_test():
    import inspect
    import sys

    source = inspect.getsource(sys.modules[__name__])
    tested = {c for c in CAUSES if f'"{c}")' in source}
    assert tested == set(CAUSES), sorted(set(CAUSES) - tested)


@pytest.fixture(scope="module")
def simulated():
    """The sample world's sequence 0001 (dusk to night, the exposure jump) with its shipped
    model (learned_car_sim.npz; interpolation, smoothing, start extension on): IDS and FRAG of
    several kinds, a competing track among them (0000 and 0002 have none)."""
    from workbench.analysis.run import default_detections
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    run = prepare_run(Sequence(root, "0001", default_detections(root, "Car")), "Car")
    return run, explained(run)


@pytest.mark.parametrize("name", ["shipped", "simulated"])
def test_every_cause_agrees_with_its_text_and_its_twin(name, request):
    """On real runs: every line names its cause; a rejected link was a candidate the LP left
    out, a missing candidate was none, a competing track's link stayed on the object; and a
    FRAG counted with an IDS (same frame and object, no gap) has that IDS's cause."""
    run, ex = request.getfixturevalue(name)
    r = ex.records
    assert all(f"[{c}]" in line for c, line in zip(ex.cause, ex.line, strict=True))
    switches = np.isin(r.kind, ["IDS", "FRAG"])
    rejected = switches & (ex.cause == "rejected_link")
    assert (ex.needed_is_candidate[rejected] & (ex.needed_lp[rejected] == 0)).all()
    assert not ex.needed_is_candidate[switches & (ex.cause == "no_candidate_link")].any()
    competing = ex.cause == "competing_track"
    assert (ex.other_gt_id[competing] == r.gt_id[competing]).all()
    assert not any("(chosen)" in t for t in ex.text[rejected])
    ids = {(int(f), int(g)): str(c) for f, g, c, k in zip(r.frame, r.gt_id, ex.cause, r.kind,
                                                          strict=True) if k == "IDS"}
    twins = np.flatnonzero((r.kind == "FRAG") & (ex.gap_frames == 0)
                           & (ex.last_track_id != r.track_id))
    for i in twins:
        assert ex.cause[i] == ids[(int(r.frame[i]), int(r.gt_id[i]))], ex.text[i]
    if name == "simulated":
        assert competing.sum() > 0 and len(twins) > 0


def test_cause_other_class(tmp_path):
    """A Car detection on a labelled Misc object (KITTI 0020 has a trailer like it): the FP
    shows an object the Car evaluation does not count."""
    world = lanes(tmp_path)
    world.car("M", 5.0, 25.0, cls="Misc")
    world.detect("A")
    world.detect("M")
    theta = {f"M{f}": 3.0 for f in range(8)}
    theta.update({(f"M{f}", f"M{f + 1}"): 3.0 for f in range(7)})
    run = world.run(theta)
    fp = event(explained(run), "FP", 3)
    line = one_line(fp, "other_class")
    assert f"det {world.det(run, 'M3')} shows gt 3, a Misc (IoU 1.00)" in line
