"""The error table: one row per FP / FN / IDS / FRAG event, everything the analysis knows of it.

:class:`ErrorTable` is the one per-event table of a sequence (built by
:func:`workbench.analysis.pipeline.analyse_sequence`): the event's records row, its box and
conditions, the detection it is about, its explanation (error kind, cause, text, the link ends:
:mod:`workbench.analysis.explain`), its blame and its margin. The replay indexes it by frame, the
report writes it as ``errors.csv`` (:data:`CSV_COLUMNS`, one row per event in the evaluation's
order: sequence, frame, kind), and a second run is compared with it event by event
(:func:`same_events`). ``event_id`` is :func:`workbench.analysis.events.event_ids`
(``SEQ:FRAME:KIND:GT_ID:TRACK_ID``), the key the annotation store uses too.

Each event's box (``x1 y1 x2 y2``, image pixels) is its GT box, or the result box for a false
positive; its detection (``detection``, a row of the run's class-filtered detections) is decided
by one rule, :func:`event_detection_rows`.

The error boxes a recording draws are one per object (:func:`box_groups`: an IDS and a FRAG of
the same switch share one box); :func:`box_instances` numbers each event's box among its frame's
boxes, the instance a link into the viewer selects.
"""

from __future__ import annotations

import csv
from dataclasses import Field, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import pairwise_iou_2d
from tracker.metrics import ErrorRecords
from tracker.metrics.matching import frame_pairs
from workbench.analysis.events import ERROR_CODES, ERROR_KINDS
from workbench.analysis.histograms import CONDITIONS, ConditionValues

#: An FP of one run is the same as an FP of another in the same frame overlapping it this much.
SAME_FP_IOU = 0.5


def _column(fill, dtype) -> Field:
    """A per-event column of :class:`ErrorTable` with its 'absent' value and dtype."""
    return field(metadata={"fill": fill, "dtype": dtype})


