"""The paper's matching table: the match net against classic affinities on the same pairs.

**Candidate pairs** (one definition, printed with its counts): in every sequence, every pair of
*true* detections (matched to a label of the class, :mod:`tracker.association`; detections
matched to a neutral-class label do not count) in consecutive frames t, t + 1 that the
tracker's graph gate admits (:func:`tracker.graph.build_graph` with ``max_gap = 1`` and the
model's gate, ego-motion compensated where poses exist). A pair is *positive* when both
detections are matched to the same label id.

**Methods**: each gives a score per pair, higher meaning "same object":

- ``match_net``: theta_link of the learned match net on the inputs the tracker's final pass
  gives it: the link features with each detection's velocity from the first pass's tracks
  (:meth:`tracker.tracking.Tracker.first_pass_velocities`, the run's model and settings;
  :func:`tracker.learn.data.first_pass_velocity`). Without them (``velocity`` None: ``python -m
  tracker.evaluate_matching --velocity none``) the net sees what it sees in the first pass
  only, no prediction and the raw displacement per frame, and its best threshold then moves
  with each sequence's relative speeds (docs/experiments.md#calibration-of-the-match-net-
  across-sequences: on held-out train-split sequences 2.67 % errors against 1.12 %);
- ``iou_2d``: 2D image-box IoU;
- ``box_size``: minus the relative size difference of the two image boxes,
  -(|w_a - w_b| / (w_a + w_b) + |h_a - h_b| / (h_a + h_b));
- ``centre_distance``: minus the ground-plane distance of the box centres, metres;
- where images exist: ``appearance_cosine`` (cosine similarity of the mean-centred 64 x 64
  crops' pixels), and on 8 x 8 x 8-bin RGB histograms of the crops ``histogram_correlation``,
  ``bhattacharyya`` and ``chi_square`` (OpenCV ``compareHist``; the two distances negated).

**Error**: every method predicts "same" when its score exceeds a threshold. The threshold used
on a sequence is the one with the fewest errors on the *other* sequences' pairs
(leave-one-sequence-out), so no method is tuned on what it is scored on; the match net must
also not have been trained on the sequence it scores (a cross-validation folder gives every
sequence its own fold's model). Reported: errors / pairs overall, on positives and on
negatives.

**Calibration** (where a method's scores mean the same on every sequence): each sequence's own
best threshold (``thresholds``; their spread, in the method's units, is what a threshold chosen
on other sequences has to bridge) and ``pooled_errors``, the errors of one threshold chosen on
all pairs together (a ranking that no per-sequence offset disturbs). A method that ranks well
but whose best threshold moves between sequences has few pooled errors and many
leave-one-sequence-out ones.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from tracker.features import link_features
from tracker.geometry import pairwise_iou_2d
from tracker.graph import DetectionGraph, GraphConfig, build_graph, velocity_in_graph
from tracker.learn.data import LabelledSequence
from tracker.nets.inputs import DetectionInputs, LinkInputs, link_inputs
from tracker.rangemin import range_argmin

APPEARANCE = ("appearance_cosine", "histogram_correlation", "bhattacharyya", "chi_square")


@dataclass(frozen=True, eq=False)
class CandidatePairs:
    """Candidate pairs of one sequence (module docstring); P rows.

    src, dst: (P,) rows in the sequence's detections; positive: (P,) bool; graph: the gated
    graph over the sequence's true detections (its links are the pairs, in order); detections /
    links: the match net's inputs.
    """

    sequence: str
    src: np.ndarray
    dst: np.ndarray
    positive: np.ndarray
    graph: DetectionGraph
    detections: DetectionInputs
    links: LinkInputs

    def __len__(self) -> int:
        return len(self.src)


def candidate_pairs(seq: LabelledSequence, gate: GraphConfig, bev: bool = True,
                    velocity: np.ndarray | None = None) -> CandidatePairs:
    """The candidate pairs of ``seq`` under ``gate`` (its max_gap is set to 1); ``bev`` False:
    no BEV pair cells in the links' inputs (a match net without the BEV branch); ``velocity``:
    (N, 3) per detection of ``seq``, in the world frame of its poses (the camera's without),
    NaN where unknown (:func:`tracker.learn.data.first_pass_velocity`), for the links'
    inputs; None: no prediction. The pairs are the same either way."""
    rows = np.flatnonzero((seq.gt_id >= 0) & ~seq.neutral)
    poses = seq.sensors.T_world_from_cam
    graph = build_graph(seq.detections[rows], replace(gate, max_gap=1), poses)
    src, dst = rows[graph.link_src], rows[graph.link_dst]
    v = None
    if velocity is not None:
        # rows are frame-sorted: the graph's order
        v = velocity_in_graph(np.asarray(velocity, np.float64)[rows], poses,
                              graph.reference_frame)
    return CandidatePairs(
        sequence=seq.name, src=src, dst=dst, positive=seq.gt_id[src] == seq.gt_id[dst],
        graph=graph, detections=seq.inputs.take(rows),
        links=link_inputs(graph, link_features(graph, v), poses, bev))


def classic_scores(seq: LabelledSequence, pairs: CandidatePairs) -> dict[str, np.ndarray]:
    """Scores of the classic affinities (module docstring); appearance ones with images."""
    boxes = seq.detections
    a, b = boxes.box2d_px[pairs.src], boxes.box2d_px[pairs.dst]
    wa, ha = a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]
    wb, hb = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        size = -(np.abs(wa - wb) / np.maximum(wa + wb, 1e-9)
                 + np.abs(ha - hb) / np.maximum(ha + hb, 1e-9))
    ref = pairs.graph.boxes_ref.xyz_cam_m
    g = pairs.graph
    distance = np.hypot(ref[g.link_dst, 0] - ref[g.link_src, 0],
                        ref[g.link_dst, 2] - ref[g.link_src, 2])
    out = {"iou_2d": pairwise_iou_2d(a, b), "box_size": size, "centre_distance": -distance}
    crops = seq.inputs.crops
    if crops is not None:
        out.update(appearance_scores(crops[pairs.src], crops[pairs.dst]))
    return out


def appearance_scores(crops_a: np.ndarray, crops_b: np.ndarray) -> dict[str, np.ndarray]:
    """Appearance affinities of crop pairs ((P, 3, S, S) uint8 each)."""
    import cv2

    fa = crops_a.reshape(len(crops_a), -1).astype(np.float64)
    fb = crops_b.reshape(len(crops_b), -1).astype(np.float64)
    fa -= fa.mean(axis=1, keepdims=True)
    fb -= fb.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(fa, axis=1) * np.linalg.norm(fb, axis=1)
    cosine = np.where(norm > 0, (fa * fb).sum(axis=1) / np.maximum(norm, 1e-12), 0.0)
    ha, hb = _histograms(crops_a), _histograms(crops_b)
    methods = {"histogram_correlation": (cv2.HISTCMP_CORREL, 1.0),
               "bhattacharyya": (cv2.HISTCMP_BHATTACHARYYA, -1.0),
               "chi_square": (cv2.HISTCMP_CHISQR, -1.0)}
    out = {"appearance_cosine": cosine}
    for name, (method, sign) in methods.items():
        out[name] = sign * np.array([cv2.compareHist(x, y, method)
                                     for x, y in zip(ha, hb, strict=True)])
    return out


def _histograms(crops: np.ndarray, bins: int = 8) -> np.ndarray:
    """(P, bins^3) float32 RGB histograms summing to 1 (all-zero crops: a zero histogram)."""
    pixels = crops.reshape(len(crops), 3, -1) // (256 // bins)
    index = (pixels[:, 0] * bins + pixels[:, 1]) * bins + pixels[:, 2]
    out = np.zeros((len(crops), bins ** 3), np.float32)
    for i, row in enumerate(index):
        out[i] = np.bincount(row, minlength=bins ** 3)
    sums = out.sum(axis=1, keepdims=True)
    return np.where(sums > 0, out / np.maximum(sums, 1), 0).astype(np.float32)


# ----------------------------------------------------------------------------- thresholds
def best_threshold(scores: np.ndarray, positive: np.ndarray) -> float:
    """The threshold t (predict "same" when score > t) with the fewest errors on these pairs;
    midway between two distinct scores (or outside all of them)."""
    if len(scores) == 0:
        return 0.0
    values, inverse = np.unique(scores, return_inverse=True)
    pos = np.bincount(inverse, weights=positive.astype(float), minlength=len(values))
    neg = np.bincount(inverse, weights=(~positive).astype(float), minlength=len(values))
    return _threshold_of_counts(values, pos, neg)


def _threshold_of_counts(values: np.ndarray, pos: np.ndarray, neg: np.ndarray) -> float:
    """:func:`best_threshold` from the distinct scores (sorted) and the positive and negative
    pairs at each (integer counts as floats; values without pairs are left out first)."""
    keep = (pos + neg) > 0
    values, pos, neg = values[keep], pos[keep], neg[keep]
    if len(values) == 0:
        return 0.0
    # Split k: values[:k] predicted different, values[k:] same (k = 0 .. len(values)).
    errors = np.concatenate([[0.0], np.cumsum(pos)]) + \
        np.concatenate([[neg.sum()], neg.sum() - np.cumsum(neg)])
    k = int(np.argmin(errors))
    if k == 0:
        return float(values[0]) - 1.0
    if k == len(values):
        return float(values[-1]) + 1.0
    return float((values[k - 1] + values[k]) / 2)


@dataclass(frozen=True)
class MatchingResult:
    """Summed leave-one-sequence-out errors of one method."""

    errors: int
    positive_errors: int
    negative_errors: int
    pairs: int
    positives: int
    thresholds: dict[str, float] = field(default_factory=dict)
    pooled_errors: int = 0
    #: Per sequence, (errors, pairs) at the threshold chosen on the others.
    sequence_errors: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def threshold_spread(self) -> tuple[float, float]:
        """(lowest, highest) of the sequences' own best thresholds (NaN without any)."""
        values = list(self.thresholds.values())
        return (min(values), max(values)) if values else (float("nan"), float("nan"))

    @property
    def pooled_error_rate(self) -> float:
        return self.pooled_errors / self.pairs if self.pairs else float("nan")

    @property
    def error_rate(self) -> float:
        return self.errors / self.pairs if self.pairs else float("nan")

    @property
    def positive_error_rate(self) -> float:
        return self.positive_errors / self.positives if self.positives else float("nan")

    @property
    def negative_error_rate(self) -> float:
        negatives = self.pairs - self.positives
        return self.negative_errors / negatives if negatives else float("nan")


def leave_one_out_errors(scores: dict[str, np.ndarray], positive: dict[str, np.ndarray]
                         ) -> MatchingResult:
    """Each sequence scored with the threshold that is best on the other sequences
    (:func:`leave_one_out_thresholds`)."""
    names = [n for n in scores if len(scores[n])]
    pos_errors = neg_errors = pairs = positives = 0
    chosen = leave_one_out_thresholds({n: scores[n] for n in names},
                                      {n: positive[n] for n in names})
    per_sequence = {}
    for name in names:
        truth = positive[name]
        same = scores[name] > chosen[name]
        pos, neg = int((~same & truth).sum()), int((same & ~truth).sum())
        per_sequence[name] = (pos + neg, len(truth))
        pos_errors += pos
        neg_errors += neg
        pairs += len(truth)
        positives += int(truth.sum())
    thresholds = {n: best_threshold(scores[n], positive[n]) for n in names}
    pooled = 0
    if names:       # one threshold for all pairs: the pooled counts' best
        truth_all = np.concatenate([positive[n] for n in names])
        every = np.concatenate([scores[n] for n in names])
        pooled = int(((every > best_threshold(every, truth_all)) != truth_all).sum())
    return MatchingResult(pos_errors + neg_errors, pos_errors, neg_errors, pairs, positives,
                          thresholds, pooled, per_sequence)


def leave_one_out_thresholds(scores: dict[str, np.ndarray], positive: dict[str, np.ndarray]
                             ) -> dict[str, float]:
    """Sequence -> :func:`best_threshold` of the *other* sequences' pairs, for every sequence
    with pairs (ValueError when only one has any), without sorting or scanning the others'
    pairs once per sequence.

    Over the pooled distinct scores (sorted once), a split j (scores below position j
    predicted different) makes E(j) errors on all pairs, and a sequence's own pairs make
    e(j) of them, a step function that changes only at the sequence's own scores; the others'
    errors are E(j) - e(j). Between two of its own scores e is constant, so the others' best
    split there is the leftmost minimum of E over that range of positions
    (:func:`tracker.rangemin.range_argmin`, all ranges of all sequences at once). Ties go to
    the leftmost split, as in :func:`best_threshold`, and a score only the sequence itself has
    is left out when the threshold is placed midway between the others' neighbouring scores:
    the same thresholds, to the bit. Time about O(P log P) for P pairs in all (a scan per
    sequence: O(S x P) for S sequences)."""
    names = [n for n in scores if len(scores[n])]
    if len(names) == 1:
        raise ValueError("the matching evaluation needs pairs in at least two sequences "
                         "(thresholds are chosen on the other sequences)")
    if not names:
        return {}
    values, inverse = np.unique(np.concatenate([scores[n] for n in names]), return_inverse=True)
    inverse = inverse.reshape(-1)
    truth_all = np.concatenate([positive[n] for n in names]).astype(bool)
    pos = np.bincount(inverse, weights=truth_all, minlength=len(values))
    neg = np.bincount(inverse, weights=~truth_all, minlength=len(values))
    # E(j), j = 0 .. U: positives below the split plus negatives at or above it.
    errors = np.concatenate([[0.0], np.cumsum(pos)]) + \
        (neg.sum() - np.concatenate([[0.0], np.cumsum(neg)]))
    # Each sequence's distinct scores (sorted by sequence, then score) and its counts at each.
    sizes = np.array([len(scores[n]) for n in names])
    u = len(values)
    keys, where = np.unique(np.repeat(np.arange(len(names)), sizes) * (u + 1) + inverse,
                            return_inverse=True)
    where = where.reshape(-1)
    own_pos = np.bincount(where, weights=truth_all, minlength=len(keys))
    own_neg = np.bincount(where, weights=~truth_all, minlength=len(keys))
    own_seq, at = np.divmod(keys, u + 1)
    first = np.searchsorted(own_seq, np.arange(len(names) + 1))     # rows of each sequence
    # Sequence s's ranges of splits between its own scores u_1 < .. < u_m: [0, u_1],
    # [u_1 + 1, u_2], .., [u_m + 1, U], laid out from row first[s] + s.
    n_ranges = len(keys) + len(names)
    range_seq = np.repeat(np.arange(len(names)), np.diff(first) + 1)
    lo, hi = np.zeros(n_ranges, np.int64), np.full(n_ranges, u, np.int64)
    row = np.arange(len(keys)) + own_seq
    hi[row], lo[row + 1] = at, at + 1
    best = range_argmin(errors, lo, hi)
    # e on each range: the sequence's positives below it plus its negatives from it on.
    cum_pos = np.concatenate([[0.0], np.cumsum(own_pos)])
    cum_neg = np.concatenate([[0.0], np.cumsum(own_neg)])
    below = np.arange(n_ranges) - range_seq                 # own rows below the range, + first
    e = cum_pos[below] - cum_pos[first[range_seq]] + cum_neg[first[range_seq + 1]] - \
        cum_neg[below]
    others = errors[best] - e
    # The leftmost range reaching the sequence's minimum, and its leftmost split.
    starts = first[:-1] + np.arange(len(names))
    reached = np.flatnonzero(others == np.minimum.reduceat(others, starts)[range_seq])
    _, leftmost = np.unique(range_seq[reached], return_index=True)
    split = best[reached[leftmost]]
    # Scores no other sequence has are left out where the threshold is placed.
    alone = (pos[at] + neg[at]) == (own_pos + own_neg)
    ends = np.searchsorted(own_seq[alone], np.arange(len(names) + 1))
    left_out = at[alone]
    return {name: _threshold_at_split(values, int(split[i]), left_out[ends[i]:ends[i + 1]])
            for i, name in enumerate(names)}


def _threshold_at_split(values: np.ndarray, j: int, left_out: np.ndarray) -> float:
    """:func:`_threshold_of_counts`' threshold for split ``j`` of ``values`` (scores below
    position j predicted different) when the positions ``left_out`` (sorted) have no pairs:
    midway between the nearest kept scores below and from j on, or 1 beyond the kept ones."""
    def kept(i: int, step: int) -> int | None:
        k = int(np.searchsorted(left_out, i))
        if step < 0:
            k = int(np.searchsorted(left_out, i, side="right")) - 1
        while 0 <= i < len(values) and 0 <= k < len(left_out) and left_out[k] == i:
            i, k = i + step, k + step
        return i if 0 <= i < len(values) else None

    below, above = kept(j - 1, -1), kept(j, 1)
    if below is None and above is None:
        return 0.0
    if below is None:
        return float(values[above]) - 1.0
    if above is None:
        return float(values[below]) + 1.0
    return float((values[below] + values[above]) / 2)


def sequence_scores(seq: LabelledSequence, gate: GraphConfig,
                    net_scores: Callable[[LabelledSequence, CandidatePairs], np.ndarray] | None
                    = None, bev: bool = True, velocity: np.ndarray | None = None
                    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One sequence's part of the table: (method -> (P,) scores, (P,) positive) of its
    candidate pairs under ``gate`` (``net_scores`` as :func:`matching_table`; ``bev`` and
    ``velocity``, the match net's, as :func:`candidate_pairs`)."""
    pairs = candidate_pairs(seq, gate, bev, velocity)
    scores = classic_scores(seq, pairs)
    if net_scores is not None:
        scores = {"match_net": net_scores(seq, pairs), **scores}
    return scores, pairs.positive


def true_detections(seq: LabelledSequence) -> int:
    """The detections of ``seq`` that candidate pairs are made of (module docstring)."""
    return int(((seq.gt_id >= 0) & ~seq.neutral).sum())


def table_from_scores(scores: dict[str, dict[str, np.ndarray]], positive: dict[str, np.ndarray],
                      with_images: bool, n_true_detections: int
                      ) -> tuple[dict[str, MatchingResult], dict[str, int]]:
    """({method: result}, counts) from every sequence's part (:func:`sequence_scores`):
    ``scores`` sequence -> method -> (P,), ``positive`` sequence -> (P,), in the sequences'
    order; appearance methods only ``with_images`` (every sequence has images)."""
    by_method: dict[str, dict[str, np.ndarray]] = {}
    for name, methods in scores.items():
        for method, values in methods.items():
            by_method.setdefault(method, {})[name] = values
    table = {m: leave_one_out_errors(v, positive) for m, v in by_method.items()
             if with_images or m not in APPEARANCE}
    n_pos = sum(int(p.sum()) for p in positive.values())
    n_all = sum(len(p) for p in positive.values())
    counts = {"sequences": len(positive), "pairs": n_all, "positives": n_pos,
              "negatives": n_all - n_pos, "true_detections": n_true_detections}
    return table, counts


def matching_table(sequences: list[LabelledSequence], gate: GraphConfig,
                   net_scores: Callable[[LabelledSequence, CandidatePairs], np.ndarray] | None
                   = None, velocity: Callable[[LabelledSequence], np.ndarray] | None = None
                   ) -> tuple[dict[str, MatchingResult], dict[str, int]]:
    """({method: result}, counts) over ``sequences`` (module docstring).

    ``net_scores(seq, pairs)``: the match net's scores of a sequence's pairs (None: classic
    methods only); ``velocity(seq)``: the (N, 3) velocities of its inputs
    (:func:`tracker.learn.data.first_pass_velocity` with the model that scores it; None: no
    prediction).
    Appearance methods are included when every sequence has images. The same as
    :func:`table_from_scores` of every sequence's :func:`sequence_scores` (the report merges
    those one sequence at a time).
    """
    scores, positive = {}, {}
    for seq in sequences:
        v = velocity(seq) if velocity is not None and net_scores is not None else None
        scores[seq.name], positive[seq.name] = sequence_scores(seq, gate, net_scores,
                                                               velocity=v)
    return table_from_scores(scores, positive,
                             all(s.inputs.crops is not None for s in sequences),
                             sum(true_detections(s) for s in sequences))


def net_pair_scores(net, pairs: CandidatePairs) -> np.ndarray:
    """(P,) theta_link of the match net on the pairs (``net``: a TrackingNet)."""
    import torch

    from tracker.nets import TorchDetections, TorchLinks

    if len(pairs) == 0:
        return np.zeros(0)
    with torch.inference_mode():
        theta, _ = net.match(TorchDetections.of(pairs.detections), TorchLinks.of(pairs.links))
    return theta.double().numpy()
