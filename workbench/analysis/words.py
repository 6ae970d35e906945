"""Numbers in the explanations' words: IoUs, reduced costs, frame lists (display rounding)."""

from __future__ import annotations

import numpy as np


def margin_words(reduced_cost: float) -> str:
    """``|reduced_cost|`` for display, ``n/a`` when unknown."""
    return "n/a" if not np.isfinite(reduced_cost) else f"{abs(reduced_cost):.2f}"


def rejected_words(reduced_cost: float, what: str) -> str:
    """A rejected variable's reduced cost in words."""
    if not np.isfinite(reduced_cost):
        return "reduced cost n/a"
    if abs(reduced_cost) < 5e-3:
        # A non-basic variable priced at 0: the duals give no margin (degenerate optimum).
        return "reduced cost 0.00 (degenerate optimum: no dual margin)"
    return f"reduced cost {reduced_cost:.2f}: {what} must rise by {margin_words(reduced_cost)}"


def theta_det_words(theta: float) -> str:
    return " (< 0: the cost model calls it a false detection)" if theta < 0 else \
        " (> 0, but no link or start / end made it worth keeping)"


def iou_words(value: float) -> str:
    """An IoU for display; 3 decimals just under the 0.5 threshold, so 0.4996 is not '0.50'."""
    return f"{value:.3f}" if 0.495 <= value < 0.5 else f"{value:.2f}"


def frame_list(frames: list[int]) -> str:
    return f"{frames[0]}-{frames[-1]}" if len(frames) > 2 else ", ".join(map(str, frames))


def flip_words(margin: float, what: str) -> str:
    """``; flip margin 0.42 (WHAT 0.42)``: an exact margin (:mod:`workbench.analysis.margins`)
    in words, or nothing when it is unknown (NaN) and ``beyond the search bound`` for +inf."""
    if np.isnan(margin):
        return ""
    if np.isinf(margin):
        return "; flip margin beyond the search bound"
    return f"; flip margin {margin:.2f} ({what} {margin:.2f})"
