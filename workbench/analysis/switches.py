"""Why an identity switch or a fragmentation happened (the IDS / FRAG rows of the explanations).

IDS / FRAG of GT g at frame t, track B (A: the track that had g at its last tracked frame f0).
The *causing link* is the chosen link into the event's detection (B's detection at t, or B's
next detection when B's box at t was filled in by post-processing:
:func:`workbench.analysis.errors.event_detection_rows`). The link g *needed* is A's: from A's
detection at f0 (or, when A's box there was made by post-processing, A's last detection
before t) to g's detection at t. Causes, first that applies:

- ``filled_box``: B has no detection at or after t (its box was made by post-processing);
- B starts at its detection (no chosen link into it): the needed link was a candidate the LP
  rejected (``rejected_link``, with how far its score must rise) or no candidate at all
  (``no_candidate_link``: gated out, longer than the maximum gap, or pruned as worth less than
  an end plus a new); or the needed link was chosen, so A kept g and a second detection of g
  started B, whose box the evaluator matched over A's (``competing_track``: the decision to
  flip is B's start);
- ``wrong_link``: the causing link joins another GT object (or a false detection) to g;
- ``gap``: a FRAG whose track resumes on the same object (the frames in between had no box
  on g);
- the causing link stays on g, so B was on g before t: a FRAG across untracked frames whose
  needed link was rejected or no candidate is that (``rejected_link``, ``no_candidate_link``);
  otherwise (an IDS, its FRAG twin, or a needed link that was chosen) two tracks were on g:
  ``competing_track``. Its text tells the story: both tracks' boxes and detections at f0 and
  which one the evaluator matched, both tracks' links into g's detection at t with their
  scores, and how far each would have to move to flip the LP's choice (exact flip margins of
  :mod:`workbench.analysis.margins` where computed, else the reduced costs' lower bounds).

The devkit counts an IDS only between consecutive tracked frames of the object: a track change
across untracked frames is FN (each untracked frame) + FRAG, not IDS; the text says so.
"""

from __future__ import annotations

import numpy as np

from tracker.geometry import iou_2d
from workbench.analysis.run_index import RunIndex, detection_fields, object_of
from workbench.analysis.words import flip_words, frame_list, iou_words, rejected_words


