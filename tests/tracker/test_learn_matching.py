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


def _others_best(scores: dict[str, np.ndarray], positive: dict[str, np.ndarray], name: str
                 ) -> float:
    """The definition: best_threshold of the pairs of every sequence but ``name``."""
    others = [n for n in scores if n != name and len(scores[n])]
    return best_threshold(np.concatenate([scores[n] for n in others]),
                          np.concatenate([positive[n] for n in others]))


def _coarse_sequences(rng, n_seq: int, max_pairs: int, spread: float, slope: float,
                      shifted: bool = False) -> tuple[dict, dict]:
    """Random sequences of coarse scores (rounded to 0-2 decimals: many ties, and values only
    one sequence has), positives likelier at higher scores; ``shifted``: each sequence's
    scores offset by its own random amount."""
    scores, positive = {}, {}
    for i in range(n_seq):
        n = int(rng.integers(0, max_pairs))
        values = np.round(rng.normal(size=n) * spread, int(rng.integers(0, 3)))
        scores[f"{i:04d}"] = values + (rng.normal() if shifted else 0.0)
        positive[f"{i:04d}"] = rng.random(n) < 1 / (1 + np.exp(-slope * values))
    return scores, positive


def _direct(scores: dict[str, np.ndarray], positive: dict[str, np.ndarray]) -> tuple:
    """The definition: per sequence, best_threshold of the others' pairs, then its errors."""
    names = [n for n in scores if len(scores[n])]
    pos_errors = neg_errors = 0
    for name in names:
        same = scores[name] > _others_best(scores, positive, name)
        pos_errors += int((~same & positive[name]).sum())
        neg_errors += int((same & ~positive[name]).sum())
    return pos_errors, neg_errors


def test_pooled_leave_one_out_equals_the_direct_one():
    rng = np.random.default_rng(11)
    for trial in range(30):
        scores, positive = _coarse_sequences(rng, int(rng.integers(2, 9)), 40, 1.0, 3.0)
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
        scores, positive = _coarse_sequences(rng, int(rng.integers(2, 30)), 300, 3.0, 1.0,
                                             shifted=trial % 2 == 1)
        names = [n for n in scores if len(scores[n])]
        if len(names) < 2:
            continue
        got = leave_one_out_thresholds(scores, positive)
        assert list(got) == names
        for name in names:
            assert got[name] == _others_best(scores, positive, name), (trial, name)


def test_one_sequence_with_pairs_cannot_be_left_out():
    with pytest.raises(ValueError, match="at least two sequences"):
        leave_one_out_thresholds({"A": np.array([1.0]), "B": np.zeros(0)},
                                 {"A": np.array([True]), "B": np.zeros(0, bool)})


def test_candidate_pairs_take_world_velocities_into_their_graph_frame(kitti_root):
    """The match net's inputs with a velocity: the same pairs; every link then has a
    prediction, and with one world velocity u for every detection under turning poses its rate
    is |world displacement - u| on the ground plane (rotated the wrong way it is not)."""
    from dataclasses import replace

    from tests.tracker.test_track import _turning_poses
    from tracker.config import TrackerConfig
    from tracker.features import LINK_FEATURE_NAMES, MAX_RATE_MPF
    from tracker.learn.data import load_sequences
    from tracker.learn.matching import candidate_pairs

    [seq] = load_sequences(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car",
                           ["0003"], "Car", None, bev=False, frontal=False)
    poses = _turning_poses(seq.num_frames)
    seq = replace(seq, sensors=replace(seq.sensors, T_world_from_cam=poses))
    gate = TrackerConfig().graph
    u = np.array([0.7, 0.0, -0.4])
    plain = candidate_pairs(seq, gate, bev=False)
    moving = candidate_pairs(seq, gate, bev=False,
                             velocity=np.tile(u, (len(seq.detections), 1)))
    assert len(plain) > 100
    for name in ("src", "dst", "positive"):
        assert np.array_equal(getattr(plain, name), getattr(moving, name))
    column = {n: i for i, n in enumerate(LINK_FEATURE_NAMES)}
    assert (plain.links.features[:, column["no_prediction"]] == 1).all()
    assert (moving.links.features[:, column["no_prediction"]] == 0).all()
    d = seq.detections
    world = np.einsum("nij,nj->ni", poses[d.frame][:, :3, :3], d.xyz_cam_m) + \
        poses[d.frame][:, :3, 3]
    step = world[moving.dst] - world[moving.src]
    expected = np.minimum(np.hypot(step[:, 0] - u[0], step[:, 2] - u[2]), MAX_RATE_MPF)
    np.testing.assert_allclose(moving.links.features[:, column["residual_mpf"]], expected,
                               rtol=1e-5, atol=1e-5)
