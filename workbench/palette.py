"""The one palette of the workbench: every colour the replay and the report draw, and its name.

Both the Rerun recording (:mod:`workbench.replay`) and the HTML report (:mod:`workbench.report`:
its CSS, its matplotlib figures, its gallery pictures) take their colours from here, so a kind
of error has one colour everywhere. This module imports numpy only (the report must not load
rerun).

The rules, each checked by ``tests/workbench/test_palette.py``:

- **Errors by kind** (:data:`ERROR_COLOURS`, one per :data:`workbench.analysis.events.
  ERROR_CODES`): FP magenta, MISS orange, DROP cyan, FN olive, IDS red, FRAG violet; IDS and
  FRAG far apart. Links judged against the GT reuse them on purpose: a chosen link joining two
  objects is drawn as an IDS (red), the best rejected link an object needed as a FRAG (violet).
- **Tracks** (:func:`track_colour`): a stable colour per id from :data:`TRACK_HUES_DEG`, hues
  at least :data:`MIN_HUE_GAP_DEG` degrees from every error hue and from the GT green, so a
  track never reads as an error (a violet track beside a violet FRAG was the complaint), each
  hue in a darker and a lighter shade.
- **Contrast**: every colour has at least 3:1 contrast (WCAG 2, graphics) against white and
  against the viewer's near-black dark theme (:data:`DARK_BACKGROUND`), i.e. a relative
  luminance in [0.125, 0.29] (:func:`legible`).
- GT green; detections on a grey-blue to blue ramp by score; LIDAR neutral grey; LP starts
  teal, ends brown.

Colours are ``(r, g, b)`` tuples of 0-255 ints; :func:`hex_colour` gives ``#RRGGBB`` (CSS,
matplotlib) and :func:`bgr` the order OpenCV draws in.
"""

from __future__ import annotations

import colorsys

import numpy as np

from workbench.analysis.events import ERROR_CODES, ERROR_NAMES

RGB = tuple[int, int, int]
WHITE: RGB = (255, 255, 255)
#: The dark theme's background (rerun's viewer, near-black).
DARK_BACKGROUND: RGB = (20, 20, 20)
#: Relative luminance band with >= 3:1 contrast against both white and DARK_BACKGROUND.
LEGIBLE_LUMINANCE = (0.125, 0.29)

GT_COLOUR: RGB = (0, 170, 80)
#: Detections by score: low (<= DETECTION_SCORE_RANGE[0]) grey-blue to high deep blue.
DETECTION_RAMP: tuple[RGB, RGB] = ((125, 135, 155), (50, 110, 255))
DETECTION_SCORE_RANGE = (0.0, 10.0)
ERROR_COLOURS: dict[str, RGB] = {"FP": (235, 0, 200), "MISS": (235, 110, 0),
                                 "DROP": (0, 155, 200), "FN": (165, 130, 0),
                                 "IDS": (225, 0, 0), "FRAG": (130, 60, 255)}
#: Links judged against the GT: a chosen link joining two objects (red, as an IDS), and the
#: best rejected link an object needed (violet, as a FRAG).
LINK_ERROR_COLOURS: dict[str, RGB] = {"wrong": ERROR_COLOURS["IDS"],
                                      "needed": ERROR_COLOURS["FRAG"]}
CANDIDATE_RAMP: tuple[RGB, RGB] = ((145, 145, 145), (100, 100, 100))
LIDAR_RAMP: tuple[RGB, RGB] = ((100, 100, 100), (145, 145, 145))     # neutral grey, low to high
LP_NEW_COLOUR: RGB = (0, 150, 150)
LP_END_COLOUR: RGB = (160, 95, 30)
#: Neutral grey of "how many tracks" series and other non-error counts.
NEUTRAL_COLOUR: RGB = (110, 110, 110)
#: The report's share-of-detections bars (a light detection blue; never text or a line).
DETECTION_SHARE_COLOUR: RGB = (158, 202, 225)

#: Track hues (degrees), each >= MIN_HUE_GAP_DEG from every error hue and the GT hue, in an
#: order that puts consecutive ids far apart on the wheel.
TRACK_HUES_DEG = (80.0, 237.0, 166.0, 326.0, 110.0, 279.0, 212.0, 65.0, 292.0, 176.0, 125.0,
                  341.0, 245.0, 95.0)
MIN_HUE_GAP_DEG = 15.0


