"""The labelled-sequence loader that the spatial fit, training and the matching evaluation share:
both commands refuse empty supervision there, naming the file."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from tracker.cli.fit import main as fit_main
from tracker.errors import DataError
from tracker.learn.data import load_sequences


def copy_without_labels(kitti_root: Path, tmp_path: Path, name: str) -> tuple[Path, Path]:
    """A data root holding sequence ``name``'s calibration and Car detections and an empty
    label file; returns (root, detection folder)."""
    root, dets = tmp_path / "data", tmp_path / "dets"
    for sub in ("calib", "label_02"):
        (root / "training" / sub).mkdir(parents=True)
    shutil.copy(kitti_root / "training" / "calib" / f"{name}.txt", root / "training" / "calib")
    (root / "training" / "label_02" / f"{name}.txt").write_text("")
    dets.mkdir()
    shutil.copy(kitti_root / "detections" / "pointrcnn" / "Car" / f"{name}.txt", dets)
    return root, dets


def test_loader_refuses_an_empty_label_file_and_labels_without_the_class(kitti_root, tmp_path):
    root, dets = copy_without_labels(kitti_root, tmp_path, "0003")
    label = root / "training" / "label_02" / "0003.txt"
    with pytest.raises(DataError, match="^" + re.escape(f"{label}: no labels: sequence 0003")):
        load_sequences(root, dets, ["0003"])
    # KITTI 0017 labels pedestrians and cyclists only: no Car (nor Van) to learn from, alone;
    # beside 0003 (cars) it is fine.
    car = kitti_root / "detections" / "pointrcnn" / "Car"
    label = kitti_root / "training" / "label_02" / "0017.txt"
    refusal = re.escape(f"{label}: no Car labels in sequence(s) 0017")
    with pytest.raises(DataError, match="^" + refusal):
        load_sequences(kitti_root, car, ["0017"])
    assert [s.name for s in load_sequences(kitti_root, car, ["0003", "0017"])] == \
        ["0003", "0017"]


@pytest.mark.slow          # the training command imports torch
@pytest.mark.parametrize("case", ["empty label file", "no object of the class"])
@pytest.mark.parametrize("command", ["fit", "train"])
def test_fit_and_train_refuse_empty_supervision_naming_the_file(kitti_root, tmp_path, capsys,
                                                                 command, case):
    from tracker.cli.train import main as train_main

    if case == "empty label file":
        root, dets = copy_without_labels(kitti_root, tmp_path, "0003")
        name = "0003"
    else:
        root, dets, name = kitti_root, kitti_root / "detections" / "pointrcnn" / "Car", "0017"
    out = tmp_path / "runs" / "model"
    args = ["--data", str(root), "--dets", str(dets), "--seqs", name]
    if command == "fit":
        code = fit_main([*args, "--out", str(out.with_suffix(".json")), "--quick"])
    else:
        code = train_main([*args, "--out", str(out), "--epochs", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {root / 'training' / 'label_02' / f'{name}.txt'}: ")
    assert not out.with_suffix(".json").exists() and not (out / "model.npz").exists()
