"""python -m tracker.evaluate: the results' manifest decides the class and the sequences; a
contradicting --cls, a folder without results, a typo in a path are one line, exit 2."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.commands import assert_user_error, run_cli
from tests.synthetic import LABEL, write_calib_file, write_root
from tracker.boxes import BoxesCam
from tracker.kitti import write_results
from tracker.outputs import write_stamp

PEDESTRIAN = "detections/pointrcnn/Pedestrian"


def evaluate(*args):
    return run_cli("tracker.evaluate", *args)


@pytest.fixture(scope="module")
def pedestrian_run(kitti_root, tmp_path_factory):
    """A Pedestrian run on 0000 and 0002 (its config.json says Pedestrian)."""
    out = tmp_path_factory.mktemp("ped") / "results"
    proc = run_cli("tracker.track", "--data", kitti_root, "--dets", kitti_root / PEDESTRIAN,
                   "--cls", "Pedestrian", "--seqs", "0000,0002", "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


def test_a_pedestrian_run_is_scored_as_pedestrian(kitti_root, pedestrian_run):
    """It was scored as Car (MOTA 0.00 %, every pedestrian a miss, exit 0)."""
    proc = evaluate("--data", kitti_root, "--results", pedestrian_run, "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["config"]["cls"] == "pedestrian"
    assert sorted(result["per_sequence"]) == ["0000", "0002"]
    assert result["total"]["tp"] > 0 and result["total"]["mota"] > 0.2


def test_a_contradicting_cls_is_refused_naming_both(kitti_root, pedestrian_run):
    proc = evaluate("--data", kitti_root, "--results", pedestrian_run, "--cls", "car")
    assert_user_error(proc, "--cls Car contradicts", str(pedestrian_run / "config.json"),
                      "the run tracked Pedestrian")
    ok = evaluate("--data", kitti_root, "--results", pedestrian_run, "--cls", "PEDESTRIAN")
    assert ok.returncode == 0, ok.stderr


def test_the_manifest_sequences_are_evaluated_without_seqs(kitti_root, pedestrian_run):
    """A partial run (a partial batch) lists only the sequences it wrote: those are scored,
    not every labelled sequence (which failed: result file not found)."""
    proc = evaluate("--data", kitti_root, "--results", pedestrian_run)
    assert proc.returncode == 0, proc.stderr
    assert "2 sequences" in proc.stdout and "0003" not in proc.stdout
    refused = evaluate("--data", kitti_root, "--results", pedestrian_run, "--seqs", "0003")
    assert_user_error(refused, "--seqs: 0003 not in the run")


def test_run_sequences_without_labels_are_skipped_with_a_note(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 12, "0001": 12}, labels=True)
    (root / "training" / "label_02" / "0001.txt").unlink()
    out = tmp_path / "results"
    assert run_cli("tracker.track", "--data", root, "--dets", dets, "--out",
                   out).returncode == 0
    proc = evaluate("--data", root, "--results", out)
    assert proc.returncode == 0, proc.stderr
    assert "note: no labels for 0001" in proc.stderr and "1 sequences" in proc.stdout
    (root / "training" / "label_02" / "0000.txt").unlink()
    assert_user_error(evaluate("--data", root, "--results", out),
                      "none of the sequences", "(0000, 0001) has a label file")


def test_a_folder_without_result_files_is_named_for_what_it_is(kitti_root, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    write_stamp(run, "python -m tracker.train")
    assert_user_error(evaluate("--data", kitti_root, "--results", run),
                      "no result files (00NN.txt)", "an output of python -m tracker.train")
    assert_user_error(evaluate("--data", kitti_root, "--results", tmp_path / "nowhere"),
                      "nowhere: no such folder")


def test_a_typo_in_data_says_no_such_folder(pedestrian_run):
    assert_user_error(evaluate("--data", "../shared/kiti", "--results", pedestrian_run),
                      "--data ../shared/kiti: no such folder")


def test_hints_list_only_labelled_sequences(tmp_path):
    root = tmp_path / "data"
    write_root(root, {"0000": 8}, labels=True)
    write_calib_file(root / "training" / "calib" / "0007.txt")     # calibration, no labels
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "0000.txt").write_text("")
    line = assert_user_error(evaluate("--data", root, "--results", tmp_path / "res", "--seqs",
                                      "seq_x"), "--seqs: sequence name 'seq_x'")
    assert line.endswith("try 0000")
    missing = assert_user_error(evaluate("--data", root, "--results", tmp_path / "res",
                                         "--seqs", "0007"), "0007.txt: label file not found")
    assert "labelled sequences: 0000)" in missing


def test_a_deeply_nested_manifest_is_one_line(kitti_root, tmp_path):
    res = tmp_path / "res"
    res.mkdir()
    (res / "0000.txt").write_text("")
    (res / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    assert_user_error(evaluate("--data", kitti_root, "--results", res),
                      str(res / "config.json"), "nested")


# ----------------------------- labels and results outside the sequence, empty labels, stale files
def test_a_label_frame_typo_is_an_error_not_ten_million_frames(call, kitti_root, tmp_path):
    root = tmp_path / "kitti"
    (root / "training" / "label_02").mkdir(parents=True)
    shutil.copytree(kitti_root / "training" / "calib", root / "training" / "calib")
    lines = (kitti_root / "training" / "label_02" / "0000.txt").read_text().splitlines()
    lines[40] = "10000000 " + lines[40].split(" ", 1)[1]
    (root / "training" / "label_02" / "0000.txt").write_text("\n".join(lines) + "\n")
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.txt").write_text("")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert_user_error(out, "label_02/0000.txt:41: field frame: 10000000 is outside the "
                           "sequence (frames 0..153, the KITTI train split's frame table)")
    write_results(results / "0000.txt", BoxesCam.create(
        xyz_cam_m=[[1, 1, 10]], hwl_m=[[1, 1, 1]], rotation_y_rad=[0], frame=[154],
        track_id=[1], score=[1.0]))
    (root / "training" / "label_02" / "0000.txt").write_text(LABEL + "\n")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert_user_error(out, "results/0000.txt:1: field frame: 154 is outside the sequence")


def test_an_empty_label_file_says_there_is_no_ground_truth(call, kitti_root, tmp_path):
    root = tmp_path / "kitti"
    (root / "training" / "label_02").mkdir(parents=True)
    shutil.copytree(kitti_root / "training" / "calib", root / "training" / "calib")
    (root / "training" / "label_02" / "0000.txt").write_text("")
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.txt").write_text("")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert out.returncode == 0, out.stderr
    assert "note: no ground truth of class car" in out.stderr
    total = next(line for line in out.stdout.splitlines() if line.startswith("TOTAL"))
    assert total.split()[1] == "n/a" and "inf" not in out.stdout
    assert "155 frames" in out.stdout            # N + 1 of the frame table, not one frame


def test_evaluate_warns_about_result_files_the_manifest_does_not_list(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 15, "0002": 15}, labels=True)
    out = tmp_path / "results"
    assert call("tracker.track", "--data", root, "--dets", dets, "--out", out, "--seqs",
                   "0000").returncode == 0
    shutil.copy(out / "0000.txt", out / "0002.txt")      # a stale file from another run
    ev = call("tracker.evaluate", "--data", root, "--results", out)
    assert ev.returncode == 0, ev.stderr
    assert f"warning: {out / '0002.txt'} is not listed in {out / 'config.json'}" in ev.stderr
    assert "0000.txt is not listed" not in ev.stderr
