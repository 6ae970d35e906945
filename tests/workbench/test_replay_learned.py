"""The replay with the shipped learned model: links carry the learned score and its branch
contributions, which add up to it."""

from __future__ import annotations

import numpy as np
import pytest

from tests.workbench.rrd import column
from tracker.classes import tracked_class
from workbench.replay.cli import main


@pytest.fixture(autouse=True)
def rerun_enabled(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)


def test_replay_uses_the_learned_model_and_logs_branch_contributions(world_root, tmp_path,
                                                                     capsys):
    assert tracked_class("Car").learned_model_path.is_file()
    rrd = tmp_path / "learned.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:12",
                 "--save", str(rrd), "--max-points", "500"]) == 0
    assert "using the spatial model" not in capsys.readouterr().err
    score = column(rrd, "/world/ego/links", "link_score")
    parts = [name for name in ("part_geometry", "part_bev", "part_frontal", "part_appearance",
                               "part_bias") if column(rrd, "/world/ego/links", name)]
    assert "part_geometry" in parts and "part_bias" in parts
    total = sum(np.concatenate([np.array(v) for _, v in column(rrd, "/world/ego/links", p)])
                for p in parts)
    links = np.concatenate([np.array(v) for _, v in score])
    # Attributes are rounded to 3 decimals: the rounded parts add up within 0.5e-3 each.
    assert len(links) > 20 and np.allclose(total, links, atol=0.5e-3 * (len(parts) + 1))


def test_replay_falls_back_to_the_spatial_model_without_2d_boxes(tmp_path, capsys):
    """Detections without image boxes (a LIDAR-only detector): the learned model's detection
    features are missing, so the replay says so and runs the spatial model."""
    from tracker.kitti import load_detections, write_detections
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    dets = load_detections(root / "detections" / "sim" / "Car" / "0002.txt")
    folder = tmp_path / "dets"
    write_detections(folder / "0002.txt", dets.replace(box2d_px=np.zeros((len(dets), 4))))
    rrd = tmp_path / "fallback.rrd"
    assert main(["--data", str(root), "--seq", "0002", "--frames", "0:5", "--dets",
                 str(folder), "--save", str(rrd), "--max-points", "100"]) == 0
    said = capsys.readouterr()
    # The choice is the headline's model line (stdout); the domain warning goes to stderr.
    assert "the learned model needs 2D image boxes" in said.out
    assert "using the spatial model" in said.out
    assert "warning: model spatial_car.json was trained on pointrcnn" in said.err
    assert not column(rrd, "/world/ego/links", "part_geometry")