def explain_switch(index: RunIndex, event: dict) -> dict:
    """The explanation columns of one IDS or FRAG event (module docstring)."""
    kind, t, g, track = event["kind"], event["frame"], event["gt_id"], event["track_id"]
    last_frame, last_track = index.last_tracked(g, t)
    previous = event["previous_track_id"] if kind == "IDS" else last_track
    gap = index.untracked_frames(g, last_frame, t)
    changed = previous >= 0 and previous != track
    out = {"last_track_id": previous, "gap_frames": gap, "error": kind,
           "counted_as_frag": kind == "FRAG" and changed and gap > 0, "last_frame": last_frame,
           "last_track_det": -1, "last_track_iou": np.nan, "track_det_at_last": -1,
           "track_iou_at_last": np.nan}
    if kind == "IDS":
        head = short = f"IDS gt {g}: track {previous} -> {track}"
    elif not changed:
        head = f"FRAG gt {g}: track {track} resumes after {gap} untracked frame(s)"
        short = f"FRAG gt {g}: track {track} resumes after {gap} frame(s)"
    elif gap == 0:
        head = (f"FRAG gt {g}: track {previous} -> {track} (the switch of this frame's IDS: "
                f"the devkit counts both)")
        short = f"FRAG gt {g}: track {previous} -> {track} (and IDS)"
    else:
        head = (f"FRAG gt {g}: track {previous} -> {track} after {gap} untracked frame(s) "
                f"(counted as FN + FRAG, not IDS: the devkit counts an ID switch only "
                f"between consecutive tracked frames)")
        short = f"FRAG gt {g}: track {previous} -> {track} after {gap} frame(s) (FN + FRAG)"

    def result(cause: str, gist: str, text: str) -> dict:
        return {**out, "cause": cause, "line": f"{short} [{cause}]: {gist}",
                "text": f"{head}; {text}"}

    if not index.tracked:
        out["cause"] = "no_tracker_record"
        return {**out, "line": f"{short} [no_tracker_record]: saved results",
                "text": f"{head} (saved results)"}
    if last_frame >= 0:
        _boxes_at_last(index, out, g, previous, track, last_frame)
    anchor = event["detection"]
    if anchor >= 0:
        out.update(detection_fields(index, anchor))
    needed = _needed_link(index, g, last_frame, previous, t, anchor)
    out.update(needed)
    need_text, need_gist = _needed_text(index, g, needed), _needed_gist(needed)
    k = index.chosen_into.get(anchor, -1) if anchor >= 0 else -1
    if anchor < 0:
        return result("filled_box", f"track {track}'s box here was filled in by "
                                    f"post-processing{'; ' + need_gist if need_gist else ''}",
                      f"track {track}'s box here was filled in by post-processing"
                      f"{need_text}")
    if k < 0:
        if needed["needed_is_candidate"] and needed["needed_lp"] > 0.5:
            return _second_start(index, event, out, result)
        cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
        return result(cause, f"track {track} starts at det {anchor}; {need_gist}",
                      f"track {track} starts at det {anchor} (LP y_new 1){need_text}")
    out.update(_link_fields(index, k))
    src = out["link_src"]
    src_object, src_words = object_of(index, src)
    out["other_gt_id"] = src_object
    flip = flip_words(event["margin"], "its score must fall by")
    link = (f"chosen link det {src} (frame {out['link_src_frame']}, {src_words}, "
            f"track {out['link_src_track_id']}) -> det {anchor} (frame "
            f"{out['link_dst_frame']}, gt {g}): score {out['link_score']:.2f}, LP 1, reduced "
            f"cost {out['link_reduced_cost']:.2f}")
    if (needed.get("needed_src"), needed.get("needed_dst")) == (src, anchor):
        need_text = ""                          # the link it needed is the causing one
    if src_object != g:
        return result("wrong_link", f"chosen link det {src} ({src_words}) -> det {anchor}, "
                                    f"score {out['link_score']:.2f}",
                      f"wrong {link}{flip}{need_text}")
    if kind == "FRAG" and previous == track:
        return result("gap", f"track {track} resumed by the link det {src} -> det {anchor}; "
                             f"{_gap_words(index, g, track, last_frame, t, short=True)}",
                      f"the track stayed on gt {g} ({link}) but "
                      f"{_gap_words(index, g, track, last_frame, t)}")
    chosen_needed = needed["needed_is_candidate"] and needed["needed_lp"] > 0.5
    if kind == "FRAG" and gap > 0 and not chosen_needed:
        # Track B was on g already, on boxes the evaluator did not match: the break is the
        # old track's, and the link g needed from it decides (a chosen one decides nothing:
        # then two tracks were on g).
        cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
        return result(cause, f"track {track} already followed gt {g}; {need_gist}",
                      f"track {track} came from gt {g} itself ({link}){need_text}")
    return _competing(index, event, out, result, link, flip)