@dataclass(frozen=True, eq=False)
class ErrorTable:
    """K error events, one row each: the one per-event table of a sequence (or of a report).

    Identity: ``records`` (the events' :class:`ErrorRecords` rows: sequence, frame, kind,
    gt_id, track_id, previous_track_id, conditions, gt_index / result_index), ``event_id``
    (K,) str, ``box2d_px`` (K, 4) the event's box, ``conditions`` their
    :class:`ConditionValues`.

    The detection the event is about (one rule, :func:`event_detection_rows`): ``detection``
    (K,) int64, a row of the run's detections, -1 when none. ``nearest_det``: a MISS's
    best-overlapping detection (IoU > 0 but below the association's threshold), else -1.

    The explanation (:mod:`workbench.analysis.explain`; columns of the 'absent' value where not
    computed): ``error`` (str, :data:`~workbench.analysis.events.ERROR_CODES`), ``cause`` (str,
    :data:`~workbench.analysis.explain.CAUSES`), ``line`` (str, the explanation in one short
    line that names the cause: the replay's log), ``text`` (str, the whole explanation: the
    error box, the table, ``errors.csv``);
    ``det_score``, ``det_iou`` (2D IoU with the object; FP: the best with any object),
    ``det_theta``, ``det_lp``, ``det_reduced_cost`` (float64) of ``detection`` (of
    ``nearest_det`` for a MISS), ``det_track_id``, ``other_gt_id`` (int64: the object the FN's
    detection's track is matched to instead, the object an IDS / FRAG's causing link came
    from, the object an FP's detection shows); ``track_length`` (int64), ``track_mean_score``
    (float64) of ``track_id``; ``last_track_id`` (int64: IDS the track before the switch, FRAG
    the track the object had before its gap), ``gap_frames`` (int64, FRAG: untracked frames
    before it), ``counted_as_frag`` (bool: a track change the devkit counts as FN + FRAG, not
    IDS); at the object's last tracked frame ``last_frame`` (int64): the detection behind the
    last track's box ``last_track_det`` (int64, -1 for a box post-processing made) and its IoU
    with the object ``last_track_iou``, the event track's detection ``track_det_at_last`` and
    IoU ``track_iou_at_last`` (-1 / NaN when it had no box there). The causing link of an
    IDS / FRAG (the chosen link into ``detection``):
    ``link_src``, ``link_dst``, ``link_src_frame``, ``link_dst_frame``, ``link_src_gt_id``,
    ``link_dst_gt_id``, ``link_src_track_id``, ``link_dst_track_id`` (int64), ``link_score``
    (theta_link), ``link_lp``, ``link_reduced_cost`` (float64); the link the object needed:
    ``needed_src``, ``needed_dst``, ``needed_src_frame`` (int64), ``needed_is_candidate``
    (bool), ``needed_score``, ``needed_lp``, ``needed_reduced_cost``, ``needed_margin``
    (float64, its exact flip margin when the margins were computed).

    The oracle runs and margins (:mod:`.blame`, :mod:`.margins`): ``blame`` (str failure mode,
    "" when not computed), ``margin`` and ``reduced_cost`` (float64 of the event's decision;
    NaN without one, +inf beyond the search bound), ``decision`` (str, the variable they are
    of: ``det``, ``link``, ``new``), ``removed_by`` (oracle run -> (K,) bool; empty when not
    computed).
    """

    records: ErrorRecords
    event_id: np.ndarray
    box2d_px: np.ndarray
    conditions: ConditionValues
    detection: np.ndarray = _column(-1, np.int64)
    nearest_det: np.ndarray = _column(-1, np.int64)
    error: np.ndarray = _column("", str)
    cause: np.ndarray = _column("", str)
    line: np.ndarray = _column("", str)
    text: np.ndarray = _column("", str)
    det_score: np.ndarray = _column(np.nan, np.float64)
    det_iou: np.ndarray = _column(np.nan, np.float64)
    det_theta: np.ndarray = _column(np.nan, np.float64)
    det_lp: np.ndarray = _column(np.nan, np.float64)
    det_reduced_cost: np.ndarray = _column(np.nan, np.float64)
    det_track_id: np.ndarray = _column(-1, np.int64)
    other_gt_id: np.ndarray = _column(-1, np.int64)
    track_length: np.ndarray = _column(0, np.int64)
    track_mean_score: np.ndarray = _column(np.nan, np.float64)
    last_track_id: np.ndarray = _column(-1, np.int64)
    gap_frames: np.ndarray = _column(0, np.int64)
    counted_as_frag: np.ndarray = _column(False, bool)
    last_frame: np.ndarray = _column(-1, np.int64)
    last_track_det: np.ndarray = _column(-1, np.int64)
    last_track_iou: np.ndarray = _column(np.nan, np.float64)
    track_det_at_last: np.ndarray = _column(-1, np.int64)
    track_iou_at_last: np.ndarray = _column(np.nan, np.float64)
    link_src: np.ndarray = _column(-1, np.int64)
    link_dst: np.ndarray = _column(-1, np.int64)
    link_src_frame: np.ndarray = _column(-1, np.int64)
    link_dst_frame: np.ndarray = _column(-1, np.int64)
    link_src_gt_id: np.ndarray = _column(-1, np.int64)
    link_dst_gt_id: np.ndarray = _column(-1, np.int64)
    link_src_track_id: np.ndarray = _column(-1, np.int64)
    link_dst_track_id: np.ndarray = _column(-1, np.int64)
    link_score: np.ndarray = _column(np.nan, np.float64)
    link_lp: np.ndarray = _column(np.nan, np.float64)
    link_reduced_cost: np.ndarray = _column(np.nan, np.float64)
    needed_src: np.ndarray = _column(-1, np.int64)
    needed_dst: np.ndarray = _column(-1, np.int64)
    needed_src_frame: np.ndarray = _column(-1, np.int64)
    needed_is_candidate: np.ndarray = _column(False, bool)
    needed_score: np.ndarray = _column(np.nan, np.float64)
    needed_lp: np.ndarray = _column(np.nan, np.float64)
    needed_reduced_cost: np.ndarray = _column(np.nan, np.float64)
    needed_margin: np.ndarray = _column(np.nan, np.float64)
    blame: np.ndarray = _column("", str)
    margin: np.ndarray = _column(np.nan, np.float64)
    reduced_cost: np.ndarray = _column(np.nan, np.float64)
    decision: np.ndarray = _column("", str)
    removed_by: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def build(cls, records: ErrorRecords, event_id: np.ndarray, box2d_px: np.ndarray,
              conditions: ConditionValues, **columns: np.ndarray) -> ErrorTable:
        """A table of K events; the per-event ``columns`` not given are 'absent'."""
        k = len(records)
        absent = {f.name: np.full(k, f.metadata["fill"], f.metadata["dtype"])
                  for f in per_event_columns()}
        return cls(records, event_id, box2d_px, conditions, **absent).with_columns(**columns)

    def with_columns(self, **columns: np.ndarray) -> ErrorTable:
        """The table with the given per-event columns replaced, each made (K,) of its dtype."""
        dtypes = {f.name: f.metadata["dtype"] for f in per_event_columns()}
        unknown = set(columns) - set(dtypes)
        if unknown:
            raise ValueError(f"not columns of the error table: {sorted(unknown)}")
        typed = {name: np.asarray(v, dtypes[name]).reshape(len(self)) for name, v in
                 columns.items()}
        return replace(self, **typed)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index) -> ErrorTable:
        """Rows selected by a boolean mask, an index array or a slice."""
        return replace(self, records=self.records[index], event_id=self.event_id[index],
                       box2d_px=self.box2d_px[index], conditions=self.conditions[index],
                       removed_by={k: v[index] for k, v in self.removed_by.items()},
                       **{f.name: getattr(self, f.name)[index] for f in per_event_columns()})

    @classmethod
    def concatenate(cls, parts: list[ErrorTable]) -> ErrorTable:
        names = sorted(set().union(*(p.removed_by for p in parts))) if parts else []
        if any(set(p.removed_by) != set(names) for p in parts if len(p)):
            names = []                   # blame of some sequences only: drop the columns
        empty = cls.build(ErrorRecords.empty(), np.zeros(0, str), np.zeros((0, 4)),
                          ConditionValues.concatenate([]))
        parts = [empty, *parts]
        return cls(
            ErrorRecords.concatenate([p.records for p in parts]),
            np.concatenate([p.event_id.astype(str) for p in parts]),
            np.concatenate([p.box2d_px for p in parts]),
            ConditionValues.concatenate([p.conditions for p in parts[1:]]),
            **{f.name: np.concatenate([getattr(p, f.name) for p in parts])
               for f in per_event_columns()},
            removed_by={n: np.concatenate([p.removed_by[n] for p in parts[1:]])
                        for n in names})

    def counts(self, column: str = "error") -> dict[str, int]:
        """Events per value of a column (``error`` or ``cause``), most frequent first."""
        values, n = np.unique(getattr(self, column), return_counts=True)
        order = np.argsort(-n, kind="stable")
        return {str(values[i]): int(n[i]) for i in order}


