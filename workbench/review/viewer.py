"""The viewer behind the review page's links: a report's recordings, rerun's web viewer on them,
and what the user selected there.

A report links every gallery item, error row and blame cell to ``_review/view?seq=S&frame=N``
(:func:`workbench.report.html.viewer_link`). :class:`ReviewViewer` answers it: when the
sequence's recording is there (:class:`~workbench.review.recordings.RecordingJobs`), with the
address of rerun's web viewer on it at that frame, paused, in its own layout
(:class:`workbench.replay.catalog.RecordingCatalog`); when it is not, it starts rendering it
and the page shows the progress until it can go on.

A link with ``box=K`` also selects the event's error box (instance K of the frame's error boxes,
:func:`workbench.analysis.errors.box_instances`), so the page opens on its explanation.

The selection: the web viewer pages it opens connect back to a ``rerun mcp`` child
(:class:`workbench.replay.viewer_control.WebViewerControl`), so :meth:`ReviewViewer.selection`
can read what the user selected in the last page opened, and which of the report's events that
is: an error box is (sequence, frame, instance), and ``boxes`` (:func:`read_report_boxes`, from
``errors.csv``) names the events drawn on each, so a box selected in the viewer can be tagged on
the review page.

Everything that loads rerun (the catalog, the web viewer, the MCP child) starts on the first
request that needs it, in this process; importing this module loads nothing of it.
"""

from __future__ import annotations

import csv
import threading
from pathlib import Path

from tracker.errors import DataError
from workbench.review.recordings import RecordingJobs, RecordingStatus


class ViewerUnavailableError(Exception):
    """The viewer cannot be started here (rerun or its catalog extra missing, no port)."""


