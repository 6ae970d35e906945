"""The error vocabulary, event ids, error events in words, and the running counts behind the
per-frame metrics.

Vocabulary (one definition each, shared by the analysis, the replay and the report):

- :data:`ERROR_KINDS`: the devkit's kinds of error rows (``FP``, ``FN``, ``IDS``, ``FRAG``);
- :data:`ERROR_CODES`: the finer kinds (``error`` column of the error table): ``FN`` splits into
  ``MISS`` (the detector missed the object), ``DROP`` (a detection existed and the tracker
  dropped it: the LP left it out, or post-processing removed its track) and ``FN`` (a
  detection existed and was tracked, but the evaluator matched its track elsewhere);
- :data:`MATCHED`: the kinds of a matched (GT, result) pair.
"""

from __future__ import annotations

import numpy as np

from tracker.metrics import ErrorRecords, mota

ERROR_KINDS = ("FP", "FN", "IDS", "FRAG")
#: The finer error kinds, in display order (module docstring).
ERROR_CODES = ("FP", "MISS", "DROP", "FN", "IDS", "FRAG")
#: What each error code means, for legends.
ERROR_NAMES = {
    "FP": "false positive (a track box on no object)",
    "MISS": "missed object: the detector missed it",
    "DROP": "missed object: a detection existed, the tracker dropped it",
    "FN": "missed object: its detection was tracked, the track matched elsewhere",
    "IDS": "identity switch",
    "FRAG": "fragmentation (tracking resumes after a gap)",
}
MATCHED = ("TP", "TP_IGNORED")


def frame_slices(frames: np.ndarray, num_frames: int) -> np.ndarray:
    """(num_frames + 1,) start offsets of each frame in a frame-sorted array."""
    return np.searchsorted(frames, np.arange(num_frames + 1))


def event_ids(records: ErrorRecords) -> np.ndarray:
    """(K,) str id of each event row, ``SEQ:FRAME:KIND:GT_ID:TRACK_ID`` (e.g.
    ``0001:120:IDS:7:15``; -1 where the side is absent).

    The one key by which the report (``errors.csv``, gallery items), the annotation store and the
    replay refer to the same error: stable across runs for the same event, so two runs can be
    compared event by event.
    """
    parts = [records.sequence, records.frame.astype(str), records.kind,
             records.gt_id.astype(str), records.track_id.astype(str)]
    out = parts[0].astype(object)
    for part in parts[1:]:
        out = out + ":" + part.astype(object)
    return out.astype(str)


def describe_event(kind: str, gt_id: int, track_id: int, previous_track_id: int) -> str:
    if kind == "IDS":
        return f"IDS gt {gt_id}: track {previous_track_id} -> {track_id}"
    if kind == "FRAG":
        return f"FRAG gt {gt_id}: track {track_id} resumes"
    if kind == "FN":
        return f"FN gt {gt_id}"
    return f"FP track {track_id}"


def running_counts(records: ErrorRecords, num_frames: int) -> dict[str, np.ndarray]:
    """Per frame, the counts of each record kind up to and including that frame, and the
    running sum of matched IoUs (``iou_sum``)."""
    counts = {}
    for kind in (*ERROR_KINDS, *MATCHED):
        rows = records.kind == kind
        counts[kind] = np.cumsum(np.bincount(records.frame[rows], minlength=num_frames)
                                 [:num_frames])
    matched = np.isin(records.kind, MATCHED)
    counts["iou_sum"] = np.cumsum(np.bincount(records.frame[matched],
                                              weights=records.iou[matched],
                                              minlength=num_frames)[:num_frames])
    return counts


def running_mota(counts: dict[str, np.ndarray], t: int) -> float:
    """MOTA up to and including frame ``t`` (:func:`tracker.metrics.mota`; -inf before any
    labelled object)."""
    return mota(counts["FN"][t], counts["FP"][t], counts["IDS"][t],
                counts["TP"][t] + counts["FN"][t])
