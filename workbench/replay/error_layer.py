"""The analysis' error table in the recording: the error log, the error table, the error boxes,
the histograms, the summary and the terminal headline.

:class:`ErrorLayer` indexes the one per-event table it is handed
(:class:`~workbench.analysis.errors.ErrorTable` of :func:`workbench.analysis.pipeline.
analyse_sequence`) by frame, and logs each frame's rows from it: every column it shows (kind,
cause, explanation, blame, margin, the detection) is the table's own, so the replay and the
report cannot disagree about an event.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from tracker.boxes import BoxesCam
from tracker.metrics import mota
from workbench.analysis.conditions import box_brightness, describe_conditions
from workbench.analysis.errors import ErrorTable, box_groups, event_boxes
from workbench.analysis.events import ERROR_CODES, ERROR_NAMES, frame_slices
from workbench.analysis.explain import CAUSES
from workbench.analysis.histograms import BY_NAME, condition_histograms, event_conditions
from workbench.analysis.pipeline import SequenceAnalysis
from workbench.palette import ERROR_COLOURS, LINK_ERROR_COLOURS
from workbench.replay.chunks import HeavyRows
from workbench.replay.rerun_log import (
    ERROR_BOX_MARGIN_M,
    log_bar_chart,
    log_boxes,
    pack_rgba,
)

#: Bar charts of error counts (and rates) by condition: (entity name, error codes, condition of
#: :data:`workbench.analysis.histograms.CONDITIONS`, the report's bins). ``fn`` counts every
#: missed object (MISS + DROP + FN).
ERROR_HISTOGRAMS = (
    ("fn_by_occlusion", ("MISS", "DROP", "FN"), "occlusion"),
    ("fn_by_truncation", ("MISS", "DROP", "FN"), "truncation"),
    ("fn_by_distance", ("MISS", "DROP", "FN"), "distance_m"),
    ("miss_by_distance", ("MISS",), "distance_m"),
    ("drop_by_distance", ("DROP",), "distance_m"),
    ("drop_by_occlusion", ("DROP",), "occlusion"),
    ("fp_by_distance", ("FP",), "distance_m"),
    ("ids_by_occlusion", ("IDS",), "occlusion"),
    ("ids_by_truncation", ("IDS",), "truncation"),
    ("ids_by_distance", ("IDS",), "distance_m"),
    ("frag_by_occlusion", ("FRAG",), "occlusion"),
    ("frag_by_distance", ("FRAG",), "distance_m"),
)
#: The paper's error histograms: wrongly decided candidate links per bin (rate), by condition.
LINK_HISTOGRAMS = ("occlusion", "truncation", "distance_m", "height_px", "iou_gt")
HISTOGRAM_NAMES = tuple(name for name, _, _ in ERROR_HISTOGRAMS) + tuple(
    f"links_by_{c}" for c in LINK_HISTOGRAMS)
#: Frames per chunk of the error log and table (a few hundred rows).
ROWS_MAX_FRAMES = 50
#: Error codes of the tracker's own errors (the detector's are MISS and most FP).
TRACKER_ERRORS = ("DROP", "FN", "IDS", "FRAG")


def format_percent(value: float) -> str:
    """``67.48 %``, or ``n/a`` for an undefined ratio (MOTA -inf or MOTP NaN without labelled
    objects of the class), as ``tracker.evaluate`` prints it."""
    return f"{100 * value:.2f} %" if np.isfinite(value) else "n/a"


class ErrorLayer:
    """One sequence's error events, by frame (module docstring).

    Args:
        rec: the recording; heavy: its rows sent as chunks (the log and the table have
            several rows a frame).
        analysis: the sequence's analysis with labels (``analysis.evaluation`` not None).
    """

    def __init__(self, rec: rr.RecordingStream, heavy: HeavyRows, analysis: SequenceAnalysis):
        self.rec, self.heavy, self.analysis = rec, heavy, analysis
        run = analysis.run
        n = run.sequence.num_frames
        self.table: ErrorTable = analysis.errors
        records = self.table.records
        self.start = frame_slices(records.frame, n)
        self.boxes = event_boxes(records, run.sequence.gt, run.tracks)
        # Per frame and error code, for the counts and the running rates.
        self.code_counts = {code: np.bincount(records.frame[self.table.error == code],
                                              minlength=n)[:n] for code in ERROR_CODES}
        self.gt_error: dict[int, str] = {}          # GT row -> its error code in its frame
        for r, code in zip(records.gt_index.tolist(), self.table.error.tolist(), strict=True):
            if r >= 0:
                self.gt_error.setdefault(r, code)

    def in_frames(self, frames: range | None) -> np.ndarray:
        """(K,) bool: the events inside ``frames`` (None: all)."""
        f = self.table.records.frame
        if frames is None:
            return np.ones(len(f), bool)
        return (f >= frames.start) & (f < frames.stop)

    def positions_velo(self, T_velo_from_cam: np.ndarray, frames: range | None = None
                       ) -> np.ndarray:
        """(K, 3) the centres of the error boxes of ``frames``, in the velodyne frame of their
        own frame (what the ego-following top-down view shows), metres."""
        centres = self.boxes.centre_cam_m[self.in_frames(frames)]
        return centres @ T_velo_from_cam[:3, :3].T + T_velo_from_cam[:3, 3]

    def first_frames(self, frames: range | None = None) -> dict[str, int]:
        """The first frame of each error code among ``frames`` (codes without an event left
        out), in :data:`ERROR_CODES` order."""
        inside = self.in_frames(frames)
        out = {}
        for code in ERROR_CODES:
            rows = inside & (self.table.error == code)
            if rows.any():
                out[code] = int(self.table.records.frame[rows].min())
        return out

    def at(self, t: int) -> tuple[ErrorTable, BoxesCam]:
        """Frame t's events and the box each is shown on."""
        lo, hi = self.start[t], self.start[t + 1]
        return self.table[lo:hi], self.boxes[lo:hi]

    # ------------------------------------------------------------------------------ frames
    def log_frame(self, t: int, integral: np.ndarray | None) -> None:
        """Frame t's rows of the error log and the error table, and its error boxes.

        The table's rows carry their own ``event`` time (the event's row in the sequence's
        table) besides ``frame``: a dataframe view on ``event`` lists every event, where one
        on ``frame`` shows one row per frame. The boxes are one per object (an IDS and a FRAG
        on the same GT object share one box and one label,
        :func:`~workbench.analysis.errors.box_groups`) and log
        ``show_labels`` at every frame: an empty frame's clear empties it, and a cleared value
        would carry over to the next frame with errors, hiding their labels (385 of 837
        frames of KITTI 0020 with rerun 0.41's recordings).
        """
        events, boxes = self.at(t)
        r = events.records
        brightness = box_brightness(integral, boxes.box2d_px)
        conditions = [describe_conditions(int(r.occlusion[i]), float(r.truncation[i]),
                                          float(r.distance_m[i]), float(brightness[i]),
                                          float(r.iou[i])) for i in range(len(events))]
        # The short line (kind, ids, cause, why) and what the report says of the event; the
        # whole explanation and the conditions are the box's and the table's columns.
        lines = [line + _blame_text(str(events.blame[i]), float(events.margin[i]))
                 for i, line in enumerate(events.line.tolist())]
        colours = np.array([ERROR_COLOURS[c] for c in events.error], np.uint8).reshape(-1, 3)
        if lines:       # one row per error; a chunk holds many frames' rows
            frames = [t] * len(lines)
            size = sum(map(len, lines))
            first = int(self.start[t])
            self.heavy.add("errors/log", frames,
                           (lines, events.error.tolist(), pack_rgba(colours)), size,
                           _log_columns, max_frames=ROWS_MAX_FRAMES)
            self.heavy.add("errors/table", frames, (events, conditions), size,
                           _table_columns, max_frames=ROWS_MAX_FRAMES,
                           times={"event": list(range(first, first + len(lines)))})
        groups = box_groups(events.error, r.gt_id)
        if not groups:
            log_boxes(self.rec, "errors", boxes, colours, None)       # clears the entity
            return
        head = np.array([g[0] for g in groups], np.int64)

        def joined(values, sep: str = " + ") -> np.ndarray:
            return np.array([sep.join(str(values[i]) for i in g) for g in groups], str)

        log_boxes(self.rec, "errors", boxes[head], colours[head],
                  [_box_label(events, g) for g in groups], show_labels=True,
                  margin_m=ERROR_BOX_MARGIN_M,
                  event_id=joined(events.event_id, " "), kind=joined(r.kind),
                  error=joined(events.error), cause=joined(events.cause),
                  gt_id=r.gt_id[head], track_id=r.track_id[head],
                  det_id=events.detection[head], nearest_det_id=events.nearest_det[head],
                  explanation=joined(events.text, "\n"),
                  conditions=np.array([conditions[g[0]] for g in groups], str),
                  blame=joined(events.blame),
                  margin=np.round(events.margin[head].astype(np.float64), 3),
                  **({} if integral is None else {"brightness": brightness[head]}))

    # ------------------------------------------------------------------------------ static
    def log_histograms(self) -> None:
        """Errors per bin and their rate (per labelled object, per result box for FP), and the
        link error rate per bin: the report's tables (workbench.analysis.histograms)."""
        a, table = self.analysis, self.table
        records = a.evaluation.records
        tables = {h.condition.name: h for h in condition_histograms(
            a.detections, a.link_dst, a.link_wrong, table.conditions, table.records.kind,
            table.error)}
        objects = event_conditions(records[np.isin(records.kind, ["TP", "FN"])])
        boxes = event_conditions(records[np.isin(records.kind, ["TP", "FP"])])
        for name, picked, condition in ERROR_HISTOGRAMS:
            c = BY_NAME[condition]
            counts = sum(tables[condition].codes[code] for code in picked)[:-1]    # no n/a
            base = boxes if picked == ("FP",) else objects
            denominator = np.bincount(c.bin_index(base.values[condition]),
                                      minlength=c.n_bins)[:-1]
            centres, widths = _bins(condition)
            colour = ERROR_COLOURS[picked[0]] if len(picked) == 1 else ERROR_COLOURS["MISS"]
            log_bar_chart(self.rec, f"errors/hist/{name}", counts, centres, widths, colour)
            rate = np.where(denominator > 0, counts / np.maximum(denominator, 1), 0.0)
            log_bar_chart(self.rec, f"errors/rate/{name}", rate, centres, widths, colour)
        for condition in LINK_HISTOGRAMS:
            centres, widths = _bins(condition)
            rate = np.nan_to_num(tables[condition].link_error_rate[:-1])
            log_bar_chart(self.rec, f"errors/hist/links_by_{condition}", rate, centres, widths,
                          LINK_ERROR_COLOURS["wrong"])
            log_bar_chart(self.rec, f"errors/rate/links_by_{condition}", rate, centres, widths,
                          LINK_ERROR_COLOURS["wrong"])

    def headline(self, frames: range | None = None) -> str:
        """One line for the terminal: the metrics, and where the errors are.

        ``frames``: the frames replayed (``--frames A:B``); None or the whole sequence gives
        the devkit's totals. A part of the sequence gives the counts of the events in those
        frames (the rows of the recording's error log: an IDS at frame A against frame A - 1
        counts), and MOTA over the labelled objects of those frames. Undefined ratios (no
        labelled object of the class) read ``n/a``, as ``tracker.evaluate`` prints them.
        """
        run, table = self.analysis.run, self.table
        n = run.sequence.num_frames
        event_frames = table.records.frame
        if frames is None or (frames.start == 0 and frames.stop >= n):
            t = self.analysis.evaluation.total
            fn, fp, ids, frag, mota_value = t.fn, t.fp, t.ids, t.frag, t.mota
            label, shown = f"{run.sequence.name} {run.cls}", np.ones(len(table), bool)
        else:
            records = self.analysis.evaluation.records
            inside = (records.frame >= frames.start) & (records.frame < frames.stop)
            kinds = records.kind[inside]
            fn, fp, ids, frag, tp = (int((kinds == k).sum())
                                     for k in ("FN", "FP", "IDS", "FRAG", "TP"))
            mota_value = mota(fn, fp, ids, tp + fn)
            label = (f"{run.sequence.name} {run.cls} frames {frames.start}-{frames.stop - 1}"
                     f" of 0-{n - 1}")
            shown = (event_frames >= frames.start) & (event_frames < frames.stop)
        codes = table.error[shown]
        counts = {code: int((codes == code).sum()) for code in ERROR_CODES}
        kinds = ", ".join(f"{code} {counts[code]}" for code in ERROR_CODES if counts[code])
        metrics = (f"{label}: MOTA {format_percent(mota_value)}, IDS {ids}, FRAG {frag}, "
                   f"FP {fp}, FN {fn}")
        if not shown.any():
            return f"{metrics} (no errors)"
        tracker_errors = event_frames[shown & np.isin(table.error, TRACKER_ERRORS)]
        return (f"{metrics} ({kinds}); first error at frame {int(event_frames[shown].min())}; "
                f"tracker errors (DROP, FN, IDS, FRAG) at frames "
                f"{frame_summary(tracker_errors)}")

    def summary_markdown(self) -> str:
        """The headline metrics and what the errors come from (the first panel)."""
        run, table = self.analysis.run, self.table
        t, counts = self.analysis.evaluation.total, table.counts("error")
        name = run.sequence.name
        # The headline first, on one line, so that it shows in a short panel.
        lines = [f"**MOTA {format_percent(t.mota)}** · MOTP {format_percent(t.motp)} · "
                 f"IDS {t.ids} · FRAG {t.frag} · FP {t.fp} · FN {t.fn} (detector missed "
                 f"{counts.get('MISS', 0)}, tracker dropped {counts.get('DROP', 0)}, tracked "
                 f"elsewhere {counts.get('FN', 0)}) · {name} {run.cls}",
                 "", "| MOTA | MOTP | IDS | FRAG | FP | FN |", "|---|---|---|---|---|---|",
                 f"| **{format_percent(t.mota)}** | {format_percent(t.motp)} | {t.ids} | "
                 f"{t.frag} | {t.fp} | {t.fn} |", "", "## First of each kind", "",
                 "The frame of each kind's first event and its line: click that frame's row "
                 "in the **errors** log (ID switches alone: the **ID switches** tab) to go "
                 "there; the box it names is labelled in every view. (A markdown link in "
                 "rerun 0.47 can select an entity, not move the time cursor.)", "",
                 "| kind | count | first at frame | first event |", "| --- | --- | --- | --- |"]
        first_row = {code: int(np.flatnonzero(table.error == code)[0])
                     for code in ERROR_CODES if (table.error == code).any()}
        lines += [f"| {code} | {counts.get(code, 0)} | "
                  + (f"**{int(table.records.frame[first_row[code]])}** | "
                     f"{_markdown_cell(str(table.line[first_row[code]]))} |"
                     if code in first_row else "none | |") for code in ERROR_CODES]
        lines += ["", "## Errors by kind", "", "| kind | count | meaning |",
                  "| --- | --- | --- |"]
        lines += [f"| {code} | {counts.get(code, 0)} | {ERROR_NAMES[code]} |"
                  for code in ERROR_CODES]
        lines += ["", "## Causes", "", "| cause | count | meaning |", "| --- | --- | --- |"]
        lines += [f"| {cause} | {n} | {CAUSES[cause]} |"
                  for cause, n in table.counts("cause").items()]
        frames = table.records.frame
        first = int(frames.min()) if len(table) else None
        tracker_errors = frames[np.isin(table.error, TRACKER_ERRORS)]
        lines += ["", "## Navigate",
                  "* the **errors** log lists one line per error with its cause: click a row's "
                  "frame to go there; select a box in a view to see its ids and numbers;",
                  f"* first error at frame {first}; errors the tracker made (DROP, FN, IDS, "
                  f"FRAG) at frames {frame_summary(tracker_errors)};",
                  "* the time panel lists every entity: its marks show where errors are "
                  "(`errors/log`), a click moves there."]
        return "\n".join(lines)


