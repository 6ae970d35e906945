"""Small pieces of the Rerun logging layer: box orientation, the legend, the analysis table in the
recording (the colours themselves: test_palette.py)."""

from __future__ import annotations

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import corners_cam
from workbench.palette import hex_colour, legend
from workbench.replay.rerun_log import boxes_archetype, legend_markdown, pack_rgba


def rotate(q_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    return 2 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2 * w * np.cross(u, v)


def test_logged_box_matches_the_kitti_corners():
    boxes = BoxesCam.create(xyz_cam_m=[[2.0, 1.6, 15.0]], hwl_m=[[1.5, 1.8, 4.2]],
                            rotation_y_rad=[0.7])
    arch = boxes_archetype(boxes)
    centre = np.array(arch.centers.as_arrow_array().to_pylist()[0])
    half = np.array(arch.half_sizes.as_arrow_array().to_pylist()[0])
    q = np.array(arch.quaternions.as_arrow_array().to_pylist()[0])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    rerun_corners = np.array([centre + rotate(q, s * half) for s in signs])
    kitti = corners_cam(boxes)[0]
    distances = np.linalg.norm(rerun_corners[:, None] - kitti[None], axis=2)
    assert distances.min(axis=1).max() < 1e-5          # the same 8 corners (float32)


def test_the_legend_names_every_colour_with_a_chip():
    from workbench.replay.rerun_log import legend_image

    text = legend_markdown()
    entries = legend()
    for name, rgb in entries.items():
        assert name in text and hex_colour(rgb) in text
    # The chips: each legend row's swatch is painted in its colour.
    image = legend_image()
    for i, rgb in enumerate(entries.values()):
        y = 4 + i * 22 + 11
        assert tuple(int(c) for c in image[y, 20]) == tuple(rgb)
    assert pack_rgba(np.array([[255, 0, 16]], np.uint8))[0] == 0xFF0010FF


def test_the_replay_logs_the_analysis_table_as_it_is(world_root, tmp_path, monkeypatch):
    """The recording's error table and error boxes, read back with rerun's reader, are the
    rows of the analysis' one per-event table: the same events, detections (a MISS names none;
    its nearest detection has its own column), causes and explanations."""
    from tests.workbench.rrd import column
    from tracker.sequence import Sequence
    from workbench.analysis.run import prepare_run
    from workbench.replay.cli import main
    from workbench.replay.logger import replay_analysis

    monkeypatch.delenv("RERUN", raising=False)
    rrd = tmp_path / "table.rrd"
    frames = range(0, 30)
    assert main(["--data", str(world_root), "--seq", "0000", "--frames",
                 f"{frames.start}:{frames.stop}", "--save", str(rrd), "--max-points",
                 "500"]) == 0
    seq = Sequence(world_root, "0000", world_root / "detections" / "sim" / "Car")
    table = replay_analysis(prepare_run(seq, "Car")).errors
    table = table[(table.records.frame >= frames.start) & (table.records.frame < frames.stop)]
    assert len(table) >= 5 and len(set(table.error)) >= 2      # several events and kinds

    def cells(entity: str, name: str) -> list:
        return [v for _, cell in column(rrd, entity, name) for v in cell]

    # The table: one row per event. The boxes: one per object (an IDS and a FRAG of the same
    # switch share one box, its columns joined in the box's order), so split them back.
    logged = dict(zip(cells("/errors/table", "event_id"), zip(
        cells("/errors/table", "det_id"), cells("/errors/table", "nearest_det_id"),
        cells("/errors/table", "cause"), cells("/errors/table", "explanation"), strict=True),
        strict=True))
    assert sorted(logged) == sorted(table.event_id.tolist())
    for i, event in enumerate(table.event_id.tolist()):
        assert logged[event] == (table.detection[i], table.nearest_det[i], table.cause[i],
                                 table.text[i])
    boxes = {}
    for ids, cause, text in zip(cells("/world/ego/errors", "event_id"),
                                cells("/world/ego/errors", "cause"),
                                cells("/world/ego/errors", "explanation"), strict=True):
        for event, c, t in zip(ids.split(" "), cause.split(" + "), text.split("\n"),
                               strict=True):
            boxes[event] = (c, t)
    assert sorted(boxes) == sorted(table.event_id.tolist())
    for i, event in enumerate(table.event_id.tolist()):
        assert boxes[event] == (table.cause[i], table.text[i])
    misses = table.error == "MISS"
    assert misses.any() and (table.detection[misses] == -1).all()
