"""The matching table's thresholds (tracker.learn.matching): the leave-one-sequence-out pooled
once gives the thresholds and errors of choosing each on the other sequences' pairs directly;
each sequence's own best threshold and the pooled error separate ranking from calibration, on
hand-built scores."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.learn.matching import best_threshold, leave_one_out_errors, leave_one_out_thresholds


def test_a_score_offset_per_sequence_misfires_left_out_but_not_pooled():
    """Two sequences rank their pairs perfectly but on scales 3 apart: each one's threshold,
    chosen on the other, misclassifies it whole; one threshold for both errs on one side only;
    the own thresholds show the offset."""
    scores = {"A": np.array([1.0, 1.2, 0.0, 0.2]), "B": np.array([4.0, 4.2, 3.0, 3.2])}
    positive = {n: np.array([True, True, False, False]) for n in scores}
    r = leave_one_out_errors(scores, positive)
    assert (r.errors, r.positive_errors, r.negative_errors) == (4, 2, 2)
    assert r.thresholds == {"A": pytest.approx(0.6), "B": pytest.approx(3.6)}
    assert r.threshold_spread == (pytest.approx(0.6), pytest.approx(3.6))
    assert r.pooled_errors == 2 and r.pooled_error_rate == 0.25


def test_a_calibrated_method_loses_nothing_left_out():
    rng = np.random.default_rng(0)
    scores, positive = {}, {}
    for name in ("A", "B", "C"):
        truth = rng.random(50) < 0.7
        scores[name] = np.where(truth, rng.uniform(1, 2, 50), rng.uniform(-2, -1, 50))
        positive[name] = truth
    r = leave_one_out_errors(scores, positive)
    assert r.errors == r.pooled_errors == 0
    low, high = r.threshold_spread
    assert -1 <= low <= high <= 1


def test_the_best_threshold_lies_between_the_classes():
    assert best_threshold(np.array([0.0, 1.0, 2.0, 3.0]),
                          np.array([False, False, True, True])) == 1.5
    assert best_threshold(np.array([5.0, 6.0]), np.array([True, True])) == 4.0


def _direct(scores: dict[str, np.ndarray], positive: dict[str, np.ndarray]) -> tuple:
    """The definition: per sequence, best_threshold of the others' pairs, then its errors."""
    names = [n for n in scores if len(scores[n])]
    pos_errors = neg_errors = 0
    for name in names:
        others = [n for n in names if n != name]
        t = best_threshold(np.concatenate([scores[n] for n in others]),
                           np.concatenate([positive[n] for n in others]))
        same = scores[name] > t
        pos_errors += int((~same & positive[name]).sum())
        neg_errors += int((same & ~positive[name]).sum())
    return pos_errors, neg_errors


def test_pooled_leave_one_out_equals_the_direct_one():
    rng = np.random.default_rng(11)
    for trial in range(30):
        n_seq = int(rng.integers(2, 9))
        scores, positive = {}, {}
        for i in range(n_seq):
            n = int(rng.integers(0, 40))
            # Coarse scores: many ties, and values only one sequence has.
            values = np.round(rng.normal(size=n), int(rng.integers(0, 3)))
            scores[f"{i:04d}"] = values
            positive[f"{i:04d}"] = rng.random(n) < 1 / (1 + np.exp(-3 * values))
        if sum(len(v) > 0 for v in scores.values()) < 2:
            continue
        result = leave_one_out_errors(scores, positive)
        assert (result.positive_errors, result.negative_errors) == _direct(scores, positive), \
            trial
        assert result.pairs == sum(len(v) for v in scores.values())


def test_left_out_thresholds_are_the_others_best_to_the_bit():
    """Many sequences over a shared pool of coarse scores (ties, scores only one sequence has,
    ranges longer than a block of tracker.rangemin): each threshold is exactly best_threshold
    of the other sequences' pairs."""
    rng = np.random.default_rng(5)
    for trial in range(12):
        n_seq = int(rng.integers(2, 30))
        scores, positive = {}, {}
        for i in range(n_seq):
            n = int(rng.integers(0, 300))
            values = np.round(rng.normal(size=n) * 3, int(rng.integers(0, 3)))
            scores[f"{i:04d}"] = values + (rng.normal() if trial % 2 else 0.0)
            positive[f"{i:04d}"] = rng.random(n) < 1 / (1 + np.exp(-values))
        names = [n for n in scores if len(scores[n])]
        if len(names) < 2:
            continue
        got = leave_one_out_thresholds(scores, positive)
        assert list(got) == names
        for name in names:
            others = [n for n in names if n != name]
            want = best_threshold(np.concatenate([scores[n] for n in others]),
                                  np.concatenate([positive[n] for n in others]))
            assert got[name] == want, (trial, name)


def test_one_sequence_with_pairs_cannot_be_left_out():
    with pytest.raises(ValueError, match="at least two sequences"):
        leave_one_out_thresholds({"A": np.array([1.0]), "B": np.zeros(0)},
                                 {"A": np.array([True]), "B": np.zeros(0, bool)})
