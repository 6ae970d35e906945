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


def test_tracker_velocity_windows_use_no_labels_and_take_the_world_frame(kitti_root):
    """Mode ``tracker``: the second pass's windows with the shipped spatial model's first-pass
    velocities: the same whatever the labels say (mode ``gt`` changes with them), and under
    turning poses the window graph's velocities are the world ones rotated into its frame."""
    from dataclasses import replace

    import numpy as np

    from tests.tracker.test_track import _turning_poses
    from tracker.config import TrackerConfig
    from tracker.learn.data import make_window, reference_velocities

    [seq] = load_sequences(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car",
                           ["0003"], "Car", None, bev=False, frontal=False)
    config = TrackerConfig()
    # Labels that split every object into two alternating ids: no two frames in a row agree.
    scrambled = replace(seq, gt_id=np.where(seq.gt_id >= 0,
                                            seq.gt_id + 1000 * (seq.detections.frame % 2), -1))

    def window(s, mode):
        velocity = reference_velocities(s, config) if mode == "tracker" else None
        return make_window(s, 20, 40, mode, config, velocity)

    a, b = window(seq, "tracker"), window(scrambled, "tracker")
    assert np.isfinite(a.links.features).all() and a.graph.n_link > 50
    assert np.array_equal(a.links.features, b.links.features)
    assert np.array_equal(a.graph.link_src, b.graph.link_src)
    assert not np.array_equal(window(seq, "gt").links.features,
                              window(scrambled, "gt").links.features)

    posed = replace(seq, sensors=replace(seq.sensors,
                                         T_world_from_cam=_turning_poses(seq.num_frames)))
    world = reference_velocities(posed, config)
    w = make_window(posed, 20, 40, "tracker", config, world)
    rows = w.rows
    known = np.isfinite(world[rows, 0])
    assert known.sum() > 20
    # The graph's reference is the window's first frame: its rotation takes world -> graph.
    rotation = posed.sensors.T_world_from_cam[int(w.graph.detections.frame[0]), :3, :3]
    from tracker.features import link_features
    expected = link_features(w.graph, world[rows] @ rotation)
    assert np.allclose(w.links.features[:, 0], np.minimum(
        expected.residual_m / expected.gap, 100.0).astype(np.float32))
    wrong = link_features(w.graph, world[rows] @ rotation.T)
    assert not np.allclose(wrong.residual_m, expected.residual_m)


def test_default_folds_partition_the_sequences_balancing_their_frames():
    """Every sequence in exactly one fold; largest first, each to the fold with the fewest
    frames so far (ties to the lower fold); k clipped to the number of sequences."""
    from types import SimpleNamespace

    from tracker.learn.data import default_folds

    frames = {"a": 800, "b": 300, "c": 300, "d": 250, "e": 100, "f": 90, "g": 60}
    seqs = [SimpleNamespace(name=n, num_frames=f) for n, f in frames.items()]
    folds = default_folds(seqs, 3)
    assert sorted(n for f in folds for n in f) == sorted(frames)
    # a -> 0; b -> 1; c -> 2; d -> 1 (300 < 800, tie with 2 to the lower); e -> 2; f -> 2
    # (400 < 550); g -> 2 (490 < 550).
    assert folds == [["a"], ["b", "d"], ["c", "e", "f", "g"]]
    totals = [sum(frames[n] for n in f) for f in folds]
    assert max(totals) - min(totals) <= max(frames.values())
    assert len(default_folds(seqs, 20)) == len(seqs)
    assert default_folds(seqs, 0) == [sorted(frames)]