def _log_columns(rows: list[tuple[list[str], list[str], np.ndarray]]):
    return rr.TextLog.columns(text=[t for r in rows for t in r[0]],
                              level=[lv for r in rows for lv in r[1]],
                              color=np.concatenate([r[2] for r in rows]))


def _table_columns(rows: list[tuple[ErrorTable, list[str]]]):
    """AnyValues columns of the error table, one row per error event."""
    events = ErrorTable.concatenate([events for events, _ in rows])
    return rr.AnyValues.columns(
        event_id=events.event_id.astype(str), error=events.error.astype(str),
        cause=events.cause.astype(str), gt_id=events.records.gt_id,
        track_id=events.records.track_id, det_id=events.detection,
        nearest_det_id=events.nearest_det, explanation=events.text.astype(str),
        conditions=np.array([c for _, conditions in rows for c in conditions], str))


def _markdown_cell(text: str) -> str:
    """Text safe inside a markdown table cell (no cell breaks, no line breaks)."""
    return text.replace("|", "\\|").replace("\n", " ")


def _blame_text(blame: str, margin: float) -> str:
    """`` | blame matching, margin 0.42`` (what the report says of the error), or nothing."""
    parts = ([f"blame {blame}"] if blame else []) + \
        ([f"margin {margin:.2f}"] if np.isfinite(margin) else [])
    return f" | {', '.join(parts)}" if parts else ""


