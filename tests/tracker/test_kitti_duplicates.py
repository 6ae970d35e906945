"""Repeated rows: a label or result file has one row per track and frame; a detection file lists
each detection once. Either repeat is an error naming the file, the line of the repeat and the
line it repeats (tracker.kitti's module docstring says why detections are not dropped)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tests.commands import assert_user_error, run_cli
from tests.synthetic import scene, write_root
from tracker.boxes import BoxesCam
from tracker.errors import DataError
from tracker.kitti import load_detections, load_tracking_file, write_detections


def labelled(root: Path) -> tuple[Path, Path]:
    """A labelled world of two sequences: (detections folder, label file of 0000)."""
    dets = write_root(root, {"0000": 12, "0002": 12}, labels=True)
    return dets, root / "training" / "label_02" / "0000.txt"


def insert_line(path: Path, at: int, text: str) -> None:
    """Put ``text`` as line ``at`` (1-based) of ``path``."""
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(at - 1, text if text.endswith("\n") else text + "\n")
    path.write_text("".join(lines))


# ------------------------------------------------------------------- labels and results
def test_a_label_row_of_a_track_already_in_its_frame_is_refused(tmp_path):
    _, labels = labelled(tmp_path)
    lines = labels.read_text().splitlines()
    insert_line(labels, 8, lines[2])                 # line 3 again, as line 8
    frame, track = lines[2].split()[:2]
    with pytest.raises(DataError, match=re.escape(
            f"{labels}:8: track {track} (Car) is already in frame {frame} (line 3)")):
        load_tracking_file(labels)


def test_two_objects_given_one_id_in_a_frame_are_refused(tmp_path):
    _, labels = labelled(tmp_path)
    fields = labels.read_text().splitlines()[0].split()
    fields[13] = str(float(fields[13]) + 5.0)        # another box, same frame and id
    insert_line(labels, 2, " ".join(fields))
    with pytest.raises(DataError, match=rf"{re.escape(str(labels))}:2: track {fields[1]} "
                                        rf"\(Car\) is already in frame {fields[0]} \(line 1\)"):
        load_tracking_file(labels)


def test_one_id_in_two_classes_is_two_tracks(tmp_path):
    """The devkit evaluates each class on its own: joined per-class results may reuse ids."""
    _, labels = labelled(tmp_path)
    fields = labels.read_text().splitlines()[0].split()
    fields[2] = "Pedestrian"
    insert_line(labels, 2, " ".join(fields))
    boxes = load_tracking_file(labels)
    assert ((boxes.frame == int(fields[0])) & (boxes.track_id == int(fields[1]))).sum() == 2


def test_dontcare_rows_may_repeat(tmp_path):
    _, labels = labelled(tmp_path)
    dontcare = "0 -1 DontCare -1 -1 -10 100 150 200 250 -1000 -1000 -1000 -10 -1 -1 -1"
    insert_line(labels, 1, dontcare)
    insert_line(labels, 1, dontcare)
    boxes = load_tracking_file(labels)
    assert (boxes.cls == "DontCare").sum() == 2


def test_evaluate_refuses_a_repeated_label_or_result_row(tmp_path):
    dets, labels = labelled(tmp_path / "data")
    out = tmp_path / "results"
    assert run_cli("tracker.track", "--data", tmp_path / "data", "--dets", dets, "--out",
                   out).returncode == 0
    assert run_cli("tracker.evaluate", "--data", tmp_path / "data", "--results",
                   out).returncode == 0
    result = out / "0002.txt"
    written = result.read_text()
    insert_line(result, 3, written.splitlines()[0])
    proc = run_cli("tracker.evaluate", "--data", tmp_path / "data", "--results", out)
    assert_user_error(proc, f"{result}:3: track", "(line 1)")
    result.write_text(written)
    insert_line(labels, 5, labels.read_text().splitlines()[0])
    assert_user_error(run_cli("tracker.evaluate", "--data", tmp_path / "data", "--results",
                              out), f"{labels}:5: track", "(line 1)")


def test_the_train_split_labels_have_no_repeats(kitti_root):
    for path in sorted((kitti_root / "training" / "label_02").glob("*.txt")):
        boxes = load_tracking_file(path)           # its tracks span many frames each
        assert len(np.unique(boxes.track_id)) < len(boxes) / 5


# -------------------------------------------------------------------------- detections
def detections_file(tmp_path: Path, fmt: str) -> tuple[Path, BoxesCam]:
    boxes = scene(np.random.default_rng(3), n_frames=6)
    path = tmp_path / f"{fmt}.txt"
    write_detections(path, boxes, fmt)
    return path, boxes


@pytest.mark.parametrize("fmt", ["pointrcnn", "kitti"])
def test_an_exact_repeat_of_a_detection_is_refused_with_both_lines(tmp_path, fmt):
    path, _ = detections_file(tmp_path, fmt)
    insert_line(path, 9, path.read_text().splitlines()[4])
    with pytest.raises(DataError, match=re.escape(f"{path}:9: the same detection as line 5")):
        load_detections(path)


def test_a_repeat_in_the_tracking_format_is_refused_too(tmp_path):
    path = tmp_path / "tracking.txt"
    row = "3 -1 Car 0 0 0.1 100 150 200 250 1.5 1.6 3.9 1.0 1.6 20.0 0.1 4.5"
    path.write_text(f"{row}\n0 -1 Car 0 0 0.1 10 15 20 25 1.5 1.6 3.9 -1 1.6 9 0.1 2\n{row}\n")
    with pytest.raises(DataError, match=re.escape(f"{path}:3: the same detection as line 1")):
        load_detections(path)


def test_near_duplicates_are_kept(tmp_path):
    """A detector's near-duplicates (the same box, another score; or another class) are
    detections of their own: only a repeat in every field is refused."""
    path, boxes = detections_file(tmp_path, "pointrcnn")
    fields = path.read_text().splitlines()[4].split(",")
    other_score = fields.copy()
    other_score[6] = f"{float(fields[6]) + 0.0001:.4f}"
    other_class = fields.copy()
    other_class[1] = "1"
    insert_line(path, 6, ",".join(other_score))
    insert_line(path, 7, ",".join(other_class))
    assert len(load_detections(path)) == len(boxes) + 2


def test_a_file_written_twice_is_refused_by_track_at_its_second_copy(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 12})
    path = dets / "0000.txt"
    n = len(path.read_text().splitlines())
    path.write_text(path.read_text() * 2)
    proc = run_cli("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "out")
    assert_user_error(proc, f"{path}:{n + 1}: the same detection as line 1")
    assert not (tmp_path / "out").exists()


def test_the_train_split_detections_have_no_repeats(kitti_root):
    files = sorted((kitti_root / "detections" / "pointrcnn").glob("*/*.txt"))
    assert len(files) == 30
    for path in files:
        load_detections(path)