class ReviewViewer:
    """A report's recordings and the web viewer on them (module docstring).

    ``boxes``: the report's events on each error box, (sequence, frame, instance) -> event
    ids (:func:`read_report_boxes`); ``selection``: also start the ``rerun mcp`` child that
    reads the viewer's selection.
    """

    def __init__(self, jobs: RecordingJobs,
                 boxes: dict[tuple[str, int, int], list[str]] | None = None,
                 selection: bool = True):
        self.jobs = jobs
        self.boxes = dict(boxes or {})
        self.jobs.on_ready = self._register
        self.selection_enabled = selection
        self._lock = threading.Lock()
        self._catalog = None
        self._control = None

    # ---------------------------------------------------------------------------- parts
    def catalog(self):
        with self._lock:
            if self._catalog is None:
                try:
                    from workbench.replay.catalog import RecordingCatalog

                    self._catalog = RecordingCatalog()
                except (ImportError, OSError, RuntimeError) as exc:
                    raise ViewerUnavailableError(f"rerun's catalog could not start ({exc}); "
                                            f"install the viz extra: pip install -e .[viz]"
                                            ) from None
            return self._catalog

    def control(self):
        """The ``rerun mcp`` client, or None when selection is off or it cannot start."""
        if not self.selection_enabled:
            return None
        with self._lock:
            if self._control is None:
                try:
                    from workbench.replay.viewer_control import WebViewerControl

                    self._control = WebViewerControl()
                except Exception as exc:      # a missing binary, a child that died at once
                    print(f"review: the viewer's selection cannot be read ({exc})")
                    self.selection_enabled = False
                    return None
            return self._control

    def _register(self, sequence: str, path: Path) -> None:
        self.catalog().add(sequence, path)

    # ---------------------------------------------------------------------------- links
    def check(self, sequence: str, frame: int) -> None:
        if sequence not in self.jobs.sequences:
            raise DataError(f"sequence {sequence!r} is not one of this report's "
                            f"({', '.join(sorted(self.jobs.sequences))})")
        if frame < 0:
            raise DataError(f"frame {frame}: must be >= 0")

    def open(self, sequence: str, frame: int, box: int | None = None
             ) -> tuple[str | None, RecordingStatus]:
        """(the web viewer's address on ``sequence`` at ``frame``, paused, error box ``box``
        selected, or None while the recording is being rendered; its status)."""
        self.check(sequence, frame)
        status = self.jobs.ensure(sequence)
        if status.state != "ready":
            return None, status
        catalog = self.catalog()
        if not catalog.has(sequence):           # found on disk before the catalog started
            catalog.add(sequence, self.jobs.path(sequence))
        return catalog.page_url(sequence, frame, self.control(), box), status

    def status(self, sequence: str) -> RecordingStatus:
        self.check(sequence, 0)
        return self.jobs.ensure(sequence)

    # ------------------------------------------------------------------------ selection
    def selection(self) -> dict:
        """What is selected in the last viewer page opened from the review page: the
        selection as rerun reports it, the sequence and frame shown, and the report's events
        it names (``events``: those on a selected error box, or on every error box of the
        frame when the entity itself is selected; empty when it names none)."""
        control = self.control()
        if control is None:
            return {"available": False, "events": [],
                    "reason": "the viewer's selection is off (--no-selection) or rerun mcp "
                              "could not start"}
        from workbench.replay.catalog import ERROR_BOXES
        from workbench.replay.viewer_control import ViewerControlError, time_cursor

        try:
            state = control.state()
            selection = control.selection()
        except ViewerControlError as exc:
            return {"available": False, "events": [],
                    "reason": f"no viewer opened from this page answers ({exc})"}
        frame, play_state = time_cursor(state)
        sequence = _sequence_of(state, selection)
        items = selection.get("items", [])
        events: list[str] = []
        if sequence is not None and frame is not None:
            for item in items:
                entity = item.get("entity") or {}
                if entity.get("entity_path") != ERROR_BOXES:
                    continue
                instance = entity.get("instance")
                keys = ([(sequence, frame, int(instance))] if instance is not None else
                        [k for k in self.boxes if k[:2] == (sequence, frame)])
                events += [e for k in keys for e in self.boxes.get(k, []) if e not in events]
        return {"available": True, "sequence": sequence, "frame": frame,
                "play_state": play_state, "items": items, "events": events}

    def close(self) -> None:
        with self._lock:
            if self._control is not None:
                self._control.close()
            if self._catalog is not None:
                self._catalog.close()


def _sequence_of(state: dict, selection: dict) -> str | None:
    """The sequence whose recording the selection belongs to (``seq-NNNN``: its store id
    ends with the recording id the replay gives it)."""
    store = selection.get("store_id") or state.get("active_store_id") or ""
    recording = store.rsplit(":", 1)[-1]
    return recording[len("seq-"):] if recording.startswith("seq-") else None


def read_report_boxes(report: Path) -> dict[tuple[str, int, int], list[str]]:
    """The events of the report's ``errors.csv`` on each error box of its recordings:
    (sequence, frame, instance) -> event ids (:func:`workbench.analysis.errors.box_instances`
    of its ``sequence``, ``frame``, ``error`` and ``gt_id`` columns); empty for a table without
    them."""
    from workbench.analysis.errors import box_instances

    with (Path(report) / "errors.csv").open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    needed = ("event_id", "sequence", "frame", "error", "gt_id")
    if not rows or any(c not in rows[0] for c in needed):
        return {}
    try:
        columns = {c: [r[c] for r in rows] for c in needed}
        frames, gt_ids = [int(v) for v in columns["frame"]], [int(v) for v in columns["gt_id"]]
    except ValueError:
        return {}
    instances = box_instances(columns["sequence"], frames, columns["error"], gt_ids)
    out: dict[tuple[str, int, int], list[str]] = {}
    for event, sequence, frame, k in zip(columns["event_id"], columns["sequence"], frames,
                                         instances.tolist(), strict=True):
        out.setdefault((sequence, frame, int(k)), []).append(event)
    return out
