"""The analysis layer's shared pieces: event ids and the running counts."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.kitti import load_tracking_file
from tracker.metrics import evaluate
from tracker.sequence import Sequence
from workbench.analysis.events import event_ids, running_counts, running_mota


def test_event_ids_are_unique_and_name_the_event(kitti_root, tmp_path):
    seq = Sequence(kitti_root, "0005")
    gt = seq.gt
    cars = gt[gt.cls == "Car"]
    # GT as results, with every other frame of track 4 relabelled: IDS events appear.
    ids = np.where((cars.track_id == 4) & (cars.frame % 2 == 0), 99, cars.track_id)
    ev = evaluate({"0005": gt}, {"0005": cars.replace(track_id=ids, score=np.ones(len(cars)))},
                  {"0005": seq.num_frames})
    keys = event_ids(ev.records)
    assert len(set(keys.tolist())) == len(keys)
    switches = keys[ev.records.kind == "IDS"]
    assert len(switches) > 0 and all(k.split(":")[2] == "IDS" and k.split(":")[3] == "4"
                                      for k in switches)
    counts = running_counts(ev.records, seq.num_frames)
    assert running_mota(counts, seq.num_frames - 1) == ev.total.mota


def test_event_ids_of_saved_results_are_stable(kitti_root, tmp_path):
    seq = Sequence(kitti_root, "0017")
    tracks = seq.gt[seq.gt.cls == "Car"][::2]
    a = evaluate({"0017": seq.gt}, {"0017": tracks}, {"0017": seq.num_frames}).records
    path = tmp_path / "0017.txt"
    from tracker.kitti import write_results

    write_results(path, tracks.replace(score=np.ones(len(tracks))))
    b = evaluate({"0017": seq.gt}, {"0017": load_tracking_file(path)},
                 {"0017": seq.num_frames}).records
    assert np.array_equal(event_ids(a), event_ids(b))


def test_same_events_matches_gt_events_by_id_and_false_positives_by_overlap():
    from workbench.analysis.errors import same_events

    box = np.array([[100.0, 100, 200, 200]])
    a = dict(a_sequence=np.array(["0001", "0001", "0002", "0001", "0001"]),
             a_frame=np.array([3, 3, 3, 4, 5]), a_kind=np.array(["FP", "FP", "FP", "FN", "IDS"]),
             a_gt_id=np.array([-1, -1, -1, 7, 7]),
             a_box=np.concatenate([box, box + 150, box, box, box]))
    b = dict(b_sequence=np.array(["0001", "0002", "0001", "0001"]),
             b_frame=np.array([3, 4, 4, 5]), b_kind=np.array(["FP", "FP", "FN", "FN"]),
             b_gt_id=np.array([-1, -1, 7, 7]), b_box=np.concatenate([box + 10, box, box, box]))
    # FP 0 overlaps b's FP of that frame; FP 1 is elsewhere in the image; FP 2 is in another
    # sequence (b's 0002 FP is in frame 4); the FN has its twin; the IDS does not (b has an FN).
    assert same_events(**a, **b).tolist() == [True, False, False, True, False]
    assert not same_events(**a, **{k: v[:0] for k, v in b.items()}).any()


def test_every_smoothed_track_box_is_traced_back_to_its_detection(kitti_root, tmp_path):
    """The shipped model smooths its output boxes, so a box is no longer its detection's box:
    the analysis takes the detection behind each box from the tracker's records, and for saved
    results from the best-overlapping detection of the frame."""
    from tracker.kitti import write_results
    from workbench.analysis.decisions import DetectionDecisions, track_detection_rows
    from workbench.analysis.run import prepare_run

    seq = Sequence(kitti_root, "0005", kitti_root / "detections" / "pointrcnn" / "Car")
    run = prepare_run(seq, "Car")
    assert run.config.postprocess.smooth_frames >= 1
    exact = DetectionDecisions.from_run(run).detection_of_track_rows(len(run.tracks))
    has = exact >= 0
    moved = has & (np.abs(run.tracks.box2d_px - run.detections.box2d_px[exact]).max(1) > 1e-6)
    assert has.mean() > 0.8 and moved.sum() > 0.5 * has.sum()
    saved = tmp_path / "0005.txt"
    write_results(saved, run.tracks)
    guessed = track_detection_rows(load_tracking_file(saved), run.detections)
    assert (guessed == exact).mean() > 0.98
    # The analysis of the tracker run itself: every FP on a tracked detection's box names it.
    from workbench.analysis.pipeline import analyse_sequence

    table = analyse_sequence(run, run.evaluation.config if run.evaluation else None,
                             blame=False, margins=False, images=False).errors
    fp = table.records.kind == "FP"
    np.testing.assert_array_equal(table.detection[fp], exact[table.records.result_index[fp]])
    assert (table.detection[fp] >= 0).mean() > 0.5


def test_one_rule_names_the_detection_of_every_event(kitti_root):
    """The detection an event is about, recomputed here from the tracker's own records: an
    FN's associated detection (none for a detector miss, whose nearest detection is a column of
    its own), the detection behind an FP's box, and for an IDS / FRAG the detection behind its
    box or, for a box post-processing made, the track's next box with a detection."""
    from workbench.analysis.decisions import DetectionDecisions
    from workbench.analysis.pipeline import analyse_sequence
    from workbench.analysis.run import prepare_run

    seq = Sequence(kitti_root, "0020", kitti_root / "detections" / "pointrcnn" / "Car")
    run = prepare_run(seq, "Car")
    table = analyse_sequence(run, run.evaluation.config, blame=False, margins=False,
                             images=False).errors
    behind = DetectionDecisions.from_run(run).detection_of_track_rows(len(run.tracks))
    tracks, r = run.tracks, table.records
    made = 0
    for i in range(len(table)):
        t, kind = int(r.frame[i]), str(r.kind[i])
        if kind == "FN":
            own = np.flatnonzero((run.detections.frame == t)
                                 & (run.detection_gt_id == r.gt_id[i]))
            want = int(own[0]) if len(own) else -1
            assert (table.error[i] == "MISS") == (want < 0)
        else:
            want = int(behind[r.result_index[i]])
            if want < 0 and kind in ("IDS", "FRAG"):
                later = np.flatnonzero((tracks.track_id == r.track_id[i]) & (tracks.frame >= t)
                                       & (behind >= 0))
                want = int(behind[later[np.argmin(tracks.frame[later])]]) if len(later) else -1
                made += want >= 0
        assert table.detection[i] == want, table.event_id[i]
        if table.error[i] != "MISS":
            assert table.nearest_det[i] == -1
    assert made > 0                        # boxes post-processing made, named by their track
    misses = table.error == "MISS"
    assert (table.nearest_det[misses] >= 0).sum() > 0.5 * misses.sum()


def test_the_table_takes_its_columns_absent_or_typed():
    from tracker.metrics import ErrorRecords
    from workbench.analysis.errors import ErrorTable
    from workbench.analysis.histograms import ConditionValues

    empty = ErrorTable.build(ErrorRecords.empty(), np.zeros(0, str), np.zeros((0, 4)),
                             ConditionValues.concatenate([]), cause=np.zeros(0, str))
    assert len(empty) == 0 and empty.detection.dtype == np.int64
    with pytest.raises(ValueError, match="not columns of the error table"):
        empty.with_columns(nonsense=np.zeros(0))
    both = ErrorTable.concatenate([empty, empty])
    assert len(both) == 0 and both.text.dtype.kind == "U"