# ----------------------------------------------------------------------------- competing
def _competing(index: RunIndex, event: dict, out: dict, result, link: str, flip: str) -> dict:
    """Two tracks on one object: the story of the switch (module docstring)."""
    t, g, track = event["frame"], event["gt_id"], event["track_id"]
    previous, f0, anchor = out["last_track_id"], out["last_frame"], event["detection"]
    score, both_there = out["link_score"], out["track_iou_at_last"] == out["track_iou_at_last"]
    parts = []
    if f0 >= 0 and previous >= 0:
        here = (f"at frame {f0} gt {g} had track {previous} "
                f"({_box_words(index, previous, f0, out['last_track_det'])}, IoU "
                f"{iou_words(out['last_track_iou'])}, matched)")
        if both_there:
            status = index.gt_of_track.get((f0, track), -1)
            here += (f" and track {track} ({_box_words(index, track, f0, out['track_det_at_last'])}"
                     f", IoU {iou_words(out['track_iou_at_last'])}, "
                     + (f"matched to gt {status})" if status >= 0 else "unmatched)"))
        else:
            here += f"; track {track} had no box there"
        parts.append(here)
    b_box = _box_words(index, track, t)
    now = (f"at frame {t} the evaluator matched track {track} ({b_box}, IoU "
           f"{iou_words(event['iou'])})")
    row = index.track_row.get((t, previous), -1) if previous >= 0 else -1
    a_iou = index.iou_with_gt(index.tracks.box2d_px[row], t, g) if row >= 0 else np.nan
    if row >= 0:
        now += f" over track {previous} ({_box_words(index, previous, t)}, IoU {iou_words(a_iou)})"
    elif previous >= 0:
        now += f"; track {previous} had no box there"
    parts.append(now)
    chosen_link = (f"det {out['link_src']} -> det {anchor} (score {score:.2f}, LP 1"
                   + _flip_clause(event["margin"]) + ")")
    n_src, n_dst = out.get("needed_src", -1), out.get("needed_dst", -1)
    if out["needed_is_candidate"] and out["needed_lp"] > 0.5:
        # The last track kept the object's detection: the evaluator preferred the other box.
        parts.append(f"track {previous} kept gt {g}'s det {n_dst} (link det {n_src} -> det "
                     f"{n_dst}, chosen) and track {track} was there by the link {chosen_link}")
        gist = (f"its box beat {previous}'s det {n_dst} (IoU {iou_words(event['iou'])} vs "
                f"{iou_words(a_iou)}); link det {out['link_src']} -> det {anchor}"
                + _short_flip(event["margin"]))
    elif out["needed_is_candidate"]:
        n_score, n_margin = out["needed_score"], out["needed_margin"]
        went = index.chosen_from.get(n_src, -1)
        instead = ""
        if went >= 0:
            other_dst = int(index.links.dst[went])
            instead = (f"; track {previous} went on from det {n_src} to det {other_dst} "
                       f"({object_of(index, other_dst)[1]}, score "
                       f"{index.links.score[went]:.2f})")
        parts.append(f"the LP gave det {anchor} to track {track} by the link {chosen_link}, not "
                     f"to track {previous} by det {n_src} (frame {out['needed_src_frame']}) -> "
                     f"det {n_dst} (score {n_score:.2f}, LP 0, reduced cost "
                     f"{out['needed_reduced_cost']:.2f}){instead}"
                     + _flip_sentence(event["margin"], n_margin))
        gist = (f"link det {out['link_src']} -> det {anchor} ({score:.2f}) chosen over "
                f"{n_src} -> {n_dst} ({n_score:.2f})"
                + _short_flip(n_margin if np.isfinite(n_margin) else event["margin"]))
    else:
        why = (f"track {previous} had no candidate link det {n_src} -> det {n_dst}"
               if n_src >= 0 and n_dst >= 0 else f"track {previous} had no detection to link")
        parts.append(f"the LP gave det {anchor} to track {track} by the link {chosen_link}; "
                     f"{why}")
        gist = f"link det {out['link_src']} -> det {anchor} ({score:.2f}); " + (
            f"no candidate link from {previous}'s det {n_src}" if n_src >= 0 and n_dst >= 0
            else f"track {previous} had no detection to link")
    both = (f"tracks {previous}, {track} both on gt {g} at frame {f0}" if both_there
            else f"track {track} took gt {g} from {previous}")
    return result("competing_track", f"{both}; {gist}", "; ".join(parts))


def _second_start(index: RunIndex, event: dict, out: dict, result) -> dict:
    """Two tracks on one object, the event's new: the last track kept the object (the link it
    needed was chosen), and a second detection of the object started the event's track, whose
    box the evaluator matched instead (the last track's box there overlapped less)."""
    t, g, track, anchor = event["frame"], event["gt_id"], event["track_id"], event["detection"]
    previous, n_src, n_dst = out["last_track_id"], out["needed_src"], out["needed_dst"]
    out["other_gt_id"] = g                       # (the other track is on g too)
    row = index.track_row.get((t, previous), -1) if previous >= 0 else -1
    a_iou = index.iou_with_gt(index.tracks.box2d_px[row], t, g) if row >= 0 else np.nan
    a_box = (f"{_box_words(index, previous, t)}, IoU {iou_words(a_iou)}" if row >= 0
             else "no box there")
    start = f"new from det {anchor}" + _flip_clause(event["margin"])
    text = (f"track {previous} kept gt {g} by the link det {n_src} (frame "
            f"{out['needed_src_frame']}) -> det {n_dst} (score {out['needed_score']:.2f}, LP 1); "
            f"track {track} started at det {anchor} (LP y_new 1, theta_det "
            f"{out.get('det_theta', np.nan):.2f}), a second detection on gt {g}; at frame {t} "
            f"the evaluator matched track {track}'s box (IoU {iou_words(event['iou'])}) over "
            f"track {previous}'s ({a_box}): keeping det {anchor} as a track of its own is the "
            f"decision that would have had to flip ({start})")
    gist = (f"track {previous} kept gt {g} (det {n_dst}) but a second detection, det {anchor}, "
            f"started track {track}, whose box won (IoU {iou_words(event['iou'])} vs "
            f"{iou_words(a_iou)})" + _short_flip(event["margin"]))
    return result("competing_track", gist, text)


