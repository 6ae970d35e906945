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
MODP are bit-identical to it. Per-event rows (TP, FP, FN, IDS, FRAG ...) come back as
:class:`ErrorRecords` for the workbench's error analysis.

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
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from tracker.boxes import DONTCARE, BoxesCam
from tracker.errors import DataError
from tracker.geometry import bev_corners, convex_intersection_area
from tracker.kitti import Sequence, load_tracking_file

CLASSES = ("car", "pedestrian", "cyclist")
MODES = ("2d", "3d")
#: Event kinds of :class:`ErrorRecords`, in the order rows of one frame are listed.
KINDS = ("TP", "TP_IGNORED", "FP", "FP_IGNORED", "FN", "FN_IGNORED", "IDS", "FRAG")

MAX_OCCLUSION = 2          # GT with occlusion > 2 (3 = unknown) is neutral
MAX_TRUNCATION = 0         # GT with truncation level > 0 is neutral
MIN_HEIGHT_PX = 25.0       # unmatched results at most this high are ignored
DONTCARE_COVER = 0.5       # unmatched results covered more than this by DontCare are ignored
_MAX_COST = 1e9            # the devkit's cost of a pair below the IoU threshold


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Attributes:
        cls: ``car``, ``pedestrian`` or ``cyclist`` (the last as in AB3DMOT's devkit).
        mode: ``2d`` (image-box IoU, the official devkit) or ``3d`` (AB3DMOT's 3D IoU). The
            ignore rules use the 2D image boxes in both modes (sec. 2).
        iou_threshold: a pair matches when ``1 - IoU <= 1 - iou_threshold``; None = 0.5 in 2D,
            0.25 in 3D.
    """

    cls: str = "car"
    mode: str = "2d"
    iou_threshold: float | None = None

    def __post_init__(self) -> None:
        if self.cls not in CLASSES:
            raise ValueError(f"unknown class {self.cls!r} (one of {', '.join(CLASSES)})")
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
        return {"car": ("car", "van"), "pedestrian": ("pedestrian", "person_sitting"),
                "cyclist": ("cyclist",)}[self.cls]

    @property
    def neutral_type(self) -> str | None:
        """Lower-cased type of the neighbouring class (neutral GT, ignored unmatched results)."""
        return {"car": "van", "pedestrian": "person_sitting", "cyclist": None}[self.cls]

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


def clear_mot(counts: MotCounts) -> ClearMot:
    """Derive the final CLEAR MOT fields from counts (sec. 5), as the devkit's formulas do."""
    c = counts
    if c.n_gt == 0:
        mota = moda = motal = -math.inf
    else:
        mota = 1 - (c.fn + c.fp + c.ids) / float(c.n_gt)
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
        mota=mota, motp=motp, moda=moda, modp=modp, motal=motal, precision=precision,
        recall=recall, f1=f1, far=far, tp=c.tp, tp_ignored=c.tp_ignored, fp=c.fp,
        fp_ignored=c.fp_ignored, fn=c.fn, fn_ignored=c.fn_ignored, ids=c.ids, frag=c.frag,
        n_gt=c.n_gt, n_frames=c.n_frames, mt=mt, pt=pt, ml=ml, n_mt=c.n_mt, n_pt=c.n_pt,
        n_ml=c.n_ml, n_trajectories=c.n_trajectories,
        n_trajectories_ignored=c.n_trajectories_ignored,
    )


# ----------------------------------------------------------------------------------- records
@dataclass(frozen=True, eq=False)
class ErrorRecords:
    """One row per evaluation event, as parallel arrays (K rows).

    Kinds (:data:`KINDS`): ``TP`` / ``TP_IGNORED`` a matched pair (its GT non-neutral / neutral);
    ``FP`` an unmatched result, ``FP_IGNORED`` one the rules ignore; ``FN`` / ``FN_IGNORED`` an
    unmatched non-neutral / neutral GT; ``IDS`` / ``FRAG`` the trajectory events of sec. 6, at the
    frame where they are counted (a TP or TP_IGNORED row of the same pair is also present).

    Attributes:
        sequence:          (K,) str, sequence name.
        frame:             (K,) int64.
        kind:              (K,) str, one of :data:`KINDS`.
        gt_id:             (K,) int64, GT track id; -1 for FP rows.
        track_id:          (K,) int64, result track id; -1 for FN rows.
        previous_track_id: (K,) int64, for IDS the id the GT had before the switch, else -1.
        iou:               (K,) float64, IoU of the pair (in the evaluation's mode); for FP / FN
                           rows the highest IoU with any box of the other side in that frame
                           (0 if none), which tells a near miss from nothing there.
        distance_m:        (K,) float64, ground-plane distance of the GT (else of the result).
        height_px:         (K,) float64, image-box height of the GT (else of the result).
        truncation:        (K,) float64, the GT's truncation, -1 without GT.
        occlusion:         (K,) int64, the GT's occlusion, -1 without GT.
        gt_index:          (K,) int64, row in the GT BoxesCam given to :func:`evaluate`, or -1.
        result_index:      (K,) int64, row in the result BoxesCam, or -1.

    Rows are sorted by sequence (in evaluation order), frame, then kind in :data:`KINDS` order.
    """

    sequence: np.ndarray
    frame: np.ndarray
    kind: np.ndarray
    gt_id: np.ndarray
    track_id: np.ndarray
    previous_track_id: np.ndarray
    iou: np.ndarray
    distance_m: np.ndarray
    height_px: np.ndarray
    truncation: np.ndarray
    occlusion: np.ndarray
    gt_index: np.ndarray
    result_index: np.ndarray

    @classmethod
    def empty(cls) -> ErrorRecords:
        return cls.concatenate([])

    @classmethod
    def concatenate(cls, parts: Iterable[ErrorRecords]) -> ErrorRecords:
        parts = list(parts)
        values = {}
        for f in fields(cls):
            arrays = [getattr(p, f.name) for p in parts]
            values[f.name] = (np.concatenate(arrays) if arrays
                              else np.zeros(0, dtype=_RECORD_DTYPES[f.name]))
        return cls(**values)

    def __len__(self) -> int:
        return len(self.frame)

    def __getitem__(self, index) -> ErrorRecords:
        """Rows selected by a boolean mask, an index array or a slice."""
        return ErrorRecords(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def of_kind(self, *kinds: str) -> ErrorRecords:
        """The rows of the given kind(s), e.g. ``records.of_kind("FP", "FN")``."""
        unknown = set(kinds) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown record kind(s) {sorted(unknown)} (known: {KINDS})")
        return self[np.isin(self.kind, list(kinds))]

    def in_frame(self, sequence: str, frame: int) -> ErrorRecords:
        """The rows of one frame of one sequence."""
        return self[(self.sequence == sequence) & (self.frame == frame)]

    def as_columns(self) -> dict[str, list]:
        """Plain Python columns (for CSV / JSON writers)."""
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}


_RECORD_DTYPES = {
    "sequence": "<U16", "frame": np.int64, "kind": "<U10", "gt_id": np.int64,
    "track_id": np.int64, "previous_track_id": np.int64, "iou": np.float64,
    "distance_m": np.float64, "height_px": np.float64, "truncation": np.float64,
    "occlusion": np.int64, "gt_index": np.int64, "result_index": np.int64,
}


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


def evaluate_dirs(data_root: str | Path, results_dir: str | Path, seqs: list[str] | None = None,
                  config: EvalConfig = DEFAULT_CONFIG) -> Evaluation:
    """Evaluate the result files ``results_dir/00NN.txt`` against ``data_root/training``.

    ``seqs`` None means every sequence with a label file. N comes from
    ``Sequence(data_root, name).num_frames`` (the devkit's seqmap for KITTI train sequences);
    record ``gt_index`` values index ``Sequence(...).gt``. A missing label or result file raises
    :class:`DataError` naming it; an empty result file means no tracks.
    """
    root, results_dir = Path(data_root), Path(results_dir)
    label_dir = root / "training" / "label_02"
    if seqs is None:
        seqs = sorted(p.stem for p in label_dir.glob("*.txt"))
        if not seqs:
            raise DataError(f"{label_dir}: no label files")
    gt, results, num_frames = {}, {}, {}
    for name in seqs:
        label_path = label_dir / f"{name}.txt"
        if not label_path.is_file():
            raise DataError(f"{label_path}: label file not found (sequence {name})")
        sequence = Sequence(root, name)
        result_path = results_dir / f"{name}.txt"
        if not result_path.is_file():
            raise DataError(f"{result_path}: result file not found (sequence {name})")
        gt[name] = sequence.gt
        num_frames[name] = sequence.num_frames
        results[name] = load_tracking_file(result_path)
    return evaluate(gt, results, num_frames, config)


# ------------------------------------------------------------------------- one sequence
def _evaluate_sequence(name: str, gt: BoxesCam, results: BoxesCam, num_frames: int,
                       config: EvalConfig) -> tuple[MotCounts, ErrorRecords]:
    """Counts and event rows of one sequence (the devkit's per-frame loop, vectorised)."""
    n_frames = num_frames + 1            # the devkit's extra, empty frame N (sec. 1)
    last_frame = num_frames
    dontcare_gt = gt.cls == DONTCARE
    dontcare_res = results.cls == DONTCARE

    # Loading (sec. 1, 2).
    gt_keep = ~dontcare_gt & _type_contains(gt.cls, config.loaded_types) & (gt.track_id != -1)
    _check_frames(name, "ground truth", gt.frame[gt_keep | dontcare_gt], last_frame, upper=True)
    res_keep = ((_type_contains(results.cls, config.loaded_types) | dontcare_res)
                & ((results.track_id != -1) | dontcare_res))
    _check_frames(name, "results", results.frame[res_keep], last_frame, upper=False)
    _check_unique_ids(name, results.frame[res_keep], results.track_id[res_keep])
    res_keep &= results.frame <= last_frame          # later frames are silently skipped

    # Positions: rows sorted by frame (stable, so input order within a frame is kept).
    g_idx = _frame_sorted(np.flatnonzero(gt_keep), gt.frame)
    r_idx = _frame_sorted(np.flatnonzero(res_keep), results.frame)
    d_idx = _frame_sorted(np.flatnonzero(dontcare_gt), gt.frame)
    g_frame, r_frame, d_frame = gt.frame[g_idx], results.frame[r_idx], gt.frame[d_idx]
    g_box, r_box, d_box = gt.box2d_px[g_idx], results.box2d_px[r_idx], gt.box2d_px[d_idx]
    n_g, n_r = len(g_idx), len(r_idx)

    # All same-frame (GT, result) pairs, ordered by GT position then result position.
    pair_g, pair_r = _frame_pairs(g_frame, r_frame, n_frames)
    if config.mode == "2d":
        pair_iou = _pair_iou_2d(g_box[pair_g], r_box[pair_r])
    else:
        pair_iou = _pair_iou_3d(gt[g_idx], results[r_idx], pair_g, pair_r)
    pair_cost = 1.0 - pair_iou
    m_g, m_r, m_cost = _match(pair_g, pair_r, pair_cost, g_frame, r_frame, n_frames,
                              max_cost=1.0 - config.threshold)

    gt_match = np.full(n_g, -1, dtype=np.int64)        # result position matched to each GT
    gt_match[m_g] = m_r
    res_matched = np.zeros(n_r, dtype=bool)
    res_matched[m_r] = True

    # Neutral GT and ignored unmatched results (sec. 2). Truncation is read as int(float(text)).
    neutral_type = config.neutral_type
    g_neutral = ((gt.occlusion[g_idx] > MAX_OCCLUSION)
                 | (np.trunc(gt.truncation[g_idx]) > MAX_TRUNCATION)
                 | _type_equals(gt.cls[g_idx], neutral_type))
    r_covered = _dontcare_covered(r_box, r_frame, d_box, d_frame, n_frames)
    r_ignored = ~res_matched & (_type_equals(results.cls[r_idx], neutral_type)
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
    walk = _walk_trajectories(g_tid, matched_tid, g_neutral)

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
        _event_rows(name, "TP", gt, results, g_idx[m_g[g_real]], r_idx[m_r[g_real]],
                    m_iou[g_real]),
        _event_rows(name, "TP_IGNORED", gt, results, g_idx[m_g[m_neutral]],
                    r_idx[m_r[m_neutral]], m_iou[m_neutral]),
        _event_rows(name, "FP", gt, results, None, r_idx[r_miss[r_real]],
                    best_r[r_miss[r_real]]),
        _event_rows(name, "FP_IGNORED", gt, results, None, r_idx[r_miss[~r_real]],
                    best_r[r_miss[~r_real]]),
        _event_rows(name, "FN", gt, results, g_idx[g_miss[~g_neutral[g_miss]]], None,
                    best_g[g_miss[~g_neutral[g_miss]]]),
        _event_rows(name, "FN_IGNORED", gt, results, g_idx[g_miss[g_neutral[g_miss]]], None,
                    best_g[g_miss[g_neutral[g_miss]]]),
        _event_rows(name, "IDS", gt, results, g_idx[ids_pos], r_idx[gt_match[ids_pos]],
                    iou_at_g[ids_pos], previous=np.asarray(walk.ids_previous, np.int64)),
        _event_rows(name, "FRAG", gt, results, g_idx[frag_pos], r_idx[gt_match[frag_pos]],
                    iou_at_g[frag_pos]),
    ]
    records = ErrorRecords.concatenate(parts)
    # Parts are in KINDS order, so a stable sort by frame keeps kinds ordered within a frame.
    return counts, records[np.argsort(records.frame, kind="stable")]


def _event_rows(sequence: str, kind: str, gt: BoxesCam, results: BoxesCam,
                gt_rows: np.ndarray | None, result_rows: np.ndarray | None, iou: np.ndarray,
                previous: np.ndarray | None = None) -> ErrorRecords:
    """K rows of one kind; ``gt_rows`` / ``result_rows`` (K,) index the input boxes (None: the
    kind has no box on that side). GT fields come from the GT box when there is one."""
    k = len(iou)
    none = np.full(k, -1, np.int64)
    source, rows = (gt, gt_rows) if gt_rows is not None else (results, result_rows)
    return ErrorRecords(
        sequence=np.full(k, sequence, dtype=_RECORD_DTYPES["sequence"]),
        frame=source.frame[rows],
        kind=np.full(k, kind, dtype=_RECORD_DTYPES["kind"]),
        gt_id=gt.track_id[gt_rows] if gt_rows is not None else none,
        track_id=results.track_id[result_rows] if result_rows is not None else none,
        previous_track_id=previous if previous is not None else none,
        iou=np.asarray(iou, np.float64),
        distance_m=source.distance_m[rows],
        height_px=source.height_px[rows],
        truncation=gt.truncation[gt_rows] if gt_rows is not None else np.full(k, -1.0),
        occlusion=gt.occlusion[gt_rows] if gt_rows is not None else none,
        gt_index=gt_rows if gt_rows is not None else none,
        result_index=result_rows if result_rows is not None else none,
    )


# ------------------------------------------------------------------------------------ helpers
def _type_contains(cls: np.ndarray, substrings: tuple[str, ...]) -> np.ndarray:
    """(N,) bool: the lower-cased type contains one of ``substrings`` (the devkit's loading)."""
    names, inverse = np.unique(cls, return_inverse=True)
    hit = np.array([any(s in n.lower() for s in substrings) for n in names], dtype=bool)
    return hit[inverse.reshape(-1)] if len(cls) else np.zeros(0, dtype=bool)


def _type_equals(cls: np.ndarray, lower_type: str | None) -> np.ndarray:
    """(N,) bool: the lower-cased type equals ``lower_type`` (never when None)."""
    if lower_type is None or not len(cls):
        return np.zeros(len(cls), dtype=bool)
    names, inverse = np.unique(cls, return_inverse=True)
    hit = np.array([n.lower() == lower_type for n in names], dtype=bool)
    return hit[inverse.reshape(-1)]


def _check_frames(name: str, what: str, frames: np.ndarray, last_frame: int, upper: bool) -> None:
    bad = (frames < 0) | (frames > last_frame) if upper else frames < 0
    if bad.any():
        frame = int(frames[np.argmax(bad)])
        raise DataError(f"sequence {name}: {what} has frame {frame}, outside the sequence's "
                        f"frames 0..{last_frame} (N = {last_frame})")


def _check_unique_ids(name: str, frame: np.ndarray, track_id: np.ndarray) -> None:
    """The devkit refuses a class whose results repeat a (frame, track id) pair."""
    if len(frame) < 2:
        return
    order = np.lexsort((track_id, frame))
    f, t = frame[order], track_id[order]
    repeated = (f[1:] == f[:-1]) & (t[1:] == t[:-1])
    if repeated.any():
        i = int(np.argmax(repeated))
        raise DataError(f"sequence {name}: results repeat track id {int(t[i])} in frame "
                        f"{int(f[i])}; track ids must be unique per frame (the devkit refuses "
                        f"to evaluate the class)")


def _frame_sorted(rows: np.ndarray, frame: np.ndarray) -> np.ndarray:
    return rows[np.argsort(frame[rows], kind="stable")]


def _frame_pairs(frame_a: np.ndarray, frame_b: np.ndarray, n_frames: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) with ``frame_a[i] == frame_b[j]``, for frame-sorted ``frame_b``.

    Returns two (P,) int64 arrays, ordered by i then j.
    """
    per_frame_b = np.bincount(frame_b, minlength=n_frames)
    start_b = np.cumsum(per_frame_b) - per_frame_b
    count = per_frame_b[frame_a]
    ia = np.repeat(np.arange(len(frame_a)), count)
    offset = np.cumsum(count) - count
    ib = np.repeat(start_b[frame_a] - offset, count) + np.arange(int(count.sum()))
    return ia, ib.astype(np.int64)


def _intersection_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) overlap areas of image-box pairs a[k], b[k], each (P, 4) x1 y1 x2 y2 (0 if none)."""
    iw = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    ih = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    return np.where((iw > 0) & (ih > 0), iw * ih, 0.0)


def _pair_iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) IoU of image-box pairs: :func:`tracker.geometry.iou_2d`'s formula, pair by pair.

    Same operations in the same order as the devkit's ``boxoverlap`` (inter / (a + b - inter)),
    so the IoU is bit-identical to it.
    """
    inter = _intersection_2d(a, b)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inter > 0, inter / union, 0.0)


def _pair_iou_3d(a: BoxesCam, b: BoxesCam, pair_a: np.ndarray, pair_b: np.ndarray) -> np.ndarray:
    """(P,) 3D IoU of the box pairs a[pair_a[k]], b[pair_b[k]].

    :func:`tracker.geometry.iou_3d`'s formula (footprint overlap x height overlap / union of
    volumes, AB3DMOT's IoU3D) evaluated pair by pair instead of as a full matrix per frame.
    Identical boxes give exactly 1 (the devkit's clipper crashes on them, sec. 3).
    """
    # Footprints whose circumscribed circles do not meet cannot overlap.
    radius_a = np.hypot(a.hwl_m[:, 1], a.hwl_m[:, 2])[pair_a] / 2
    radius_b = np.hypot(b.hwl_m[:, 1], b.hwl_m[:, 2])[pair_b] / 2
    xz_a, xz_b = a.xyz_cam_m[pair_a][:, [0, 2]], b.xyz_cam_m[pair_b][:, [0, 2]]
    near = ((xz_a - xz_b) ** 2).sum(axis=1) < (radius_a + radius_b) ** 2
    inter_bev = np.zeros(len(pair_a))
    if near.any():
        inter_bev[near] = convex_intersection_area(bev_corners(a)[pair_a[near]],
                                                   bev_corners(b)[pair_b[near]])
    ya, yb = a.xyz_cam_m[pair_a, 1], b.xyz_cam_m[pair_b, 1]
    top = np.maximum(ya - a.hwl_m[pair_a, 0], yb - b.hwl_m[pair_b, 0])
    bottom = np.minimum(ya, yb)
    inter = inter_bev * np.clip(bottom - top, 0.0, None)
    union = a.volume_m3[pair_a] + b.volume_m3[pair_b] - inter
    iou = np.clip(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0), 0.0, 1.0)
    # The polygon clipping leaves identical boxes an ulp or so below 1; make them exactly 1.
    same = ((a.xyz_cam_m[pair_a] == b.xyz_cam_m[pair_b]).all(axis=1)
            & (a.hwl_m[pair_a] == b.hwl_m[pair_b]).all(axis=1)
            & (a.rotation_y_rad[pair_a] == b.rotation_y_rad[pair_b])
            & (a.volume_m3[pair_a] > 0))
    iou[same] = 1.0
    return iou


def _match(pair_g: np.ndarray, pair_r: np.ndarray, pair_cost: np.ndarray, g_frame: np.ndarray,
           r_frame: np.ndarray, n_frames: int, max_cost: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The devkit's per-frame minimum-cost assignment (sec. 3), as matched pairs.

    A pair is valid when its cost ``1 - IoU <= max_cost``. In a frame where every GT and every
    result has at most one valid pair, the assignment (which first maximises the number of valid
    pairs) is exactly those pairs, so only frames with competing pairs are solved, on the
    devkit's matrix (cost 1e9 for invalid pairs). Returns GT positions, result positions and
    costs, ordered by GT position (frame, then row: the devkit's summation order).
    """
    valid = pair_cost <= max_cost
    vg, vr, vc = pair_g[valid], pair_r[valid], pair_cost[valid]
    crowded_g = np.bincount(vg, minlength=len(g_frame)) > 1
    crowded_r = np.bincount(vr, minlength=len(r_frame)) > 1
    crowded = np.zeros(n_frames, dtype=bool)
    crowded[g_frame[crowded_g]] = True
    crowded[r_frame[crowded_r]] = True
    simple = ~crowded[g_frame[vg]]
    m_g, m_r, m_cost = [vg[simple]], [vr[simple]], [vc[simple]]
    if crowded.any():
        per_g = np.bincount(g_frame, minlength=n_frames)
        per_r = np.bincount(r_frame, minlength=n_frames)
        start_g = np.cumsum(per_g) - per_g
        start_r = np.cumsum(per_r) - per_r
        pair_start = np.searchsorted(pair_g, start_g)   # pairs of a frame are contiguous
        for f in np.flatnonzero(crowded):
            n, m = per_g[f], per_r[f]
            cost = pair_cost[pair_start[f]:pair_start[f] + n * m].reshape(n, m)
            cost = np.where(cost <= max_cost, cost, _MAX_COST)
            rows, cols = linear_sum_assignment(cost)
            keep = cost[rows, cols] < _MAX_COST
            m_g.append(start_g[f] + rows[keep])
            m_r.append(start_r[f] + cols[keep])
            m_cost.append(cost[rows[keep], cols[keep]])
    g, r, c = np.concatenate(m_g), np.concatenate(m_r), np.concatenate(m_cost)
    order = np.argsort(g, kind="stable")
    return g[order].astype(np.int64), r[order].astype(np.int64), c[order]


def _dontcare_covered(r_box: np.ndarray, r_frame: np.ndarray, d_box: np.ndarray,
                      d_frame: np.ndarray, n_frames: int) -> np.ndarray:
    """(R,) bool: some DontCare region of the frame covers more than half of the result box."""
    pair_r, pair_d = _frame_pairs(r_frame, d_frame, n_frames)
    a, d = r_box[pair_r], d_box[pair_d]
    inter = _intersection_2d(a, d)
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        cover = np.where(inter > 0, inter / area, 0.0)
    return np.bincount(pair_r[cover > DONTCARE_COVER], minlength=len(r_box)) > 0


@dataclass(frozen=True)
class _Walk:
    """Trajectory results of one sequence; positions index the frame-sorted GT rows."""

    n_mt: int
    n_pt: int
    n_ml: int
    n_dropped: int
    ids_pos: list[int]
    ids_previous: list[int]
    frag_pos: list[int]


def _walk_trajectories(gt_track_id: np.ndarray, matched_id: np.ndarray, neutral: np.ndarray
                       ) -> _Walk:
    """IDS, FRAG and MT/PT/ML over every GT trajectory, walked exactly as the devkit (sec. 6).

    Args (G = frame-sorted GT rows): ``gt_track_id`` (G,), ``matched_id`` (G,) track id of the
    matched result or -1, ``neutral`` (G,) bool. A trajectory lists the rows of one GT id in
    frame order (frames without that GT are not in it).
    """
    order = np.argsort(gt_track_id, kind="stable")
    bounds = np.flatnonzero(np.diff(gt_track_id[order])) + 1
    ids_all, flags_all, pos_all = (matched_id[order].tolist(), neutral[order].tolist(),
                                   order.tolist())
    n_mt = n_pt = n_ml = n_dropped = 0
    ids_pos: list[int] = []
    ids_previous: list[int] = []
    frag_pos: list[int] = []
    starts = [0, *bounds.tolist()]
    ends = [*bounds.tolist(), len(order)]
    for start, end in zip(starts, ends, strict=True):
        if start == end:
            continue
        ids, flags, pos = ids_all[start:end], flags_all[start:end], pos_all[start:end]
        if all(flags):
            n_dropped += 1
            continue
        if all(i == -1 for i in ids):
            n_ml += 1
            continue
        length = len(ids)
        last = ids[0]                            # taken even when entry 0 is neutral
        tracked = 1 if ids[0] >= 0 else 0
        for f in range(1, length):
            if flags[f]:
                last = -1
                continue
            if last != ids[f] and last != -1 and ids[f] != -1 and ids[f - 1] != -1:
                ids_pos.append(pos[f])
                ids_previous.append(last)
            if (f < length - 1 and ids[f - 1] != ids[f] and last != -1 and ids[f] != -1
                    and ids[f + 1] != -1):
                frag_pos.append(pos[f])
            if ids[f] != -1:
                tracked += 1
                last = ids[f]
        f = length - 1
        if length > 1 and ids[f - 1] != ids[f] and last != -1 and ids[f] != -1 and not flags[f]:
            frag_pos.append(pos[f])
        ratio = tracked / float(length - sum(flags))
        if ratio > 0.8:
            n_mt += 1
        elif ratio < 0.2:
            n_ml += 1
        else:
            n_pt += 1
    return _Walk(n_mt, n_pt, n_ml, n_dropped, ids_pos, ids_previous, frag_pos)
