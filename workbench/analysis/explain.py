"""Why each error happened: one causal explanation per error event, as columns of the error table.

:func:`explain_events` fills the explanation columns of :class:`~workbench.analysis.errors.
ErrorTable` (``error``, ``cause``, ``text`` and the numbers and link ends behind them) for the
events of one run; :func:`workbench.analysis.pipeline.analyse_sequence` calls it, and the replay
(error log, error boxes) and the report (``errors.csv``, the page) read the same table.

Vocabulary:

- ``kind``: the devkit's kind (``FP``, ``FN``, ``IDS``, ``FRAG``), as in the records.
- ``error``: the finer kind (:data:`~workbench.analysis.events.ERROR_CODES`): ``FN`` splits into
  ``MISS``, ``DROP`` and ``FN``.
- ``cause``: one of :data:`CAUSES` (a short key; the dict gives its meaning).
- ``text``: the explanation with ids and numbers (rounded for display).

Ids: ``det`` = row in the run's class-filtered, frame-sorted detections (``RunData.detections``,
what the tracker's windows index, and what the replay logs as ``det_id``); ``gt`` = the label's
track id; ``track`` = the output track id. -1 = none. Numbers: detection ``score`` as the
detector gave it; ``theta`` = the LP cost coefficient of the variable (theta_det of a detection,
theta_link of a link; positive rewards selecting it); ``lp`` = its value y in the optimum (0/1);
``reduced_cost`` = theta - A^T u (:mod:`tracker.solve`): >= 0 for a chosen variable (how far its
theta may fall before the solution changes), <= 0 for a rejected one (minus how far it must rise
to enter); ``margin`` in the text is ``|reduced_cost|``.

The causal chain, per kind (the detection in question is the table's ``detection``,
:func:`workbench.analysis.errors.event_detection_rows`):

- FN of GT g at frame t: the detection associated with g at t (:mod:`tracker.association`, 2D
  IoU >= 0.5). None: ``detector_missed`` (with the best IoU of any detection there, the table's
  ``nearest_det``). Else it was left out by the LP (``dropped_by_tracker``: its theta_det,
  y_det = 0 and reduced cost), kept but its track removed by post-processing
  (``dropped_by_postprocess``), or in a track the evaluator matched to another GT
  (``tracked_as_other_gt``) or to nothing (``track_unmatched``).
- IDS / FRAG of GT g at frame t: :mod:`workbench.analysis.switches`.
- FP of track T at frame t: its length (boxes) and mean score, and its box's detection: none
  (``filled_box``: interpolated or extrapolated by post-processing), of no GT object
  (``false_detection``, or ``loose_box`` when it overlaps one below the IoU threshold), of an
  object of a class the evaluation does not count (``other_class``: Misc, Truck ...), of a GT
  object (associated, or overlapping it at the threshold: a second detection of it) that another
  track is matched to (``duplicate_track``), or whose box the output smoothing moved below the
  IoU threshold (``smoothed_box``: the detection matches it, the track's box does not), or that
  the evaluator left unmatched all the same (``unmatched_box``: a 3D evaluation, whose IoU is
  not the image boxes').

With saved results (``--results``: no tracker run) the tracker's side is unknown:
``no_tracker_record``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tracker.association import IOU_MIN as ASSOCIATION_IOU
from tracker.geometry import iou_2d
from tracker.metrics import ErrorRecords
from workbench.analysis.decisions import DetectionDecisions, detection_of_track_rows
from workbench.analysis.errors import per_event_columns
from workbench.analysis.links import LinkTable
from workbench.analysis.run import RunData
from workbench.analysis.run_index import LOOSE_IOU, RunIndex, detection_fields
from workbench.analysis.switches import explain_switch
from workbench.analysis.words import flip_words, iou_words, rejected_words, theta_det_words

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
    "other_class": "the track's detection shows an object of a class the evaluation does not "
                   "count (Misc, Truck, ...)",
    "smoothed_box": "the track's detection shows an object; smoothing moved its box below the "
                    "IoU threshold",
    "no_tracker_record": "saved results: no tracker decisions to inspect",
}
#: The columns :func:`explain_events` fills (the table's per-event columns but the detection
#: rule's and the blame's and margins').
EXPLANATION_COLUMNS = tuple(f.name for f in per_event_columns() if f.name not in (
    "detection", "blame", "margin", "reduced_cost", "decision"))


def explain_events(run: RunData, records: ErrorRecords, events: ErrorRecords,
                   detection: np.ndarray, decisions: DetectionDecisions | None = None,
                   links: LinkTable | None = None, track_rows: np.ndarray | None = None,
                   margin: np.ndarray | None = None,
                   link_margin: Callable[[int, int], float] | None = None
                   ) -> dict[str, np.ndarray]:
    """The explanation columns (:data:`EXPLANATION_COLUMNS`, each (K,) object, typed by
    :meth:`ErrorTable.build <workbench.analysis.errors.ErrorTable.build>`) of K error events.

    Args:
        run: the run the events are of.
        records: every row of the evaluation (matches included), in the analysis' mode.
        events: its K error rows (:func:`workbench.analysis.errors.error_events`).
        detection: (K,) the detection each event is about
            (:func:`workbench.analysis.errors.event_detection_rows`).
        decisions, links, track_rows: the run's :class:`DetectionDecisions`, candidate links
            and the detection behind each track box, when the caller has them (built here
            otherwise).
        margin: (K,) the exact flip margin of each event's decision
            (:func:`workbench.analysis.margins.error_margins`), NaN where unknown.
        link_margin: ``(src, dst) -> flip margin`` of a candidate link
            (:class:`workbench.analysis.margins.LinkMargins`), or None without margins.
    """
    decisions = decisions if decisions is not None else DetectionDecisions.from_run(run)
    links = links if links is not None else LinkTable.from_tracking(run.tracking)
    if track_rows is None:
        track_rows = detection_of_track_rows(run, decisions)
    index = RunIndex(run, records, decisions, links, track_rows, link_margin)
    margin = np.full(len(events), np.nan) if margin is None else np.asarray(margin, float)
    fill = {f.name: f.metadata["fill"] for f in per_event_columns()}
    columns = {name: np.full(len(events), fill[name], object) for name in EXPLANATION_COLUMNS}
    for i in range(len(events)):
        kind = str(events.kind[i])
        out = {"frame": int(events.frame[i]), "kind": kind, "gt_id": int(events.gt_id[i]),
               "track_id": int(events.track_id[i]),
               "previous_track_id": int(events.previous_track_id[i]),
               "gt_row": int(events.gt_index[i]), "result_row": int(events.result_index[i]),
               "detection": int(detection[i]), "iou": float(events.iou[i]),
               "margin": float(margin[i])}
        explain = {"FN": _explain_fn, "FP": _explain_fp}.get(kind, explain_switch)
        values = explain(index, out)
        track = out["track_id"]
        if track >= 0:
            values.setdefault("track_length", index.track_length.get(track, 0))
            values.setdefault("track_mean_score", index.track_score.get(track, np.nan))
        for name, value in values.items():
            columns[name][i] = value
    return columns


# --------------------------------------------------------------------------------------- FN
def _explain_fn(index: RunIndex, event: dict) -> dict:
    t, g, d = event["frame"], event["gt_id"], event["detection"]
    if d < 0:
        best, which = index.best_detection(event["gt_row"], t)
        found = which >= 0 and best > 0
        near = (f"best detection IoU {iou_words(best)} (det {which}, score "
                f"{index.dets.score[which]:.2f}), below 0.5" if found
                else "no detection overlaps it")
        return {"error": "MISS", "cause": "detector_missed", "nearest_det": which,
                "det_iou": best,
                "det_score": float(index.dets.score[which]) if which >= 0 else np.nan,
                "line": f"FN gt {g} [detector_missed]: the detector missed it " + (
                    f"(nearest det {which}, IoU {iou_words(best)})" if found
                    else "(no detection overlaps it)"),
                "text": f"FN gt {g}: the detector missed it ({near})"}
    out = detection_fields(index, d)
    out["det_iou"] = float(iou_2d(index.dets.box2d_px[d], index.gt.box2d_px[event["gt_row"]])
                           [0, 0])
    seen = f"det {d} (score {index.dets.score[d]:.2f}, IoU {iou_words(out['det_iou'])})"
    if not index.tracked:
        return {**out, "error": "FN", "cause": "no_tracker_record",
                "line": f"FN gt {g} [no_tracker_record]: det {d} existed, no track on it "
                        f"(saved results)",
                "text": f"FN gt {g}: {seen} existed; the saved results have no track on it"}
    dec = index.dec
    if dec.lp_value[d] < 0.5:
        flip = event["margin"]
        return {**out, "error": "DROP", "cause": "dropped_by_tracker",
                "line": f"FN gt {g} [dropped_by_tracker]: det {d} dropped by the tracker "
                        f"(theta_det {dec.theta[d]:.2f}"
                        + (f", needs +{flip:.2f}" if np.isfinite(flip) else "") + ")",
                "text": f"FN gt {g}: {seen} dropped by the tracker: theta_det "
                        f"{dec.theta[d]:.2f}{theta_det_words(dec.theta[d])}, LP y_det 0, "
                        f"{rejected_words(dec.reduced_cost[d], 'theta_det')}"
                        + flip_words(flip, "theta_det must rise by")}
    if dec.track_id[d] < 0:
        w = int(dec.window_track_id[d])
        return {**out, "error": "DROP", "cause": "dropped_by_postprocess",
                "line": f"FN gt {g} [dropped_by_postprocess]: det {d} was in track {w}, which "
                        f"post-processing removed",
                "text": f"FN gt {g}: {seen} was tracked (LP y_det 1, track {w}) but "
                        f"post-processing removed track {w} (too short or too weak)"}
    track = int(dec.track_id[d])
    other = index.gt_of_track.get((t, track), -1)
    out["other_gt_id"] = other
    if other >= 0:
        return {**out, "error": "FN", "cause": "tracked_as_other_gt",
                "line": f"FN gt {g} [tracked_as_other_gt]: det {d} is in track {track}, "
                        f"matched to gt {other} here",
                "text": f"FN gt {g}: {seen} is in track {track}, which the evaluator "
                        f"matched to gt {other} in this frame"}
    return {**out, "error": "FN", "cause": "track_unmatched",
            "line": f"FN gt {g} [track_unmatched]: det {d} is in track {track}, matched to "
                    f"no object here",
            "text": f"FN gt {g}: {seen} is in track {track}, but the evaluator matched "
                    f"track {track} to no object here"}


# --------------------------------------------------------------------------------------- FP
def _explain_fp(index: RunIndex, event: dict) -> dict:
    t, track, d = event["frame"], event["track_id"], event["detection"]
    length = index.track_length.get(track, 0)
    mean = index.track_score.get(track, np.nan)
    head = f"FP track {track} ({length} boxes, mean score {mean:.2f})"

    def result(cause: str, gist: str, text: str, **values) -> dict:
        return {**values, "error": "FP", "cause": cause,
                "line": f"FP track {track} [{cause}]: {gist}", "text": f"{head}: {text}"}

    if not index.tracked:
        return result("no_tracker_record", "its box matches no object (saved results)",
                      "its box matches no object (saved results)")
    if d < 0:
        return result("filled_box", "a box post-processing made, on no object",
                      "its box here was interpolated or extrapolated by post-processing and "
                      "matches no object")
    out = detection_fields(index, d)
    seen = f"det {d} (score {index.dets.score[d]:.2f}, theta_det {index.dec.theta[d]:.2f})"
    g, second = int(index.det_gt[d]), ""
    if g < 0:
        best, which_gt = index.best_object(index.dets.box2d_px[d], t)
        out["det_iou"], out["other_gt_id"] = best, which_gt
        other_class = index.class_of(which_gt, t) if best >= ASSOCIATION_IOU else ""
        if other_class and other_class not in index.counted_classes:
            return result("other_class", f"det {d} shows gt {which_gt}, a {other_class} "
                                         f"(IoU {iou_words(best)})",
                          f"{seen} shows gt {which_gt} (IoU {iou_words(best)}), a "
                          f"{other_class}: a class the evaluation of {index.run.cls} does not "
                          f"count", **out)
        if best >= ASSOCIATION_IOU:
            # It shows an object whose association took another detection: a second one.
            g, second = which_gt, " (a second detection of it)"
        elif best > LOOSE_IOU:
            return result("loose_box", f"det {d} overlaps gt {which_gt} at IoU "
                                       f"{iou_words(best)} only",
                          f"{seen} overlaps gt {which_gt} with IoU {iou_words(best)} only "
                          f"(below 0.5)", **out)
        else:
            return result("false_detection", f"follows det {d}, which shows no object",
                          f"follows {seen}, which shows no object", **out)
    out["other_gt_id"] = g
    owner = index.track_of_gt.get((t, g), (-1, -1))[0]
    out["det_iou"] = det_iou = index.iou_with_gt(index.dets.box2d_px[d], t, g)
    if owner >= 0:
        return result("duplicate_track", f"det {d} shows gt {g}{second}, matched to track "
                                         f"{owner}",
                      f"{seen} shows gt {g}{second}, which the evaluator matched to track "
                      f"{owner}: a duplicate track", **out)
    box_iou = index.iou_with_gt(index.tracks.box2d_px[event["result_row"]], t, g)
    if box_iou < ASSOCIATION_IOU <= det_iou:
        return result("smoothed_box", f"det {d} shows gt {g} (IoU {iou_words(det_iou)}), the "
                                      f"smoothed box IoU {iou_words(box_iou)}",
                      f"{seen} shows gt {g}{second} (IoU {iou_words(det_iou)}), but the output "
                      f"smoothing moved the track's box to IoU {iou_words(box_iou)}", **out)
    return result("unmatched_box", f"det {d} shows gt {g}, the evaluator did not match it",
                  f"{seen} shows gt {g}{second} but the evaluator did not match it", **out)