def _boxes_at_last(index: RunIndex, out: dict, g: int, previous: int, track: int,
                   f0: int) -> None:
    """The last track's and the event track's boxes at the last tracked frame f0."""
    row = index.track_row.get((f0, previous), -1) if previous >= 0 else -1
    if row >= 0:
        out["last_track_det"] = int(index.track_det[row])
        out["last_track_iou"] = index.iou_of_row.get(row, np.nan)
    row = index.track_row.get((f0, track), -1) if track != previous else -1
    if row >= 0:
        out["track_det_at_last"] = int(index.track_det[row])
        out["track_iou_at_last"] = index.iou_with_gt(index.tracks.box2d_px[row], f0, g)


def _box_words(index: RunIndex, track: int, frame: int, det: int | None = None) -> str:
    """``det 311``, or how post-processing made the track's box at ``frame``."""
    det = index.track_detection_at(track, frame) if det is None else det
    if det >= 0:
        return f"det {det}"
    before, after = index.detection_around(track, frame)
    if before >= 0 and after >= 0:
        return (f"a box interpolated between det {before} (frame {index.dets.frame[before]}) "
                f"and det {after} (frame {index.dets.frame[after]})")
    if after >= 0:
        return f"a box extrapolated before det {after} (frame {index.dets.frame[after]})"
    return "a box post-processing made"


def _flip_clause(margin: float) -> str:
    """``, flip margin 0.42`` of a chosen variable, or nothing when unknown."""
    if np.isnan(margin):
        return ""
    return ", flip margin beyond the search bound" if np.isinf(margin) else \
        f", flip margin {margin:.2f}"


def _short_flip(margin: float) -> str:
    return f"; flips at {margin:.2f}" if np.isfinite(margin) else ""


def _flip_sentence(chosen: float, rejected: float) -> str:
    """Which decision would have had to flip, and by how much (exact flip margins)."""
    if np.isfinite(chosen) and np.isfinite(rejected) and abs(chosen - rejected) < 5e-3:
        return (f": the choice flips when either score moves by {chosen:.2f} toward the "
                f"other (flip margin)")
    parts = []
    if np.isfinite(chosen):
        parts.append(f"the chosen link's score falls by {chosen:.2f}")
    if np.isfinite(rejected):
        parts.append(f"the other's rises by {rejected:.2f}")
    return (": the choice flips when " + " or ".join(parts) + " (flip margins)") if parts \
        else ""


# ---------------------------------------------------------------------------------- links
def _link_fields(index: RunIndex, k: int) -> dict:
    links, dec, dets = index.links, index.dec, index.dets
    src, dst = int(links.src[k]), int(links.dst[k])
    return {"link_src": src, "link_dst": dst,
            "link_src_frame": int(dets.frame[src]), "link_dst_frame": int(dets.frame[dst]),
            "link_src_gt_id": int(index.det_gt[src]), "link_dst_gt_id": int(index.det_gt[dst]),
            "link_src_track_id": int(dec.track_id[src]),
            "link_dst_track_id": int(dec.track_id[dst]),
            "link_score": float(links.score[k]), "link_lp": float(links.lp_value[k]),
            "link_reduced_cost": float(links.reduced_cost[k])}


def _needed_link(index: RunIndex, g: int, last_frame: int, previous: int, t: int,
                 anchor: int) -> dict:
    """The link that would have kept g on its last track: from that track's detection at the
    last tracked frame (its last detection before t when the box there was made; g's own
    detection there when the track has none) to g's detection at t."""
    out = {"needed_is_candidate": False}
    if last_frame < 0:
        return out
    src = index.track_detection_at(previous, last_frame)
    if src < 0:
        src = index.detection_around(previous, t)[0] if previous >= 0 else -1
    if src < 0:
        src = index.det_of_gt.get((last_frame, g), -1)
    dst = index.det_of_gt.get((t, g), anchor)
    out.update(needed_src=src, needed_dst=dst,
               needed_src_frame=int(index.dets.frame[src]) if src >= 0 else -1)
    k = index.link_of.get((src, dst), -1) if src >= 0 and dst >= 0 else -1
    if k >= 0:
        links = index.links
        out.update(needed_is_candidate=True, needed_score=float(links.score[k]),
                   needed_lp=float(links.lp_value[k]),
                   needed_reduced_cost=float(links.reduced_cost[k]),
                   needed_margin=index.link_margin(src, dst))
    return out


