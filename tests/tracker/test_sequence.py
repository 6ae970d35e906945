"""The lazy Sequence: where its frame count comes from (seqmap, oxts, the KITTI table, frame
files, detections), and frame files that skip a number."""

from __future__ import annotations

import shutil

import pytest

from tests.synthetic import write_calib_file, write_root
from tracker.errors import DataError
from tracker.kitti import load_detections
from tracker.sequence import Sequence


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
