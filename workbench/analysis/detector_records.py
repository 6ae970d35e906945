"""What a 3D detector did against the labels: per labelled object and per detection.

One measurement for any (labels, detections) pair, so that the same code describes PointRCNN on
KITTI and the simulated detector on a generated world (:mod:`workbench.sim.detector_fit` fits the
latter to the former, ``python -m benchmarks.detector`` prints both). The records are summarised
in binned tables by :mod:`workbench.analysis.detector_tables` and two detectors' tables compared
by :mod:`workbench.analysis.detector_comparison`.

Association: per frame, :func:`tracker.association.match_to_ground_truth` (one-to-one, maximum
total 2D IoU over pairs with IoU >= 0.5, the devkit's criterion) between the detections of the
class and the labels of the class and its neutral class (Car: Car and Van). The 2D association is
used for the box errors too, on purpose: a 3D (or BEV) IoU >= 0.5 requirement would censor the
error distribution it measures (a car's 3D IoU falls below 0.5 at about 0.8 m of centre error),
so a noisier detector would look as precise as a better one, with fewer true positives; the
image boxes tolerate a depth error of about 10 % of the range before a match is lost.

Every detection gets one kind (:data:`DETECTION_KINDS`):

- ``tp``: matched to a label of the class;
- ``neutral``: matched to a neutral label (a Van): the devkit neither rewards nor punishes it;
- ``dontcare``: unmatched and covered more than half by a DontCare region (ignored by the devkit,
  :func:`tracker.metrics.matching.dontcare_covered`);
- ``duplicate``: unmatched, BEV IoU >= :data:`OVERLAP_BEV_IOU` with a label (class or neutral)
  that another detection matched: a second 3D box on one object, what makes a tracker start a
  second track on one car;
- ``mislocalised``: unmatched, BEV IoU >= :data:`OVERLAP_BEV_IOU` with a label nobody matched:
  the object was seen, but its image box is not good enough to count (the devkit counts an FP
  and an FN);
- ``background``: every other detection (nothing labelled there in 3D).

Duplicates are judged in 3D on purpose: of PointRCNN's unmatched Car detections on the KITTI
train split that overlap a matched car's image box (2D IoU >= 0.3, about 1000), the median lies
7.5 m from that car along the line of sight (a ghost or an unlabelled car behind it); only 7 of
them overlap it on the ground.

The *false positives* of the tables are duplicates, mislocalised and background detections (what
the devkit counts as FP, less its 25 px height rule, which is a metric choice, not detector
behaviour).

Labelled objects of the class (never the neutral class, never DontCare) carry their conditions:
ground-plane distance (m), KITTI occlusion level (0-3), image-box height (px) and *truncation as
a fraction* of the projected 3D box outside the image (:func:`tracker.geometry.truncation_fraction`
with the sequence's P2). KITTI tracking labels store truncation as a level 0/1/2 and the
simulated labels as a fraction; the fraction recomputed from the 3D box is the one quantity both
have (on the KITTI train split, level 0 has fractions below 0.17 in 95 % of its cars, level 1
above 0.49).

Box errors of true positives (detection minus label): BEV centre error (m), its components along
the viewing ray (depth) and across it, the size error as the mean absolute log ratio of h, w, l
(0.05 = 5 %), the yaw error folded to [0, pi/2] (a box is symmetric under a half turn for the 2D
association) and the flip rate (yaw off by more than pi/2).

Usage: :func:`measure_sequence` per sequence (:func:`measure_folder` for a KITTI-layout
folder), :meth:`DetectionRecords.concatenate` to merge.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from tracker.association import match_to_ground_truth
from tracker.boxes import BoxesCam
from tracker.classes import DONTCARE, tracked_class
from tracker.geometry import (
    KITTI_IMAGE_WH,
    bev_corners,
    footprint_radius_m,
    pairwise_iou_bev,
    truncation_fraction,
)
from tracker.metrics.matching import dontcare_covered, frame_pairs

#: Least BEV IoU of an unmatched detection with a label for it to be on that object (duplicate
#: or mislocalised) rather than on the background.
OVERLAP_BEV_IOU = 0.1
DETECTION_KINDS = ("tp", "neutral", "dontcare", "duplicate", "mislocalised", "background")
FALSE_KINDS = ("duplicate", "mislocalised", "background")
_KIND = {name: i for i, name in enumerate(DETECTION_KINDS)}


@dataclass(frozen=True, eq=False)
class DetectionRecords:
    """Per labelled object (G rows, ``gt_``) and per detection (D rows, ``det_``) of some
    sequences of one class; merge sequences with :meth:`concatenate`.

    gt_distance_m, gt_truncation (fraction), gt_height_px: (G,) float64; gt_occlusion (G,) int64;
    gt_detected (G,) bool; gt_score (G,) the matched detection's score (NaN when missed);
    gt_centre_error_m, gt_depth_error_m (along the viewing ray, + = too far), gt_lateral_error_m
    (across it, + = to its left seen from above),
    gt_size_error (mean |log ratio| of h, w, l), gt_yaw_error_rad (folded to [0, pi/2]),
    gt_yaw_flipped (bool): the box errors of the matched detection, NaN / False when missed.
    det_kind (D,) int64 index into :data:`DETECTION_KINDS`; det_score, det_distance_m (D,);
    det_gt (D,) int64 row of the labelled object a true positive shows (-1 for other kinds).
    n_frames: frames of the sequences (for rates per frame).
    """

    gt_distance_m: np.ndarray
    gt_occlusion: np.ndarray
    gt_truncation: np.ndarray
    gt_height_px: np.ndarray
    gt_detected: np.ndarray
    gt_score: np.ndarray
    gt_centre_error_m: np.ndarray
    gt_depth_error_m: np.ndarray
    gt_lateral_error_m: np.ndarray
    gt_size_error: np.ndarray
    gt_yaw_error_rad: np.ndarray
    gt_yaw_flipped: np.ndarray
    det_kind: np.ndarray
    det_score: np.ndarray
    det_distance_m: np.ndarray
    det_gt: np.ndarray
    n_frames: int

    @classmethod
    def concatenate(cls, parts: Sequence[DetectionRecords]) -> DetectionRecords:
        if not parts:
            raise ValueError("no records to concatenate")
        arrays = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
                  for f in fields(cls) if f.name not in ("n_frames", "det_gt")}
        offsets = np.cumsum([0] + [len(p.gt_detected) for p in parts[:-1]])
        det_gt = np.concatenate([np.where(p.det_gt >= 0, p.det_gt + o, -1)
                                 for p, o in zip(parts, offsets, strict=True)])
        return cls(**arrays, det_gt=det_gt, n_frames=sum(p.n_frames for p in parts))

    @property
    def num_labels(self) -> int:
        return len(self.gt_detected)

    def kind_mask(self, *kinds: str) -> np.ndarray:
        """(D,) bool: the detections of any of ``kinds``."""
        return np.isin(self.det_kind, [_KIND[k] for k in kinds])


def _fold_yaw(delta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|yaw error| folded to [0, pi/2] and whether it was a flip (|error| > pi/2)."""
    wrapped = np.abs(np.arctan2(np.sin(delta_rad), np.cos(delta_rad)))
    flipped = wrapped > np.pi / 2
    return np.where(flipped, np.pi - wrapped, wrapped), flipped


