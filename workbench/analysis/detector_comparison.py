"""Two detectors' tables side by side: a bin-by-bin comparison within tolerances, and as text.

The tables are :func:`workbench.analysis.detector_tables.detector_tables` of each detector
(usually PointRCNN on KITTI as the reference, the simulated detector on a generated world,
standardised to the reference's composition, as the other); :func:`compare_tables` judges each
bin against a :class:`Tolerance` (the test of the simulated detector and ``python -m
workbench.sim.fit_detector``), :func:`format_side_by_side` prints them (``python -m
benchmarks.detector``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from workbench.analysis.detector_tables import DetectorTables, Row

#: The tables a comparison of two detectors looks at (not the duplicates' scores: PointRCNN
#: leaves 7 duplicates on the KITTI train split; not the depth bias: about 0 for both).
COMPARED_TABLES = (
    "recall_by_distance", "recall_by_occlusion", "recall_by_truncation", "recall_by_height",
    "score_tp", "score_false", "precision_by_score", "tp_score_by_distance",
    "centre_error_by_distance", "centre_error_p90_by_distance", "size_error_by_distance",
    "yaw_error_by_distance", "yaw_flip_by_distance", "per_frame")


@dataclass(frozen=True)
class Tolerance:
    """A bin agrees when ``|a - b| <= absolute + relative * |a| + k_se * sqrt(se_a^2 + se_b^2)``
    (``a`` the reference); bins with fewer than ``min_n`` (effective) items on either side, and
    the bins named in ``skip``, are not compared."""

    absolute: float
    relative: float = 0.0
    k_se: float = 2.0
    min_n: int = 30
    skip: tuple[str, ...] = ()


@dataclass(frozen=True)
class BinComparison:
    """One compared bin: the two rows, the allowed difference and whether it was compared."""

    table: str
    bin: str
    reference: Row
    other: Row
    allowed: float
    compared: bool

    @property
    def difference(self) -> float:
        return self.other.value - self.reference.value

    @property
    def ok(self) -> bool:
        return (not self.compared) or abs(self.difference) <= self.allowed

    @property
    def excess(self) -> float:
        """|difference| / allowed (above 1: outside the tolerance); 0 when not compared."""
        return abs(self.difference) / self.allowed if self.compared and self.allowed > 0 else 0.0


def compare_tables(reference: DetectorTables, other: DetectorTables,
                   tolerances: Mapping[str, Tolerance]) -> list[BinComparison]:
    """Bin-by-bin comparison of the tables named in ``tolerances`` (the reference's bins)."""
    out = []
    for name, tol in tolerances.items():
        theirs = {r.bin: r for r in other.table(name)}
        for ref in reference.table(name):
            row = theirs.get(ref.bin, Row(name, ref.bin, 0, np.nan, np.nan))
            compared = bool(ref.n >= tol.min_n and row.n >= tol.min_n
                            and ref.bin not in tol.skip
                            and np.isfinite(ref.value) and np.isfinite(row.value))
            se = float(np.hypot(ref.se, row.se)) if compared else np.nan
            allowed = tol.absolute + tol.relative * abs(ref.value) + tol.k_se * se
            out.append(BinComparison(name, ref.bin, ref, row, float(allowed), compared))
    return out


def format_side_by_side(reference: DetectorTables, other: DetectorTables,
                        names: tuple[str, str] = ("reference", "other"),
                        comparisons: Sequence[BinComparison] = (),
                        extra: tuple[str, DetectorTables] | None = None) -> str:
    """The two detectors' tables as text, one line per bin: ``n`` and value of each, the
    difference and, for compared bins, the allowed difference and ``ok`` / ``FAIL``;
    ``extra`` = (name, tables) adds a last column of values (e.g. ``other`` unweighted)."""
    judged = {(c.table, c.bin): c for c in comparisons}
    more = {} if extra is None else {(r.table, r.bin): r for r in extra[1].rows}
    lines = []
    for table in reference.names:
        lines.append(table)
        lines.append(f"  {'bin':<16}{'n':>7}{names[0]:>11}{'n':>7}{names[1]:>11}"
                     f"{'diff':>9}" + (f"{extra[0]:>10}" if extra else "")
                     + (f"{'allowed':>9}" if comparisons else ""))
        theirs = {r.bin: r for r in other.table(table)}
        for ref in reference.table(table):
            row = theirs.get(ref.bin, Row(table, ref.bin, 0, np.nan, np.nan))
            line = (f"  {ref.bin:<16}{ref.n:>7}{ref.value:>11.3f}{row.n:>7}{row.value:>11.3f}"
                    f"{row.value - ref.value:>9.3f}")
            if extra is not None:
                line += f"{more.get((table, ref.bin), row).value:>10.3f}"
            c = judged.get((table, ref.bin))
            if c is not None and c.compared:
                line += f"{c.allowed:9.3f} {'ok' if c.ok else 'FAIL'}"
            lines.append(line)
    return "\n".join(lines)