def per_event_columns() -> tuple[Field, ...]:
    """The fields of :class:`ErrorTable` that are plain (K,) columns with an 'absent' value."""
    return tuple(f for f in fields(ErrorTable) if "fill" in f.metadata)


def error_events(records: ErrorRecords) -> ErrorRecords:
    """The FP, FN, IDS and FRAG rows of an evaluation (in its order)."""
    return records.of_kind(*ERROR_KINDS)


def event_boxes(events: ErrorRecords, gt: BoxesCam, tracks: BoxesCam) -> BoxesCam:
    """(K rows) each event's box: its GT box, else its result box (false positives)."""
    with_gt = events.gt_index >= 0
    boxes = BoxesCam.concatenate([gt[events.gt_index[with_gt]],
                                  tracks[events.result_index[~with_gt]]])
    order = np.r_[np.flatnonzero(with_gt), np.flatnonzero(~with_gt)]
    return boxes[np.argsort(order)]


def event_detection_rows(events: ErrorRecords, track_rows: np.ndarray, tracks: BoxesCam,
                         detection_gt_id: np.ndarray, detection_frame: np.ndarray
                         ) -> np.ndarray:
    """(K,) the detection each event is about, -1 when none: the one rule of the analysis.

    - FN: the detection the association gives the GT object in that frame (``detection_gt_id``);
      none for a detector miss (its nearest detection is the table's ``nearest_det``);
    - FP: the detection behind the track box (none for a box post-processing made);
    - IDS, FRAG: the detection behind the track box, or, for a box post-processing made
      (interpolated or extrapolated), the track's first detection after it: the one whose
      link or start is the tracker's decision that put the track there.

    ``track_rows``: (T,) the detection behind each row of ``tracks`` (-1 for a made box);
    ``detection_gt_id``, ``detection_frame``: (N,) of the frame-sorted detections.
    """
    out = np.full(len(events), -1, np.int64)
    has_result = events.result_index >= 0
    out[has_result] = track_rows[events.result_index[has_result]]
    fn = events.kind == "FN"
    if fn.any() and len(detection_gt_id):
        span = int(max(detection_gt_id.max(), events.gt_id.max())) + 2
        keys = np.where(detection_gt_id >= 0, detection_frame * span + detection_gt_id, -1)
        order = np.argsort(keys)
        wanted = events.frame[fn] * span + events.gt_id[fn]
        pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(keys) - 1)
        found = keys[order][pos] == wanted
        out[np.flatnonzero(fn)[found]] = order[pos[found]]
    made = np.flatnonzero(np.isin(events.kind, ["IDS", "FRAG"]) & has_result & (out < 0))
    backed = np.flatnonzero(track_rows >= 0)
    if len(made) and len(backed):
        # The track's boxes with a detection, by (track, frame); the first at or after t.
        span = int(max(tracks.frame.max(), events.frame.max())) + 1
        keys = tracks.track_id[backed].astype(np.int64) * span + tracks.frame[backed]
        order = np.argsort(keys)
        wanted = events.track_id[made] * span + events.frame[made]
        pos = np.searchsorted(keys[order], wanted)
        ok = pos < len(keys)
        pos = np.minimum(pos, len(keys) - 1)
        ok &= tracks.track_id[backed[order[pos]]] == events.track_id[made]
        out[made[ok]] = track_rows[backed[order[pos[ok]]]]
    return out


