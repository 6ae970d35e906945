"""python -m tracker.track as a newcomer runs it: the class checked against the class table and
against the detections, paths and sequence names that say what is wrong, in one line, exit 2."""

from __future__ import annotations

import json
import shutil
import signal

import pytest

from tests.commands import assert_user_error, listing, run_cli, start_cli, wait_for
from tests.synthetic import write_calib_file, write_root
from tracker.kitti import load_detections, write_detections
from tracker.outputs import write_stamp

CAR, PEDESTRIAN = "detections/pointrcnn/Car", "detections/pointrcnn/Pedestrian"


def track(*args):
    return run_cli("tracker.track", *args)


def test_a_class_outside_the_class_table_is_refused(kitti_root, tmp_path):
    proc = track("--data", kitti_root, "--dets", kitti_root / CAR, "--out", tmp_path / "out",
                 "--cls", "Truck")
    assert_user_error(proc, "--cls: unknown class 'Truck'", "Car, Pedestrian, Cyclist")
    assert not (tmp_path / "out").exists()


def test_detections_of_another_class_are_refused_and_name_the_class(kitti_root, tmp_path):
    """Pedestrian detections with the default --cls Car tracked nothing and exited 0. Now:
    exit 2 naming the class the files hold, and an earlier result in --out stays whole."""
    out = tmp_path / "out"
    assert track("--data", kitti_root, "--dets", kitti_root / CAR, "--out", out, "--seqs",
                 "0000").returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = track("--data", kitti_root, "--dets", kitti_root / PEDESTRIAN, "--out", out,
                 "--overwrite")
    assert_user_error(proc, f"--dets {kitti_root / PEDESTRIAN} (10 sequences): no Car "
                      "detection (the files hold Pedestrian 6648); pass --cls Pedestrian, or "
                      "--dets with Car detections")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    alone = track("--data", kitti_root, "--dets", kitti_root / PEDESTRIAN, "--out",
                  tmp_path / "r", "--seqs", "0000", "--cls", "cyclist")
    assert_user_error(alone, f"--dets {kitti_root / PEDESTRIAN / '0000.txt'}: no Cyclist "
                      "detection (the file holds Pedestrian 525); pass --cls Pedestrian")
    assert not (tmp_path / "r").exists()


def test_the_run_says_how_many_detections_of_the_class_it_tracked(kitti_root, tmp_path):
    """Car and Pedestrian rows in one file: the Car rows are tracked, the others counted as
    ignored; a sequence without a Car gets one note naming what its file holds."""
    dets = tmp_path / "dets"
    cars = load_detections(kitti_root / CAR / "0000.txt")
    people = load_detections(kitti_root / PEDESTRIAN / "0000.txt")
    write_detections(dets / "0000.txt", cars.concatenate([cars, people]))
    write_detections(dets / "0002.txt", load_detections(kitti_root / PEDESTRIAN / "0002.txt"))
    proc = track("--data", kitti_root, "--dets", dets, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert (f"tracks of {len(cars):,} Car detections; ignored: "
            f"{len(people) + len(load_detections(dets / '0002.txt')):,} Pedestrian)"
            ) in proc.stdout
    notes = [line for line in proc.stderr.splitlines() if line.startswith("note:")]
    assert notes == [f"note: sequence 0002: no Car detections (its file holds "
                     f"{len(load_detections(dets / '0002.txt')):,} Pedestrian)"]
    assert (tmp_path / "out" / "0002.txt").read_text() == ""


def test_many_sequences_without_the_class_are_one_note(tmp_path):
    frames = {f"{k:04d}": 8 for k in range(8)}
    dets = write_root(tmp_path / "data", frames)
    for name in list(frames)[1:]:
        (dets / f"{name}.txt").write_text("")
    proc = track("--data", tmp_path / "data", "--dets", dets, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    notes = [line for line in proc.stderr.splitlines() if line.startswith("note:")]
    assert notes == ["note: no Car detections in 7 of 8 sequences: 0001, 0002, 0003, 0004, "
                     "0005, 0006, 0007"]


@pytest.mark.parametrize("data, snippet", [
    ("../shared/kiti", "--data ../shared/kiti: no such folder"),
    ("{root}/training", "not a dataset root (no training/calib folder"),
    ("{root}/training/calib/0000.txt", "not a folder"),
])
def test_a_wrong_data_path_says_what_is_wrong(kitti_root, tmp_path, data, snippet):
    data = data.format(root=kitti_root)
    proc = track("--data", data, "--dets", kitti_root / CAR, "--out", tmp_path / "out")
    line = assert_user_error(proc, snippet)
    assert "available: none" not in line
    if data.endswith("training"):
        assert f"did you mean {kitti_root}?" in line


def test_a_wrong_dets_path_says_no_such_folder(kitti_root, tmp_path):
    proc = track("--data", kitti_root, "--dets", kitti_root / "detections/pointrcnn/Carr",
                 "--out", tmp_path / "out")
    assert_user_error(proc, "Carr: no such folder")


def test_sequence_hints_list_the_sequences_with_detections(tmp_path):
    """Calibration for three sequences, detections for one: the hints name that one."""
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 8})
    for name in ("0001", "0005"):
        write_calib_file(root / "training" / "calib" / f"{name}.txt")
    (root / "training" / "seqmap.txt").write_text(
        "0000 empty 000000 000008\n0001 empty 000000 000008\n0005 empty 000000 000008\n")
    bad_name = assert_user_error(track("--data", root, "--dets", dets, "--out", tmp_path / "o",
                                       "--seqs", "seq_x"), "--seqs: sequence name 'seq_x'")
    assert bad_name.endswith("try 0000")
    missing = assert_user_error(track("--data", root, "--dets", dets, "--out", tmp_path / "o",
                                      "--seqs", "0005"), "0005.txt: detection file not found")
    assert missing.endswith("--dets: 0000)") and "0001" not in missing


