"""What the tracker decided about each detection, and which detection is behind each track box.

Ids: a detection is a row of the run's class-filtered, frame-sorted detections
(``RunData.detections``, what the tracker's windows index and what the replay logs as
``det_id``); a track box is a row of ``RunData.tracks``.

- :class:`DetectionDecisions`: per detection, the LP's decision in the window that output its
  frame (final pass): its theta_det, y_det, reduced cost, new / end, and the output track.
- :func:`track_detection_rows`: the detection behind each box of saved results (no tracker
  record: the best-overlapping detection of the frame). A tracker run knows it exactly:
  :meth:`DetectionDecisions.detection_of_track_rows`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import pairwise_iou_2d
from tracker.metrics.matching import frame_pairs
from workbench.analysis.run import RunData

#: Saved results: a track box comes from the same-frame detection it overlaps most when their
#: 2D IoU is at least this (the output smoothing moves a box by a few pixels, a large part of a
#: far car's box: IoU 0.6-0.8 is common below 25 px).
SAME_BOX_IOU = 0.5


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
        track_row = box_rows(run.tracks.frame, run.tracks.track_id, run.detections.frame,
                             window_id)
        track_id = np.where(track_row >= 0, window_id, -1)
        return cls(track_id, window_id, theta, lp, reduced, new, end, track_row)

    def detection_of_track_rows(self, num_track_rows: int) -> np.ndarray:
        """(T,) detection row behind each track row, -1 for boxes filled in by post-processing."""
        out = np.full(num_track_rows, -1, np.int64)
        have = self.track_row >= 0
        out[self.track_row[have]] = np.flatnonzero(have)
        return out


def box_rows(box_frame: np.ndarray, box_track_id: np.ndarray, frame: np.ndarray,
             track_id: np.ndarray) -> np.ndarray:
    """(M,) the row of the box of track ``track_id[i]`` at frame ``frame[i]`` among B boxes
    (``box_frame``, ``box_track_id``: (B,), at most one box per track and frame), -1 where that
    track has no box there (or ``track_id`` is -1)."""
    frame, track_id = np.asarray(frame, np.int64), np.asarray(track_id, np.int64)
    out = np.full(len(frame), -1, np.int64)
    if len(box_frame) == 0 or len(frame) == 0:
        return out
    span = int(max(box_track_id.max(), track_id.max())) + 2
    keys = box_frame.astype(np.int64) * span + box_track_id
    order = np.argsort(keys, kind="stable")
    wanted = frame * span + track_id
    pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(keys) - 1)
    found = (track_id >= 0) & (keys[order][pos] == wanted)
    out[found] = order[pos[found]]
    return out


def track_detection_rows(tracks: BoxesCam, detections: BoxesCam) -> np.ndarray:
    """(T,) the detection row each box of saved results was output from, -1 for boxes the
    post-processing made (interpolated, extended): the same-frame row of the frame-sorted
    ``detections`` it overlaps most, by 2D IoU >= :data:`SAME_BOX_IOU`."""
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


def detection_of_track_rows(run: RunData, decisions: DetectionDecisions | None) -> np.ndarray:
    """(T,) the detection behind each of the run's track boxes: exact from the tracker's
    ``decisions``, guessed by overlap for saved results (``decisions`` None)."""
    if decisions is not None and run.tracking is not None:
        return decisions.detection_of_track_rows(len(run.tracks))
    return track_detection_rows(run.tracks, run.detections)