def same_events(a_sequence: np.ndarray, a_frame: np.ndarray, a_kind: np.ndarray,
                a_gt_id: np.ndarray, a_box: np.ndarray, b_sequence: np.ndarray,
                b_frame: np.ndarray, b_kind: np.ndarray, b_gt_id: np.ndarray,
                b_box: np.ndarray) -> np.ndarray:
    """(Ka,) bool: event i of run a has the same event in run b.

    Same sequence, frame and kind, and the same GT id; for false positives (no GT id) a false
    positive of b in that frame whose box overlaps by 2D IoU >= :data:`SAME_FP_IOU`. Track ids
    are not compared: two runs number their tracks differently.
    """
    def keys(seq, frame, kind, gt):
        return np.char.add(np.char.add(np.char.add(np.asarray(seq).astype(str), ":"),
                                       np.char.add(np.asarray(frame).astype(str), ":")),
                           np.char.add(np.char.add(np.asarray(kind).astype(str), ":"),
                                       np.asarray(gt).astype(str)))

    a_fp, b_fp = np.asarray(a_kind) == "FP", np.asarray(b_kind) == "FP"
    out = np.zeros(len(a_frame), bool)
    out[~a_fp] = np.isin(keys(a_sequence, a_frame, a_kind, a_gt_id)[~a_fp],
                         keys(b_sequence, b_frame, b_kind, b_gt_id)[~b_fp])
    a_rows, b_rows = np.flatnonzero(a_fp), np.flatnonzero(b_fp)
    if len(a_rows) and len(b_rows):
        # One integer per (sequence, frame), then every FP pair of a and b in the same frame.
        frame_keys = np.concatenate([
            keys(np.asarray(a_sequence)[a_rows], np.asarray(a_frame)[a_rows], "FP", ""),
            keys(np.asarray(b_sequence)[b_rows], np.asarray(b_frame)[b_rows], "FP", "")])
        groups, code = np.unique(frame_keys, return_inverse=True)
        a_code, b_code = code[:len(a_rows)], code[len(a_rows):]
        b_order = np.argsort(b_code, kind="stable")
        pair_a, pair_b = frame_pairs(a_code, b_code[b_order], len(groups))
        iou = pairwise_iou_2d(np.asarray(a_box)[a_rows[pair_a]],
                              np.asarray(b_box)[b_rows[b_order[pair_b]]])
        best = np.zeros(len(a_rows))
        np.maximum.at(best, pair_a, iou)
        out[a_rows] = best >= SAME_FP_IOU
    return out


def box_groups(error: np.ndarray, gt_id: np.ndarray) -> list[list[int]]:
    """One frame's events grouped by the box they are drawn on: the events of one GT object
    together (an IDS and a FRAG of the same switch), each FP alone.

    ``error`` (K,) str error codes and ``gt_id`` (K,) int GT ids (-1: none) of the frame's
    events in the table's order. Groups come in the order of their first event, their events
    by :data:`~workbench.analysis.events.ERROR_CODES` (IDS before FRAG: the box takes the
    first one's colour). Group k is instance k of the frame's error boxes in the recording.
    """
    order = {code: k for k, code in enumerate(ERROR_CODES)}
    codes = [str(c) for c in np.asarray(error).tolist()]
    groups: dict[tuple[str, int], list[int]] = {}
    for i, (code, gt) in enumerate(zip(codes, np.asarray(gt_id).tolist(), strict=True)):
        key = ("gt", int(gt)) if gt >= 0 and code != "FP" else ("row", i)
        groups.setdefault(key, []).append(i)
    return [sorted(g, key=lambda i: order[codes[i]]) for g in groups.values()]


