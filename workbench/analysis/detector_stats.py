"""How a 3D detector behaves against the labels: recall, scores, box errors, false positives.

One measurement for any (labels, detections) pair, so that the same code describes PointRCNN on
KITTI and the simulated detector on a generated world (:mod:`workbench.sim.calibration` fits the
latter to the former, ``python -m benchmarks.detector`` prints both).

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

Usage: :func:`measure_sequence` per sequence, :meth:`DetectionRecords.concatenate` to merge,
:func:`detector_tables` for the binned tables, :func:`compare_tables` for a bin-by-bin comparison
of two of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
from workbench.analysis.histograms import BY_NAME, Condition

#: Least BEV IoU of an unmatched detection with a label for it to be on that object (duplicate
#: or mislocalised) rather than on the background.
OVERLAP_BEV_IOU = 0.1
DETECTION_KINDS = ("tp", "neutral", "dontcare", "duplicate", "mislocalised", "background")
FALSE_KINDS = ("duplicate", "mislocalised", "background")
_KIND = {name: i for i, name in enumerate(DETECTION_KINDS)}

#: The bins of the tables: distance, occlusion and box height as the report's conditions
#: (:mod:`workbench.analysis.histograms`), truncation as a fraction (see the module docstring).
DISTANCE = BY_NAME["distance_m"]
OCCLUSION = BY_NAME["occlusion"]
HEIGHT = BY_NAME["height_px"]
TRUNCATION = Condition("truncation_fraction", "truncated fraction", (0.0, 0.05, 0.3, 0.6, 1.01),
                       ("<0.05", "0.05-0.3", "0.3-0.6", ">=0.6"))
#: Score bins of the precision table (the scores are logits; PointRCNN's released detections
#: start at -0.85).
SCORE = Condition("score", "detector score", (-1e9, 0.0, 1.0, 2.0, 4.0, 6.0, 8.0, 1e9),
                  ("<0", "0-1", "1-2", "2-4", "4-6", "6-8", ">=8"))
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
#: The tables a comparison of two detectors looks at (not the duplicates' scores: PointRCNN
#: leaves 7 duplicates on the KITTI train split; not the depth bias: about 0 for both).
COMPARED_TABLES = (
    "recall_by_distance", "recall_by_occlusion", "recall_by_truncation", "recall_by_height",
    "score_tp", "score_false", "precision_by_score", "tp_score_by_distance",
    "centre_error_by_distance", "centre_error_p90_by_distance", "size_error_by_distance",
    "yaw_error_by_distance", "yaw_flip_by_distance", "per_frame")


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


# ------------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Row:
    """One bin of one table: ``value`` measured on ``n`` items (the effective number
    ``(sum w)^2 / sum w^2`` when weighted) with standard error ``se``; NaN where ``n`` is 0."""

    table: str
    bin: str
    n: int
    value: float
    se: float


def _effective_n(w: np.ndarray) -> float:
    total = float(w.sum())
    return total * total / float((w * w).sum()) if total > 0 else 0.0


def _rate(hits: np.ndarray, w: np.ndarray) -> tuple[int, float, float]:
    """Weighted share of ``hits`` with a binomial standard error on the effective count,
    floored at the one-item resolution so that an empirical 0 or 1 of a small bin does not
    claim to be exact."""
    n = _effective_n(w)
    if n <= 0:
        return 0, np.nan, np.nan
    p = float((w * hits).sum() / w.sum())
    return round(n), p, max(np.sqrt(p * (1 - p) / n), 0.5 / n)


def _quantile(values: np.ndarray, w: np.ndarray, q: float) -> tuple[int, float, float]:
    """Weighted q-quantile and a distribution-free standard error: half the distance between
    the quantiles at q -/+ sqrt(q (1 - q) / n) (a binomial 68 % interval of the rank)."""
    ok = np.isfinite(values) & (w > 0)
    values, w = values[ok], w[ok]
    n = _effective_n(w)
    if n <= 0:
        return 0, np.nan, np.nan
    order = np.argsort(values, kind="stable")
    values, w = values[order], w[order]
    cum = (np.cumsum(w) - 0.5 * w) / w.sum()          # mid-point plotting positions

    def at(p: float) -> float:
        return float(np.interp(np.clip(p, 0, 1), cum, values))

    half = np.sqrt(q * (1 - q) / n)
    return round(n), at(q), (at(q + half) - at(q - half)) / 2


def _binned(name: str, condition: Condition, values: np.ndarray, data: np.ndarray,
            w: np.ndarray, stat) -> list[Row]:
    index = condition.bin_index(values)
    return [Row(name, label, *stat(data[index == k], w[index == k]))
            for k, label in enumerate(condition.bin_labels)]


@dataclass(frozen=True, eq=False)
class DetectorTables:
    """The tables of one detector: ``rows`` in a fixed order (see :func:`detector_tables`)."""

    rows: tuple[Row, ...]

    def table(self, name: str) -> list[Row]:
        return [r for r in self.rows if r.table == name]

    @property
    def names(self) -> list[str]:
        return list(dict.fromkeys(r.table for r in self.rows))

    def as_dict(self) -> dict[str, list[dict]]:
        """JSON-ready: table name -> rows as dicts (NaN as None)."""
        def clean(x):
            return None if isinstance(x, float) and not np.isfinite(x) else x

        return {name: [{"bin": r.bin, "n": r.n, "value": clean(r.value), "se": clean(r.se)}
                       for r in self.table(name)] for name in self.names}

    @classmethod
    def from_dict(cls, tables: dict[str, list[dict]]) -> DetectorTables:
        """The tables :meth:`as_dict` gave (None back to NaN)."""
        def value(x):
            return np.nan if x is None else float(x)

        return cls(tuple(Row(name, row["bin"], int(row["n"]), value(row["value"]),
                             value(row["se"])) for name, rows in tables.items() for row in rows))


#: Cells of :func:`composition_weights`: distance bins x occlusion levels 0-3.
N_CELLS = 4 * len(DISTANCE.bin_labels)


def cells_of(distance_m: np.ndarray, occlusion: np.ndarray) -> np.ndarray:
    """(N,) cell of each object for :func:`composition_weights`: its distance bin x its
    occlusion level (0-3), ``4 * bin + level``; -1 outside every distance bin."""
    d = DISTANCE.bin_index(distance_m)
    return np.where(d < len(DISTANCE.bin_labels), d * 4 + np.clip(occlusion, 0, 3), -1)


def composition_cells(records: DetectionRecords) -> np.ndarray:
    """(G,) :func:`cells_of` the records' labelled objects."""
    return cells_of(records.gt_distance_m, records.gt_occlusion)