def measure_sequence(labels: BoxesCam, detections: BoxesCam, n_frames: int,
                     P2: np.ndarray, cls: str = "Car",
                     image_wh: tuple[int, int] = KITTI_IMAGE_WH) -> DetectionRecords:
    """The records of one sequence.

    Args:
        labels: all label rows of the sequence (DontCare and other classes included; KITTI
            tracking labels or a generated world's, in any order).
        detections: the detections of ``cls`` (other classes are dropped), any order.
        n_frames: frames of the sequence.
        P2: (3, 4) camera projection of the sequence (for the truncation fraction).
        cls: the class (any case).
    """
    known = tracked_class(cls)
    dets = detections[detections.is_class(known.name)]
    dets = dets[np.argsort(dets.frame, kind="stable")]
    gt_id, neutral = match_to_ground_truth(dets, labels, known.name)
    on_object = np.isin(labels.cls, (known.name, *known.neutral))
    objects = labels[on_object]
    dontcare = labels[labels.cls == DONTCARE]

    # Per labelled object of the class: its detection (if any), via (frame, track id).
    gt = objects[objects.cls == known.name]
    matched = gt_id >= 0
    key_det = dets.frame[matched].astype(np.int64) * (1 << 32) + gt_id[matched]
    key_gt = gt.frame.astype(np.int64) * (1 << 32) + gt.track_id
    order = np.argsort(key_det)
    pos = np.clip(np.searchsorted(key_det[order], key_gt), 0, max(len(key_det) - 1, 0))
    found = (len(key_det) > 0) & (key_det[order][pos] == key_gt) if len(key_det) else \
        np.zeros(len(gt), bool)
    det_of_gt = np.flatnonzero(matched)[order][pos] if len(key_det) else np.zeros(len(gt), int)
    det_of_gt = np.where(found, det_of_gt, -1)

    G = len(gt)
    nan = np.full(G, np.nan)
    score, centre, depth, lateral, size, yaw = (nan.copy() for _ in range(6))
    flipped = np.zeros(G, bool)
    if found.any():
        g = np.flatnonzero(found)
        d = dets[det_of_gt[g]]
        t = gt[g]
        delta = d.xyz_cam_m[:, [0, 2]] - t.xyz_cam_m[:, [0, 2]]
        ray = t.xyz_cam_m[:, [0, 2]] / np.maximum(t.distance_m, 1e-6)[:, None]
        score[g] = d.score
        centre[g] = np.linalg.norm(delta, axis=1)
        depth[g] = (delta * ray).sum(axis=1)
        lateral[g] = ray[:, 0] * delta[:, 1] - ray[:, 1] * delta[:, 0]
        size[g] = np.abs(np.log(d.hwl_m / t.hwl_m)).mean(axis=1)
        yaw[g], flipped[g] = _fold_yaw(d.rotation_y_rad - t.rotation_y_rad)

    det_gt = np.full(len(dets), -1, np.int64)
    det_gt[det_of_gt[found]] = np.flatnonzero(found)
    # Per detection: its kind.
    kind = np.full(len(dets), _KIND["background"], np.int64)
    kind[matched] = np.where(neutral[matched], _KIND["neutral"], _KIND["tp"])
    unmatched = np.flatnonzero(~matched)
    if len(unmatched):
        covered = dontcare_covered(dets.box2d_px[unmatched], dets.frame[unmatched],
                                   dontcare.box2d_px[np.argsort(dontcare.frame, kind="stable")],
                                   np.sort(dontcare.frame), n_frames)
        # BEV overlap of each unmatched detection with the labelled objects of its frame, on
        # the pairs whose footprint circles meet (tracker.geometry's one prefilter).
        obj_order = np.argsort(objects.frame, kind="stable")
        objs = objects[obj_order]
        obj_key = objs.frame.astype(np.int64) * (1 << 32) + objs.track_id
        taken = np.isin(obj_key, dets.frame[matched].astype(np.int64) * (1 << 32)
                        + gt_id[matched])                  # labels some detection matched
        cand = dets[unmatched]
        pair_d, pair_o = frame_pairs(cand.frame, objs.frame, n_frames)
        near = (np.linalg.norm(cand.xyz_cam_m[pair_d][:, [0, 2]]
                               - objs.xyz_cam_m[pair_o][:, [0, 2]], axis=1)
                < footprint_radius_m(cand)[pair_d] + footprint_radius_m(objs)[pair_o])
        pair_d, pair_o = pair_d[near], pair_o[near]
        overlap = np.zeros(len(pair_d), bool)
        if len(pair_d):
            overlap = pairwise_iou_bev(
                bev_corners(cand)[pair_d], bev_corners(objs)[pair_o],
                cand.hwl_m[pair_d, 1] * cand.hwl_m[pair_d, 2],
                objs.hwl_m[pair_o, 1] * objs.hwl_m[pair_o, 2]) >= OVERLAP_BEV_IOU
        on_taken = np.bincount(pair_d[overlap & taken[pair_o]], minlength=len(cand)) > 0
        on_free = np.bincount(pair_d[overlap & ~taken[pair_o]], minlength=len(cand)) > 0
        kind[unmatched] = np.select(
            [covered, on_taken, on_free],
            [_KIND["dontcare"], _KIND["duplicate"], _KIND["mislocalised"]], _KIND["background"])

    return DetectionRecords(
        gt_distance_m=gt.distance_m, gt_occlusion=gt.occlusion.astype(np.int64),
        gt_truncation=truncation_fraction(gt, P2, image_wh), gt_height_px=gt.height_px,
        gt_detected=found, gt_score=score, gt_centre_error_m=centre, gt_depth_error_m=depth,
        gt_lateral_error_m=lateral, gt_size_error=size, gt_yaw_error_rad=yaw,
        gt_yaw_flipped=flipped, det_kind=kind, det_score=dets.score.astype(np.float64),
        det_distance_m=dets.distance_m, det_gt=det_gt, n_frames=int(n_frames))


def measure_folder(root, detections_dir, names: Sequence[str], cls: str = "Car"
                   ) -> DetectionRecords:
    """Records of sequences ``names`` of a KITTI-layout dataset ``root`` (labels and calib under
    ``training/``) with detection files ``detections_dir/{name}.txt``; read by
    :class:`tracker.sequence.Sequence`."""
    from tracker.sequence import Sequence as KittiSequence

    parts = []
    for name in names:
        seq = KittiSequence(root, name, detections=detections_dir)
        parts.append(measure_sequence(seq.gt, seq.detections, seq.num_frames, seq.calib.P2, cls))
    return DetectionRecords.concatenate(parts)
