"""CLEAR MOT metrics with the exact semantics of the official KITTI tracking devkit.

The specification is ``shared/notes/kitti-eval.md`` (sections 1-6, 8, 10); section numbers below
("sec. 3") refer to it. In short, per sequence of N frames (the devkit evaluates N + 1 frames, the
last one empty):

1. Load: GT and results whose lower-cased type *contains* one of the class's strings (car: car,
   van; pedestrian: pedestrian, person_sitting; cyclist: cyclist), plus DontCare regions. Rows
   with track id -1 are dropped (DontCare excepted). Result rows beyond frame N are skipped.
2. Match per frame: rows = GT in input order, columns = results in input order, cost
   ``1 - IoU``, 1e9 where ``1 - IoU > 1 - threshold``; minimum-cost assignment (scipy's
   ``linear_sum_assignment``, which the notes found bit-identical to the devkit's Munkres).
3. Account: neutral GT (the neighbouring class, occlusion > 2, truncation level > 0) is never an
   FN and its matches are "ignored TP"; an unmatched result is ignored (not FP) when typed as the
   neighbouring class, at most 25 px high, or covered more than half by a DontCare region.
4. Walk each GT trajectory for IDS, FRAG and MT/PT/ML exactly as the devkit does (sec. 6).

Everything is computed from integer counts plus two float term arrays (:class:`MotCounts`);
:func:`clear_mot` derives the final fields from counts, for one sequence and for the combined
result alike (as TrackEval does), and float sums are accumulated in the devkit's order so MOTP and
MODP are bit-identical to it; :func:`mota` is the project's one MOTA formula. Per-event rows
(TP, FP, FN, IDS, FRAG ...) come back as :class:`~tracker.metrics.records.ErrorRecords` for the
workbench's error analysis; reading result folders is :mod:`tracker.metrics.io`.

Readings of the devkit worth knowing: truncation is its integer level (the devkit parses
``int(float(text))``, so a fractional truncation below 1 is level 0 and not neutral); result rows
typed DontCare are result boxes like any other; 3D IoU of identical boxes is exactly 1 (the
devkit's clipper crashes on them). Deviations, on purpose: when no result line of the class exists
in any sequence, the devkit refuses to evaluate the class, here it evaluates (every GT is an FN);
GT beyond frame N, where the devkit crashes, and negative frames raise :class:`DataError`.
sAMOTA (sec. 7) is not implemented.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np

from tracker.boxes import BoxesCam
from tracker.classes import DONTCARE, TRACKED_CLASSES, tracked_class
from tracker.errors import DataError
from tracker.geometry import pairwise_iou_2d, pairwise_iou_3d
from tracker.metrics.matching import (
    check_frames,
    check_unique_ids,
    dontcare_covered,
    frame_pairs,
    frame_sorted,
    match,
    type_contains,
    type_equals,
    walk_trajectories,
)
from tracker.metrics.records import ErrorRecords, event_rows

MODES = ("2d", "3d")

MAX_OCCLUSION = 2          # GT with occlusion > 2 (3 = unknown) is neutral
MAX_TRUNCATION = 0         # GT with truncation level > 0 is neutral
MIN_HEIGHT_PX = 25.0       # unmatched results at most this high are ignored


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Attributes:
        cls: ``car``, ``pedestrian`` or ``cyclist`` (the last as in AB3DMOT's devkit); any case
            is accepted and stored lower-cased.
        mode: ``2d`` (image-box IoU, the official devkit) or ``3d`` (AB3DMOT's 3D IoU). The
            ignore rules use the 2D image boxes in both modes (sec. 2).
        iou_threshold: a pair matches when ``1 - IoU <= 1 - iou_threshold``; None = 0.5 in 2D,
            0.25 in 3D.
    """

    cls: str = "car"
    mode: str = "2d"
    iou_threshold: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cls", tracked_class(self.cls).key)     # ValueError if unknown
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r} (one of {', '.join(MODES)})")
        if self.iou_threshold is not None and not 0.0 < self.iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in (0, 1], got {self.iou_threshold}")

    @property
    def threshold(self) -> float:
        """The effective IoU threshold."""
        if self.iou_threshold is not None:
            return float(self.iou_threshold)
        return 0.5 if self.mode == "2d" else 0.25

    @property
    def loaded_types(self) -> tuple[str, ...]:
        """Lower-cased substrings of the types loaded for this class (DontCare aside, sec. 2)."""
        return TRACKED_CLASSES[self.cls].loaded_types

    @property
    def neutral_type(self) -> str | None:
        """Lower-cased type of the neighbouring class (neutral GT, ignored unmatched results)."""
        return TRACKED_CLASSES[self.cls].neutral_type

    def as_dict(self) -> dict:
        return {"cls": self.cls, "mode": self.mode, "iou_threshold": self.threshold}


