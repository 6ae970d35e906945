"""The fast whole-file reader of tracker.tables agrees with the strict parser, row for row and
message for message, on real KITTI files and on every kind of input it must hand over."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import TRAIN_SEQS
from tracker import tables
from tracker.errors import DataError
from tracker.kitti import load_detections, load_tracking_file


def _strict(monkeypatch):
    """Only the strict (chunked) parser: no file is small enough for the fast reader."""
    monkeypatch.setattr(tables, "FAST_MAX_BYTES", -1)


def _same(a, b) -> None:
    assert len(a) > 0
    for field in ("frame", "track_id", "cls", "truncation", "occlusion", "alpha_rad",
                  "box2d_px", "hwl_m", "xyz_cam_m", "rotation_y_rad", "score"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype and np.array_equal(x, y), field


def _fast_calls(monkeypatch) -> list:
    """Records what each fast read returned (a Table, or None: handed to the strict parser)."""
    seen = []
    fast = tables._read_fast

    def record(*args):
        seen.append(fast(*args))
        return seen[-1]

    monkeypatch.setattr(tables, "_read_fast", record)
    return seen


@pytest.mark.parametrize("seq", TRAIN_SEQS[:4])
def test_real_files_read_fast_give_the_strict_parsers_boxes(kitti_root, seq, monkeypatch):
    dets = kitti_root / "detections" / "pointrcnn" / "Car" / f"{seq}.txt"
    label = kitti_root / "training" / "label_02" / f"{seq}.txt"
    seen = _fast_calls(monkeypatch)
    fast = load_detections(dets), load_tracking_file(label)
    assert len(seen) == 2 and all(t is not None for t in seen)   # both read by numpy
    _strict(monkeypatch)
    strict = load_detections(dets), load_tracking_file(label)
    for a, b in zip(fast, strict, strict=True):
        _same(a, b)


GOOD = ("0,2,350.0678,183.6268,476.8438,268.2623,13.2282,1.4856,1.5878,3.7222,-3.7996,1.4589,"
        "14.4839,-1.5817,-1.3251")


@pytest.mark.parametrize("text, reason", [
    (f"{GOOD}\n\n{GOOD.replace('0,2', '1,2', 1)}\n", "a blank line (line numbers)"),
    (f"{GOOD.replace('0,2', '0.0,2.0', 1)}\n", "integral decimals in integer fields"),
    (f"\ufeff{GOOD}\n", "a byte-order mark"),
    (GOOD.replace("13.2282", "1_3"), "an underscore in a number (Python's float reads it)"),
    (f"{GOOD}\r\n{GOOD.replace('0,2', '1,2', 1)}\r\n", None),
])
def test_files_the_fast_reader_hands_over_read_the_same(tmp_path, monkeypatch, text, reason):
    path = tmp_path / "0000.txt"
    path.write_text(text, encoding="utf-8")
    seen = _fast_calls(monkeypatch)
    fast = load_detections(path)
    assert (seen[-1] is None) == (reason is not None), reason
    _strict(monkeypatch)
    _same(fast, load_detections(path))


@pytest.mark.parametrize("bad", [
    GOOD.replace("13.2282", "nan"), GOOD.replace("13.2282", "inf"),
    GOOD.replace("13.2282", ""),
    GOOD.replace("0,2,", "0,7,", 1), GOOD.replace("0,2,", "-1,2,", 1),
    GOOD.replace("0,2,", "99999999999999999999,2,", 1), GOOD + ",1.0",
    GOOD.replace("0,2,", "0.5,2,", 1),
])
def test_bad_rows_give_the_strict_parsers_message(tmp_path, monkeypatch, bad):
    path = tmp_path / "0000.txt"
    path.write_text(f"{GOOD.replace('0,2', '1,2', 1)}\n{bad}\n", encoding="utf-8")
    with pytest.raises(DataError) as fast:
        load_detections(path)
    _strict(monkeypatch)
    with pytest.raises(DataError) as strict:
        load_detections(path)
    assert str(fast.value) == str(strict.value)
    assert "0000.txt:2:" in str(fast.value)