def _why_no_candidate(index: RunIndex, src: int, dst: int) -> str:
    span = int(index.dets.frame[dst] - index.dets.frame[src])
    max_gap = index.max_gap
    return (f"it spans {span} frames, more than the maximum gap of {max_gap}"
            if max_gap is not None and span > max_gap else
            "gated out, or pruned as worth less than an end plus a new")


def _needed_text(index: RunIndex, g: int, needed: dict) -> str:
    src, dst = needed.get("needed_src", -1), needed.get("needed_dst", -1)
    if src < 0 or dst < 0:
        return f"; gt {g} had no detection to link from" if src < 0 else ""
    where = f"det {src} (frame {needed['needed_src_frame']}) -> det {dst}"
    if not needed["needed_is_candidate"]:
        return (f"; the link gt {g} needed, {where}, was no candidate "
                f"({_why_no_candidate(index, src, dst)})")
    lp, reduced = needed["needed_lp"], needed["needed_reduced_cost"]
    verdict = "chosen" if lp > 0.5 else "rejected, " + rejected_words(reduced, "its score") \
        + flip_words(needed.get("needed_margin", np.nan), "its score must rise by")
    return (f"; the link gt {g} needed, {where}: score {needed['needed_score']:.2f}, "
            f"LP {lp:.0f} ({verdict})")


def _needed_gist(needed: dict) -> str:
    src, dst = needed.get("needed_src", -1), needed.get("needed_dst", -1)
    if src < 0 or dst < 0:
        return "no detection to link from" if src < 0 and "needed_dst" in needed else ""
    if not needed["needed_is_candidate"]:
        return f"the link det {src} -> det {dst} was no candidate"
    if needed["needed_lp"] > 0.5:
        return f"the link det {src} -> det {dst} was chosen"
    margin = needed.get("needed_margin", np.nan)
    rise = margin if np.isfinite(margin) else abs(needed["needed_reduced_cost"])
    return (f"the link det {src} -> det {dst} was rejected (score {needed['needed_score']:.2f}"
            + (f", needs +{rise:.2f}" if np.isfinite(rise) else "") + ")")


def _gap_words(index: RunIndex, g: int, track: int, last_frame: int, t: int,
               short: bool = False) -> str:
    """Why the evaluator saw g untracked between its last tracked frame and t."""
    frames = [f for f in index.gt_frames.get(g, []) if last_frame < f < t]
    loose, elsewhere, absent = [], [], []
    for f in frames:
        row = index.track_row.get((f, track), -1)
        if row < 0:
            absent.append(f)
        elif index.gt_of_track.get((f, track), -1) >= 0:
            elsewhere.append(f"{f} (matched to gt {index.gt_of_track[(f, track)]})")
        else:
            gt_rows = index.objects[index.object_start[f]:index.object_start[f + 1]]
            gt_rows = gt_rows[index.gt.track_id[gt_rows] == g]
            iou = iou_2d(index.tracks.box2d_px[row], index.gt.box2d_px[gt_rows[:1]])
            loose.append((f, f"{f} (IoU {iou_words(float(iou.max(initial=0.0)))})"))
    if short:
        parts = ([f"box off gt {g} at frame {frame_list([f for f, _ in loose])}"] if loose
                 else []) + ([f"on another object at {len(elsewhere)} frame(s)"] if elsewhere
                             else []) + ([f"no box at frame {frame_list(absent)}"] if absent
                                         else [])
        return ", ".join(parts) or "no match in between"
    parts = []
    if loose:
        parts.append(f"its box at frame {', '.join(w for _, w in loose)} overlapped gt {g} "
                     f"below 0.5")
    if elsewhere:
        parts.append(f"its box at frame {', '.join(elsewhere)} was on another object")
    if absent:
        parts.append(f"it had no box at frame {frame_list(absent)} (a skip link the "
                     f"interpolation did not fill)")
    return "; ".join(parts) if parts else "the evaluator saw no match in between"
