"""Lookups over one run for the explanations: who is where, per frame, object, track and link.

:class:`RunIndex` is built once per run (:func:`workbench.analysis.explain.explain_events`) and
answers the questions an explanation asks: which detection shows object g at frame t, which
track the evaluator matched to g, which detections a track holds, which link was chosen into a
detection, which candidate joins two detections, and the best overlaps of a box. Ids as in
:mod:`workbench.analysis.decisions` (``det`` = detection row, ``gt`` = label track id,
``track`` = output track id, -1 = none). Both kinds of explanation (:mod:`.explain` for FN and
FP, :mod:`.switches` for IDS and FRAG) use :func:`detection_fields` (a detection's ``det_*``
columns) and :func:`object_of` (the object a detection shows, in words), which live here so
that the imports run one way (explain imports switches, neither is imported back).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tracker.association import IOU_MIN as ASSOCIATION_IOU
from tracker.classes import tracked_class
from tracker.geometry import iou_2d
from tracker.metrics import ErrorRecords
from workbench.analysis.decisions import DetectionDecisions
from workbench.analysis.events import MATCHED, frame_slices
from workbench.analysis.links import LinkTable
from workbench.analysis.run import RunData
from workbench.analysis.words import iou_words

#: A detection matching no object at IoU >= 0.5 that overlaps one above this is a loose box of
#: that object (not a false detection) when judging links.
LOOSE_IOU = 0.1


class RunIndex:
    """Lookups over one run (module docstring).

    Args:
        run: the run (its detections, tracks, GT, tracker records and settings).
        records: every row of the evaluation whose events are explained (TP rows included:
            the matches), in the analysis' mode.
        decisions: the tracker's decisions per detection (all -1 / NaN for saved results).
        links: the candidate links of the final solves (empty for saved results).
        track_rows: (T,) the detection behind each track box, -1 for a box post-processing
            made (:func:`workbench.analysis.decisions.detection_of_track_rows`).
        link_margin: ``(src, dst) -> flip margin`` of a candidate link, or None (unknown).
    """

    def __init__(self, run: RunData, records: ErrorRecords, decisions: DetectionDecisions,
                 links: LinkTable, track_rows: np.ndarray,
                 link_margin: Callable[[int, int], float] | None = None):
        self.run, self.dec, self.links, self.records = run, decisions, links, records
        self.link_margin = link_margin if link_margin is not None else _unknown_margin
        self.gt, self.dets, self.tracks = run.sequence.gt, run.detections, run.tracks
        self.det_gt = run.detection_gt_id
        self.tracked = run.tracking is not None
        self.track_det = track_rows
        self.max_gap = run.config.graph.max_gap if run.config is not None else None
        tracked = tracked_class(run.cls)
        #: Label classes the evaluation of ``run.cls`` counts (the class and its neutral one).
        self.counted_classes = (tracked.name, *tracked.neutral)
        n_frames = run.sequence.num_frames
        self.det_start = frame_slices(self.dets.frame, n_frames)
        objects = np.flatnonzero(~self.gt.is_dontcare)
        self.objects = objects[np.argsort(self.gt.frame[objects], kind="stable")]
        self.object_start = frame_slices(self.gt.frame[self.objects], n_frames)
        tracks = run.tracks
        self.track_row = {(int(f), int(i)): r for r, (f, i) in
                          enumerate(zip(tracks.frame.tolist(), tracks.track_id.tolist(),
                                        strict=True))}
        ids, index, count = np.unique(tracks.track_id, return_inverse=True, return_counts=True)
        mean = np.bincount(index.reshape(-1), weights=tracks.score, minlength=len(ids))
        self.track_length = dict(zip(ids.tolist(), count.tolist(), strict=True))
        self.track_score = dict(zip(ids.tolist(), (mean / np.maximum(count, 1)).tolist(),
                                    strict=True))
        self.det_of_gt = {(int(f), int(g)): d for d, (f, g) in
                          enumerate(zip(self.dets.frame.tolist(), self.det_gt.tolist(),
                                        strict=True)) if g >= 0}
        m = records[np.isin(records.kind, MATCHED)]
        self.gt_of_track = {(int(f), int(t)): int(g) for f, t, g in
                            zip(m.frame.tolist(), m.track_id.tolist(), m.gt_id.tolist(),
                                strict=True)}
        self.track_of_gt = {(int(f), int(g)): (int(t), int(r)) for f, g, t, r in
                            zip(m.frame.tolist(), m.gt_id.tolist(), m.track_id.tolist(),
                                m.result_index.tolist(), strict=True)}
        self.iou_of_row = dict(zip(m.result_index.tolist(), m.iou.tolist(), strict=True))
        tp = m[m.kind == "TP"]
        self.tracked_frames: dict[int, list[int]] = {}
        for f, g in sorted(zip(tp.frame.tolist(), tp.gt_id.tolist(), strict=True)):
            self.tracked_frames.setdefault(g, []).append(f)
        self.gt_frames: dict[int, list[int]] = {}
        for f, g in sorted(zip(self.gt.frame[objects].tolist(),
                               self.gt.track_id[objects].tolist(), strict=True)):
            self.gt_frames.setdefault(g, []).append(f)
        # A track's detections in frame order (the boxes output from a detection).
        self.track_dets: dict[int, list[int]] = {}
        behind = np.flatnonzero(track_rows >= 0)
        for r in behind[np.argsort(tracks.frame[behind], kind="stable")].tolist():
            self.track_dets.setdefault(int(tracks.track_id[r]), []).append(int(track_rows[r]))
        chosen = links.lp_value > 0.5
        self.chosen_into = dict(zip(links.dst[chosen].tolist(),
                                    np.flatnonzero(chosen).tolist(), strict=True))
        self.chosen_from = dict(zip(links.src[chosen].tolist(),
                                    np.flatnonzero(chosen).tolist(), strict=True))
        self.link_of = {(int(s), int(d)): k for k, (s, d) in
                        enumerate(zip(links.src.tolist(), links.dst.tolist(), strict=True))}

    # ------------------------------------------------------------------------------ objects
    def best_detection(self, gt_row: int, t: int) -> tuple[float, int]:
        """Best 2D IoU of any detection of frame t with GT row ``gt_row``, and that detection
        (0.0, -1 when none overlaps)."""
        lo, hi = self.det_start[t], self.det_start[t + 1]
        if hi == lo:
            return 0.0, -1
        iou = iou_2d(self.gt.box2d_px[gt_row], self.dets.box2d_px[lo:hi])[0]
        best = int(np.argmax(iou))
        return (float(iou[best]), lo + best) if iou[best] > 0 else (0.0, -1)

    def best_object(self, box2d_px: np.ndarray, t: int) -> tuple[float, int]:
        """Best 2D IoU of an image box with any labelled object of frame t, and its gt id."""
        rows = self.objects[self.object_start[t]:self.object_start[t + 1]]
        if len(rows) == 0:
            return 0.0, -1
        iou = iou_2d(box2d_px, self.gt.box2d_px[rows])[0]
        best = int(np.argmax(iou))
        return float(iou[best]), int(self.gt.track_id[rows[best]])

    def class_of(self, g: int, t: int) -> str:
        """The label class of GT object g at frame t ('' when it is not there)."""
        rows = self.objects[self.object_start[t]:self.object_start[t + 1]]
        rows = rows[self.gt.track_id[rows] == g]
        return str(self.gt.cls[rows[0]]) if len(rows) else ""

    def iou_with_gt(self, box2d_px: np.ndarray, t: int, g: int) -> float:
        """2D IoU of an image box with GT object g at frame t (NaN if g is not there)."""
        rows = self.objects[self.object_start[t]:self.object_start[t + 1]]
        rows = rows[self.gt.track_id[rows] == g]
        return float(iou_2d(box2d_px, self.gt.box2d_px[rows[:1]])[0, 0]) if len(rows) \
            else np.nan

    def last_tracked(self, g: int, t: int) -> tuple[int, int]:
        """Last frame before t where the evaluator matched g (TP), and that track; -1s."""
        frames = self.tracked_frames.get(g, [])
        i = np.searchsorted(frames, t) - 1
        if i < 0:
            return -1, -1
        f = frames[i]
        return f, self.track_of_gt[(f, g)][0]

    def untracked_frames(self, g: int, last_frame: int, t: int) -> int:
        """Frames of g strictly between its last tracked frame and t (its FN frames)."""
        if last_frame < 0:
            return 0
        frames = self.gt_frames.get(g, [])
        return int(np.searchsorted(frames, t) - np.searchsorted(frames, last_frame, "right"))

    # ------------------------------------------------------------------------------- tracks
    def track_detection_at(self, track: int, frame: int) -> int:
        """The detection behind the track's box at ``frame`` (-1: no box, or a filled one)."""
        row = self.track_row.get((frame, track), -1)
        return int(self.track_det[row]) if row >= 0 else -1

    def detection_around(self, track: int, t: int) -> tuple[int, int]:
        """The track's last detection before frame t and its first at or after t (-1s)."""
        before = after = -1
        for d in self.track_dets.get(track, []):
            if self.dets.frame[d] < t:
                before = d
            else:
                after = d
                break
        return before, after


def detection_fields(index: RunIndex, d: int) -> dict:
    """The ``det_*`` columns of detection d (its score and the tracker's decision on it)."""
    dec = index.dec
    return {"det_score": float(index.dets.score[d]), "det_theta": float(dec.theta[d]),
            "det_lp": float(dec.lp_value[d]), "det_reduced_cost": float(dec.reduced_cost[d]),
            "det_track_id": int(dec.track_id[d])}


def object_of(index: RunIndex, d: int) -> tuple[int, str]:
    """The object detection d shows (its associated gt; else the object it overlaps at the
    association's IoU, whose association took another detection: a second detection of it;
    else the object it overlaps with IoU > :data:`LOOSE_IOU`: a loose box), and words for it."""
    g = int(index.det_gt[d])
    if g >= 0:
        return g, f"gt {g}"
    best, which = index.best_object(index.dets.box2d_px[d], int(index.dets.frame[d]))
    if best >= ASSOCIATION_IOU:
        return which, f"a second detection of gt {which}, IoU {iou_words(best)}"
    if best > LOOSE_IOU:
        return which, f"loose box on gt {which}, IoU {iou_words(best)}"
    return -1, "no object: a false detection"


def _unknown_margin(src: int, dst: int) -> float:
    return np.nan