def composition_weights(records: DetectionRecords, reference: DetectionRecords
                        ) -> tuple[np.ndarray, float]:
    """(G,) weights that give ``records``' labelled objects the ``reference``'s composition
    (direct standardisation over distance bin x occlusion level), scaled to the reference's
    labels per frame, and the share of the reference's objects in cells ``records`` has.

    A generated street is not KITTI's mix of cars: the sample world has 2.5 times KITTI's share
    of cars beyond 60 m and of largely occluded ones, so its raw recall by distance (or height,
    or score by distance) also measures that mix. Weighted, every table of the records answers
    "how would this detector do on the reference's objects" (an object in a cell the records
    lack cannot be represented: the returned coverage says how much of the reference that is).
    """
    cells = composition_cells(records)
    ref_cells = composition_cells(reference)
    ref_per_frame = np.bincount(ref_cells[ref_cells >= 0], minlength=N_CELLS) / max(
        reference.n_frames, 1)
    own = np.bincount(cells[cells >= 0], minlength=N_CELLS) / max(records.n_frames, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_cell = np.where(own > 0, ref_per_frame / own, 0.0)
    w = np.where(cells >= 0, per_cell[np.maximum(cells, 0)], 0.0)
    coverage = float(ref_per_frame[own > 0].sum() / max(ref_per_frame.sum(), 1e-12))
    return w, coverage


def detector_tables(records: DetectionRecords, weights: np.ndarray | None = None
                    ) -> DetectorTables:
    """The binned tables of some records, optionally with (G,) weights of the labelled objects
    (:func:`composition_weights`; a true positive carries its object's weight, every other
    detection weight 1).

    Tables (units): ``recall_by_{distance,occlusion,truncation,height}`` (share of labelled
    objects detected; the distance, truncation and height tables count occlusion levels 0-2,
    the devkit's, since level 3 means "unknown" in KITTI and "fully hidden" in a generated
    world); ``score_{tp,false,duplicate}`` (quantiles of the scores of true positives, of all
    false positives and of duplicates); ``precision_by_score`` (share of true positives among
    the detections of a score bin, neutral and DontCare ones left out);
    ``tp_score_by_distance`` (median score, by the label's distance);
    ``centre_error_by_distance`` (median BEV centre error, m), ``centre_error_p90_by_distance``
    (its 90th percentile), ``depth_bias_by_distance`` (median signed depth error, m),
    ``size_error_by_distance`` (median mean |log ratio|), ``yaw_error_by_distance`` (median
    folded yaw error, rad), ``yaw_flip_by_distance`` (share of flipped yaws); ``per_frame``
    (false positives, duplicates, mislocalised and background detections per frame).
    """
    r = records
    w = np.ones(r.num_labels) if weights is None else np.asarray(weights, np.float64)
    rows: list[Row] = []
    detected = r.gt_detected.astype(np.float64)
    seen = r.gt_occlusion <= 2
    rows += _binned("recall_by_distance", DISTANCE, r.gt_distance_m, detected, w * seen, _rate)
    rows += _binned("recall_by_occlusion", OCCLUSION, r.gt_occlusion, detected, w, _rate)
    rows += _binned("recall_by_truncation", TRUNCATION, r.gt_truncation, detected, w * seen,
                    _rate)
    rows += _binned("recall_by_height", HEIGHT, r.gt_height_px, detected, w * seen, _rate)
    det_w = np.where(r.det_gt >= 0, w[np.maximum(r.det_gt, 0)], 1.0)
    for name, mask in (("score_tp", r.kind_mask("tp")), ("score_false", r.kind_mask(*FALSE_KINDS)),
                       ("score_duplicate", r.kind_mask("duplicate"))):
        rows += [Row(name, f"q{round(100 * q)}", *_quantile(r.det_score[mask], det_w[mask], q))
                 for q in QUANTILES]
    kept = ~r.kind_mask("neutral", "dontcare")
    rows += _binned("precision_by_score", SCORE, r.det_score[kept],
                    r.kind_mask("tp")[kept].astype(np.float64), det_w[kept], _rate)
    found = r.gt_detected

    def median(x, wx):
        return _quantile(x, wx, 0.5)

    def p90(x, wx):
        return _quantile(x, wx, 0.9)

    d = r.gt_distance_m
    wf = w * found
    rows += _binned("tp_score_by_distance", DISTANCE, d, r.gt_score, wf, median)
    rows += _binned("centre_error_by_distance", DISTANCE, d, r.gt_centre_error_m, wf, median)
    rows += _binned("centre_error_p90_by_distance", DISTANCE, d, r.gt_centre_error_m, wf, p90)
    rows += _binned("depth_bias_by_distance", DISTANCE, d, r.gt_depth_error_m, wf, median)
    rows += _binned("size_error_by_distance", DISTANCE, d, r.gt_size_error, wf, median)
    rows += _binned("yaw_error_by_distance", DISTANCE, d, r.gt_yaw_error_rad, wf, median)
    rows += _binned("yaw_flip_by_distance", DISTANCE, d, r.gt_yaw_flipped.astype(float), wf,
                    _rate)
    F = max(r.n_frames, 1)
    for name, kinds in (("false_positives", FALSE_KINDS), ("duplicates", ("duplicate",)),
                        ("mislocalised", ("mislocalised",)), ("background", ("background",))):
        count = int(r.kind_mask(*kinds).sum())
        # Poisson standard error of a rate per frame (at least one event's worth).
        rows.append(Row("per_frame", name, r.n_frames, count / F, max(np.sqrt(count), 1.0) / F))
    return DetectorTables(tuple(rows))


# ------------------------------------------------------------------------------- comparison
@dataclass(frozen=True)
class Tolerance:
    """A bin agrees when ``|a - b| <= absolute + relative * |a| + k_se * sqrt(se_a^2 + se_b^2)``
    (``a`` the reference); bins with fewer than ``min_n`` (effective) items on either side, and
    the bins named in ``skip``, are not compared."""

    absolute: float
    relative: float = 0.0
    k_se: float = 2.0
    min_n: int = 30
    skip: tuple[str, ...] = ()


@dataclass(frozen=True)
class BinComparison:
    """One compared bin: the two rows, the allowed difference and whether it was compared."""

    table: str
    bin: str
    reference: Row
    other: Row
    allowed: float
    compared: bool

    @property
    def difference(self) -> float:
        return self.other.value - self.reference.value

    @property
    def ok(self) -> bool:
        return (not self.compared) or abs(self.difference) <= self.allowed

    @property
    def excess(self) -> float:
        """|difference| / allowed (above 1: outside the tolerance); 0 when not compared."""
        return abs(self.difference) / self.allowed if self.compared and self.allowed > 0 else 0.0


def compare_tables(reference: DetectorTables, other: DetectorTables,
                   tolerances: Mapping[str, Tolerance]) -> list[BinComparison]:
    """Bin-by-bin comparison of the tables named in ``tolerances`` (the reference's bins)."""
    out = []
    for name, tol in tolerances.items():
        theirs = {r.bin: r for r in other.table(name)}
        for ref in reference.table(name):
            row = theirs.get(ref.bin, Row(name, ref.bin, 0, np.nan, np.nan))
            compared = bool(ref.n >= tol.min_n and row.n >= tol.min_n
                            and ref.bin not in tol.skip
                            and np.isfinite(ref.value) and np.isfinite(row.value))
            se = float(np.hypot(ref.se, row.se)) if compared else np.nan
            allowed = tol.absolute + tol.relative * abs(ref.value) + tol.k_se * se
            out.append(BinComparison(name, ref.bin, ref, row, float(allowed), compared))
    return out


def format_side_by_side(reference: DetectorTables, other: DetectorTables,
                        names: tuple[str, str] = ("reference", "other"),
                        comparisons: Sequence[BinComparison] = (),
                        extra: tuple[str, DetectorTables] | None = None) -> str:
    """The two detectors' tables as text, one line per bin: ``n`` and value of each, the
    difference and, for compared bins, the allowed difference and ``ok`` / ``FAIL``;
    ``extra`` = (name, tables) adds a last column of values (e.g. ``other`` unweighted)."""
    judged = {(c.table, c.bin): c for c in comparisons}
    more = {} if extra is None else {(r.table, r.bin): r for r in extra[1].rows}
    lines = []
    for table in reference.names:
        lines.append(table)
        lines.append(f"  {'bin':<16}{'n':>7}{names[0]:>11}{'n':>7}{names[1]:>11}"
                     f"{'diff':>9}" + (f"{extra[0]:>10}" if extra else "")
                     + (f"{'allowed':>9}" if comparisons else ""))
        theirs = {r.bin: r for r in other.table(table)}
        for ref in reference.table(table):
            row = theirs.get(ref.bin, Row(table, ref.bin, 0, np.nan, np.nan))
            line = (f"  {ref.bin:<16}{ref.n:>7}{ref.value:>11.3f}{row.n:>7}{row.value:>11.3f}"
                    f"{row.value - ref.value:>9.3f}")
            if extra is not None:
                line += f"{more.get((table, ref.bin), row).value:>10.3f}"
            c = judged.get((table, ref.bin))
            if c is not None and c.compared:
                line += f"{c.allowed:9.3f} {'ok' if c.ok else 'FAIL'}"
            lines.append(line)
    return "\n".join(lines)
