"""Small pieces of the Rerun logging layer: box orientation, colours, the legend."""

from __future__ import annotations

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import corners_cam
from workbench.analysis.events import ERROR_CODES
from workbench.replay.rerun_log import (
    ERROR_COLOURS,
    GT_COLOUR,
    PALETTE,
    boxes_archetype,
    detection_colour,
    hex_colour,
    legend_markdown,
    pack_rgba,
    track_colour,
)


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


def relative_luminance(rgb) -> float:
    c = np.asarray(rgb, np.float64) / 255.0
    c = np.where(c <= 0.03928, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return float(0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])


def contrast(a, b) -> float:
    """WCAG 2 contrast ratio of two sRGB colours."""
    la, lb = sorted([relative_luminance(a), relative_luminance(b)], reverse=True)
    return (la + 0.05) / (lb + 0.05)


def test_every_colour_reads_on_the_light_and_the_dark_theme():
    for name, rgb in PALETTE.items():
        assert contrast(rgb, (255, 255, 255)) >= 2.9, f"{name} on white"
        assert contrast(rgb, (20, 20, 20)) >= 2.9, f"{name} on the dark theme"
    assert min(GT_COLOUR) < 200                             # not near-white any more
    for ids in (np.arange(40),):
        for rgb in track_colour(ids):
            assert contrast(rgb, (20, 20, 20)) >= 2.9


def test_layers_and_error_kinds_have_distinct_colours():
    assert set(ERROR_COLOURS) == set(ERROR_CODES)
    distance = np.linalg.norm(np.subtract(ERROR_COLOURS["IDS"], ERROR_COLOURS["FRAG"]))
    assert distance > 150                                   # IDS and FRAG clearly apart
    colours = {tuple(c) for c in PALETTE.values()}
    assert len(colours) >= len(PALETTE) - 2                 # links share IDS / FRAG on purpose
    low, high = detection_colour(np.array([0.0, 10.0]))
    assert high[2] > low[2] and tuple(high) not in {tuple(c) for c in ERROR_COLOURS.values()}
    # Track colours: one id, one colour; none near the GT green.
    colours = track_colour([3, 7, 3, 4])
    assert np.array_equal(colours[0], colours[2])
    assert len({tuple(c) for c in colours[[0, 1, 3]]}) == 3
    gt = np.asarray(GT_COLOUR, np.float64)
    assert min(np.linalg.norm(track_colour(np.arange(200)) - gt, axis=1)) > 60
    assert pack_rgba(np.array([[255, 0, 16]], np.uint8))[0] == 0xFF0010FF


def test_the_legend_names_every_colour():
    text = legend_markdown()
    for name, rgb in PALETTE.items():
        assert name in text and hex_colour(rgb) in text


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

    for entity in ("/errors/table", "/world/ego/errors"):
        logged = dict(zip(cells(entity, "event_id"), zip(
            cells(entity, "det_id"), cells(entity, "nearest_det_id"), cells(entity, "cause"),
            cells(entity, "explanation"), strict=True), strict=True))
        assert sorted(logged) == sorted(table.event_id.tolist())
        for i, event in enumerate(table.event_id.tolist()):
            assert logged[event] == (table.detection[i], table.nearest_det[i], table.cause[i],
                                     table.text[i])
    misses = table.error == "MISS"
    assert misses.any() and (table.detection[misses] == -1).all()
