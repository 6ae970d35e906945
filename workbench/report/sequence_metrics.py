"""The report's per-sequence metrics at fleet scale, off the heap: each sequence's CLEAR MOT, HOTA
(per mode, with its curves over alpha) and identity metrics are written as metrics.json text into
a spool file as the partials are merged, and only the page's rows are kept in memory (the
:data:`PAGE_SEQUENCES` of lowest MOTA). metrics.json copies the spool's sections into its
per-sequence dicts (:func:`workbench.report.data_files.write_metrics`), the same bytes as
``json.dump(..., indent=1)`` of the whole payload.

About 9 kB of JSON a sequence go to the spool: anonymous temporary files in the system's
temporary folder (``TMPDIR``; a partials folder may be read-only), gone when the report is
written or the process ends. What stays in memory a sequence is its name.
"""

from __future__ import annotations

import heapq
import json
import math
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO

from tracker.metrics import ClearMot, finite_values
from tracker.metrics.hota import Hota
from tracker.metrics.identity import Identity

#: Sequences the page's per-sequence tables list at most (metrics.json lists every one).
PAGE_SEQUENCES = 100


@dataclass(frozen=True)
class SequenceRow:
    """One sequence's metrics as the page shows them: ``order`` its place in the report's
    sequence order, ``hota`` per mode (the modes it has)."""

    order: int
    name: str
    clear: ClearMot
    hota: dict[str, Hota]
    identity: Identity | None


class SequenceMetrics:
    """The per-sequence metrics of a report: every one spooled as metrics.json entries per
    section (``clear``, ``hota/<mode>``, ``identity``), the page's rows kept (:meth:`page_rows`)."""

    def __init__(self, page_limit: int | None = None) -> None:
        self.page_limit = PAGE_SEQUENCES if page_limit is None else page_limit
        self.count = 0
        self._spools: dict[str, IO[str]] = {}
        #: A max-heap (negated keys) of the page's rows: the ``page_limit`` of lowest MOTA.
        self._page: list[tuple[float, int, SequenceRow]] = []

    def __len__(self) -> int:
        return self.count

    def add(self, name: str, clear: ClearMot, hota: dict[str, Hota],
            identity: Identity | None) -> None:
        """Spool one sequence's metrics (in the report's order) and keep its row if the page
        lists it."""
        entries = {"clear": finite_values(clear.as_dict()),
                   **{f"hota/{m}": finite_values(h.as_dict()) for m, h in hota.items()}}
        if identity is not None:
            entries["identity"] = identity.as_dict()
        for section, value in entries.items():
            text = json.dumps(value, indent=1, allow_nan=False)
            self._spool(section, f"{json.dumps(name)}: {text}")
        row = SequenceRow(self.count, name, clear, dict(hota), identity)
        self.count += 1
        # The page's order: lowest MOTA first, ties in the report's order, undefined last.
        item = (-_page_key(clear), -row.order, row)
        if len(self._page) < self.page_limit:
            heapq.heappush(self._page, item)
        elif self._page and item[:2] > self._page[0][:2]:
            heapq.heapreplace(self._page, item)

    def _spool(self, section: str, entry: str) -> None:
        f = self._spools.get(section)
        if f is None:
            f = self._spools[section] = tempfile.TemporaryFile(
                "w+", prefix=f"metrics-{section.replace('/', '-')}-")
        else:
            f.write(",\n")
        f.write(entry)

    @property
    def capped(self) -> bool:
        """Whether the page lists fewer sequences than there are."""
        return self.count > self.page_limit

    def page_rows(self) -> list[SequenceRow]:
        """The rows the page lists: every sequence in the report's order, or of more than
        ``page_limit``, those of lowest MOTA, lowest first (ties in the report's order,
        undefined MOTA last)."""
        rows = [row for _, _, row in self._page]
        if not self.capped:
            return sorted(rows, key=lambda r: r.order)
        return sorted(rows, key=lambda r: (_page_key(r.clear), r.order))

    def sections(self) -> list[str]:
        return list(self._spools)

    def write_section(self, out: IO[str], section: str, level: int) -> None:
        """The JSON object of ``section``'s entries (name -> metrics), written into ``out`` as
        ``json.dump(..., indent=1)`` writes an object whose items sit at ``level``: ``{}``
        for a section no sequence has."""
        f = self._spools.get(section)
        if f is None:
            out.write("{}")
            return
        pad = "\n" + " " * level
        out.write("{" + pad)
        f.seek(0)
        for chunk in _chunks(f):
            out.write(chunk.replace("\n", pad))
        out.write("\n" + " " * (level - 1) + "}")
        f.seek(0, 2)


def _page_key(clear: ClearMot) -> float:
    return math.inf if math.isnan(clear.mota) else clear.mota


def _chunks(f: IO[str], size: int = 1 << 20) -> Iterator[str]:
    while chunk := f.read(size):
        yield chunk

