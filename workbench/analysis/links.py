"""The candidate links of a run's final solves as one table, judged against the ground truth."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracker.tracking import TrackingOutput


@dataclass(frozen=True, eq=False)
class LinkTable:
    """All candidate links of the windows' final solves, as global parallel arrays (L rows).

    src, dst: rows in the run's detections; frame: the later end's frame; score: theta;
    lp_value: y; reduced_cost: of the link variable; parts: the cost model's additive parts of
    theta by name (a learned model's branch contributions; empty for the spatial model). A
    frame's links come from the window that output that frame, so overlapping windows do not
    show a link twice.
    """

    src: np.ndarray
    dst: np.ndarray
    frame: np.ndarray
    score: np.ndarray
    lp_value: np.ndarray
    reduced_cost: np.ndarray
    parts: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def from_tracking(cls, tracking: TrackingOutput | None) -> LinkTable:
        parts, branch = [], []
        for w in (tracking.windows if tracking is not None else []):
            g, s = w.graph, w.solution
            index = w.detection_index
            frame = g.detections.frame[g.link_dst]
            keep = (frame >= w.output_frames[0]) & (frame < w.output_frames[1])
            parts.append((index[g.link_src][keep], index[g.link_dst][keep], frame[keep],
                          np.asarray(w.costs.theta_link)[keep], s.y[g.link_slice][keep],
                          s.reduced_cost[g.link_slice][keep]))
            branch.append({k: np.asarray(v)[keep] for k, v in w.costs.link_parts.items()})
        if not parts:
            z = np.zeros(0)
            return cls(z.astype(np.int64), z.astype(np.int64), z.astype(np.int64), z, z, z)
        columns = [np.concatenate(c) for c in zip(*parts, strict=True)]
        order = np.argsort(columns[2], kind="stable")
        names = set.intersection(*(set(b) for b in branch))      # parts every window has
        link_parts = {k: np.concatenate([b[k] for b in branch])[order] for k in sorted(names)}
        return cls(*(c[order] for c in columns), parts=link_parts)

    def in_frame(self, frame: int) -> np.ndarray:
        lo, hi = np.searchsorted(self.frame, [frame, frame + 1])
        return np.arange(lo, hi)


def link_errors(links: LinkTable, detection_gt_id: np.ndarray, rows: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks over links ``rows``: chosen; wrong (chosen, joining two different GT objects);
    missed (rejected, within one GT object, and its later end got no chosen link)."""
    src, dst = detection_gt_id[links.src[rows]], detection_gt_id[links.dst[rows]]
    chosen = links.lp_value[rows] > 0.5
    wrong = chosen & (src >= 0) & (dst >= 0) & (src != dst)
    missed = ~chosen & (src >= 0) & (src == dst) \
        & ~np.isin(links.dst[rows], links.dst[rows[chosen]])
    return chosen, wrong, missed


def focus_link(links: LinkTable, detection_gt_id: np.ndarray, rows: np.ndarray
               ) -> tuple[int, str] | None:
    """The link among ``rows`` most worth a look, and why: a chosen link joining two different
    GT objects, else a rejected link between detections of one GT object, else the weakest
    chosen link."""
    if len(rows) == 0:
        return None
    chosen, wrong, missed = link_errors(links, detection_gt_id, rows)
    if wrong.any():
        return int(rows[np.argmax(wrong)]), "chosen link joins two GT objects"
    if missed.any():
        return int(rows[np.argmax(missed)]), "rejected link within one GT object"
    if chosen.any():
        candidates = rows[chosen]
        return int(candidates[np.argmin(links.score[candidates])]), "weakest chosen link"
    return None


def link_truth(src: np.ndarray, dst: np.ndarray, detection_gt_id: np.ndarray,
               detection_frame: np.ndarray) -> np.ndarray:
    """(L,) bool: the ground-truth value of each link (src -> dst, rows of the detections).

    A link is true when both ends show the same GT object and no detection of that object lies
    in a frame strictly between them: the GT trajectory's own chain, which uses the shortest
    skip, so a skip link over a detection of the same object is false (as in the structured
    model's Hamming loss). The association gives an object at most one detection per frame.
    """
    gt_src, gt_dst = detection_gt_id[src], detection_gt_id[dst]
    same = (gt_src >= 0) & (gt_src == gt_dst)
    # Per GT object, the frame of its next detection after each detection (vectorised: sort
    # the true detections by (object, frame); the next row of the same object is the next one).
    true_rows = np.flatnonzero(detection_gt_id >= 0)
    order = true_rows[np.lexsort((detection_frame[true_rows], detection_gt_id[true_rows]))]
    next_frame = np.full(len(detection_gt_id), -1, np.int64)
    same_next = detection_gt_id[order[1:]] == detection_gt_id[order[:-1]]
    next_frame[order[:-1][same_next]] = detection_frame[order[1:][same_next]]
    return same & (detection_frame[dst] == next_frame[src])


def needed_links(links: LinkTable, detection_gt_id: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Mask over links ``rows``: per detection, the best-scoring rejected link that joins it to
    an earlier detection of its own GT object, where no chosen link does (the link the object
    needed; at most one per detection, so one per object and frame)."""
    src, dst = detection_gt_id[links.src[rows]], detection_gt_id[links.dst[rows]]
    chosen = links.lp_value[rows] > 0.5
    own = (src >= 0) & (src == dst)
    served = np.unique(links.dst[rows[chosen & own]])
    candidate = ~chosen & own & ~np.isin(links.dst[rows], served)
    out = np.zeros(len(rows), bool)
    if candidate.any():
        idx = np.flatnonzero(candidate)
        # Best score first, then the first of each destination detection.
        order = idx[np.lexsort((-links.score[rows[idx]], links.dst[rows[idx]]))]
        _, first = np.unique(links.dst[rows[order]], return_index=True)
        out[order[first]] = True
    return out
