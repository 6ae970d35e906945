"""The matching table's leave-one-sequence-out (tracker/learn/matching.py): pooled once, the same
thresholds and errors as choosing each threshold on the other sequences' pairs directly."""

from __future__ import annotations

import numpy as np

from tracker.learn.matching import best_threshold, leave_one_out_errors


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