# ------------------------------------------------ bad input is one message; labels are never read
def test_an_outlier_row_through_the_command_is_one_message(kitti_root, tmp_path):
    dets = tmp_path / "dets"
    dets.mkdir()
    lines = (kitti_root / CAR / "0000.txt").read_text().splitlines()
    parts = lines[100].split(",")
    parts[6] = "1e15"
    lines.insert(101, ",".join(parts))
    (dets / "0000.txt").write_text("\n".join(lines) + "\n")
    out = run_cli("tracker.track", "--data", kitti_root, "--dets", dets, "--out", tmp_path / "r")
    assert_user_error(out, "0000.txt:102: field score", "|score| must be <= 10000")
    assert not (tmp_path / "r").exists()


def test_a_label_folder_as_dets_is_refused(call, kitti_root, tmp_path):
    out = call("tracker.track", "--data", kitti_root, "--dets",
                  kitti_root / "training" / "label_02", "--seqs", "0000", "--out", tmp_path / "r")
    assert_user_error(out, "label_02/0000.txt:1: no score column", "tracking format")


def test_unreadable_input_and_unwritable_output_are_one_message(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 10})
    (dets / "0000.txt").unlink()
    (dets / "0000.txt").mkdir()
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out",
                              tmp_path / "r"), "0000.txt: is a folder")
    dets = write_root(tmp_path / "data2", {"0000": 10})
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert_user_error(call("tracker.track", "--data", tmp_path / "data2", "--dets", dets,
                              "--out", a_file), "exists and is not a folder")
    assert_user_error(call("tracker.track", "--data", tmp_path / "data2", "--dets", dets,
                              "--out", a_file / "sub"), "--out")
    assert a_file.read_text() == "x"


def test_tracking_never_reads_the_labels(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 20, "0001": 20})
    baseline = call("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "a")
    assert baseline.returncode == 0, baseline.stderr
    labels = root / "training" / "label_02"
    labels.mkdir(parents=True)
    (labels / "0000.txt").write_bytes(b"\xff\xfe garbage that no reader accepts\n")
    (labels / "0001.txt").mkdir()                    # not even a file
    again = call("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "b")
    assert again.returncode == 0, again.stderr
    for name in ("0000.txt", "0001.txt"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # A test split has no labels at all.
    shutil.move(root / "training", root / "testing")
    test_split = call("tracker.track", "--data", root, "--dets", dets, "--out",
                         tmp_path / "c", "--split", "testing")
    assert test_split.returncode == 0, test_split.stderr


# --------------------------------- results whole or absent: --overwrite, Ctrl-C, two runs at once
def test_track_refuses_a_non_empty_out_and_overwrite_replaces_it_whole(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 15, "0002": 15})
    out = tmp_path / "results"
    first = call("tracker.track", "--data", root, "--dets", dets, "--out", out)
    assert first.returncode == 0, first.stderr
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                              "--seqs", "0000"), "earlier output", "--overwrite")
    again = call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                    "--seqs", "0000", "--overwrite")
    assert again.returncode == 0, again.stderr
    assert listing(out) == ["0000.txt", "config.json"]  # no stale 0002
    manifest = json.loads((out / "config.json").read_text())
    assert manifest["result_files"] == ["0000.txt"] and manifest["sequences"] == ["0000"]
    assert manifest["frames"]["0000"]["num_frames"] == 15
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_text("precious")
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out", foreign,
                              "--overwrite"), "not an output of this project's commands")
    assert (foreign / "holiday.jpg").read_text() == "precious"


@pytest.mark.slow
def test_ctrl_c_during_track_leaves_the_old_results_untouched(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {f"{i:04d}": 300 for i in range(12)})
    out = tmp_path / "results"
    out.mkdir()
    (out / "config.json").write_text('{"result_files": ["0000.txt"]}\n')
    (out / "0000.txt").write_text("old\n")
    write_stamp(out, "python -m tracker.track")
    proc = start_cli("tracker.track", "--data", root, "--dets", dets, "--out", out,
                     "--overwrite")
    tmp = tmp_path / f".results.tmp-{proc.pid}"
    wait_for(lambda: tmp.is_dir() and any(tmp.glob("*.txt")) or proc.poll() is not None,
             what="the first result file")
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "interrupted"
    assert listing(out) == ["0000.txt", "config.json"]
    assert (out / "0000.txt").read_text() == "old\n"
    assert not tmp.exists()


@pytest.mark.slow
def test_two_runs_on_one_out_leave_one_whole_result(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {f"{i:04d}": 60 for i in range(4)})
    out = tmp_path / "results"
    runs = [start_cli("tracker.track", "--data", root, "--dets", dets, "--out", out,
                      "--overwrite", *seqs) for seqs in ([], ["--seqs", "0001,0003"])]
    codes = [run.wait(timeout=120) for run in runs]
    assert 0 in codes and set(codes) <= {0, 2}, codes
    manifest = json.loads((out / "config.json").read_text())
    assert listing(out) == sorted([*manifest["result_files"], "config.json"])
    fresh = tmp_path / "fresh"
    seqs = ["--seqs", ",".join(manifest["sequences"])]
    assert run_cli("tracker.track", "--data", root, "--dets", dets, "--out", fresh,
                   *seqs).returncode == 0
    for name in manifest["result_files"]:
        assert (out / name).read_bytes() == (fresh / name).read_bytes()
    assert not list(tmp_path.glob(".results.*"))
