"""The one palette (workbench/palette.py): its rules, and that the recording and the report both
draw with it (a real .rrd read back with rerun's reader, a real report page and figure)."""

from __future__ import annotations

import re

import numpy as np

from workbench.analysis.events import ERROR_CODES
from workbench.palette import (
    DARK_BACKGROUND,
    ERROR_COLOURS,
    GT_COLOUR,
    MIN_HUE_GAP_DEG,
    TRACK_PALETTE,
    WHITE,
    contrast_ratio,
    detection_colour,
    hex_colour,
    hue_deg,
    hue_distance_deg,
    legend,
    track_colour,
)


def test_every_colour_reads_on_the_light_and_the_dark_theme():
    for name, rgb in legend().items():
        assert contrast_ratio(rgb, WHITE) >= 3.0, f"{name} on white"
        assert contrast_ratio(rgb, DARK_BACKGROUND) >= 3.0, f"{name} on the dark theme"
    for rgb in TRACK_PALETTE:
        assert min(contrast_ratio(rgb, WHITE), contrast_ratio(rgb, DARK_BACKGROUND)) >= 3.0
    assert min(GT_COLOUR) < 200                             # not near-white


def test_track_colours_never_use_an_error_hue_nor_the_gt_green():
    """The complaint: violet tracks beside a violet FRAG. Every track colour's hue is at least
    MIN_HUE_GAP_DEG from every error kind's and from the GT green."""
    reserved = [hue_deg(c) for c in (*ERROR_COLOURS.values(), GT_COLOUR)]
    for rgb in track_colour(np.arange(200)):
        gap = min(hue_distance_deg(hue_deg(rgb), h) for h in reserved)
        assert gap >= MIN_HUE_GAP_DEG, (tuple(rgb), gap)
    colours = track_colour([3, 7, 3, 4])
    assert np.array_equal(colours[0], colours[2])           # one id, one colour
    assert len({tuple(c) for c in TRACK_PALETTE}) == len(TRACK_PALETTE) >= 20


def test_error_kinds_have_distinct_colours_ids_and_frag_far_apart():
    assert list(ERROR_COLOURS) == list(ERROR_CODES)
    assert len(set(ERROR_COLOURS.values())) == len(ERROR_CODES)
    assert hue_distance_deg(hue_deg(ERROR_COLOURS["IDS"]), hue_deg(ERROR_COLOURS["FRAG"])) > 60
    low, high = detection_colour(np.array([0.0, 10.0]))
    assert high[2] > low[2] and tuple(high) not in set(ERROR_COLOURS.values())


def test_the_recording_and_the_report_draw_each_error_kind_in_the_palettes_colour(
        world_root, tmp_path, monkeypatch):
    """The same events in a replay recording (error boxes and the error log, read back with
    rerun's reader) and in the report (the page's CSS, the histogram figure's bars): each error
    code in the palette's colour, in both."""
    from tests.workbench.rrd import column, latest_at
    from workbench.replay.cli import main as replay
    from workbench.replay.rerun_log import pack_rgba
    from workbench.report.html import colour_css
    from workbench.report.plots import CODE_COLOURS

    monkeypatch.delenv("RERUN", raising=False)
    rrd = tmp_path / "p.rrd"
    assert replay(["--data", str(world_root), "--seq", "0000", "--max-points", "100",
                   "--save", str(rrd)]) == 0
    packed = {code: int(pack_rgba(np.array([rgb], np.uint8))[0])
              for code, rgb in ERROR_COLOURS.items()}
    seen = set()
    boxes = latest_at(rrd, "/world/ego/errors", ["error", "Boxes3D:colors"], range(30))
    for codes, colours in zip(boxes["error"], boxes["Boxes3D:colors"], strict=True):
        for code, colour in zip(codes or [], colours or [], strict=True):
            first = code.split(" + ")[0]           # a shared box takes its first kind's colour
            assert colour == packed[first], code
            seen.add(first)
    for (_, levels), (_, colours) in zip(column(rrd, "/errors/log", "TextLog:level"),
                                         column(rrd, "/errors/log", "TextLog:color"),
                                         strict=True):
        for level, colour in zip(levels, colours, strict=True):
            if level in packed:
                assert colour == packed[level]
                seen.add(level)
    assert len(seen) >= 3, seen
    css = dict(re.findall(r"\.code-(\w+)\{color:(#[0-9A-F]{6})\}", colour_css()))
    assert css == {code: hex_colour(rgb) for code, rgb in ERROR_COLOURS.items()}
    assert CODE_COLOURS == css