DEFAULT_CONFIG = EvalConfig()


# ------------------------------------------------------------------------------------ counts
@dataclass(frozen=True, eq=False)
class MotCounts:
    """Everything the final CLEAR MOT fields are derived from; adds up across sequences.

    Integer counts (names as in :class:`ClearMot`) plus, for bit-exact float sums in the devkit's
    order:
        motp_terms: (TP_all,) float64, ``1 - (1 - IoU)`` of every matched pair, neutral ones
            included, in sequence, frame and GT-row order.
        modp_terms: (n_frames,) float64, each frame's mean IoU of its non-neutral TPs (1 when it
            has none), in sequence and frame order.
    """

    tp: int
    tp_ignored: int
    fp: int
    fp_ignored: int
    fn: int
    fn_ignored: int
    ids: int
    frag: int
    n_gt: int
    n_frames: int
    n_mt: int
    n_pt: int
    n_ml: int
    n_trajectories: int
    n_trajectories_ignored: int
    motp_terms: np.ndarray
    modp_terms: np.ndarray

    @classmethod
    def combine(cls, parts: Iterable[MotCounts]) -> MotCounts:
        """Sum of several sequences' counts (term arrays concatenated in the given order)."""
        parts = list(parts)
        values = {}
        for f in fields(cls):
            if f.name.endswith("_terms"):
                values[f.name] = np.concatenate(
                    [np.zeros(0)] + [getattr(p, f.name) for p in parts])
            else:
                values[f.name] = sum(int(getattr(p, f.name)) for p in parts)
        return cls(**values)


@dataclass(frozen=True)
class ClearMot:
    """CLEAR MOT totals of one sequence or of several combined (all ratios are fractions).

    ``tp`` is TP_all (neutral matches included, the devkit's printed "True Positives");
    ``tp_ignored`` of them matched neutral GT. ``n_gt`` counts non-neutral GT boxes (the MOTA
    denominator); ``n_frames`` is the sum of N + 1 over sequences. ``mt``/``pt``/``ml`` are
    fractions of the ``n_trajectories`` GT trajectories that count (``n_trajectories_ignored``
    were neutral in every frame). Undefined ratios follow the devkit: MOTA = MODA = MOTAL = -inf
    when n_gt = 0, MOTP = inf when TP_all = 0, precision = recall = 0 when either denominator is
    0, FAR and MODP NaN when there are no frames.
    """

    mota: float
    motp: float
    moda: float
    modp: float
    motal: float
    precision: float
    recall: float
    f1: float
    far: float
    tp: int
    tp_ignored: int
    fp: int
    fp_ignored: int
    fn: int
    fn_ignored: int
    ids: int
    frag: int
    n_gt: int
    n_frames: int
    mt: float
    pt: float
    ml: float
    n_mt: int
    n_pt: int
    n_ml: int
    n_trajectories: int
    n_trajectories_ignored: int

    def as_dict(self) -> dict:
        return asdict(self)


def finite_or_none(value):
    """``value``, or None for a non-finite float (JSON has no inf / NaN: e.g. the MOTA of a
    sequence without ground truth)."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def finite_values(metrics: dict) -> dict:
    """:func:`finite_or_none` of every value of a metrics dict (``ClearMot.as_dict()``)."""
    return {k: finite_or_none(v) for k, v in metrics.items()}


def mota(fn: int, fp: int, ids: int, n_gt: int) -> float:
    """MOTA = 1 - (FN + FP + IDS) / n_gt, the project's one formula; -inf without GT (the
    devkit's value: a sequence without labelled objects of the class has no MOTA)."""
    return 1 - (fn + fp + ids) / float(n_gt) if n_gt else -math.inf