def box_instances(sequence: np.ndarray, frame: np.ndarray, error: np.ndarray,
                  gt_id: np.ndarray) -> np.ndarray:
    """(K,) int: each event's error box, as its instance index among the boxes of its sequence
    and frame (:func:`box_groups`; the replay logs them in that order).

    The columns of a table or of ``errors.csv`` in their order, several sequences allowed; the
    events of one (sequence, frame) need not be contiguous, their order among themselves is
    the one that counts."""
    sequence, frame = np.asarray(sequence).astype(str), np.asarray(frame).astype(np.int64)
    error, gt_id = np.asarray(error).astype(str), np.asarray(gt_id).astype(np.int64)
    out = np.zeros(len(frame), np.int64)
    rows_of: dict[tuple[str, int], list[int]] = {}
    for i, key in enumerate(zip(sequence.tolist(), frame.tolist(), strict=True)):
        rows_of.setdefault(key, []).append(i)
    for rows in rows_of.values():
        rows = np.asarray(rows)
        for k, group in enumerate(box_groups(error[rows], gt_id[rows])):
            out[rows[group]] = k
    return out


def persisting_in(table: ErrorTable, records: ErrorRecords, boxes: BoxesCam) -> np.ndarray:
    """(K,) bool: each event of ``table`` is also an event of ``records`` (another run's error
    rows, with ``boxes`` their event boxes, :func:`event_boxes`)."""
    r = table.records
    return same_events(r.sequence, r.frame, r.kind, r.gt_id, table.box2d_px, records.sequence,
                       records.frame, records.kind, records.gt_id, boxes.box2d_px)


# ------------------------------------------------------------------------------ CSV
_RECORD_COLUMNS = ("sequence", "frame", "kind", "gt_id", "track_id", "previous_track_id")
#: The columns of errors.csv, in order (``bin_<condition>``: the bin label of each condition).
CSV_COLUMNS = ("event_id", *_RECORD_COLUMNS, "x1", "y1", "x2", "y2", "detection",
               *(c.name for c in CONDITIONS), *(f"bin_{c.name}" for c in CONDITIONS),
               "blame", "removed_by", "margin", "reduced_cost", "decision", "error", "cause",
               "explanation")


def _number(value: float) -> str:
    if np.isnan(value):
        return ""
    return "inf" if np.isinf(value) else f"{value:.4f}".rstrip("0").rstrip(".")


def csv_rows(table: ErrorTable) -> list[dict[str, str]]:
    """The rows of errors.csv as dicts (:data:`CSV_COLUMNS`)."""
    r = table.records
    bins = table.conditions.bins()
    labels = {c.name: np.array(c.labels) for c in CONDITIONS}
    removed = np.full(len(table), "", dtype=object)
    for name, flags in sorted(table.removed_by.items()):     # in a merged table's order
        removed = np.where(flags, removed + np.where(removed == "", "", ";") + name, removed)
    rows = []
    for i in range(len(table)):
        row = {"event_id": str(table.event_id[i])}
        for name in _RECORD_COLUMNS:
            row[name] = str(getattr(r, name)[i])
        for j, name in enumerate(("x1", "y1", "x2", "y2")):
            row[name] = f"{table.box2d_px[i, j]:.2f}"
        row["detection"] = str(table.detection[i])
        for c in CONDITIONS:
            row[c.name] = _number(float(table.conditions.values[c.name][i]))
            row[f"bin_{c.name}"] = str(labels[c.name][bins[c.name][i]])
        row["blame"] = str(table.blame[i])
        row["removed_by"] = str(removed[i])
        row["margin"] = _number(float(table.margin[i]))
        row["reduced_cost"] = _number(float(table.reduced_cost[i]))
        row["decision"] = str(table.decision[i])
        row["error"] = str(table.error[i])
        row["cause"] = str(table.cause[i])
        row["explanation"] = str(table.text[i])
        rows.append(row)
    return rows


def write_csv(path: str | Path, table: ErrorTable) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(csv_rows(table))


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
