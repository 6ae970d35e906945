"""Why each error happened: one causal explanation per error event, as pure data (no rerun).

Computed once per run (:func:`explain_errors`) and shared by the replay (error log, error boxes,
link layer) and the report (``errors.csv``, gallery). One row per FP / FN / IDS / FRAG row of the
evaluation's :class:`~tracker.metrics.ErrorRecords`, keyed by the shared event id
:func:`workbench.analysis.events.event_ids` (``SEQ:FRAME:KIND:GT_ID:TRACK_ID``).

Interface (for the report and the annotations)::

    from workbench.analysis.explain import explain_errors, CAUSES, ERROR_CODES
    ex = explain_errors(run)            # run: workbench.analysis.run.RunData
    ex.event_id[i], ex.kind[i], ex.error[i], ex.cause[i], ex.text[i]   # (K,) columns
    ex.rows_of(event_ids)               # positions of given event ids (-1 when absent)
    ex.to_rows()                        # list of dicts (one per event), e.g. for a CSV

Vocabulary:

- ``kind``: the devkit's kind (``FP``, ``FN``, ``IDS``, ``FRAG``), as in the records.
- ``error``: the replay's finer kind (:data:`ERROR_CODES`): ``FN`` splits into ``MISS`` (the
  detector missed the object), ``DROP`` (a detection existed and the tracker dropped it: the LP
  left it out, or post-processing removed its track) and ``FN`` (a detection existed and was
  tracked, but the evaluator matched its track elsewhere).
- ``cause``: one of :data:`CAUSES` (a short key; the dict gives its meaning).
- ``text``: the one-line explanation with ids and numbers (rounded for display).

Ids: ``det`` = row in the run's class-filtered, frame-sorted detections (``RunData.detections``,
what the tracker's windows index, and what the replay logs as ``det_id``); ``gt`` = the label's
track id; ``track`` = the output track id. -1 = none. Numbers: detection ``score`` as the
detector gave it; ``theta`` = the LP cost coefficient of the variable (theta_det of a detection,
theta_link of a link; positive rewards selecting it); ``lp`` = its value y in the optimum (0/1);
``reduced_cost`` = theta - A^T u (:mod:`tracker.solve`): >= 0 for a chosen variable (how far its
theta may fall before the solution changes), <= 0 for a rejected one (minus how far it must rise
to enter); ``margin`` in the text is ``|reduced_cost|``.

The causal chain, per kind:

- FN of GT g at frame t: the detection associated with g at t (:mod:`tracker.association`, 2D
  IoU >= 0.5). None: ``detector_missed`` (with the best IoU of any detection there). Else it was
  left out by the LP (``dropped_by_tracker``: its theta_det, y_det = 0 and reduced cost), kept
  but its track removed by post-processing (``dropped_by_postprocess``), or in a track the
  evaluator matched to another GT (``tracked_as_other_gt``) or to nothing (``track_unmatched``).
- IDS / FRAG of GT g at frame t, track B (previous track A): the *causing link* is the chosen
  link into B's detection at t (or B's next detection, when B's box at t was filled in by
  post-processing). It joins another GT object (or a false detection) to g: ``wrong_link``. No
  chosen link (B starts at t): the link g *needed*, from g's detection at its last tracked frame
  to its detection at t, was a candidate the LP rejected (``rejected_link``) or no candidate at
  all (``no_candidate_link``: gated out, longer than the maximum gap, or pruned as worth less
  than an end plus a new). A FRAG whose track resumes on the same object: ``gap`` (the frames in
  between had no box on g). An IDS whose causing link stays on g: ``competing_track``.
  The devkit counts an IDS only between consecutive tracked frames of the object: a track change
  across untracked frames is FN (each untracked frame) + FRAG, not IDS; the text says so.
- FP of track T at frame t: its length (boxes) and mean score, and its box's detection: none
  (``filled_box``: interpolated or extrapolated by post-processing), of no GT object
  (``false_detection``, or ``loose_box`` when it overlaps one below the IoU threshold), or of a GT
  object that another track is matched to (``duplicate_track``), or of a GT object whose box
  the output smoothing moved below the IoU threshold (``smoothed_box``: the detection matches
  it, the track's box does not).

With saved results (``--results``: no tracker run) the tracker's side is unknown:
``no_tracker_record``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from tracker.association import IOU_MIN as ASSOCIATION_IOU
from tracker.geometry import iou_2d
from workbench.analysis.events import event_ids, frame_slices
from workbench.analysis.links import LinkTable
from workbench.analysis.run import RunData

#: The replay's error kinds, in display order (``FN`` split by cause, see the module docstring).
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
#: Cause key -> meaning.
CAUSES = {
    "detector_missed": "no detection of the object",
    "dropped_by_tracker": "a detection existed; the LP left it out (y_det = 0)",
    "dropped_by_postprocess": "a detection was tracked; post-processing removed its track",
    "tracked_as_other_gt": "its detection is in a track the evaluator matched to another object",
    "track_unmatched": "its detection is in a track the evaluator matched to nothing here",
    "wrong_link": "a chosen link joins another object (or a false detection) to this one",
    "rejected_link": "the link the object needed was a candidate; the LP rejected it",
    "no_candidate_link": "the link the object needed was not a candidate (gate, max gap, pruned)",
    "gap": "the same track resumes; the frames between had no box on the object",
    "competing_track": "another track on the same object took over",
    "false_detection": "the track follows a detection of no object",
    "loose_box": "the track's detection overlaps an object below the IoU threshold",
    "duplicate_track": "the track's detection shows an object another track is matched to",
    "filled_box": "the box was interpolated or extrapolated by post-processing",
    "unmatched_box": "the track's box matched no object for the evaluator",
    "smoothed_box": "the track's detection shows an object; smoothing moved its box below the "
                    "IoU threshold",
    "no_tracker_record": "saved results: no tracker decisions to inspect",
}
ERROR_KINDS = ("FP", "FN", "IDS", "FRAG")
#: A detection matching no object at IoU >= 0.5 that overlaps one above this is a loose box of
#: that object (not a false detection) when judging links.
LOOSE_IOU = 0.1
_MATCHED = ("TP", "TP_IGNORED")


@dataclass(frozen=True, eq=False)
class DetectionDecisions:
    """What the tracker decided about each detection (N rows of ``RunData.detections``).

    From the window that output the detection's frame (final pass). NaN / -1 without a tracker
    run (saved results).

    track_id:     (N,) int64, output track id (-1: not selected, or its track was removed).
    window_track_id: (N,) int64, the track id the LP gave it (-1: y_det = 0).
    theta:        (N,) float64, theta_det.
    lp_value:     (N,) float64, y_det.
    reduced_cost: (N,) float64, of y_det.
    new, end:     (N,) bool, the LP starts / ends a trajectory at the detection.
    track_row:    (N,) int64, row of the detection's box in ``RunData.tracks`` (-1 none).
    """

    track_id: np.ndarray
    window_track_id: np.ndarray
    theta: np.ndarray
    lp_value: np.ndarray
    reduced_cost: np.ndarray
    new: np.ndarray
    end: np.ndarray
    track_row: np.ndarray

    @classmethod
    def from_run(cls, run: RunData) -> DetectionDecisions:
        n = len(run.detections)
        window_id = np.full(n, -1, np.int64)
        theta, lp, reduced = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        new, end = np.zeros(n, bool), np.zeros(n, bool)
        for w in (run.tracking.windows if run.tracking is not None else []):
            g, s = w.graph, w.solution
            frames = g.detections.frame
            keep = (frames >= w.output_frames[0]) & (frames < w.output_frames[1])
            rows = w.detection_index[keep]
            window_id[rows] = w.track_id[keep]
            theta[rows] = np.asarray(w.costs.theta_det)[keep]
            lp[rows] = s.y[g.det_slice][keep]
            reduced[rows] = s.reduced_cost[g.det_slice][keep]
            new[rows] = s.y[g.new_slice][keep] > 0
            end[rows] = s.y[g.end_slice][keep] > 0
        tracks = run.tracks
        row_of = {(int(f), int(i)): r for r, (f, i) in
                  enumerate(zip(tracks.frame.tolist(), tracks.track_id.tolist(), strict=True))}
        track_row = np.array([row_of.get((int(f), int(i)), -1) if i >= 0 else -1 for f, i in
                              zip(run.detections.frame.tolist(), window_id.tolist(),
                                  strict=True)], np.int64).reshape(n)
        track_id = np.where(track_row >= 0, window_id, -1)
        return cls(track_id, window_id, theta, lp, reduced, new, end, track_row)

    def detection_of_track_rows(self, num_track_rows: int) -> np.ndarray:
        """(T,) detection row behind each track row, -1 for boxes filled in by post-processing."""
        out = np.full(num_track_rows, -1, np.int64)
        have = self.track_row >= 0
        out[self.track_row[have]] = np.flatnonzero(have)
        return out


@dataclass(frozen=True, eq=False)
class ErrorExplanations:
    """One causal explanation per error event (K rows, in the records' order: frame, kind).

    Identity: ``event_id`` (str, the shared key), ``record_index`` (int64, row in
    ``RunData.evaluation.records``), ``frame`` (int64), ``kind`` (str, devkit kind), ``error``
    (str, :data:`ERROR_CODES`), ``cause`` (str, :data:`CAUSES` key), ``gt_id``, ``track_id``,
    ``previous_track_id`` (int64, as in the records; for FRAG the track the object had before
    its gap), ``gap_frames`` (int64, FRAG: untracked frames before it; else 0),
    ``counted_as_frag`` (bool: a track change the devkit counts as FN + FRAG, not IDS).

    The detection in question (FN: the object's; FP / IDS / FRAG: the track's at that frame):
    ``det`` (int64), ``det_score``, ``det_iou`` (2D IoU with the object; FP / MISS: the best
    with any object / detection there), ``det_theta``, ``det_lp``, ``det_reduced_cost``
    (float64, NaN when absent), ``det_track_id`` (int64, its output track), ``other_gt_id``
    (int64: the object the detection's track is matched to instead (FN), the object the
    causing link came from (IDS / FRAG), the object the FP's detection shows (FP); -1).

    The track: ``track_length`` (int64, boxes of ``track_id``), ``track_mean_score`` (float64).

    The causing link (IDS / FRAG; -1 / NaN when none) and the link the object needed:
    ``link_src``, ``link_dst`` (int64 detection rows), ``link_src_frame``, ``link_dst_frame``,
    ``link_src_gt_id``, ``link_dst_gt_id``, ``link_src_track_id``, ``link_dst_track_id``
    (int64), ``link_score`` (theta_link), ``link_lp``, ``link_reduced_cost`` (float64);
    ``needed_src``, ``needed_dst``, ``needed_src_frame`` (int64), ``needed_is_candidate`` (bool),
    ``needed_score``, ``needed_lp``, ``needed_reduced_cost`` (float64).

    ``text``: (K,) str, the one-line explanation.
    """

    event_id: np.ndarray
    record_index: np.ndarray
    frame: np.ndarray
    kind: np.ndarray
    error: np.ndarray
    cause: np.ndarray
    gt_id: np.ndarray
    track_id: np.ndarray
    previous_track_id: np.ndarray
    gap_frames: np.ndarray
    counted_as_frag: np.ndarray
    det: np.ndarray
    det_score: np.ndarray
    det_iou: np.ndarray
    det_theta: np.ndarray
    det_lp: np.ndarray
    det_reduced_cost: np.ndarray
    det_track_id: np.ndarray
    other_gt_id: np.ndarray
    track_length: np.ndarray
    track_mean_score: np.ndarray
    link_src: np.ndarray
    link_dst: np.ndarray
    link_src_frame: np.ndarray
    link_dst_frame: np.ndarray
    link_src_gt_id: np.ndarray
    link_dst_gt_id: np.ndarray
    link_src_track_id: np.ndarray
    link_dst_track_id: np.ndarray
    link_score: np.ndarray
    link_lp: np.ndarray
    link_reduced_cost: np.ndarray
    needed_src: np.ndarray
    needed_dst: np.ndarray
    needed_src_frame: np.ndarray
    needed_is_candidate: np.ndarray
    needed_score: np.ndarray
    needed_lp: np.ndarray
    needed_reduced_cost: np.ndarray
    text: np.ndarray

    def __len__(self) -> int:
        return len(self.event_id)

    def __getitem__(self, index) -> ErrorExplanations:
        """Rows selected by a boolean mask, an index array or a slice."""
        return ErrorExplanations(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def rows_of(self, ids: np.ndarray | list[str]) -> np.ndarray:
        """(M,) position of each event id, -1 for ids not explained here."""
        where = {e: i for i, e in enumerate(self.event_id.tolist())}
        return np.array([where.get(str(e), -1) for e in ids], np.int64)

    def to_rows(self) -> list[dict]:
        """One plain dict per event (Python scalars), e.g. for a CSV writer."""
        names = [f.name for f in fields(self)]
        columns = [getattr(self, name).tolist() for name in names]
        return [dict(zip(names, values, strict=True)) for values in zip(*columns, strict=True)]

    def counts(self, column: str = "error") -> dict[str, int]:
        """Events per value of a column (``error`` or ``cause``), most frequent first."""
        values, n = np.unique(getattr(self, column), return_counts=True)
        order = np.argsort(-n, kind="stable")
        return {str(values[i]): int(n[i]) for i in order}


# ----------------------------------------------------------------------------------- builder
def explain_errors(run: RunData, decisions: DetectionDecisions | None = None,
                   links: LinkTable | None = None) -> ErrorExplanations:
    """The explanation of every FP / FN / IDS / FRAG event of ``run`` (module docstring).

    ``decisions`` / ``links``: pass them when already built (the replay has them), else they are
    built here. Raises ValueError when the run has no evaluation (no labels of the class).
    """
    if run.evaluation is None:
        raise ValueError("the run has no evaluation (no labels of the class): nothing to explain")
    decisions = decisions if decisions is not None else DetectionDecisions.from_run(run)
    links = links if links is not None else LinkTable.from_tracking(run.tracking)
    return _Explainer(run, decisions, links).explain()


class _Explainer:
    """Lookups over one run, then one small function per error kind (all rows of one kind)."""

    def __init__(self, run: RunData, decisions: DetectionDecisions, links: LinkTable):
        self.run, self.dec, self.links = run, decisions, links
        self.records = run.evaluation.records
        self.gt = run.sequence.gt
        self.dets = run.detections
        self.det_gt = run.detection_gt_id
        self.tracked = run.tracking is not None
        n_frames = run.sequence.num_frames
        self.det_start = frame_slices(self.dets.frame, n_frames)
        objects = np.flatnonzero(~self.gt.is_dontcare)
        self.objects = objects[np.argsort(self.gt.frame[objects], kind="stable")]
        self.object_start = frame_slices(self.gt.frame[self.objects], n_frames)
        self.track_det = decisions.detection_of_track_rows(len(run.tracks))
        self.track_row = {(int(f), int(i)): r for r, (f, i) in
                          enumerate(zip(run.tracks.frame.tolist(), run.tracks.track_id.tolist(),
                                        strict=True))}
        ids, index, count = np.unique(run.tracks.track_id, return_inverse=True,
                                      return_counts=True)
        mean = np.bincount(index.reshape(-1), weights=run.tracks.score, minlength=len(ids))
        self.track_length = dict(zip(ids.tolist(), count.tolist(), strict=True))
        self.track_score = dict(zip(ids.tolist(), (mean / np.maximum(count, 1)).tolist(),
                                    strict=True))
        # Detections per (frame, gt id), per (track id) in frame order, and the matches.
        self.det_of_gt = {(int(f), int(g)): d for d, (f, g) in
                          enumerate(zip(self.dets.frame.tolist(), self.det_gt.tolist(),
                                        strict=True)) if g >= 0}
        m = self.records[np.isin(self.records.kind, _MATCHED)]
        self.gt_of_track = {(int(f), int(t)): int(g) for f, t, g in
                            zip(m.frame.tolist(), m.track_id.tolist(), m.gt_id.tolist(),
                                strict=True)}
        self.track_of_gt = {(int(f), int(g)): (int(t), int(r)) for f, g, t, r in
                            zip(m.frame.tolist(), m.gt_id.tolist(), m.track_id.tolist(),
                                m.result_index.tolist(), strict=True)}
        tp = m[m.kind == "TP"]
        self.tracked_frames: dict[int, list[int]] = {}
        for f, g in sorted(zip(tp.frame.tolist(), tp.gt_id.tolist(), strict=True)):
            self.tracked_frames.setdefault(g, []).append(f)
        self.gt_frames: dict[int, list[int]] = {}
        for f, g in sorted(zip(self.gt.frame[objects].tolist(),
                               self.gt.track_id[objects].tolist(), strict=True)):
            self.gt_frames.setdefault(g, []).append(f)
        track_dets: dict[int, list[int]] = {}
        for d in np.flatnonzero(decisions.track_id >= 0).tolist():
            track_dets.setdefault(int(decisions.track_id[d]), []).append(d)
        self.track_dets = track_dets            # detections are frame-sorted: so are these
        chosen = links.lp_value > 0.5
        self.chosen_into = dict(zip(links.dst[chosen].tolist(),
                                    np.flatnonzero(chosen).tolist(), strict=True))
        self.link_of = {(int(s), int(d)): k for k, (s, d) in
                        enumerate(zip(links.src.tolist(), links.dst.tolist(), strict=True))}

    # ------------------------------------------------------------------------------ driver
    def explain(self) -> ErrorExplanations:
        records = self.records
        rows = np.flatnonzero(np.isin(records.kind, ERROR_KINDS))
        columns = _empty_columns(len(rows))
        keys = event_ids(records[rows]) if len(rows) else np.zeros(0, str)
        for i, r in enumerate(rows.tolist()):
            kind = str(records.kind[r])
            out = {"event_id": keys[i], "record_index": r, "frame": int(records.frame[r]),
                   "kind": kind, "gt_id": int(records.gt_id[r]),
                   "track_id": int(records.track_id[r]),
                   "previous_track_id": int(records.previous_track_id[r])}
            explain = {"FN": self._fn, "FP": self._fp}.get(kind, self._switch)
            out.update(explain(r, out))
            if out["track_id"] >= 0:
                out.setdefault("track_length", self.track_length.get(out["track_id"], 0))
                out.setdefault("track_mean_score",
                               self.track_score.get(out["track_id"], np.nan))
            for name, value in out.items():
                columns[name][i] = value
        for name in _TEXT_COLUMNS:
            columns[name] = columns[name].astype(str)
        return ErrorExplanations(**columns)

    # ----------------------------------------------------------------------------------- FN
    def _fn(self, r: int, out: dict) -> dict:
        t, g = out["frame"], out["gt_id"]
        d = self.det_of_gt.get((t, g))
        if d is None:
            best, which = self._best_detection(int(self.records.gt_index[r]), t)
            near = (f"best detection IoU {_iou(best)} (det {which}, score "
                    f"{self.dets.score[which]:.2f}), below 0.5" if which >= 0 and best > 0
                    else "no detection overlaps it")
            return {"error": "MISS", "cause": "detector_missed", "det": which,
                    "det_iou": best, "det_score": self._score(which),
                    "text": f"FN gt {g}: the detector missed it ({near})"}
        out.update(self._det_fields(d))
        out["det_iou"] = float(iou_2d(self.dets.box2d_px[d],
                                      self.gt.box2d_px[self.records.gt_index[r]])[0, 0])
        seen = f"det {d} (score {self.dets.score[d]:.2f}, IoU {_iou(out['det_iou'])})"
        if not self.tracked:
            return {"error": "FN", "cause": "no_tracker_record",
                    "text": f"FN gt {g}: {seen} existed; the saved results have no track on it"}
        dec = self.dec
        if dec.lp_value[d] < 0.5:
            return {"error": "DROP", "cause": "dropped_by_tracker",
                    "text": f"FN gt {g}: {seen} dropped by the tracker: theta_det "
                            f"{dec.theta[d]:.2f}{_theta_det_words(dec.theta[d])}, LP y_det 0, "
                            f"{_rejected_words(dec.reduced_cost[d], 'theta_det')}"}
        if dec.track_id[d] < 0:
            w = int(dec.window_track_id[d])
            return {"error": "DROP", "cause": "dropped_by_postprocess",
                    "text": f"FN gt {g}: {seen} was tracked (LP y_det 1, track {w}) but "
                            f"post-processing removed track {w} (too short or too weak)"}
        track = int(dec.track_id[d])
        other = self.gt_of_track.get((t, track), -1)
        out["other_gt_id"] = other
        if other >= 0:
            return {"error": "FN", "cause": "tracked_as_other_gt",
                    "text": f"FN gt {g}: {seen} is in track {track}, which the evaluator "
                            f"matched to gt {other} in this frame"}
        return {"error": "FN", "cause": "track_unmatched",
                "text": f"FN gt {g}: {seen} is in track {track}, but the evaluator matched "
                        f"track {track} to no object here"}

    # ----------------------------------------------------------------------------------- FP
    def _fp(self, r: int, out: dict) -> dict:
        t, track = out["frame"], out["track_id"]
        length = self.track_length.get(track, 0)
        mean = self.track_score.get(track, np.nan)
        head = f"FP track {track} ({length} boxes, mean score {mean:.2f})"
        if not self.tracked:
            return {"error": "FP", "cause": "no_tracker_record",
                    "text": f"{head}: its box matches no object (saved results)"}
        d = int(self.track_det[self.records.result_index[r]])
        if d < 0:
            return {"error": "FP", "cause": "filled_box",
                    "text": f"{head}: its box here was interpolated or extrapolated by "
                            f"post-processing and matches no object"}
        out.update(self._det_fields(d))
        seen = f"det {d} (score {self.dets.score[d]:.2f}, theta_det {self.dec.theta[d]:.2f})"
        g = int(self.det_gt[d])
        if g >= 0:
            out["other_gt_id"] = g
            owner = self.track_of_gt.get((t, g), (-1, -1))[0]
            out["det_iou"] = self._iou_with_gt(self.dets.box2d_px[d], t, g)
            if owner >= 0:
                return {"error": "FP", "cause": "duplicate_track",
                        "text": f"{head}: {seen} shows gt {g}, which the evaluator matched to "
                                f"track {owner}: a duplicate track"}
            box_iou = self._iou_with_gt(self.run.tracks.box2d_px[self.records.result_index[r]],
                                        t, g)
            if box_iou < ASSOCIATION_IOU <= out["det_iou"]:
                return {"error": "FP", "cause": "smoothed_box",
                        "text": f"{head}: {seen} shows gt {g} (IoU {_iou(out['det_iou'])}), but "
                                f"the output smoothing moved the track's box to IoU "
                                f"{_iou(box_iou)}"}
            return {"error": "FP", "cause": "unmatched_box",
                    "text": f"{head}: {seen} shows gt {g} but the evaluator did not match it"}
        best, which_gt = self._best_object(d, t)
        out["det_iou"], out["other_gt_id"] = best, which_gt
        if best > LOOSE_IOU:
            return {"error": "FP", "cause": "loose_box",
                    "text": f"{head}: {seen} overlaps gt {which_gt} with IoU {_iou(best)} only "
                            f"(below 0.5)"}
        return {"error": "FP", "cause": "false_detection",
                "text": f"{head}: follows {seen}, which shows no object"}

    # ---------------------------------------------------------------------------- IDS, FRAG
    def _switch(self, r: int, out: dict) -> dict:
        kind, t, g, track = out["kind"], out["frame"], out["gt_id"], out["track_id"]
        last_frame, last_track = self._last_tracked(g, t)
        previous = out["previous_track_id"] if kind == "IDS" else last_track
        gap = self._untracked_frames(g, last_frame, t)
        changed = previous >= 0 and previous != track
        fields_out = {"previous_track_id": previous, "gap_frames": gap, "error": kind,
                      "counted_as_frag": kind == "FRAG" and changed and gap > 0}
        if kind == "IDS":
            head = f"IDS gt {g}: track {previous} -> {track}"
        elif not changed:
            head = f"FRAG gt {g}: track {track} resumes after {gap} untracked frame(s)"
        elif gap == 0:
            head = (f"FRAG gt {g}: track {previous} -> {track} (the switch of this frame's IDS: "
                    f"the devkit counts both)")
        else:
            head = (f"FRAG gt {g}: track {previous} -> {track} after {gap} untracked frame(s) "
                    f"(counted as FN + FRAG, not IDS: the devkit counts an ID switch only "
                    f"between consecutive tracked frames)")
        if not self.tracked:
            return {**fields_out, "cause": "no_tracker_record", "text": f"{head} (saved results)"}
        row = int(self.records.result_index[r])
        d = int(self.track_det[row]) if row >= 0 else -1
        anchor = d if d >= 0 else self._next_detection(track, t)
        if anchor >= 0:
            fields_out.update(self._det_fields(anchor))
        needed = self._needed_link(g, last_frame, previous, t, anchor)
        fields_out.update(needed)
        need_text = self._needed_text(g, needed)
        k = self.chosen_into.get(anchor, -1) if anchor >= 0 else -1
        if anchor < 0:
            return {**fields_out, "cause": "filled_box",
                    "text": f"{head}; track {track}'s box here was filled in by "
                            f"post-processing{need_text}"}
        if k < 0:
            cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
            return {**fields_out, "cause": cause,
                    "text": f"{head}; track {track} starts at det {anchor} (LP y_new 1)"
                            f"{need_text}"}
        fields_out.update(self._link_fields(k))
        src = fields_out["link_src"]
        src_object, src_words = self._object_of(src)
        fields_out["other_gt_id"] = src_object
        link = (f"chosen link det {src} (frame {fields_out['link_src_frame']}, {src_words}, "
                f"track {fields_out['link_src_track_id']}) -> det {anchor} (frame "
                f"{fields_out['link_dst_frame']}, gt {g}): score "
                f"{fields_out['link_score']:.2f}, LP 1, reduced cost "
                f"{fields_out['link_reduced_cost']:.2f}")
        if src_object != g:
            return {**fields_out, "cause": "wrong_link",
                    "text": f"{head}; wrong {link}{need_text}"}
        if kind == "FRAG" and previous == track:
            return {**fields_out, "cause": "gap",
                    "text": f"{head}; the track stayed on gt {g} ({link}) but "
                            f"{self._gap_words(g, track, last_frame, t)}"}
        if kind == "FRAG":
            # Track B was already on g before t (on boxes the evaluator did not match): the
            # break is the old track's, so the link g needed decides.
            cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
            return {**fields_out, "cause": cause,
                    "text": f"{head}; track {track} came from gt {g} itself ({link})"
                            f"{need_text}"}
        return {**fields_out, "cause": "competing_track", "text": f"{head}; {link}{need_text}"}

    def _object_of(self, d: int) -> tuple[int, str]:
        """The object detection d shows (its associated gt, else the object it overlaps with
        IoU > 0.1: a loose box), and words for it."""
        g = int(self.det_gt[d])
        if g >= 0:
            return g, f"gt {g}"
        best, which = self._best_object(d, int(self.dets.frame[d]))
        if best > LOOSE_IOU:
            return which, f"loose box on gt {which}, IoU {_iou(best)}"
        return -1, "no object: a false detection"

    def _gap_words(self, g: int, track: int, last_frame: int, t: int) -> str:
        """Why the evaluator saw g untracked between its last tracked frame and t."""
        frames = [f for f in self.gt_frames.get(g, []) if last_frame < f < t]
        loose, elsewhere, absent = [], [], []
        for f in frames:
            row = self.track_row.get((f, track), -1)
            if row < 0:
                absent.append(f)
            elif self.gt_of_track.get((f, track), -1) >= 0:
                elsewhere.append(f"{f} (matched to gt {self.gt_of_track[(f, track)]})")
            else:
                gt_rows = self.objects[self.object_start[f]:self.object_start[f + 1]]
                gt_rows = gt_rows[self.gt.track_id[gt_rows] == g]
                iou = iou_2d(self.run.tracks.box2d_px[row], self.gt.box2d_px[gt_rows[:1]])
                loose.append(f"{f} (IoU {_iou(float(iou.max(initial=0.0)))})")
        parts = []
        if loose:
            parts.append(f"its box at frame {', '.join(loose)} overlapped gt {g} below 0.5")
        if elsewhere:
            parts.append(f"its box at frame {', '.join(elsewhere)} was on another object")
        if absent:
            parts.append(f"it had no box at frame {_frame_list(absent)} (a skip link the "
                         f"interpolation did not fill)")
        return "; ".join(parts) if parts else "the evaluator saw no match in between"

    def _needed_link(self, g: int, last_frame: int, previous: int, t: int, anchor: int) -> dict:
        """The link from g's detection at its last tracked frame to g's detection at t."""
        out = {"needed_is_candidate": False}
        if last_frame < 0:
            return out
        src = self._track_detection_at(previous, last_frame)
        if src < 0:
            src = self.det_of_gt.get((last_frame, g), -1)
        dst = self.det_of_gt.get((t, g), anchor)
        out.update(needed_src=src, needed_dst=dst,
                   needed_src_frame=last_frame if src >= 0 else -1)
        k = self.link_of.get((src, dst), -1) if src >= 0 and dst >= 0 else -1
        if k >= 0:
            links = self.links
            out.update(needed_is_candidate=True, needed_score=float(links.score[k]),
                       needed_lp=float(links.lp_value[k]),
                       needed_reduced_cost=float(links.reduced_cost[k]))
        return out

    def _needed_text(self, g: int, needed: dict) -> str:
        src, dst = needed.get("needed_src", -1), needed.get("needed_dst", -1)
        if src < 0 or dst < 0:
            return f"; gt {g} had no detection to link from" if src < 0 else ""
        where = f"det {src} (frame {needed['needed_src_frame']}) -> det {dst}"
        if not needed["needed_is_candidate"]:
            span = int(self.dets.frame[dst] - self.dets.frame[src])
            max_gap = self.run.config.graph.max_gap if self.run.config is not None else None
            why = (f"it spans {span} frames, more than the maximum gap of {max_gap}"
                   if max_gap is not None and span > max_gap else
                   "gated out, or pruned as worth less than an end plus a new")
            return f"; the link gt {g} needed, {where}, was no candidate ({why})"
        lp, reduced = needed["needed_lp"], needed["needed_reduced_cost"]
        if lp > 0.5:
            verdict = "chosen"
        else:
            verdict = "rejected, " + _rejected_words(reduced, "its score")
        return (f"; the link gt {g} needed, {where}: score {needed['needed_score']:.2f}, "
                f"LP {lp:.0f} ({verdict})")

    # ------------------------------------------------------------------------------ lookups
    def _det_fields(self, d: int) -> dict:
        dec = self.dec
        return {"det": d, "det_score": float(self.dets.score[d]),
                "det_theta": float(dec.theta[d]), "det_lp": float(dec.lp_value[d]),
                "det_reduced_cost": float(dec.reduced_cost[d]),
                "det_track_id": int(dec.track_id[d])}

    def _link_fields(self, k: int) -> dict:
        links, dec = self.links, self.dec
        src, dst = int(links.src[k]), int(links.dst[k])
        return {"link_src": src, "link_dst": dst,
                "link_src_frame": int(self.dets.frame[src]),
                "link_dst_frame": int(self.dets.frame[dst]),
                "link_src_gt_id": int(self.det_gt[src]), "link_dst_gt_id": int(self.det_gt[dst]),
                "link_src_track_id": int(dec.track_id[src]),
                "link_dst_track_id": int(dec.track_id[dst]),
                "link_score": float(links.score[k]), "link_lp": float(links.lp_value[k]),
                "link_reduced_cost": float(links.reduced_cost[k])}

    def _score(self, d: int) -> float:
        return float(self.dets.score[d]) if d >= 0 else np.nan

    def _best_detection(self, gt_row: int, t: int) -> tuple[float, int]:
        """Best 2D IoU of any detection of frame t with GT row ``gt_row``, and that detection."""
        lo, hi = self.det_start[t], self.det_start[t + 1]
        if hi == lo:
            return 0.0, -1
        iou = iou_2d(self.gt.box2d_px[gt_row], self.dets.box2d_px[lo:hi])[0]
        best = int(np.argmax(iou))
        return (float(iou[best]), lo + best) if iou[best] > 0 else (0.0, -1)

    def _best_object(self, d: int, t: int) -> tuple[float, int]:
        """Best 2D IoU of detection d with any labelled object of frame t, and its gt id."""
        rows = self.objects[self.object_start[t]:self.object_start[t + 1]]
        if len(rows) == 0:
            return 0.0, -1
        iou = iou_2d(self.dets.box2d_px[d], self.gt.box2d_px[rows])[0]
        best = int(np.argmax(iou))
        return float(iou[best]), int(self.gt.track_id[rows[best]])

    def _iou_with_gt(self, box: np.ndarray, t: int, g: int) -> float:
        """2D IoU of image box ``box`` with GT object g at frame t (NaN if g is not there)."""
        rows = self.objects[self.object_start[t]:self.object_start[t + 1]]
        rows = rows[self.gt.track_id[rows] == g]
        return float(iou_2d(box, self.gt.box2d_px[rows[:1]])[0, 0]) if len(rows) else np.nan

    def _last_tracked(self, g: int, t: int) -> tuple[int, int]:
        """Last frame before t where the evaluator matched g (TP), and that track; -1s."""
        frames = self.tracked_frames.get(g, [])
        i = np.searchsorted(frames, t) - 1
        if i < 0:
            return -1, -1
        f = frames[i]
        return f, self.track_of_gt[(f, g)][0]

    def _untracked_frames(self, g: int, last_frame: int, t: int) -> int:
        """Frames of g strictly between its last tracked frame and t (its FN frames)."""
        if last_frame < 0:
            return 0
        frames = self.gt_frames.get(g, [])
        return int(np.searchsorted(frames, t) - np.searchsorted(frames, last_frame, "right"))

    def _track_detection_at(self, track: int, frame: int) -> int:
        for d in self.track_dets.get(track, []):
            if self.dets.frame[d] == frame:
                return d
        return -1

    def _next_detection(self, track: int, t: int) -> int:
        """The track's first detection at or after frame t (its box at t was filled in)."""
        for d in self.track_dets.get(track, []):
            if self.dets.frame[d] >= t:
                return d
        return -1


def _margin(reduced_cost: float) -> str:
    return "n/a" if not np.isfinite(reduced_cost) else f"{abs(reduced_cost):.2f}"


def _rejected_words(reduced_cost: float, what: str) -> str:
    """A rejected variable's reduced cost in words."""
    if not np.isfinite(reduced_cost):
        return "reduced cost n/a"
    if abs(reduced_cost) < 5e-3:
        # A non-basic variable priced at 0: the duals give no margin (degenerate optimum).
        return "reduced cost 0.00 (degenerate optimum: no dual margin)"
    return f"reduced cost {reduced_cost:.2f}: {what} must rise by {_margin(reduced_cost)}"


def _theta_det_words(theta: float) -> str:
    return " (< 0: the cost model calls it a false detection)" if theta < 0 else \
        " (> 0, but no link or start / end made it worth keeping)"


def _iou(value: float) -> str:
    """An IoU for display; 3 decimals just under the 0.5 threshold, so 0.4996 is not '0.50'."""
    return f"{value:.3f}" if 0.495 <= value < 0.5 else f"{value:.2f}"


def _frame_list(frames: list[int]) -> str:
    return f"{frames[0]}-{frames[-1]}" if len(frames) > 2 else ", ".join(map(str, frames))


_TEXT_COLUMNS = ("event_id", "kind", "error", "cause", "text")


def _empty_columns(k: int) -> dict[str, np.ndarray]:
    """Every column of :class:`ErrorExplanations` at its 'absent' value (-1, NaN, False, '')."""
    columns = {}
    for f in fields(ErrorExplanations):
        name = f.name
        if name in _TEXT_COLUMNS:
            columns[name] = np.full(k, "", dtype=object)
        elif name in ("counted_as_frag", "needed_is_candidate"):
            columns[name] = np.zeros(k, bool)
        elif name in ("gap_frames", "track_length", "record_index", "frame"):
            columns[name] = np.zeros(k, np.int64)
        elif name.endswith(("_id", "_frame")) or name in ("det", "link_src", "link_dst",
                                                         "needed_src", "needed_dst"):
            columns[name] = np.full(k, -1, np.int64)
        else:
            columns[name] = np.full(k, np.nan)
    return columns
