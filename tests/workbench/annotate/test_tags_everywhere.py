"""Tags everywhere: in the replay's recording (read back from the .rrd) and per event for the
report; the automatic rules on hand-made events."""

from __future__ import annotations

import numpy as np
import pytest

from tests.workbench.report_fixture import report_events
from tests.workbench.rrd import column, rows_per_frame
from tracker.metrics import ErrorRecords
from workbench.annotate.auto import AutoTagConfig, event_tags
from workbench.annotate.cli import main as annotate_main
from workbench.annotate.store import AnnotationStore
from workbench.annotate.summary import group_by_tag, source_split, tags_by_event


@pytest.fixture(autouse=True)
def rerun_enabled(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)      # RERUN=off would silently write nothing


def annotate(capsys, *args) -> None:
    code = annotate_main([str(a) for a in args])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()


def test_replay_logs_tags_on_their_boxes_links_and_corrections(capsys, tmp_path, world_root,
                                                               sim_results, refs):
    from workbench.replay.cli import main as replay_main

    db = tmp_path / "r.sqlite"
    base = ["--db", db, "--data", world_root]
    annotate(capsys, *base, "add", "--seq", "0000", "--frame", 5, "--gt", refs["gt"], "--tag",
             "occlusion", "--note", "behind the bus")
    annotate(capsys, *base, "add", "--seq", "0000", "--frame", 5, "--gt", refs["gt"], "--tag",
             "distance")
    annotate(capsys, *base, "add", "--seq", "0000", "--frame", 5, "--track", refs["track"],
             "--results", sim_results, "--tag", "association")
    annotate(capsys, *base, "add", "--seq", "0000", "--frame", 5, "--link", "4/0:1", "--tag",
             "association")
    annotate(capsys, *base, "add", "--seq", "0000", "--frames", "2:4", "--tag", "lighting")
    annotate(capsys, *base, "correct", "--seq", "0000", "--frame", 5, "--gt", refs["gt"],
             "--set", "h=3.5")
    annotate(capsys, *base, "correct", "--seq", "0000", "--frame", 7, "--add",
             "type=Car,track_id=900,h=1.5,w=1.6,l=4,x=2,y=1.7,z=20,rotation_y=0.3")
    annotate(capsys, "--db", db, "auto", "--results", sim_results)
    rrd = tmp_path / "tagged.rrd"
    # Frames 0-19: the tracker's first errors on this world (the automatic tags' events) come
    # at frame 18 with the PointRCNN-calibrated detector.
    assert replay_main(["--data", str(world_root), "--seq", "0000", "--frames", "0:20",
                        "--max-points", "500", "--save", str(rrd), "--db", str(db)]) == 0
    with AnnotationStore(db, readonly=True) as store:
        expected = [a for a in store.query(seq="0000") if a.frames.start < 20]
    logged = column(rrd, "/annotations/log", "TextLog:text")
    assert len(logged) == len(expected) and len(expected) > 7
    levels = {v[0] for _, v in column(rrd, "/annotations/log", "TextLog:level")}
    assert levels == {"HUMAN", "AUTO"}
    lines = [v[0] for _, v in logged]
    assert any(line.startswith("#occlusion frame 5 gt") and "behind the bus" in line
               for line in lines)

    human = dict(column(rrd, "/world/ego/annotations/human", "Boxes3D:labels"))
    assert sorted(human[5]) == sorted(["#occlusion #distance", "#association"])
    assert human[6] == []                                      # cleared after the frame
    assert 2 not in human                                      # a frame range has no box
    ids = dict(column(rrd, "/world/ego/annotations/human", "track_id"))
    assert sorted(ids[5]) == sorted([refs["gt"], refs["track"]])
    corrections = dict(column(rrd, "/world/ego/annotations/corrections", "Boxes3D:labels"))
    assert corrections[5] == [f"corrected gt {refs['gt']} (h) #label-error"]
    assert corrections[7] == ["added gt 900 #label-error"]
    half = dict(column(rrd, "/world/ego/annotations/corrections", "Boxes3D:half_sizes"))
    assert half[5][0][1] == pytest.approx(3.5 / 2)            # the corrected height
    assert sorted(rows_per_frame(rrd, "/world/ego/annotations/links")) == [5, 6]
    auto_frames = rows_per_frame(rrd, "/world/ego/annotations/auto")
    assert auto_frames and min(auto_frames) >= 0 and max(auto_frames) <= 20


