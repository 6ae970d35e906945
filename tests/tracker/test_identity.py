"""IDF1 / IDP / IDR: hand-computed cases, and TrackEval's Identity metric where it is installed.

TrackEval (``pip install --no-deps trackeval==1.3.0``) is the reference implementation; the
cross-checks skip without it, saying so.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.tracker.test_hota import _random_case, _trackeval_data
from tracker.kitti import load_tracking_file
from tracker.metrics import EvalConfig, evaluate
from tracker.metrics.hota import similarity_pairs
from tracker.metrics.identity import (
    IdentityCounts,
    evaluate_identity,
    identity_counts,
    identity_from_counts,
)


def test_a_switch_halfway_halves_every_identity_measure():
    """GT 1 over 4 frames; result track 7 covers the first two, track 8 the last two (IoU 1):
    the best one-to-one track match keeps 2 of 4 boxes on each side."""
    gt_id = np.array([1, 1, 1, 1])
    res_id = np.array([7, 7, 8, 8])
    pairs = np.arange(4), np.arange(4), np.ones(4)
    c = identity_counts(gt_id, res_id, *pairs)
    assert (c.idtp, c.idfn, c.idfp) == (2, 2, 2)
    m = identity_from_counts(c)
    assert m.idf1 == m.idp == m.idr == 0.5


def test_similarity_below_the_threshold_is_no_co_occurrence_and_counts_add_up():
    # Frame 0: GT 1 with result 5 at IoU 0.49 (not enough), GT 2 with result 6 at 0.5 (enough);
    # frame 1: result 5 alone (a false positive).
    c = identity_counts(np.array([1, 2]), np.array([5, 6, 5]), np.array([0, 1]),
                        np.array([0, 1]), np.array([0.49, 0.5]))
    assert (c.idtp, c.idfn, c.idfp) == (1, 1, 2)
    m = identity_from_counts(IdentityCounts.combine([c, c]))
    assert (m.idtp, m.idfn, m.idfp) == (2, 2, 4)
    assert m.idf1 == pytest.approx(2 / (2 + 3)) and m.idp == pytest.approx(2 / 6)
    empty = identity_from_counts(identity_counts(np.zeros(0), np.zeros(0), np.zeros(0),
                                                 np.zeros(0), np.zeros(0)))
    assert (empty.idf1, empty.idp, empty.idr) == (0.0, 0.0, 0.0)


def _trackeval_identity():
    pytest.importorskip("trackeval", reason="TrackEval not installed (pip install --no-deps "
                                            "trackeval==1.3.0): no cross-check of IDF1")
    from trackeval.metrics import Identity

    return Identity()


def _compare(mine, ref) -> None:
    assert (mine.idtp, mine.idfn, mine.idfp) == (ref["IDTP"], ref["IDFN"], ref["IDFP"])
    for ours, theirs in (("idf1", "IDF1"), ("idp", "IDP"), ("idr", "IDR")):
        assert getattr(mine, ours) == pytest.approx(ref[theirs], abs=1e-12)


def test_equals_trackeval_on_random_sequences_and_their_combination():
    metric = _trackeval_identity()
    rng = np.random.default_rng(11)
    counts, refs = [], {}
    for k in range(5):
        gf, gi, rf, ri, pg, pr, ps = _random_case(rng)
        ps = np.where(rng.random(len(ps)) < 0.5, ps, 0.5 + 0.5 * ps)   # many above 0.5
        counts.append(identity_counts(gi, ri, pg, pr, ps))
        refs[str(k)] = metric.eval_sequence(_trackeval_data(gf, gi, rf, ri, pg, pr, ps))
        _compare(identity_from_counts(counts[-1]), refs[str(k)])
    _compare(identity_from_counts(IdentityCounts.combine(counts)),
             metric.combine_sequences(refs))


@pytest.mark.parametrize("mode", ["2d", "3d"])
def test_equals_trackeval_on_kitti(kitti_root, mode):
    """KITTI 0005's cars, thinned, shifted and re-labelled every 60 frames as results; both
    score the boxes the devkit's rules keep (evaluate_identity)."""
    metric = _trackeval_identity()
    labels = load_tracking_file(kitti_root / "training" / "label_02" / "0005.txt")
    cars = labels[labels.cls == "Car"]
    keep = np.arange(len(cars)) % 5 != 0
    kept = cars[keep]
    results = kept.replace(track_id=kept.track_id + 1000 * (kept.frame // 60),
                           xyz_cam_m=kept.xyz_cam_m + [0.3, 0.0, 0.4],
                           box2d_px=kept.box2d_px + 6.0, score=np.ones(keep.sum()))
    n = int(labels.frame.max()) + 1
    ev = evaluate({"0005": labels}, {"0005": results}, {"0005": n}, EvalConfig("car", mode))
    mine = evaluate_identity(ev, {"0005": labels}, {"0005": results}).per_sequence["0005"]
    rows = ev.records
    g = labels[np.unique(rows.gt_index[np.isin(rows.kind, ["TP", "FN"])])]
    r = results[np.unique(rows.result_index[np.isin(rows.kind, ["TP", "FP"])])]
    ref = metric.eval_sequence(_trackeval_data(g.frame, g.track_id, r.frame, r.track_id,
                                               *similarity_pairs(g, r, mode)))
    assert 0.3 < mine.idf1 < 0.95                    # switches and misses: not trivial
    _compare(mine, ref)
