"""Identity metrics IDF1, IDP, IDR (Ristani et al., ECCV 2016 workshops), as TrackEval computes
them (``trackeval.metrics.Identity``).

Definitions, per sequence:

- A GT track g and a result track r *co-occur* in a frame when both have a box there with
  similarity (IoU) >= ``threshold`` (0.5: TrackEval's default); ``n(g, r)`` counts those frames.
  Unlike CLEAR MOT, no per-frame one-to-one matching is made first.
- GT tracks and result tracks are then matched one-to-one for the whole sequence so that the
  co-occurrences of the matched pairs add up to the most: IDTP (a minimum-cost bipartite
  assignment: TrackEval's square cost matrix with its dummy rows and columns has the same optimum
  as maximising the matched ``n(g, r)`` on the rectangular matrix, since an unmatched track
  costs its length either way).
- IDFN = GT boxes - IDTP, IDFP = result boxes - IDTP; IDR = IDTP / (IDTP + IDFN),
  IDP = IDTP / (IDTP + IDFP), IDF1 = IDTP / (IDTP + (IDFN + IDFP) / 2) (0 when the denominator
  is 0).

Sequences combine as TrackEval does: IDTP, IDFN and IDFP add up (:class:`IdentityCounts`) and
the ratios are derived once (:func:`identity_from_counts`). Which boxes are scored is the
caller's choice: :func:`evaluate_identity` takes the KITTI devkit's rules from a CLEAR
:class:`~tracker.metrics.clear.Evaluation`, exactly as :func:`tracker.metrics.hota.evaluate_hota`
does (neutral GT and the results the rules ignore are left out). Pure numpy / scipy.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.metrics.hota import similarity_pairs

#: TrackEval's similarity threshold of a co-occurrence.
IDENTITY_THRESHOLD = 0.5


@dataclass(frozen=True)
class IdentityCounts:
    """Additive identity counts (integers): IDTP, IDFN, IDFP."""

    idtp: int
    idfn: int
    idfp: int

    @classmethod
    def combine(cls, parts: Iterable[IdentityCounts]) -> IdentityCounts:
        parts = list(parts)
        return cls(sum(p.idtp for p in parts), sum(p.idfn for p in parts),
                   sum(p.idfp for p in parts))


@dataclass(frozen=True)
class Identity:
    """IDF1, IDP, IDR (fractions) and the counts behind them."""

    idf1: float
    idp: float
    idr: float
    idtp: int
    idfn: int
    idfp: int

    def as_dict(self) -> dict:
        return {"idf1": self.idf1, "idp": self.idp, "idr": self.idr, "idtp": self.idtp,
                "idfn": self.idfn, "idfp": self.idfp}


def identity_from_counts(c: IdentityCounts) -> Identity:
    """The ratios of one sequence's counts, or of several combined."""
    def ratio(num: float, den: float) -> float:
        return float(num / den) if den > 0 else 0.0

    return Identity(idf1=ratio(c.idtp, c.idtp + 0.5 * (c.idfn + c.idfp)),
                    idp=ratio(c.idtp, c.idtp + c.idfp), idr=ratio(c.idtp, c.idtp + c.idfn),
                    idtp=c.idtp, idfn=c.idfn, idfp=c.idfp)


def identity_counts(gt_id: np.ndarray, res_id: np.ndarray, pair_g: np.ndarray,
                    pair_r: np.ndarray, pair_sim: np.ndarray,
                    threshold: float = IDENTITY_THRESHOLD) -> IdentityCounts:
    """Identity counts of one sequence (module docstring).

    Args:
        gt_id: (G,) int, track id of every GT box that is scored; res_id: (R,) of every result
            box.
        pair_g, pair_r, pair_sim: (P,) same-frame (GT row, result row) pairs and their
            similarity (pairs not listed: 0). A track has at most one box per frame.
        threshold: the least similarity of a co-occurrence.
    """
    from scipy.optimize import linear_sum_assignment

    n_g, n_r = len(gt_id), len(res_id)
    if n_g == 0 or n_r == 0:
        return IdentityCounts(0, n_g, n_r)
    g_ids, g_track = np.unique(gt_id, return_inverse=True)
    r_ids, r_track = np.unique(res_id, return_inverse=True)
    hit = np.asarray(pair_sim, np.float64) >= threshold
    pair_g, pair_r = np.asarray(pair_g, np.int64)[hit], np.asarray(pair_r, np.int64)[hit]
    co = np.zeros((len(g_ids), len(r_ids)))
    np.add.at(co, (g_track.reshape(-1)[pair_g], r_track.reshape(-1)[pair_r]), 1.0)
    rows, cols = linear_sum_assignment(co, maximize=True)
    idtp = int(round(co[rows, cols].sum()))
    return IdentityCounts(idtp, n_g - idtp, n_r - idtp)


@dataclass(frozen=True, eq=False)
class IdentityEvaluation:
    """Identity metrics of several sequences: ``total`` and ``per_sequence``
    (:class:`Identity`), the additive ``counts`` per sequence, the similarity ``mode``."""

    mode: str
    total: Identity
    per_sequence: dict[str, Identity]
    counts: dict[str, IdentityCounts]


def evaluate_identity(evaluation, gt: Mapping[str, BoxesCam], results: Mapping[str, BoxesCam],
                      threshold: float = IDENTITY_THRESHOLD) -> IdentityEvaluation:
    """IDF1, IDP, IDR of the boxes a CLEAR evaluation scores, in its mode (2D or 3D IoU).

    ``evaluation``: a :class:`~tracker.metrics.clear.Evaluation` of ``results`` against ``gt``
    (the same BoxesCam per sequence). Scored, as in HOTA: the GT of its TP and FN rows and the
    results of its TP and FP rows.
    """
    records = evaluation.records
    mode = evaluation.config.mode
    counts = {}
    for name in evaluation.per_sequence:
        rows = records[records.sequence == name]
        g = gt[name][np.unique(rows.gt_index[np.isin(rows.kind, ["TP", "FN"])])]
        r = results[name][np.unique(rows.result_index[np.isin(rows.kind, ["TP", "FP"])])]
        pg, pr, sim = similarity_pairs(g, r, mode)
        counts[name] = identity_counts(g.track_id, r.track_id, pg, pr, sim, threshold)
    per_sequence = {name: identity_from_counts(c) for name, c in counts.items()}
    total = identity_from_counts(IdentityCounts.combine(counts.values()))
    return IdentityEvaluation(mode, total, per_sequence, counts)
