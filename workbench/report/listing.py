"""The report's error rows at fleet scale: counts of every row, and a bounded set of the rows.

A report over many sequences has more error events than a page can list or a process should
hold (200,900 over 1,000 KITTI-length sequences). The merge (:class:`~workbench.report.partial.
PartialMerge`) therefore keeps, of the rows of each sequence's partial as it is added:

- :class:`ErrorCounts`: every row counted, by kind, by error code, by failure mode x code and
  by failure mode x gallery group (what metrics.json, the summary and the blame tables print);
- :class:`ErrorListing`: the rows the page shows, with their row numbers in ``errors.csv``
  (which always has every row, written one partial at a time): the first
  :data:`LISTED_PER_CODE` rows of each error code in errors.csv's order, the first row of each
  failure mode x code (the blame table's links) and the :data:`TOP_DECISIONS` rows with the
  smallest flip margins (the "closest to being right" table). Each is a first-k under a
  fixed order, so pruning the kept rows whenever they grow past twice the bound gives the same
  rows as choosing over the whole table; below the bound every row is kept and the page is
  what it was before.

The gallery picks from the listed rows; with more than :data:`LISTED_PER_CODE` rows of a code
those are the code's first, so its pictures then come from the first sequences.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from workbench.analysis.blame import FAILURE_MODES
from workbench.analysis.errors import ErrorTable, box_instances
from workbench.analysis.events import ERROR_CODES, ERROR_KINDS
from workbench.report.gallery import GROUPS, group_of

#: Rows of each error code the page lists (the first, in errors.csv's order).
LISTED_PER_CODE = 2000
#: Errors in the page's "closest to being right" table (smallest finite flip margins).
TOP_DECISIONS = 25


@dataclass
class ErrorCounts:
    """Counts of every error row added. ``kinds``: devkit kind -> rows; ``codes``: error
    code -> rows; ``blame``: failure mode -> error code -> rows, ``blame_kinds`` the same by
    devkit kind, ``blame_groups`` by gallery group (modes with no row absent)."""

    rows: int = 0
    kinds: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_KINDS, 0))
    codes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_CODES, 0))
    blame: dict[str, dict[str, int]] = field(default_factory=dict)
    blame_kinds: dict[str, dict[str, int]] = field(default_factory=dict)
    blame_groups: dict[str, dict[str, int]] = field(default_factory=dict)
    removed_by: set[frozenset] = field(default_factory=set)

    @property
    def uneven_removed_by(self) -> bool:
        """Blame of some sequences only: the removed_by columns are dropped, as a whole
        table drops them (:meth:`ErrorTable.concatenate`)."""
        return len(self.removed_by) > 1

    def add(self, table: ErrorTable) -> None:
        self.rows += len(table)
        if len(table):
            self.removed_by.add(frozenset(table.removed_by))
        kind, code = table.records.kind, table.error
        for k in ERROR_KINDS:
            self.kinds[k] += int((kind == k).sum())
        for c in ERROR_CODES:
            self.codes[c] += int((code == c).sum())
        groups = group_of(table) if len(table) else np.zeros(0, str)
        for mode in FAILURE_MODES:
            of_mode = table.blame == mode
            if not of_mode.any():
                continue
            for counts, column, names in ((self.blame, code, ERROR_CODES),
                                          (self.blame_kinds, kind, ERROR_KINDS),
                                          (self.blame_groups, groups, GROUPS)):
                row = counts.setdefault(mode, dict.fromkeys(names, 0))
                for name in names:
                    row[name] += int((of_mode & (column == name)).sum())

    def blame_counts(self, by_code: bool = False) -> dict[str, dict[str, int]]:
        """failure mode -> kind (or with ``by_code`` the error code) -> events, the modes that
        occur, in :data:`FAILURE_MODES`'s order."""
        counts = self.blame if by_code else self.blame_kinds
        return {mode: dict(counts[mode]) for mode in FAILURE_MODES if mode in counts}


def kept_rows(table: ErrorTable) -> np.ndarray:
    """(K,) bool: the rows of ``table`` (in errors.csv's order) that the listing keeps (module
    docstring)."""
    keep = np.zeros(len(table), bool)
    for code in ERROR_CODES:
        keep[np.flatnonzero(table.error == code)[:LISTED_PER_CODE]] = True
        for mode in FAILURE_MODES:
            first = np.flatnonzero((table.blame == mode) & (table.error == code))[:1]
            keep[first] = True
    margin = np.where(np.isnan(table.margin), np.inf, table.margin)
    order = np.argsort(margin, kind="stable")
    keep[order[np.isfinite(margin[order])][:TOP_DECISIONS]] = True
    return keep


@dataclass
class ErrorListing:
    """The kept rows of the partials added so far (module docstring): ``table()`` gives them
    with their 1-based row numbers in errors.csv and their error box among all their frame's
    (the viewer link's ``box``: :func:`workbench.analysis.errors.box_instances`, counted over
    every row of the frame, listed or not)."""

    counts: ErrorCounts = field(default_factory=ErrorCounts)
    _parts: list[ErrorTable] = field(default_factory=list)
    _rows: list[np.ndarray] = field(default_factory=list)
    _boxes: list[np.ndarray] = field(default_factory=list)
    _pending: int = 0

    @property
    def bound(self) -> int:
        return len(ERROR_CODES) * (LISTED_PER_CODE + len(FAILURE_MODES)) + TOP_DECISIONS

    def add(self, table: ErrorTable) -> None:
        first = self.counts.rows + 1
        self.counts.add(table)
        self._parts.append(table)
        self._rows.append(np.arange(first, first + len(table), dtype=np.int64))
        r = table.records                     # a sequence's frames are all in its partial
        self._boxes.append(box_instances(r.sequence, r.frame, table.error, r.gt_id))
        self._pending += len(table)
        if self._pending > 2 * self.bound:
            self._prune()

    def _prune(self) -> None:
        table = ErrorTable.concatenate(self._parts)
        if self.counts.uneven_removed_by and table.removed_by:
            table = replace(table, removed_by={})
        rows, boxes = (np.concatenate(c) if c else np.zeros(0, np.int64)
                       for c in (self._rows, self._boxes))
        keep = kept_rows(table)
        self._parts, self._rows, self._boxes = [table[keep]], [rows[keep]], [boxes[keep]]
        self._pending = int(keep.sum())

    def table(self) -> tuple[ErrorTable, np.ndarray, np.ndarray]:
        """(the listed rows, their (K,) 1-based row numbers in errors.csv, their (K,) error
        boxes); the parts are let go."""
        self._prune()
        out = self._parts[0], self._rows[0], self._boxes[0]
        self._parts, self._rows, self._boxes, self._pending = [], [], [], 0
        return out
