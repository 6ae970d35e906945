"""The error table: one row per FP / FN / IDS / FRAG event with its conditions, blame and margin.

This is what the report writes as ``errors.csv`` (:data:`CSV_COLUMNS`, one row per event in
the evaluation's order: sequence, frame, kind) and what a second run is compared with, event by
event (:func:`same_events`). The ``event_id`` column is :func:`workbench.analysis.events.event_ids`
(``SEQ:FRAME:KIND:GT_ID:TRACK_ID``), the key the annotation store and the replay use too.

Each event's box (``x1 y1 x2 y2``, image pixels) is its GT box, or the result box for a false
positive; its detection (``detection``: a row of the run's class-filtered detections) is the
detection the event is about (the FP's track box, the FN's GT box, the box where an IDS / FRAG
happens), -1 when there is none (a GT box no detection shows, an interpolated track box).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import pairwise_iou_2d
from tracker.metrics import ErrorRecords
from tracker.metrics.matching import frame_pairs
from workbench.analysis.events import ERROR_KINDS, event_ids
from workbench.analysis.histograms import CONDITIONS, ConditionValues

#: An FP of one run is the same as an FP of another in the same frame overlapping it this much.
SAME_FP_IOU = 0.5


@dataclass(frozen=True, eq=False)
class ErrorTable:
    """K error events (see the module docstring).

    records: the events' :class:`ErrorRecords` rows; event_id: (K,) str; box2d_px: (K, 4);
    detection: (K,) int64; conditions: their :class:`ConditionValues`; blame: (K,) str failure
    mode ("" when not computed); removed_by: oracle run -> (K,) bool (empty when not
    computed); margin, reduced_cost: (K,) float64 (NaN without a decision, +inf beyond the
    search bound); decision: (K,) str, the variable the margin is of.
    """

    records: ErrorRecords
    event_id: np.ndarray
    box2d_px: np.ndarray
    detection: np.ndarray
    conditions: ConditionValues
    blame: np.ndarray
    margin: np.ndarray
    reduced_cost: np.ndarray
    decision: np.ndarray
    removed_by: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index) -> ErrorTable:
        return ErrorTable(self.records[index], self.event_id[index], self.box2d_px[index],
                          self.detection[index], self.conditions[index], self.blame[index],
                          self.margin[index], self.reduced_cost[index], self.decision[index],
                          {k: v[index] for k, v in self.removed_by.items()})

    @classmethod
    def concatenate(cls, parts: list[ErrorTable]) -> ErrorTable:
        names = sorted(set().union(*(p.removed_by for p in parts))) if parts else []
        if any(set(p.removed_by) != set(names) for p in parts if len(p)):
            names = []                   # blame of some sequences only: drop the columns
        return cls(
            ErrorRecords.concatenate([p.records for p in parts]),
            np.concatenate([np.zeros(0, "<U40")] + [p.event_id for p in parts]),
            np.concatenate([np.zeros((0, 4))] + [p.box2d_px for p in parts]),
            np.concatenate([np.zeros(0, np.int64)] + [p.detection for p in parts]),
            ConditionValues.concatenate([p.conditions for p in parts]),
            np.concatenate([np.zeros(0, "<U16")] + [p.blame for p in parts]),
            np.concatenate([np.zeros(0)] + [p.margin for p in parts]),
            np.concatenate([np.zeros(0)] + [p.reduced_cost for p in parts]),
            np.concatenate([np.zeros(0, "<U4")] + [p.decision for p in parts]),
            {n: np.concatenate([p.removed_by[n] for p in parts]) for n in names})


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


#: Saved results: a track box comes from the same-frame detection it overlaps most when their
#: 2D IoU is at least this (the output smoothing moves a box by a few pixels, a large part of a
#: far car's box: IoU 0.6-0.8 is common below 25 px).
SAME_BOX_IOU = 0.5


def track_detection_rows(tracks: BoxesCam, detections: BoxesCam) -> np.ndarray:
    """(T,) the detection row each box of saved results was output from, -1 for boxes the
    post-processing made (interpolated, extended): the same-frame row of the frame-sorted
    ``detections`` it overlaps most, by 2D IoU >= :data:`SAME_BOX_IOU`. (A tracker run knows
    the answer exactly: :meth:`workbench.analysis.explain.DetectionDecisions.
    detection_of_track_rows`.)
    """
    out = np.full(len(tracks), -1, np.int64)
    if len(tracks) == 0 or len(detections) == 0:
        return out
    n_frames = int(max(tracks.frame.max(), detections.frame.max())) + 1
    pair_t, pair_d = frame_pairs(tracks.frame, detections.frame, n_frames)
    iou = pairwise_iou_2d(tracks.box2d_px[pair_t], detections.box2d_px[pair_d])
    good = iou >= SAME_BOX_IOU
    pair_t, pair_d, iou = pair_t[good], pair_d[good], iou[good]
    best = np.lexsort((-iou, pair_t))                   # per track row, its best pair first
    first = np.r_[True, pair_t[best][1:] != pair_t[best][:-1]]
    out[pair_t[best][first]] = pair_d[best][first]
    return out


def event_detection_rows(events: ErrorRecords, track_rows: np.ndarray,
                         detection_gt_id: np.ndarray, detection_frame: np.ndarray
                         ) -> np.ndarray:
    """(K,) the detection each event is about (module docstring), -1 when none."""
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
               "blame", "removed_by", "margin", "reduced_cost", "decision")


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
    for name, flags in table.removed_by.items():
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


def build_error_table(events: ErrorRecords, gt: BoxesCam, tracks: BoxesCam,
                      detection: np.ndarray, conditions: ConditionValues) -> ErrorTable:
    """An error table without blame or margins (filled in by :func:`with_analysis`)."""
    k = len(events)
    return ErrorTable(events, event_ids(events), event_boxes(events, gt, tracks).box2d_px,
                      detection, conditions, np.full(k, "", "<U16"), np.full(k, np.nan),
                      np.full(k, np.nan), np.full(k, "", "<U4"))


def with_analysis(table: ErrorTable, blame: np.ndarray | None = None,
                  removed_by: dict[str, np.ndarray] | None = None,
                  margins: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                  ) -> ErrorTable:
    """The table with blame and / or margins set."""
    margin, reduced, decision = margins if margins is not None else \
        (table.margin, table.reduced_cost, table.decision)
    return ErrorTable(table.records, table.event_id, table.box2d_px, table.detection,
                      table.conditions, blame if blame is not None else table.blame, margin,
                      reduced, decision, removed_by if removed_by is not None else
                      table.removed_by)
