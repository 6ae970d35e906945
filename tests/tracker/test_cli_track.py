"""python -m tracker.track as a newcomer runs it: the class checked against the class table and
against the detections, paths and sequence names that say what is wrong, in one line, exit 2."""

from __future__ import annotations

import pytest

from tests.test_reliability import assert_user_error, run_cli, write_calib_file, write_root
from tracker.kitti import load_detections, write_detections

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
