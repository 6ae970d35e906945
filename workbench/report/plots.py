"""The report's figures, drawn with matplotlib into PNG files (readable without the page).

The Agg backend is chosen here, inside :func:`pyplot`, never at import: importing this module
does not touch matplotlib, and a program that already chose a backend keeps it.

- ``hist_<condition>.png``: the paper's error histogram: bars = share of the detections in each
  bin (left axis), line = link error rate of the bin on a log scale (right axis), errors per
  bin by error code (FP, MISS, DROP, FN, IDS, FRAG; second panel).
- ``blame.png``: errors by failure mode and error code; ``oracles.png``: MOTA of each oracle
  run;
- ``hota_<mode>.png``: HOTA, DetA, AssA against the localisation threshold alpha;
- ``margins.png``: the distribution of the decision margins, correct against wrong decisions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.analysis.blame import FAILURE_MODES
from workbench.analysis.events import ERROR_CODES
from workbench.analysis.histograms import ConditionHistogram
from workbench.palette import (
    DETECTION_SHARE_COLOUR,
    ERROR_COLOURS,
    GT_COLOUR,
    LINK_ERROR_COLOURS,
    NEUTRAL_COLOUR,
    hex_colour,
)

#: One colour per error code: the replay's (workbench.palette), so a kind reads the same in
#: the figures, the page and the viewer.
CODE_COLOURS = {code: hex_colour(rgb) for code, rgb in ERROR_COLOURS.items()}
DPI = 100


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only; no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return path.name


def histogram_figure(h: ConditionHistogram, path: Path) -> str:
    """The error histogram of one condition (module docstring); returns the file name."""
    plt = pyplot()
    labels = list(h.condition.labels)
    x = np.arange(len(labels))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 4.6), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 2]})
    top.bar(x, 100 * h.detection_share, color=hex_colour(DETECTION_SHARE_COLOUR),
            label="detections (%)")
    top.set_ylabel("detections (%)")
    rate = h.link_error_rate
    ok = np.isfinite(rate) & (rate > 0)
    right = top.twinx()
    if ok.any():
        from matplotlib.ticker import FuncFormatter

        right.plot(x[ok], 100 * rate[ok], "o-", color=hex_colour(LINK_ERROR_COLOURS["wrong"]),
                   label="link error rate (%)")
        right.set_yscale("log")
        plain = FuncFormatter(lambda v, _: f"{v:g}")
        right.yaxis.set_major_formatter(plain)
        right.yaxis.set_minor_formatter(plain)
    right.set_ylabel("link error rate (%, log)")
    top.set_title(f"{h.condition.label}: detections and link errors")
    width = 0.8 / len(ERROR_CODES)
    for i, code in enumerate(ERROR_CODES):
        bottom.bar(x - 0.4 + width * (i + 0.5), h.codes.get(code, np.zeros(len(x))), width,
                   color=CODE_COLOURS[code], label=code)
    bottom.set_ylabel("errors")
    bottom.legend(ncol=6, fontsize=8, loc="upper right")
    bottom.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def blame_figure(counts: dict[str, dict[str, int]], path: Path) -> str:
    """Stacked bars: errors per failure mode, by error code (``counts``: mode -> code -> n,
    :meth:`workbench.report.listing.ErrorCounts.blame_counts` with ``by_code``)."""
    plt = pyplot()
    modes = [m for m in FAILURE_MODES if m in counts]
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    left = np.zeros(len(modes))
    for code in ERROR_CODES:
        values = np.array([counts[m][code] for m in modes], np.float64)
        ax.barh(modes, values, left=left, color=CODE_COLOURS[code], label=code)
        left += values
    ax.invert_yaxis()
    ax.set_xlabel("errors")
    ax.set_title("error blame by failure mode")
    ax.legend(ncol=6, fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def oracle_figure(mota_by_run: dict[str, float], path: Path) -> str:
    """MOTA of the run and of each oracle run (what the tracker scores with that part perfect,
    post-processing as it is: estimates, not bounds)."""
    plt = pyplot()
    names = list(mota_by_run)
    values = np.array([100 * mota_by_run[n] for n in names], dtype=float)
    defined = np.isfinite(values)            # MOTA is undefined without labelled objects
    fig, ax = plt.subplots(figsize=(7.0, 2.8))
    colours = [hex_colour(NEUTRAL_COLOUR)] + [hex_colour(GT_COLOUR)] * (len(names) - 1)
    ax.barh(names, np.where(defined, values, 0.0), color=colours)
    for i, v in enumerate(values):
        ax.text(v if defined[i] else 0.0, i, f" {v:.2f} %" if defined[i] else " n/a",
                va="center", fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("MOTA (%)")
    ax.set_xlim(min(0.0, values[defined].min(initial=0.0)), 105)
    ax.set_title("MOTA with one oracle at a time (none = the run)")
    fig.tight_layout()
    return _save(fig, path)


def hota_figure(per_alpha: dict[str, np.ndarray], alphas: np.ndarray, mode: str,
                path: Path) -> str:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    for key, style, label in (("hota", "k-", "HOTA"), ("deta", "b--", "DetA"),
                              ("assa", "r-.", "AssA"), ("loca", "g:", "LocA")):
        ax.plot(alphas, 100 * per_alpha[key], style, label=label)
    ax.set_xlabel("localisation threshold alpha")
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.set_title(f"HOTA in {mode.upper()}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def margin_figure(correct: np.ndarray, wrong: np.ndarray, edges: np.ndarray, path: Path) -> str:
    """Histogram of the finite margins (below the search bound, ``edges[-1]``) of correct and
    wrong decisions, given as counts per bin of ``edges``
    (:func:`workbench.report.partial.margin_counts`)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.0))
    limit = float(edges[-1])
    centres = (edges[:-1] + edges[1:]) / 2
    for counts, colour, label in ((correct, hex_colour(GT_COLOUR), "correct"),
                                  (wrong, hex_colour(ERROR_COLOURS["IDS"]), "wrong")):
        if counts.sum():
            ax.hist(centres, bins=edges, weights=counts, color=colour, alpha=0.6, label=label)
    ax.set_yscale("log")
    ax.set_xlabel(f"flip margin (decisions below {limit:g})")
    ax.set_ylabel("decisions")
    if ax.get_legend_handles_labels()[0]:          # (no decision below the bound: no legend)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
