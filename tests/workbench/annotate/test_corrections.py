"""Label corrections exported as label_02: read back by tracker.kitti, change the evaluation
exactly as the same edit made by hand on the label arrays does."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.cli.evaluate import main as evaluate_main
from tracker.geometry import iou_2d
from tracker.kitti import load_tracking_file
from tracker.metrics import EvalConfig, evaluate, evaluate_dirs
from tracker.sequence import Sequence
from workbench.annotate.cli import main
from workbench.annotate.store import AnnotationStore

SEQS = ["0000", "0001"]


def annotate(capsys, *args) -> int:
    code = main([str(a) for a in args])
    capsys.readouterr()
    return code


def lone_true_positive(world, results):
    """A TP of sequence 0000 whose result box overlaps no other label of its frame and is one
    the devkit would not ignore unmatched (taller than 25 px, not under a DontCare region):
    deleting its GT box must turn exactly that match into one false positive. Its object has
    at least three more labelled frames (the test renames part of its trajectory)."""
    evaluation = evaluate_dirs(world, results, SEQS, EvalConfig("car"))
    records = evaluation.records
    gt = Sequence(world, "0000").gt
    tracks = load_tracking_file(results / "0000.txt")
    tp = records[(records.kind == "TP") & (records.sequence == "0000")]
    for i in range(len(tp)):
        frame, gt_row = int(tp.frame[i]), int(tp.gt_index[i])
        others = np.nonzero((gt.frame == frame) & (np.arange(len(gt)) != gt_row))[0]
        box = tracks.box2d_px[int(tp.result_index[i])][None]
        tall = box[0, 3] - box[0, 1] > 30
        later = int(((gt.track_id == tp.gt_id[i]) & (gt.frame > frame)).sum())
        if tall and later >= 3 and iou_2d(box, gt.box2d_px[others]).max(initial=0.0) < 0.05:
            return evaluation, frame, int(tp.gt_id[i]), gt_row
    raise AssertionError("no isolated true positive in the sample run")


def test_label_02_export_is_read_back_and_changes_the_evaluation(capsys, tmp_path, world_root,
                                                                 sim_results):
    base, frame, gt_id, gt_row = lone_true_positive(world_root, sim_results)
    gt = Sequence(world_root, "0000").gt
    trajectory = gt[(gt.track_id == gt_id) & (gt.frame > frame)]
    assert len(trajectory) >= 3
    rename = (int(trajectory.frame[0]), int(trajectory.frame[2]))
    empty_frame = 20
    db = tmp_path / "c.sqlite"
    common = ["--db", db, "--data", world_root, "correct", "--seq", "0000"]
    assert annotate(capsys, *common, "--frame", frame, "--gt", gt_id, "--delete") == 0
    # A car nobody tracked, on the far left of the road.
    assert annotate(capsys, *common, "--frame", empty_frame, "--add",
                    "type=Car,track_id=900,h=1.5,w=1.6,l=4,x=-9,y=1.8,z=25,rotation_y=0") == 0
    assert annotate(capsys, *common, "--frames", f"{rename[0]}:{rename[1]}", "--gt", gt_id,
                    "--set", "track_id=901") == 0
    out = tmp_path / "corrected"
    assert annotate(capsys, "--db", db, "--data", world_root, "export", "--format",
                    "label_02", "--out", out) == 0

    # Read back by tracker.kitti: exactly the three edits, every other line byte-identical.
    original_lines = (world_root / "training/label_02/0000.txt").read_text().splitlines()
    corrected_lines = (out / "training/label_02/0000.txt").read_text().splitlines()
    changed = set(original_lines) - set(corrected_lines)
    added = set(corrected_lines) - set(original_lines)
    n_renamed = rename[1] - rename[0]
    assert len(changed) == 1 + n_renamed and len(added) == 1 + n_renamed
    corrected = load_tracking_file(out / "training/label_02/0000.txt")
    assert not ((corrected.frame == frame) & (corrected.track_id == gt_id)).any()
    new = corrected[corrected.track_id == 900]
    assert new.frame.tolist() == [empty_frame] and new.cls.tolist() == ["Car"]
    np.testing.assert_allclose(new.xyz_cam_m[0], [-9, 1.8, 25])
    renamed = corrected[corrected.track_id == 901]
    assert renamed.frame.tolist() == list(range(*rename))
    assert (out / "training/label_02/0001.txt").read_bytes() == \
        (world_root / "training/label_02/0001.txt").read_bytes()

    # The oracle: the same edits made on the label arrays, evaluated in memory.
    with AnnotationStore(db, readonly=True) as store:
        fields = next(a for a in store.query() if a.correction_dict["op"] == "add") \
            .correction_dict["fields"]
    keep = np.ones(len(gt), bool)
    keep[gt_row] = False
    track_id = gt.track_id.copy()
    track_id[(gt.track_id == gt_id) & (gt.frame >= rename[0]) & (gt.frame < rename[1])] = 901
    extra = BoxesCam.create(frame=empty_frame, track_id=900, cls_name="Car",
                            truncation=fields["truncated"], occlusion=fields["occluded"],
                            alpha_rad=fields["alpha"],
                            box2d_px=[[fields[k] for k in ("x1", "y1", "x2", "y2")]],
                            hwl_m=[[1.5, 1.6, 4.0]], xyz_cam_m=[[-9, 1.8, 25]],
                            rotation_y_rad=[0.0])
    edited = BoxesCam.concatenate([gt.replace(track_id=track_id)[keep], extra])
    edited = edited[np.argsort(edited.frame, kind="stable")]
    sequences = {s: Sequence(world_root, s) for s in SEQS}
    oracle = evaluate({"0000": edited, "0001": sequences["0001"].gt},
                      {s: load_tracking_file(sim_results / f"{s}.txt") for s in SEQS},
                      {s: sequences[s].num_frames for s in SEQS}, EvalConfig("car"))
    after = evaluate_dirs(out, sim_results, SEQS, EvalConfig("car"))
    assert after.total == oracle.total
    # And by hand: the deleted GT's match became a false positive, the added car a miss.
    assert after.total.tp == base.total.tp - 1 and after.total.fp == base.total.fp + 1
    assert after.total.fn == base.total.fn + 1
    # The command line reads the corrected data root the same way.
    assert evaluate_main(["--data", str(out), "--results", str(sim_results), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["total"]["fp"] == oracle.total.fp and printed["total"]["tp"] == oracle.total.tp
    provenance = json.loads((out / "corrections.json").read_text())
    assert len(provenance["applied"]) == 3 and provenance["warnings"] == []


def test_export_replaces_its_own_folder_only_and_warns_on_a_correction_left_without_box(
        capsys, tmp_path, world_root, refs):
    db = tmp_path / "c.sqlite"
    common = ["--db", db, "--data", world_root, "correct", "--seq", "0000", "--frame", 5]
    assert annotate(capsys, *common, "--gt", refs["gt"], "--delete") == 0
    assert annotate(capsys, *common, "--gt", refs["gt"], "--set", "h=2") == 0
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    code = main(["--db", str(db), "--data", str(world_root), "export", "--format", "label_02",
                 "--out", str(foreign)])
    assert code == 2 and "never replaces it" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "mine"
    out = tmp_path / "out"
    export = ["--db", str(db), "--data", str(world_root), "export", "--format", "label_02",
              "--out", str(out)]
    assert main(export) == 0 and "not applied" in capsys.readouterr().err
    before = (out / "corrections.json").read_text()
    code = main(export)                   # the same again: refused without --overwrite
    assert code == 2 and "pass --overwrite" in capsys.readouterr().err
    assert (out / "corrections.json").read_text() == before
    assert main([*export, "--overwrite"]) == 0        # replaces the first
    assert "not applied" in capsys.readouterr().err
    assert json.loads((out / "corrections.json").read_text())["made_utc"] != \
        json.loads(before)["made_utc"]
    provenance = json.loads((out / "corrections.json").read_text())
    assert len(provenance["applied"]) == 1 and len(provenance["warnings"]) == 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.parametrize("fields, message", [
    ("track_id=1e30", "--set: field track_id: 1e30 is outside [0, 9223372036854775807]"),
    ("track_id=9223372036854775808", "field track_id"), ("track_id=-1", "field track_id"),
    ("track_id=2.5", "expected an integer"), ("x=1e30", "field x: 1e30 is outside [-500, 500]"),
    ("y=-101", "field y"), ("z=nan", "field z: not finite"), ("h=31", "field h"),
    ("w=0", "a size must be positive"), ("rotation_y=7", "field rotation_y"),
    ("alpha=-7", "field alpha"), ("x1=1e6", "field x1"), ("occluded=4", "field occluded"),
    ("truncated=3", "field truncated")])
def test_a_correction_out_of_the_readers_range_is_refused_when_written(capsys, tmp_path,
                                                                       world_root, refs, fields,
                                                                       message):
    db = tmp_path / "c.sqlite"
    code = main(["--db", str(db), "--data", str(world_root), "correct", "--seq", "0000",
                 "--frame", "5", "--gt", str(refs["gt"]), "--set", fields])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and message in lines[0], lines
    assert not db.exists()


def test_corrections_at_the_edges_of_the_ranges_export_as_label_files_the_readers_take(
        capsys, tmp_path, world_root, refs):
    db = tmp_path / "c.sqlite"
    edges = ("track_id=9223372036854775807,h=30,w=0.01,l=30,x=-500,y=100,z=500,"
             "rotation_y=-6.283,alpha=-10,x1=-100000,y1=0,x2=100000,y2=375,occluded=3,"
             "truncated=2")
    assert annotate(capsys, "--db", db, "--data", world_root, "correct", "--seq", "0000",
                    "--frame", 5, "--gt", refs["gt"], "--set", edges) == 0
    out = tmp_path / "labels"
    assert annotate(capsys, "--db", db, "--data", world_root, "export", "--format", "label_02",
                    "--out", out) == 0
    labels = load_tracking_file(out / "training" / "label_02" / "0000.txt")
    row = (labels.frame == 5) & (labels.track_id == 2**63 - 1)
    assert row.sum() == 1
    assert labels.hwl_m[row][0].tolist() == [30.0, 0.01, 30.0]
    assert labels.xyz_cam_m[row][0].tolist() == [-500.0, 100.0, 500.0]
