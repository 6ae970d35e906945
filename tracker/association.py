"""Ground-truth association of detections: which labelled object each detection shows.

In every frame, detections are matched one-to-one to the non-DontCare labels of the tracked
class and of its neutral class (Car: Car and Van; :mod:`tracker.classes`) by 2D IoU: a maximum
total-IoU assignment (Hungarian) over the pairs with IoU >= 0.5, the devkit's criterion. A
detection matched to a label of the class is *true* and takes the label's track id; an unmatched
one is *false*; one matched to a neutral label (a Van when tracking cars) is flagged so that
fitting and training can leave it out (the devkit neither rewards nor punishes it).

Used by fitting (:mod:`tracker.fit`), training, the matching evaluation and the workbench's
analysis; one definition, so they all agree on what a "true link" is.
"""

from __future__ import annotations

import numpy as np

from tracker.boxes import BoxesCam
from tracker.classes import tracked_class
from tracker.geometry import iou_2d, iou_3d

IOU_MIN = 0.5


def match_to_ground_truth(dets: BoxesCam, gt: BoxesCam, cls: str = "Car",
                          iou_min: float = IOU_MIN, mode: str = "2d"
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame one-to-one IoU matching of frame-sorted detections to labels.

    Args:
        dets: (N,) detections, sorted by frame.
        gt: label rows of the sequence (any order, DontCare and other classes included).
        cls: the tracked class (any case).
        iou_min: the least IoU of a match.
        mode: ``"2d"`` image-box IoU (the devkit's, and everything learnt uses it) or ``"3d"``
            box IoU (the workbench's analysis of a ``--mode 3d`` evaluation).

    Returns:
        (N,) int64 matched label track id (-1 unmatched) and (N,) bool "matched to a
        neutral-class label".
    """
    from scipy.optimize import linear_sum_assignment

    if mode not in ("2d", "3d"):
        raise ValueError(f"mode must be '2d' or '3d', got {mode!r}")
    neutral_names = tracked_class(cls).neutral
    keep = np.isin(gt.cls, (tracked_class(cls).name, *neutral_names))
    gt = gt[keep]
    gt_id = np.full(len(dets), -1, np.int64)
    neutral = np.zeros(len(dets), bool)
    det_bounds = np.searchsorted(dets.frame, np.arange(int(dets.frame.max(initial=-1)) + 2))
    gt = gt[np.argsort(gt.frame, kind="stable")]
    for f in np.unique(dets.frame):
        d0, d1 = det_bounds[f], det_bounds[f + 1]
        g0, g1 = np.searchsorted(gt.frame, [f, f + 1])
        if g1 == g0:
            continue
        iou = (iou_2d(dets.box2d_px[d0:d1], gt.box2d_px[g0:g1]) if mode == "2d"
               else iou_3d(dets[d0:d1], gt[g0:g1]))
        r, c = linear_sum_assignment(np.where(iou >= iou_min, iou, 0.0), maximize=True)
        ok = iou[r, c] >= iou_min
        gt_id[d0 + r[ok]] = gt.track_id[g0 + c[ok]]
        neutral[d0 + r[ok]] = np.isin(gt.cls[g0 + c[ok]], neutral_names)
    return gt_id, neutral