def clear_mot(counts: MotCounts) -> ClearMot:
    """Derive the final CLEAR MOT fields from counts (sec. 5), as the devkit's formulas do."""
    c = counts
    mota_value = mota(c.fn, c.fp, c.ids, c.n_gt)
    if c.n_gt == 0:
        moda = motal = -math.inf
    else:
        moda = 1 - (c.fn + c.fp) / float(c.n_gt)
        log_ids = math.log10(c.ids) if c.ids else 0
        motal = 1 - (c.fn + c.fp + log_ids) / float(c.n_gt)
    # np.cumsum adds strictly left to right, like the devkit's running `+=` (np.sum would not).
    total_iou = float(np.cumsum(c.motp_terms)[-1]) if len(c.motp_terms) else 0.0
    motp = total_iou / float(c.tp) if c.tp else math.inf
    if c.n_frames:
        modp = float(np.cumsum(c.modp_terms)[-1]) / float(c.n_frames)
        far = c.fp / float(c.n_frames)
    else:
        modp = far = math.nan
    if c.fp + c.tp == 0 or c.tp + c.fn == 0:
        recall = precision = 0.0
    else:
        recall = c.tp / float(c.tp + c.fn)
        precision = c.tp / float(c.fp + c.tp)
    f1 = 0.0 if recall + precision == 0 else 2.0 * precision * recall / (precision + recall)
    n_traj = c.n_trajectories
    mt, pt, ml = ((c.n_mt / n_traj, c.n_pt / n_traj, c.n_ml / n_traj) if n_traj
                  else (0.0, 0.0, 0.0))
    return ClearMot(
        mota=mota_value, motp=motp, moda=moda, modp=modp, motal=motal, precision=precision,
        recall=recall, f1=f1, far=far, tp=c.tp, tp_ignored=c.tp_ignored, fp=c.fp,
        fp_ignored=c.fp_ignored, fn=c.fn, fn_ignored=c.fn_ignored, ids=c.ids, frag=c.frag,
        n_gt=c.n_gt, n_frames=c.n_frames, mt=mt, pt=pt, ml=ml, n_mt=c.n_mt, n_pt=c.n_pt,
        n_ml=c.n_ml, n_trajectories=c.n_trajectories,
        n_trajectories_ignored=c.n_trajectories_ignored,
    )


# -------------------------------------------------------------------------------- evaluation
@dataclass(frozen=True, eq=False)
class Evaluation:
    """Result of :func:`evaluate`: combined and per-sequence metrics, counts and event rows."""

    config: EvalConfig
    total: ClearMot
    per_sequence: dict[str, ClearMot]
    counts: dict[str, MotCounts]
    records: ErrorRecords


def evaluate(gt: Mapping[str, BoxesCam], results: Mapping[str, BoxesCam],
             num_frames: Mapping[str, int], config: EvalConfig = DEFAULT_CONFIG) -> Evaluation:
    """Evaluate tracking results against ground truth as the KITTI devkit does.

    Args:
        gt: per sequence name, all label rows (DontCare included), in file order within a frame
            (the matching depends on row order, sec. 3).
        results: per sequence, the result rows (track_id and type used; score unused). Every
            sequence of ``gt`` needs an entry; an empty BoxesCam means "no tracks" (all FN).
        num_frames: per sequence, N (the devkit evaluates frames 0..N, sec. 1).
        config: class, mode and IoU threshold.

    Sequences are evaluated and combined in the order of ``gt``. Raises :class:`DataError` on
    a (frame, track id) pair repeated in the loaded results (the devkit refuses the class), on
    GT outside frames 0..N, on negative frames, and on mismatched sequence names.
    """
    names = list(gt)
    extra = sorted(set(results) - set(names))
    if extra:
        raise DataError(f"results for sequence(s) without ground truth: {', '.join(extra)}")
    for name in names:
        if name not in results:
            raise DataError(f"sequence {name}: no results given (pass BoxesCam.empty() for a "
                            f"sequence without tracks)")
        if name not in num_frames:
            raise DataError(f"sequence {name}: number of frames not given")
    counts, parts = {}, []
    for name in names:
        counts[name], records = _evaluate_sequence(name, gt[name], results[name],
                                                   int(num_frames[name]), config)
        parts.append(records)
    return Evaluation(
        config=config,
        total=clear_mot(MotCounts.combine(counts[n] for n in names)),
        per_sequence={n: clear_mot(counts[n]) for n in names},
        counts=counts,
        records=ErrorRecords.concatenate(parts),
    )


