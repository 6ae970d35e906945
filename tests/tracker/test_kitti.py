"""KITTI I/O: real labels and detections, calib spellings, oxts poses, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import TRAIN_SEQS
from tests.synthetic import LABEL, scene
from tracker.boxes import BoxesCam, BoxesError
from tracker.calib import kitti_reference_calib, load_calib, write_calib
from tracker.errors import DataError
from tracker.kitti import (
    load_detections,
    load_tracking_file,
    load_velodyne,
    write_detections,
    write_results,
    write_tracking_file,
    write_velodyne,
)
from tracker.oxts import load_oxts, oxts_to_poses, poses_to_oxts, write_oxts
from tracker.sequence import KITTI_TRAIN_FRAMES, Sequence


@pytest.mark.parametrize("seq", TRAIN_SEQS)
def test_every_train_label_file_parses(kitti_root, seq):
    labels = load_tracking_file(kitti_root / "training/label_02" / f"{seq}.txt")
    assert len(labels) > 100
    assert labels.frame.max() + 1 == KITTI_TRAIN_FRAMES[seq]
    dontcare = labels.is_dontcare
    assert dontcare.any() and (labels.track_id[dontcare] == -1).all()
    real = labels[~dontcare]
    assert (real.hwl_m > 0).all() and (real.track_id >= 0).all()
    assert set(np.unique(real.cls)) <= {"Car", "Van", "Truck", "Pedestrian", "Person", "Cyclist",
                                        "Tram", "Misc"}


@pytest.mark.parametrize("cls", ["Car", "Pedestrian", "Cyclist"])
def test_detections_of_all_classes_parse(kitti_root, cls):
    total = 0
    for seq in TRAIN_SEQS:
        dets = load_detections(kitti_root / "detections/pointrcnn" / cls / f"{seq}.txt")
        assert (dets.cls == cls).all() and (dets.track_id == -1).all()
        assert np.all(np.diff(dets.frame) >= 0)
        total += len(dets)
    assert total > 100


def test_class_selection_ignores_case_and_keeps_order(kitti_root):
    labels = load_tracking_file(kitti_root / "training/label_02" / "0000.txt")
    labels = labels[~labels.is_dontcare]
    mixed = labels.replace(cls=np.where(np.arange(len(labels)) % 2 == 0,
                                        np.char.lower(labels.cls.astype(str)), labels.cls))
    cars = mixed.of_class("CAR")
    assert len(cars) == int((labels.cls == "Car").sum()) > 0
    assert np.array_equal(cars.frame, labels.frame[labels.cls == "Car"])
    assert not labels.of_class("Bus").is_class("Bus").size
    assert BoxesCam.empty().is_class("Car").shape == (0,)


def test_calib_accepts_both_key_spellings(kitti_root, tmp_path):
    reference = load_calib(kitti_root / "training/calib/0000.txt")     # R0_rect: spelling
    tracking_style = tmp_path / "calib.txt"
    write_calib(tracking_style, reference)                             # R_rect, no colons
    assert "R_rect " in tracking_style.read_text()
    again = load_calib(tracking_style)
    for field in ("P2", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        assert np.allclose(getattr(again, field), getattr(reference, field))
    cam = np.array([[1.0, 2.0, 10.0]])
    velo = cam @ reference.T_velo_from_cam[:3, :3].T + reference.T_velo_from_cam[:3, 3]
    assert velo[0, 0] > 9.0          # velodyne x points forward
    assert np.allclose((reference.T_cam_from_velo @ np.append(velo[0], 1))[:3], cam[0])


def test_missing_calib_key_names_the_field(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("P2: " + " ".join(["1"] * 12) + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(DataError, match="Tr_velo_to_cam"):
        load_calib(path)
    path.write_text("P2: 1 2 3\n")
    with pytest.raises(DataError, match=r"bad.txt:1: field P2: expected 12"):
        load_calib(path)


def test_oxts_poses_follow_the_devkit_and_round_trip(tmp_path):
    yaw = np.linspace(0, 0.5, 20)
    T = np.tile(np.eye(4), (20, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3] = np.linspace(0, 30, 20)
    T[:, 1, 3] = np.linspace(0, 4, 20) ** 2
    path = tmp_path / "oxts.txt"
    write_oxts(path, poses_to_oxts(T))
    poses = oxts_to_poses(load_oxts(path))
    assert np.allclose(poses[0], np.eye(4))
    assert np.allclose(poses, T, atol=1e-3)


def test_tracking_file_round_trip(tmp_path):
    path = tmp_path / "labels.txt"
    path.write_text(LABEL + "\n" + LABEL.replace("0 3 Car", "1 3 Car") + "\n")
    boxes = load_tracking_file(path)
    assert len(boxes) == 2 and boxes.track_id.tolist() == [3, 3] and boxes.cls[0] == "Car"
    assert np.allclose(boxes.xyz_cam_m[0], [-4.552284, 1.858523, 13.410495])
    assert (boxes.score == -1).all()
    out = tmp_path / "results.txt"
    write_results(out, boxes.replace(score=np.array([0.5, 0.7])))
    lines = out.read_text().splitlines()
    assert all(len(line.split(" ")) == 18 for line in lines)          # single spaces
    again = load_tracking_file(out)
    assert np.allclose(again.score, [0.5, 0.7]) and np.allclose(again.box2d_px, boxes.box2d_px)
    write_tracking_file(tmp_path / "labels2.txt", boxes, with_score=False)
    assert len((tmp_path / "labels2.txt").read_text().split("\n")[0].split()) == 17


@pytest.mark.parametrize("fmt", ["pointrcnn", "kitti"])
def test_detection_formats_round_trip(tmp_path, fmt):
    boxes = BoxesCam.create(frame=[2, 0], cls_name=["Car", "Pedestrian"],
                            xyz_cam_m=[[1, 1.5, 20], [-2, 1.6, 8]],
                            hwl_m=[[1.5, 1.6, 4], [1.7, 0.6, 0.8]],
                            rotation_y_rad=[0.1, -1.0], score=[5.2, 1.1],
                            box2d_px=[[10, 20, 110, 90], [500, 150, 540, 250]])
    path = tmp_path / f"{fmt}.txt"
    write_detections(path, boxes, fmt=fmt)
    dets = load_detections(path)
    assert dets.frame.tolist() == [0, 2] and dets.cls.tolist() == ["Pedestrian", "Car"]
    assert np.allclose(dets.score, [1.1, 5.2]) and np.allclose(dets.xyz_cam_m[1], [1, 1.5, 20])


@pytest.mark.parametrize("text, match", [
    ("0 3 Car 0 1 -1.79 296.7 161.7 455.2", r"labels.txt:1: expected 17 or 18 fields"),
    (LABEL.replace("Car", "Spaceship"), r"labels.txt:1: field type: unknown class 'Spaceship'"),
    (LABEL.replace("1.823255", "nan"), r"labels.txt:1: field w: NaN"),
    (LABEL.replace("1.823255", "-1.8"), r"labels.txt:1: field hwl_m: .*positive"),
    (LABEL.replace("13.410495", "abc"), r"labels.txt:1: field z: not a number"),
    (LABEL + "\n" + LABEL.replace("-4.552284", "oops"), r"labels.txt:2: field x: not a number"),
])
def test_malformed_label_lines_name_file_line_and_field(tmp_path, text, match):
    path = tmp_path / "labels.txt"
    path.write_text(text + "\n")
    with pytest.raises(DataError, match=match):
        load_tracking_file(path)


def test_malformed_detections_name_file_line_and_field(tmp_path):
    path = tmp_path / "0000.txt"
    good = "0,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78"
    path.write_text(good + "\n" + good.replace(",8.29,", ",nan,") + "\n")
    with pytest.raises(DataError, match=r"0000.txt:2: field score"):
        load_detections(path)
    path.write_text(good + "\n" + good.replace("0,2,", "0,7,", 1) + "\n")
    with pytest.raises(DataError, match=r"0000.txt:2: field type_id: unknown class id"):
        load_detections(path)
    path.write_text(good + "\n" + good[:30] + "\n")
    with pytest.raises(DataError, match=r"0000.txt:2: expected 15 fields"):
        load_detections(path)
    with pytest.raises(DataError, match="not found"):
        load_detections(tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("")
    assert len(load_detections(tmp_path / "empty.txt")) == 0


def test_box_validation_rejects_bad_arrays():
    with pytest.raises(BoxesError, match="positive"):
        BoxesCam.create(xyz_cam_m=[[0, 0, 5]], hwl_m=[[1, 0, 1]], rotation_y_rad=[0])
    with pytest.raises(BoxesError, match="NaN"):
        BoxesCam.create(xyz_cam_m=[[0, np.nan, 5]], hwl_m=[[1, 1, 1]], rotation_y_rad=[0])
    with pytest.raises(BoxesError, match="rows"):
        BoxesCam.create(xyz_cam_m=[[0, 0, 5]], hwl_m=[[1, 1, 1]], rotation_y_rad=[0, 1])


def test_velodyne_round_trip_and_bad_size(tmp_path):
    pts = np.random.default_rng(0).random((100, 4), dtype=np.float32)
    write_velodyne(tmp_path / "000000.bin", pts)
    assert np.array_equal(load_velodyne(tmp_path / "000000.bin"), pts)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 10)
    with pytest.raises(DataError, match="multiple of 16"):
        load_velodyne(tmp_path / "bad.bin")


def test_sequence_gives_lazy_frames_of_real_data(kitti_root):
    seq = Sequence(kitti_root, "0020", detections=kitti_root / "detections/pointrcnn/Car")
    assert len(seq) == 837 and seq.poses is None
    assert seq.sensors == {"labels": True, "detections": True, "oxts": False, "velodyne": False,
                           "image_02": False}
    frame = seq.frame(100)
    assert (frame.gt.frame == 100).all() and (frame.detections.frame == 100).all()
    assert len(frame.detections) > 0 and frame.points_velo() is None and frame.image() is None
    counts = sum(len(f.detections) for f in seq)
    assert counts == len(seq.detections)
    with pytest.raises(DataError, match="out of range"):
        seq.frame(837)


def test_missing_calib_for_a_sequence_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match=r"calib/0042.txt: calibration file not found"):
        Sequence(tmp_path, "0042")


def test_reference_calib_projects_like_real_sequence_0000(kitti_root):
    real = load_calib(kitti_root / "training/calib/0000.txt")
    ref = kitti_reference_calib()
    assert np.allclose(real.P2, ref.P2, atol=1e-6)
    assert np.allclose(real.Tr_velo_to_cam, ref.Tr_velo_to_cam)


# ------------------------ strict readers: plausible values, a score column, integers, calib, oxts
@pytest.mark.parametrize("field, value, column", [
    ("score", "1e15", 6), ("x", "1e17", 10), ("z", "-600", 12), ("h", "31", 7),
    ("rotation_y", "400", 13),
])
def test_detections_outside_the_plausible_range_are_rejected(tmp_path, field, value, column):
    dets = scene(np.random.default_rng(0))
    path = tmp_path / "0000.txt"
    write_detections(path, dets)
    lines = path.read_text().splitlines()
    parts = lines[7].split(",")
    parts[column] = value
    lines[7] = ",".join(parts)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"0000.txt:8: field .*plausible range"):
        load_detections(path)


def test_detections_without_a_score_column_name_the_format(tmp_path):
    dets = scene(np.random.default_rng(0))
    object_format = tmp_path / "object.txt"
    write_detections(object_format, dets, "kitti")
    lines = [" ".join(line.split()[:-1]) for line in object_format.read_text().splitlines()]
    object_format.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"object.txt:1: no score column: read as KITTI object "
                                        r"format .* got 16 fields"):
        load_detections(object_format)
    labels = tmp_path / "labels.txt"
    write_tracking_file(labels, dets.replace(track_id=np.arange(len(dets))), with_score=False)
    with pytest.raises(DataError, match=r"labels.txt:1: no score column: read as KITTI "
                                        r"tracking format .* got 17 fields"):
        load_detections(labels)


@pytest.mark.parametrize("line, match", [
    ("0 9223372036854775808 " + LABEL[4:], r"field track_id: 9223372036854775808 is out of "),
    ("2.7 " + LABEL[2:], r"field frame: not an integer \('2.7'\)"),
    ("1e308 " + LABEL[2:], r"field frame: not an integer \('1e308'\)"),
    ("-1 " + LABEL[2:], r"field frame: -1 is out of range"),
    (LABEL.replace("Car 0 1", "Car 0 1.5"), r"field occluded: not an integer"),
])
def test_integer_fields_are_strict(tmp_path, line, match):
    path = tmp_path / "labels.txt"
    path.write_text(LABEL + "\n" + line + "\n")
    with pytest.raises(DataError, match=r"labels.txt:2: " + match):
        load_tracking_file(path)


def test_integral_decimals_and_big_ids_are_read_exactly(tmp_path):
    path = tmp_path / "labels.txt"
    path.write_text(LABEL + "\n" + "1.0 9007199254740993 " + LABEL[4:] + "\n")
    boxes = load_tracking_file(path)
    assert boxes.frame.tolist() == [0, 1]
    assert boxes.track_id.tolist() == [3, 2**53 + 1]           # no float rounding


def test_pointrcnn_type_id_must_be_an_integer(tmp_path):
    path = tmp_path / "0000.txt"
    good = "0,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78"
    path.write_text(good + "\n" + good.replace("0,2,", "0,2.5,", 1) + "\n")
    with pytest.raises(DataError, match=r"0000.txt:2: field type_id: not an integer"):
        load_detections(path)


def test_a_singular_calibration_is_one_message(tmp_path):
    from tracker.calib import load_calib

    path = tmp_path / "calib.txt"
    write_calib(path, kitti_reference_calib())
    text = path.read_text().splitlines()
    text[4] = "R_rect " + " ".join(["0"] * 9)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"calib.txt:5: field R0_rect: not a rotation"):
        load_calib(path)


@pytest.mark.parametrize("row, column, value, snippet", [
    (3, 0, "nan", "field lat: NaN or infinite"),
    (3, 1, "inf", "field lon: NaN or infinite"),
    (3, 0, "91", "field lat: latitude beyond"),
    (3, 0, "1e308", "field lat: latitude beyond"),
    (3, 1, "8.41", "the position jumps"),         # a one-line GPS glitch of ~700 m
])
def test_oxts_glitches_name_the_line(tmp_path, row, column, value, snippet):
    rows = [["49.0", f"{8.4 + 1e-6 * i:.7f}", "110"] + ["0"] * 27 for i in range(6)]
    rows[row][column] = value
    path = tmp_path / "oxts.txt"
    path.write_text("".join(" ".join(r) + "\n" for r in rows))
    with pytest.raises(DataError, match=f"oxts.txt:{row + 1}: .*{snippet}"):
        load_oxts(path)