def _box_label(events: ErrorTable, group: list[int]) -> str:
    """One short label for an error box: its kinds and ids (``IDS+FRAG gt 22: 15->20``; the
    explanations are attributes)."""
    i = group[0]
    r = events.records
    codes = "+".join(dict.fromkeys(str(events.error[k]) for k in group))
    g, track = int(r.gt_id[i]), int(r.track_id[i])
    if codes == "FP":
        return f"FP track {track}"
    switch = next((k for k in group if events.error[k] in ("IDS", "FRAG")), None)
    if switch is not None:
        previous = int(events.last_track_id[switch])
        return f"{codes} gt {g}: " + (f"{track} resumes" if previous == track
                                      else f"{previous}->{track}")
    return f"{codes} gt {g}"


def frame_summary(frames: np.ndarray, limit: int = 12) -> str:
    """Frames as a short list: the first ``limit`` and how many more."""
    frames = np.unique(frames)
    if len(frames) == 0:
        return "none"
    shown = ", ".join(map(str, frames[:limit].tolist()))
    return shown + (f" and {len(frames) - limit} more" if len(frames) > limit else "")


def _bins(condition: str) -> tuple[np.ndarray, np.ndarray]:
    """Bar centres and widths of a condition's bins (the n/a bin left out): bars fill their
    bins with a small gap; levels (occlusion, truncation) are bars at 0, 1, 2 ...; an open last
    bin is drawn as wide as the one before it."""
    c = BY_NAME[condition]
    if condition in ("occlusion", "truncation"):
        n = len(c.bin_labels)
        return np.arange(n, dtype=np.float64), np.full(n, 0.8)
    edges = np.asarray(c.edges, np.float64)
    last = edges[-2] + (edges[-2] - edges[-3])
    edges = np.append(edges[:-1], last)
    return (edges[:-1] + edges[1:]) / 2, np.diff(edges) * 0.95