# ------------------------------------------------------------------------- one sequence
def _evaluate_sequence(name: str, gt: BoxesCam, results: BoxesCam, num_frames: int,
                       config: EvalConfig) -> tuple[MotCounts, ErrorRecords]:
    """Counts and event rows of one sequence (the devkit's per-frame loop, vectorised)."""
    n_frames = num_frames + 1            # the devkit's extra, empty frame N (sec. 1)
    last_frame = num_frames
    dontcare_gt = gt.cls == DONTCARE
    dontcare_res = results.cls == DONTCARE

    # Loading (sec. 1, 2).
    gt_keep = ~dontcare_gt & type_contains(gt.cls, config.loaded_types) & (gt.track_id != -1)
    check_frames(name, "ground truth", gt.frame[gt_keep | dontcare_gt], last_frame, upper=True)
    res_keep = ((type_contains(results.cls, config.loaded_types) | dontcare_res)
                & ((results.track_id != -1) | dontcare_res))
    check_frames(name, "results", results.frame[res_keep], last_frame, upper=False)
    check_unique_ids(name, results.frame[res_keep], results.track_id[res_keep])
    res_keep &= results.frame <= last_frame          # later frames are silently skipped

    # Positions: rows sorted by frame (stable, so input order within a frame is kept).
    g_idx = frame_sorted(np.flatnonzero(gt_keep), gt.frame)
    r_idx = frame_sorted(np.flatnonzero(res_keep), results.frame)
    d_idx = frame_sorted(np.flatnonzero(dontcare_gt), gt.frame)
    g_frame, r_frame, d_frame = gt.frame[g_idx], results.frame[r_idx], gt.frame[d_idx]
    g_box, r_box, d_box = gt.box2d_px[g_idx], results.box2d_px[r_idx], gt.box2d_px[d_idx]
    n_g, n_r = len(g_idx), len(r_idx)

    # All same-frame (GT, result) pairs, ordered by GT position then result position.
    pair_g, pair_r = frame_pairs(g_frame, r_frame, n_frames)
    if config.mode == "2d":
        pair_iou = pairwise_iou_2d(g_box[pair_g], r_box[pair_r])
    else:
        pair_iou = pairwise_iou_3d(gt[g_idx], results[r_idx], pair_g, pair_r)
    pair_cost = 1.0 - pair_iou
    m_g, m_r, m_cost = match(pair_g, pair_r, pair_cost, g_frame, r_frame, n_frames,
                              max_cost=1.0 - config.threshold)

    gt_match = np.full(n_g, -1, dtype=np.int64)        # result position matched to each GT
    gt_match[m_g] = m_r
    res_matched = np.zeros(n_r, dtype=bool)
    res_matched[m_r] = True

    # Neutral GT and ignored unmatched results (sec. 2). Truncation is read as int(float(text)).
    neutral_type = config.neutral_type
    g_neutral = ((gt.occlusion[g_idx] > MAX_OCCLUSION)
                 | (np.trunc(gt.truncation[g_idx]) > MAX_TRUNCATION)
                 | type_equals(gt.cls[g_idx], neutral_type))
    r_covered = dontcare_covered(r_box, r_frame, d_box, d_frame, n_frames)
    r_ignored = ~res_matched & (type_equals(results.cls[r_idx], neutral_type)
                                | (np.abs(r_box[:, 1] - r_box[:, 3]) <= MIN_HEIGHT_PX)
                                | r_covered)

    # Per-frame MODP_t (sec. 5): the devkit adds 1 - c for every match in row order, then takes
    # the neutral ones off again. np.add.at applies its terms one by one in index order.
    m_frame = g_frame[m_g]
    m_neutral = g_neutral[m_g]
    motp_terms = 1.0 - m_cost
    modp_sum = np.zeros(n_frames)
    np.add.at(modp_sum, m_frame, motp_terms)
    np.subtract.at(modp_sum, m_frame[m_neutral], motp_terms[m_neutral])
    modp_count = np.bincount(m_frame[~m_neutral], minlength=n_frames)
    with np.errstate(divide="ignore", invalid="ignore"):
        modp_terms = np.where(modp_count > 0, modp_sum / np.maximum(modp_count, 1), 1.0)

    # Trajectories (sec. 6).
    g_tid = gt.track_id[g_idx]
    r_tid = results.track_id[r_idx]
    matched_tid = np.append(r_tid, -1)[gt_match]      # gt_match -1 picks the appended -1
    walk = walk_trajectories(g_tid, matched_tid, g_neutral)

    gt_unmatched = gt_match < 0
    counts = MotCounts(
        tp=len(m_g), tp_ignored=int(m_neutral.sum()),
        fp=int(n_r - len(m_g) - r_ignored.sum()), fp_ignored=int(r_ignored.sum()),
        fn=int((gt_unmatched & ~g_neutral).sum()), fn_ignored=int((gt_unmatched & g_neutral).sum()),
        ids=len(walk.ids_pos), frag=len(walk.frag_pos), n_gt=int((~g_neutral).sum()),
        n_frames=n_frames, n_mt=walk.n_mt, n_pt=walk.n_pt, n_ml=walk.n_ml,
        n_trajectories=walk.n_mt + walk.n_pt + walk.n_ml,
        n_trajectories_ignored=walk.n_dropped, motp_terms=motp_terms, modp_terms=modp_terms,
    )

    # Event rows (positions mapped back to input rows).
    best_g, best_r = np.zeros(n_g), np.zeros(n_r)
    np.maximum.at(best_g, pair_g, pair_iou)
    np.maximum.at(best_r, pair_r, pair_iou)
    m_iou = 1.0 - m_cost
    g_miss = np.flatnonzero(gt_unmatched)
    r_miss = np.flatnonzero(~res_matched)
    ids_pos = np.asarray(walk.ids_pos, np.int64)
    frag_pos = np.asarray(walk.frag_pos, np.int64)
    iou_at_g = np.zeros(n_g)
    iou_at_g[m_g] = m_iou
    g_real, r_real = ~m_neutral, ~r_ignored[r_miss]
    parts = [
        event_rows(name, "TP", gt, results, g_idx[m_g[g_real]], r_idx[m_r[g_real]],
                    m_iou[g_real]),
        event_rows(name, "TP_IGNORED", gt, results, g_idx[m_g[m_neutral]],
                    r_idx[m_r[m_neutral]], m_iou[m_neutral]),
        event_rows(name, "FP", gt, results, None, r_idx[r_miss[r_real]],
                    best_r[r_miss[r_real]]),
        event_rows(name, "FP_IGNORED", gt, results, None, r_idx[r_miss[~r_real]],
                    best_r[r_miss[~r_real]]),
        event_rows(name, "FN", gt, results, g_idx[g_miss[~g_neutral[g_miss]]], None,
                    best_g[g_miss[~g_neutral[g_miss]]]),
        event_rows(name, "FN_IGNORED", gt, results, g_idx[g_miss[g_neutral[g_miss]]], None,
                    best_g[g_miss[g_neutral[g_miss]]]),
        event_rows(name, "IDS", gt, results, g_idx[ids_pos], r_idx[gt_match[ids_pos]],
                    iou_at_g[ids_pos], previous=np.asarray(walk.ids_previous, np.int64)),
        event_rows(name, "FRAG", gt, results, g_idx[frag_pos], r_idx[gt_match[frag_pos]],
                    iou_at_g[frag_pos]),
    ]
    records = ErrorRecords.concatenate(parts)
    # Parts are in KINDS order, so a stable sort by frame keeps kinds ordered within a frame.
    return counts, records[np.argsort(records.frame, kind="stable")]
