"""The lazy Sequence: where its frame count comes from (seqmap, oxts, the KITTI table, frame
files, detections), frame files that skip a number, and the one check that a run holds rows of
its class (tracker.sequence.class_presence) as tracker.track, the replay, the report and the
batch make it."""

from __future__ import annotations

import shutil

import pytest

from tests.synthetic import write_calib_file, write_root
from tracker.errors import DataError
from tracker.kitti import load_detections
from tracker.sequence import Sequence, class_presence


def test_frame_count_order_seqmap_oxts_kitti_table_frame_files_detections(tmp_path,
                                                                          tiny_world):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 30}, seqmap=True)
    assert Sequence(root, "0000", dets).frame_count[0] == 30
    (root / "training" / "seqmap.txt").unlink()
    # No seqmap, no oxts: a KITTI train name uses the devkit's table (0000 has 154 frames).
    assert Sequence(root, "0000", dets).frame_count == (154, "the KITTI train split's frame "
                                                              "table")
    shutil.copytree(root / "training" / "calib", root / "training" / "calib_copy")
    (root / "training" / "calib" / "0000.txt").rename(root / "training" / "calib" / "0100.txt")
    shutil.copy(dets / "0000.txt", dets / "0100.txt")
    image_dir = root / "training" / "image_02" / "0100"
    image_dir.mkdir(parents=True)
    for f in range(25):
        (image_dir / f"{f:06d}.png").write_bytes(b"")
    (image_dir / "Thumbs.db").write_bytes(b"stray")         # a stray file adds no frame
    (image_dir / "000025.png.bak").write_bytes(b"stray")
    assert Sequence(root, "0100", dets).frame_count[0] == 25
    shutil.rmtree(image_dir)
    last = int(load_detections(dets / "0100.txt").frame.max())
    assert Sequence(root, "0100", dets).frame_count == (last + 1, f"the last frame of "
                                                                  f"{dets / '0100.txt'}")
    # The simulated world reuses KITTI names with 12 frames: counted from its own data.
    assert Sequence(tiny_world, "0000").num_frames == 12


def test_a_gap_in_the_frame_files_is_an_error(tmp_path):
    root = tmp_path / "data"
    write_calib_file(root / "training" / "calib" / "0100.txt")
    folder = root / "training" / "velodyne" / "0100"
    folder.mkdir(parents=True)
    for f in (0, 1, 3):
        (folder / f"{f:06d}.bin").write_bytes(b"")
    with pytest.raises(DataError, match=r"velodyne/0100: frame files are not numbered 0..2 "
                                        r"\(frame 000002 is missing"):
        _ = Sequence(root, "0100").frame_count


def test_rows_of_the_class_pass_with_a_headline_and_a_note_per_sequence_without(tmp_path):
    counts = {"0000": {"Car": 1200, "Pedestrian": 3}, "0001": {"Pedestrian": 7}, "0002": {}}
    presence = class_presence(counts, "Car", tmp_path)
    assert presence.per_sequence == {"0000": 1200, "0001": 0, "0002": 0}
    assert presence.headline() == "1,200 Car detections; ignored: 10 Pedestrian"
    assert presence.notes() == ["sequence 0001: no Car detections (its file holds 7 Pedestrian)",
                                "sequence 0002: no Car detections (empty file)"]
    many = {f"{k:04d}": {} for k in range(7)} | {"0009": {"Car": 1}}
    assert class_presence(many, "Car", tmp_path).notes() == [
        "no Car detections in 7 of 8 sequences: 0000, 0001, 0002, 0003, 0004, 0005, 0006"]


def test_files_of_another_class_are_refused_naming_the_file_and_the_fix(tmp_path):
    with pytest.raises(DataError) as one:
        class_presence({"0000": {"Pedestrian": 5, "Van": 1}}, "Car", tmp_path)
    assert str(one.value) == (f"--dets {tmp_path / '0000.txt'}: no Car detection (the file "
                              f"holds Pedestrian 5, Van 1); pass --cls Pedestrian, or --dets "
                              f"with Car detections")
    with pytest.raises(DataError, match=r"\(2 sequences\): no Car detection \(the files hold "
                                        r"Cyclist 4\)"):
        class_presence({"0000": {"Cyclist": 4}, "0001": {}}, "Car", tmp_path)


def test_results_count_the_neutral_class_and_may_be_empty(tmp_path):
    results = tmp_path / "r"
    vans = class_presence({"0000": {"Van": 3}}, "Car", results, "result", "--results",
                          counted=("car", "van"), empty_ok=True)
    assert vans.per_sequence == {"0000": 3}
    assert class_presence({"0000": {}}, "Car", results, "result", "--results",
                          empty_ok=True).per_sequence == {"0000": 0}
    with pytest.raises(DataError, match="no results at all, so nothing of class Car"):
        class_presence({"0000": {}}, "Car", results, "result", "--results")
    with pytest.raises(DataError, match="no Car result .*pass --cls Pedestrian, or --results "
                                        "with Car results"):
        class_presence({"0000": {"Pedestrian": 2}}, "Car", results, "result", "--results",
                       empty_ok=True)