def hex_colour(rgb) -> str:
    """``#RRGGBB``."""
    return "#{:02X}{:02X}{:02X}".format(*(int(c) for c in rgb))


def bgr(rgb) -> tuple[int, int, int]:
    """The colour in OpenCV's channel order."""
    r, g, b = (int(c) for c in rgb)
    return b, g, r


def relative_luminance(rgb) -> float:
    """WCAG 2 relative luminance of an sRGB colour (0-255 channels)."""
    c = np.asarray(rgb, np.float64) / 255.0
    c = np.where(c <= 0.03928, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return float(c @ np.array([0.2126, 0.7152, 0.0722]))


def contrast_ratio(a, b) -> float:
    """WCAG 2 contrast ratio of two sRGB colours (1 to 21)."""
    la, lb = sorted([relative_luminance(a), relative_luminance(b)], reverse=True)
    return (la + 0.05) / (lb + 0.05)


def hue_deg(rgb) -> float:
    """The colour's hue in degrees (HSV), 0-360."""
    r, g, b = (float(c) / 255.0 for c in rgb)
    return 360.0 * colorsys.rgb_to_hsv(r, g, b)[0]


def hue_distance_deg(a: float, b: float) -> float:
    """Distance of two hues on the colour wheel (0-180)."""
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def legible(rgb, lo: float = LEGIBLE_LUMINANCE[0], hi: float = LEGIBLE_LUMINANCE[1]) -> RGB:
    """Mix a colour with white (too dark) or scale it down (too light) until its relative
    luminance is in [lo, hi]: both keep its hue."""
    c = np.asarray(rgb, np.float64) / 255.0
    for _ in range(80):
        lum = relative_luminance(255 * c)
        if lum < lo:
            c = c + 0.03 * (1.0 - c)
        elif lum > hi:
            c = c * 0.97
        else:
            break
    r, g, b = (int(v) for v in np.round(255 * c))
    return r, g, b


def _track_palette() -> np.ndarray:
    """(2 * len(TRACK_HUES_DEG), 3) uint8: each hue in a darker, then a lighter shade."""
    dark, light = [], []
    for hue in TRACK_HUES_DEG:
        rgb = np.array(colorsys.hsv_to_rgb(hue / 360.0, 0.85, 1.0)) * 255.0
        dark.append(legible(rgb, LEGIBLE_LUMINANCE[0], 0.17))
        light.append(legible(rgb, 0.23, LEGIBLE_LUMINANCE[1]))
    return np.array(dark + light, dtype=np.uint8)


TRACK_PALETTE = _track_palette()


def track_colour(track_id) -> np.ndarray:
    """(N, 3) uint8 stable colour per track id (same id = same colour; module docstring)."""
    ids = np.asarray(track_id, dtype=np.int64).reshape(-1)
    return TRACK_PALETTE[ids % len(TRACK_PALETTE)]


def ramp_colour(value, lo: float, hi: float, ramp: tuple[RGB, RGB]) -> np.ndarray:
    """(N, 3) uint8 colours interpolated linearly from ``ramp[0]`` (at lo) to ``ramp[1]``."""
    t = np.clip((np.asarray(value, dtype=np.float64) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    a, b = np.array(ramp[0], np.float64), np.array(ramp[1], np.float64)
    return np.round(a + t.reshape(-1)[:, None] * (b - a)).astype(np.uint8).reshape(-1, 3)


def detection_colour(score) -> np.ndarray:
    """(N, 3) uint8 colour of detections by score (:data:`DETECTION_RAMP`)."""
    return ramp_colour(score, *DETECTION_SCORE_RANGE, DETECTION_RAMP)


def legend() -> dict[str, RGB]:
    """Every named colour of the recording and the report, in legend order."""
    return {
        "GT box": GT_COLOUR,
        "detection, low score": DETECTION_RAMP[0],
        "detection, high score": DETECTION_RAMP[1],
        **{f"error {code}: {ERROR_NAMES[code]}": ERROR_COLOURS[code] for code in ERROR_CODES},
        "link, wrong (chosen, joins two objects)": LINK_ERROR_COLOURS["wrong"],
        "link, needed (best rejected one of an object)": LINK_ERROR_COLOURS["needed"],
        "candidate link (hidden by default), by score": CANDIDATE_RAMP[1],
        "LIDAR point, by height": LIDAR_RAMP[1],
        "LP starts a trajectory (y_new = 1)": LP_NEW_COLOUR,
        "LP ends a trajectory (y_end = 1)": LP_END_COLOUR,
    }
