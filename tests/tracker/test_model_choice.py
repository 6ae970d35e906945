"""Which model runs (tracker.model_io.choose_model): the shipped model trained on the
detections' detector, the class's default otherwise, a model dropped into tracker/models/ for
another detector chosen for that detector's detections, --model forcing a file; what
tracker.track says about it, and its one warning line when the detections do not fit."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import tracker.classes
from tests.commands import run_cli
from tests.synthetic import write_root
from tracker.costs.learned import read_learned_file, write_learned_file
from tracker.kitti import load_detections, write_detections
from tracker.model_io import choose_model, read_training_data, shipped_models
from tracker.sequence import Sequence

MODELS = Path(__file__).resolve().parents[2] / "tracker" / "models"


def choice_for(root: Path, dets: Path, cls: str = "Car", name: str = "0000"):
    from tracker.costs import SequenceSensors
    from tracker.model_io import detector_of

    seq = Sequence(root, name, dets)
    return choose_model(cls, None, seq.detections.of_class(cls),
                        SequenceSensors.from_sequence(seq), detector_of(seq, cls))


def copy_kitti_detections(kitti_root: Path, folder: Path, names=("0000", "0020"),
                          change=None) -> Path:
    """KITTI's PointRCNN Car files of ``names`` under ``folder`` (scores changed by
    ``change``, boxes as they are)."""
    for name in names:
        boxes = load_detections(kitti_root / "detections" / "pointrcnn" / "Car" / f"{name}.txt")
        write_detections(folder / f"{name}.txt",
                         boxes if change is None else boxes.replace(score=change(boxes.score)))
    return folder


@pytest.fixture
def models_dir(tmp_path, monkeypatch) -> Path:
    """A copy of tracker/models/ the registry reads instead (drop files in to ship them)."""
    folder = tmp_path / "models"
    shutil.copytree(MODELS, folder)
    monkeypatch.setattr(tracker.classes, "MODELS_DIR", folder)
    return folder


def test_the_registry_lists_the_shipped_models_of_a_class_defaults_first():
    assert [m.path.name for m in shipped_models("car")] == ["learned_car.npz",
                                                           "spatial_car.json",
                                                           "learned_car_sim.npz"]
    assert [m.path.name for m in shipped_models("Cyclist")] == ["spatial_cyclist.json"]
    assert shipped_models("Truck") == []


def test_kittis_pointrcnn_detections_get_the_models_trained_on_them(kitti_root):
    car = choice_for(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car")
    assert car.path == MODELS / "learned_car.npz"
    assert car.line() == ("model learned_car.npz (numpy inference): the shipped Car model "
                          "for pointrcnn detections (trained on pointrcnn Car detections of "
                          "kitti: 10 sequences, 28,022 detections)")
    walkers = choice_for(kitti_root, kitti_root / "detections" / "pointrcnn" / "Pedestrian",
                         "Pedestrian")
    assert walkers.path == MODELS / "spatial_pedestrian.json"
    assert walkers.reason == "the shipped Pedestrian model for pointrcnn detections"


def test_another_detectors_detections_get_the_class_default_and_say_so(kitti_root, tmp_path):
    dets = copy_kitti_detections(kitti_root, tmp_path / "data" / "detections" / "other" / "Car")
    choice = choice_for(kitti_root, dets)
    assert choice.path == MODELS / "learned_car.npz"
    assert choice.reason == "no shipped Car model was trained on other detections; the " \
                            "class's default"


def test_a_model_dropped_in_for_a_detector_is_chosen_for_its_detections_only(
        kitti_root, tmp_path, models_dir):
    """Both directions: a new detector's detections get its model, PointRCNN's keep theirs."""
    shipped = read_learned_file(models_dir / "learned_car.npz")
    write_learned_file(models_dir / "learned_car_mydet.npz", shipped.net_config, shipped.state,
                       shipped.tracker, {"made": "for this test"},
                       {**shipped.training_data, "detector": "mydet", "data": "rendered"})
    assert [m.path.name for m in shipped_models("Car")] == ["learned_car.npz",
                                                           "spatial_car.json",
                                                           "learned_car_mydet.npz",
                                                           "learned_car_sim.npz"]
    mine = copy_kitti_detections(kitti_root, tmp_path / "data" / "detections" / "mydet" / "Car")
    chosen = choice_for(kitti_root, mine)
    assert chosen.path == models_dir / "learned_car_mydet.npz"
    assert chosen.reason == "the shipped Car model for mydet detections"
    assert chosen.training.describe().startswith("mydet Car detections of rendered")
    kitti = choice_for(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car")
    assert kitti.path == models_dir / "learned_car.npz"


def test_the_learned_model_needs_image_boxes_and_the_spatial_one_runs_instead(kitti_root,
                                                                           tmp_path):
    dets = tmp_path / "detections" / "pointrcnn" / "Car"
    boxes = load_detections(kitti_root / "detections" / "pointrcnn" / "Car" / "0000.txt")
    write_detections(dets / "0000.txt", boxes.replace(box2d_px=np.zeros((len(boxes), 4))))
    choice = choice_for(kitti_root, dets)
    assert choice.path == MODELS / "spatial_car.json"
    assert choice.reason == ("the shipped Car model for pointrcnn detections; the learned model "
                             "needs 2D image boxes in the detections, which the data lack; "
                             "using the spatial model spatial_car.json")


def track(root: Path, dets: Path, out: Path, *args) -> subprocess.CompletedProcess:
    proc = run_cli("tracker.track", "--data", root, "--dets", dets, "--out", out, *args)
    assert proc.returncode == 0, proc.stderr
    return proc


def said(proc: subprocess.CompletedProcess, start: str) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith(start)]


def test_track_says_which_model_ran_and_model_forces_a_file(kitti_root, tmp_path):
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    default = track(kitti_root, dets, tmp_path / "a", "--seqs", "0000,0020")
    assert said(default, "model ") == [
        "model learned_car.npz (numpy inference): the shipped Car model for pointrcnn "
        "detections (trained on pointrcnn Car detections of kitti: 10 sequences, 28,022 "
        "detections)"]
    assert said(default, "warning:") == []
    forced = track(kitti_root, dets, tmp_path / "b", "--seqs", "0000,0020", "--model",
                   MODELS / "spatial_car.json")
    assert said(forced, "model ") == [
        "model spatial_car.json: given with --model (trained on pointrcnn Car detections of "
        "kitti: 10 sequences, 28,022 detections)"]
    manifest = json.loads((tmp_path / "b" / "config.json").read_text())
    assert manifest["model_path"] == str(MODELS / "spatial_car.json")
    assert manifest["model_sha256"] == __import__("hashlib").sha256(
        (MODELS / "spatial_car.json").read_bytes()).hexdigest()
    assert manifest["tracker"]["postprocess"]["smooth_frames"] == 1
    assert (tmp_path / "a" / "0000.txt").read_bytes() != (tmp_path / "b" / "0000.txt").read_bytes()


def test_track_warns_once_when_the_scores_mean_something_else(kitti_root, tmp_path):
    """KITTI's detections with halved scores, in a pointrcnn folder: the learned model is
    chosen by the folder's name, and the check says its scores do not fit."""
    dets = copy_kitti_detections(kitti_root, tmp_path / "detections" / "pointrcnn" / "Car",
                                 change=lambda s: 0.5 * s)
    proc = track(kitti_root, dets, tmp_path / "out")
    warnings = said(proc, "warning:")
    assert len(warnings) == 1
    assert warnings[0].startswith("warning: model learned_car.npz was trained on pointrcnn Car "
                                  "detections of kitti: 10 sequences, 28,022 detections; these "
                                  "detections (pointrcnn 8,952) do not fit it: their scores "
                                  "are distributed otherwise (KS distance ")


def test_a_spatial_model_fitted_on_other_detections_warns_on_kitti(kitti_root, tmp_path):
    """tracker.fit on a synthetic world (scores N(4, 2), boxes 30-120 px, 10-45 m) records
    it; given with --model on KITTI, its detections lie outside that range."""
    root = tmp_path / "world"
    world_dets = write_root(root, {"0000": 30, "0001": 30}, labels=True)
    model = tmp_path / "runs" / "synthetic.json"
    fit = run_cli("tracker.fit", "--data", root, "--dets", world_dets, "--out", model, "--quick")
    assert fit.returncode == 0, fit.stderr
    training = read_training_data(model)
    assert (training.data, training.detector, training.sequences) == ("world", "dets", 2)
    proc = track(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car", tmp_path / "out",
                 "--seqs", "0000,0020", "--model", model)
    (warning,) = said(proc, "warning:")
    assert warning.startswith("warning: model synthetic.json was trained on dets Car "
                              "detections of world: 2 sequences")
    assert "lie outside its training range" in warning
