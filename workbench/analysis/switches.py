"""Why an identity switch or a fragmentation happened (the IDS / FRAG rows of the explanations).

IDS / FRAG of GT g at frame t, track B (previous track A): the *causing link* is the chosen
link into the event's detection (B's detection at t, or B's next detection when B's box at t
was filled in by post-processing: :func:`workbench.analysis.errors.event_detection_rows`). It
joins another GT object (or a false detection) to g: ``wrong_link``. No chosen link (B starts
there): the link g *needed*, from g's detection at its last tracked frame to its detection at
t, was a candidate the LP rejected (``rejected_link``) or no candidate at all
(``no_candidate_link``: gated out, longer than the maximum gap, or pruned as worth less than an
end plus a new). A FRAG whose track resumes on the same object: ``gap`` (the frames in between
had no box on g). An IDS whose causing link stays on g: ``competing_track``. The devkit counts
an IDS only between consecutive tracked frames of the object: a track change across untracked
frames is FN (each untracked frame) + FRAG, not IDS; the text says so.
"""

from __future__ import annotations

from tracker.geometry import iou_2d
from workbench.analysis.explain import detection_fields, object_of
from workbench.analysis.run_index import RunIndex
from workbench.analysis.words import frame_list, iou_words, rejected_words


def explain_switch(index: RunIndex, event: dict) -> dict:
    """The explanation columns of one IDS or FRAG event (module docstring)."""
    kind, t, g, track = event["kind"], event["frame"], event["gt_id"], event["track_id"]
    last_frame, last_track = index.last_tracked(g, t)
    previous = event["previous_track_id"] if kind == "IDS" else last_track
    gap = index.untracked_frames(g, last_frame, t)
    changed = previous >= 0 and previous != track
    out = {"last_track_id": previous, "gap_frames": gap, "error": kind,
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
    if not index.tracked:
        return {**out, "cause": "no_tracker_record", "text": f"{head} (saved results)"}
    anchor = event["detection"]
    if anchor >= 0:
        out.update(detection_fields(index, anchor))
    needed = _needed_link(index, g, last_frame, previous, t, anchor)
    out.update(needed)
    need_text = _needed_text(index, g, needed)
    k = index.chosen_into.get(anchor, -1) if anchor >= 0 else -1
    if anchor < 0:
        return {**out, "cause": "filled_box",
                "text": f"{head}; track {track}'s box here was filled in by "
                        f"post-processing{need_text}"}
    if k < 0:
        cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
        return {**out, "cause": cause,
                "text": f"{head}; track {track} starts at det {anchor} (LP y_new 1)"
                        f"{need_text}"}
    out.update(_link_fields(index, k))
    src = out["link_src"]
    src_object, src_words = object_of(index, src)
    out["other_gt_id"] = src_object
    link = (f"chosen link det {src} (frame {out['link_src_frame']}, {src_words}, "
            f"track {out['link_src_track_id']}) -> det {anchor} (frame "
            f"{out['link_dst_frame']}, gt {g}): score "
            f"{out['link_score']:.2f}, LP 1, reduced cost "
            f"{out['link_reduced_cost']:.2f}")
    if src_object != g:
        return {**out, "cause": "wrong_link", "text": f"{head}; wrong {link}{need_text}"}
    if kind == "FRAG" and previous == track:
        return {**out, "cause": "gap",
                "text": f"{head}; the track stayed on gt {g} ({link}) but "
                        f"{_gap_words(index, g, track, last_frame, t)}"}
    if kind == "FRAG":
        # Track B was already on g before t (on boxes the evaluator did not match): the
        # break is the old track's, so the link g needed decides.
        cause = "rejected_link" if needed["needed_is_candidate"] else "no_candidate_link"
        return {**out, "cause": cause,
                "text": f"{head}; track {track} came from gt {g} itself ({link})"
                        f"{need_text}"}
    return {**out, "cause": "competing_track", "text": f"{head}; {link}{need_text}"}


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
    """The link from g's detection at its last tracked frame to g's detection at t."""
    out = {"needed_is_candidate": False}
    if last_frame < 0:
        return out
    src = index.track_detection_at(previous, last_frame)
    if src < 0:
        src = index.det_of_gt.get((last_frame, g), -1)
    dst = index.det_of_gt.get((t, g), anchor)
    out.update(needed_src=src, needed_dst=dst, needed_src_frame=last_frame if src >= 0 else -1)
    k = index.link_of.get((src, dst), -1) if src >= 0 and dst >= 0 else -1
    if k >= 0:
        links = index.links
        out.update(needed_is_candidate=True, needed_score=float(links.score[k]),
                   needed_lp=float(links.lp_value[k]),
                   needed_reduced_cost=float(links.reduced_cost[k]))
    return out


def _needed_text(index: RunIndex, g: int, needed: dict) -> str:
    src, dst = needed.get("needed_src", -1), needed.get("needed_dst", -1)
    if src < 0 or dst < 0:
        return f"; gt {g} had no detection to link from" if src < 0 else ""
    where = f"det {src} (frame {needed['needed_src_frame']}) -> det {dst}"
    if not needed["needed_is_candidate"]:
        span = int(index.dets.frame[dst] - index.dets.frame[src])
        max_gap = index.max_gap
        why = (f"it spans {span} frames, more than the maximum gap of {max_gap}"
               if max_gap is not None and span > max_gap else
               "gated out, or pruned as worth less than an end plus a new")
        return f"; the link gt {g} needed, {where}, was no candidate ({why})"
    lp, reduced = needed["needed_lp"], needed["needed_reduced_cost"]
    verdict = "chosen" if lp > 0.5 else "rejected, " + rejected_words(reduced, "its score")
    return (f"; the link gt {g} needed, {where}: score {needed['needed_score']:.2f}, "
            f"LP {lp:.0f} ({verdict})")


def _gap_words(index: RunIndex, g: int, track: int, last_frame: int, t: int) -> str:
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
            loose.append(f"{f} (IoU {iou_words(float(iou.max(initial=0.0)))})")
    parts = []
    if loose:
        parts.append(f"its box at frame {', '.join(loose)} overlapped gt {g} below 0.5")
    if elsewhere:
        parts.append(f"its box at frame {', '.join(elsewhere)} was on another object")
    if absent:
        parts.append(f"it had no box at frame {frame_list(absent)} (a skip link the "
                     f"interpolation did not fill)")
    return "; ".join(parts) if parts else "the evaluator saw no match in between"