def test_tags_by_event_groups_failures_by_tag_with_the_human_auto_split(capsys, tmp_path,
                                                                         world_root,
                                                                         sim_results):
    db = tmp_path / "s.sqlite"
    events = report_events(world_root, sim_results)
    ids = [e["event_id"] for e in events]
    fn = next(e for e in events if e["kind"] == "FN")
    gt_id = int(fn["event_id"].split(":")[3])
    annotate(capsys, "--db", db, "auto", "--results", sim_results)
    annotate(capsys, "--db", db, "--data", world_root, "add", "--event", fn["event_id"],
             "--tag", "occlusion", "--note", "human says so")
    annotate(capsys, "--db", db, "--data", world_root, "add", "--seq", fn["seq"], "--frames",
             f"{fn['frame']}:{fn['frame'] + 3}", "--gt", gt_id, "--tag", "label-error")
    annotate(capsys, "--db", db, "--data", world_root, "add", "--seq", "0001", "--frames",
             "10:12", "--tag", "lighting")
    tags = tags_by_event(db, ids, data_root=world_root, results=sim_results)
    assert set(tags) == set(ids)
    on_gt = {e["event_id"] for e in events if e["seq"] == fn["seq"]
             and fn["frame"] <= e["frame"] < fn["frame"] + 3
             and int(e["event_id"].split(":")[3]) == gt_id}
    assert {e for e, items in tags.items()
            if any(t.tag == "label-error" and t.via == "gt" for t in items)} == on_gt
    in_frames = {e["event_id"] for e in events if e["seq"] == "0001"
                 and 10 <= e["frame"] < 12}
    assert {e for e, items in tags.items() if any(t.via == "frames" for t in items)} \
        == in_frames
    groups = {g.tag: g for g in group_by_tag(tags)}
    with AnnotationStore(db, readonly=True) as store:
        auto_occlusion = {a.event_id for a in store.query(source="auto", tag="occlusion")}
    occlusion = groups["occlusion"]
    assert occlusion.auto == len(auto_occlusion) and occlusion.human == 1
    assert occlusion.both == int(fn["event_id"] in auto_occlusion)
    assert set(occlusion.event_ids) == auto_occlusion | {fn["event_id"]}
    split = source_split(tags)
    assert split["events"] == len(ids) and split["untagged"] == 0     # auto tags every event
    assert split["human"] == len(on_gt | in_frames | {fn["event_id"]})
    # A missing database means no tags, and is not created.
    missing = tmp_path / "none.sqlite"
    assert all(v == [] for v in tags_by_event(missing, ids[:5]).values())
    assert not missing.exists()


def records(**columns) -> ErrorRecords:
    n = len(columns["kind"])
    defaults = dict(sequence=np.full(n, "0000"), frame=np.arange(n), gt_id=np.full(n, 1),
                    track_id=np.full(n, 2), previous_track_id=np.full(n, -1),
                    iou=np.zeros(n), distance_m=np.full(n, 10.0), height_px=np.full(n, 50.0),
                    truncation=np.zeros(n), occlusion=np.zeros(n, np.int64),
                    gt_index=np.zeros(n, np.int64), result_index=np.zeros(n, np.int64))
    defaults.update({k: np.asarray(v) for k, v in columns.items()})
    return ErrorRecords(**defaults)


def test_auto_rules_on_hand_made_events():
    r = records(kind=["FN", "FN", "FP", "FP", "IDS", "TP", "FRAG", "FN"],
                occlusion=[2, 1, -1, -1, 0, 3, 3, 0],
                truncation=[0.0, 0.5, -1, -1, 0, 0, 0, 0],
                distance_m=[10, 55, 12, 80, 10, 90, 10, 10],
                iou=[0.0, 0.0, 0.05, 0.3, 0.8, 0.9, 0.7, 0.2])
    brightness = np.array([np.nan, 30, 200, 200, 200, 20, 200, 120])
    detection_iou = np.array([0.7, 0.1, np.nan, np.nan, np.nan, np.nan, np.nan, 0.6])
    got: dict[int, set[str]] = {}
    for row, tag, reason in event_tags(r, brightness, detection_iou):
        got.setdefault(row, set()).add(tag)
        assert reason
    assert got == {
        0: {"occlusion"},                                   # a detection was there: no miss
        1: {"truncation", "distance", "lighting", "detector-miss"},
        2: {"detector-false-positive"},
        3: {"distance"},                                    # near a GT box: not the detector
        4: {"association"},
        6: {"occlusion", "association"},
        7: {"other"},
    }                                                       # row 5 (a TP) is not an error
    stricter = AutoTagConfig(occlusion_min=3, distance_min_m=60, dark_max=10)
    got = {}
    for row, tag, _ in event_tags(r, brightness, detection_iou, stricter):
        got.setdefault(row, set()).add(tag)
    assert got[0] == {"other"} and got[1] == {"truncation", "detector-miss"}
    assert got[3] == {"distance"} and got[6] == {"occlusion", "association"}
