"""An evaluation as text: the aligned table ``python -m tracker.evaluate`` prints (and the batch's
summary quotes), one row per sequence and a TOTAL row."""

from __future__ import annotations

import math

from tracker.metrics.clear import Evaluation

_COLUMNS = (  # header, ClearMot field, format
    ("MOTA%", "mota", "pct"), ("MOTP%", "motp", "pct"), ("MODA%", "moda", "pct"),
    ("Prec%", "precision", "pct"), ("Rec%", "recall", "pct"), ("TP", "tp", "int"),
    ("FP", "fp", "int"), ("FN", "fn", "int"), ("IDS", "ids", "int"), ("FRAG", "frag", "int"),
    ("MT", "n_mt", "int"), ("PT", "n_pt", "int"), ("ML", "n_ml", "int"),
)


def _cell(value: float | int, fmt: str) -> str:
    if fmt == "int":
        return str(value)
    return f"{100 * value:.2f}" if math.isfinite(value) else "n/a"     # e.g. MOTA without GT


def format_table(evaluation: Evaluation) -> str:
    """The per-sequence rows and the TOTAL row as aligned text (MT/PT/ML are counts)."""
    rows = [["seq", *(header for header, _, _ in _COLUMNS)]]
    items = [*evaluation.per_sequence.items(), ("TOTAL", evaluation.total)]
    for name, metrics in items:
        rows.append([name, *(_cell(getattr(metrics, field), fmt) for _, field, fmt in _COLUMNS)])
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) if i == 0 else cell.rjust(w)
                       for i, (cell, w) in enumerate(zip(row, widths, strict=True)))
             for row in rows]
    lines.insert(1, "-" * len(lines[0]))
    lines.insert(len(lines) - 1, "-" * len(lines[0]))
    config, total = evaluation.config, evaluation.total
    lines.append(f"class {config.cls}, {config.mode.upper()} IoU >= {config.threshold:g}, "
                 f"{len(evaluation.per_sequence)} sequences, {total.n_frames} frames (N + 1 "
                 f"each), {total.n_trajectories} GT trajectories (MT {100 * total.mt:.1f}%, "
                 f"PT {100 * total.pt:.1f}%, ML {100 * total.ml:.1f}%)")
    return "\n".join(lines)
