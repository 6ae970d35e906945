"""What made a run, recorded and said: the replay's headline, recording info and summary, and the
report's terminal, page and metrics.json carry the model, why it ran, its SHA-256, the tracker
settings (tracker.outputs.settings_record) and the domain check (tracker.domain); the simulated
world's detections get the sample world's model (learned_car_sim.npz), and the calibrated
simulated detector's detections fit KITTI's learned model too."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from tests.workbench.rrd import column
from tracker.config import TrackerConfig
from tracker.kitti import load_detections, write_detections
from tracker.model_io import check_model_domain, choose_model, load_model

MODELS = Path(__file__).resolve().parents[2] / "tracker" / "models"
LEARNED = MODELS / "learned_car.npz"
SIM_MODEL = MODELS / "learned_car_sim.npz"
SIM_CHOICE = ("model learned_car_sim.npz (numpy inference): the shipped Car model for sim "
              "detections (trained on sim Car detections of simtrain: 9 sequences, 8,920 "
              "detections)")


def replay(world_root: Path, rrd: Path, capsys, *args: str) -> tuple[list[str], str]:
    from workbench.replay.cli import main

    capsys.readouterr()
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:3",
                 "--max-points", "100", "--save", str(rrd), *args]) == 0
    captured = capsys.readouterr()
    return captured.out.splitlines(), captured.err


def info(rrd: Path, name: str) -> str:
    return column(rrd, "/info", name, static=True)[0][1][0]


def test_the_recording_says_which_model_ran_its_hash_and_its_settings(world_root, tmp_path,
                                                                      capsys):
    rrd = tmp_path / "0000.rrd"
    out, err = replay(world_root, rrd, capsys)
    headline = next(i for i, line in enumerate(out) if line.startswith("0000 Car "))
    assert out[headline - 1] == SIM_CHOICE
    assert "warning:" not in err
    assert info(rrd, "model_path") == str(SIM_MODEL)
    assert info(rrd, "model_sha256") == hashlib.sha256(SIM_MODEL.read_bytes()).hexdigest()
    _, shipped = load_model(SIM_MODEL)
    assert TrackerConfig.from_dict(json.loads(info(rrd, "tracker"))) == shipped
    assert info(rrd, "model_choice") == SIM_CHOICE
    check = json.loads(info(rrd, "domain_check"))
    assert check["fits"] is True and check["detector"] == "sim" and info(rrd,
                                                                         "domain_warning") == ""
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    assert f"* {SIM_CHOICE}" in summary and "the detections fit the model: " in summary


def test_the_replay_warns_when_the_detections_do_not_fit(world_root, tmp_path, capsys):
    dets = tmp_path / "data" / "detections" / "sim" / "Car"
    for name in ("0000", "0001"):
        boxes = load_detections(world_root / "detections" / "sim" / "Car" / f"{name}.txt")
        write_detections(dets / f"{name}.txt", boxes.replace(score=boxes.score - 3.0))
    rrd = tmp_path / "0000.rrd"
    out, err = replay(world_root, rrd, capsys, "--dets", str(dets))
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1
    assert warnings[0].startswith("warning: model learned_car_sim.npz was trained on sim Car "
                                  "detections of simtrain: 9 sequences, 8,920 detections; these "
                                  "detections (sim ")
    assert "of their score lie outside its training range" in warnings[0]
    assert info(rrd, "domain_warning") == warnings[0]
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    assert f"**{warnings[0]}**" in summary


def test_the_report_records_the_model_and_the_check_over_its_sequences(world_root, tmp_path,
                                                                       capsys):
    from workbench.report.cli import main

    out = tmp_path / "report"
    assert main(["--data", str(world_root), "--out", str(out), "--no-blame", "--no-images",
                 "--gallery", "1"]) == 0
    assert SIM_CHOICE in capsys.readouterr().out.splitlines()
    metrics = json.loads((out / "metrics.json").read_text())
    (model,) = metrics["models"]
    assert model["model_path"] == str(SIM_MODEL) and model["sequences"] == ["0000", "0001"]
    assert model["model_sha256"] == hashlib.sha256(SIM_MODEL.read_bytes()).hexdigest()
    assert model["tracker"] == load_model(SIM_MODEL)[1].to_dict()
    assert model["model_choice"] == SIM_CHOICE
    check = model["domain_check"]
    assert check["fits"] and check["warning"] is None
    assert check["detections"] == sum(
        len(load_detections(world_root / "detections" / "sim" / "Car" / f"{n}.txt"))
        for n in ("0000", "0001"))
    assert SIM_CHOICE.replace("'", "&#x27;") in (out / "index.html").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("path, rank", [(LEARNED, 0.7), (SIM_MODEL, 0.5)])
def test_the_calibrated_sample_fits_its_model_and_kittis(path, rank):
    """The sample world (3 sequences x 100 frames, rendered on first use): its detections fit
    its own model and the model trained on KITTI's PointRCNN, pooled and one sequence at a
    time (measured for KITTI's: KS 0.030 pooled, 0.11-0.15 per sequence; at most 2.8 % outside
    a training range; theta_det rank correlation 0.76 pooled, 0.70-0.76 per sequence; for
    the sample's: KS 0.030 pooled, 0.13-0.17 per sequence, at most 1.5 % outside, rank 0.57
    pooled, 0.37-0.66 per sequence against its bound 0.34)."""
    from tracker.sequence import Sequence
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    seqs = [Sequence(root, n, root / "detections" / "sim" / "Car") for n in ("0000", "0001",
                                                                              "0002")]
    choice = choose_model("Car", path)
    pooled = check_model_domain(choice, "Car", seqs)
    assert pooled.fits and pooled.score_ks < 0.06 and pooled.theta_rank > rank
    for seq in seqs:
        alone = check_model_domain(choice, "Car", [seq])
        assert alone.fits, (seq.name, alone.failures)
        assert np.isfinite(alone.score_ks) and max(alone.outside.values()) < 0.05
