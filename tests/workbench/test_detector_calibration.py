"""The simulated detector behaves like PointRCNN on KITTI: the detector tables of a rendered
daytime world against PointRCNN's on ``../shared/kitti`` bin by bin, and the measurement and
refit machinery behind them on hand-built scenes.

The comparison (:func:`test_rendered_daytime_world_matches_pointrcnn_bin_by_bin`) measures both
sides with :mod:`workbench.analysis.detector_records` at test time: PointRCNN's Car detections
against the labels of the ten KITTI train sequences, and the detections the generator wrote for
a small world rendered here (one daytime street, 60 frames, seed 7: neither the sample's seed 0
nor the calibration world's seed 11), standardised to KITTI's mix of distances and occlusion
levels. With the detector of generator version 3 (before the calibration) the same world fails
in 32 of its 73 compared bins, by up to 5.3 times the allowed difference: true positives
scored 4-6 points lower (median 5.1 against 9.0, 6.2 against 12.2 at 10-20 m), centre errors
3-4 times PointRCNN's (0.42 m against 0.09 m at 20-30 m), false positives scored down to -3
(PointRCNN's start at -0.85), a sixth of PointRCNN's background false positives per frame
(0.33 against 1.99). The calibrated detector passes all 74 of its bins, the closest at 0.78
of its allowed difference (recall at 40-50 m).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.calib import kitti_reference_calib
from tracker.geometry import iou_bev
from tracker.kitti import load_detections
from workbench.analysis.detector_comparison import BinComparison, Tolerance, compare_tables
from workbench.analysis.detector_records import DETECTION_KINDS, DetectionRecords, measure_sequence
from workbench.analysis.detector_tables import (
    DetectorTables,
    Row,
    composition_weights,
    detector_tables,
    weighted_quantile,
    weighted_rate,
)
from workbench.sim import calibration, detector
from workbench.sim.generate import GenerateConfig, generate

#: The rendered world of the comparison: the daytime street, long enough for about 450 labelled
#: cars (the bins of 30 m and beyond need the second half of the scenario).
WORLD = GenerateConfig(num_sequences=1, num_frames=60, seed=7, lidar_density=0.5)

#: Tolerances of the comparison, per table: |sim - PointRCNN| <= absolute + relative |PointRCNN|
#: + k_se (combined standard error). The statistical term (3 standard errors, the world's own
#: sampling: a 60-frame world has 20-80 cars per bin, standardised to KITTI's mix) is what a new
#: seed may move a bin by; the absolute and relative terms are the model's residuals on the
#: 400-frame calibration world (seed 11), which stay below them there (the largest: recall of
#: cars 40-60 px high +0.03, TP scores at 20-30 m -0.56, centre error at 30-40 m +0.023 m, yaw
#: error at 30-40 m +0.007 rad). Bins with fewer than 20 (effective) objects on either side are
#: not compared; occlusion level 3 is not (KITTI: "unknown", generated labels: fully hidden).
TOLERANCES = {
    "recall_by_distance": Tolerance(0.06, k_se=3.0, min_n=20),
    "recall_by_occlusion": Tolerance(0.06, k_se=3.0, min_n=20, skip=("3",)),
    "recall_by_truncation": Tolerance(0.06, k_se=3.0, min_n=20),
    "recall_by_height": Tolerance(0.06, k_se=3.0, min_n=20),
    # Logit units: PointRCNN's true positives span 3.0-13.2 between q10 and q90.
    "score_tp": Tolerance(0.75, k_se=3.0, min_n=20),
    "score_false": Tolerance(0.5, k_se=3.0, min_n=20),
    "precision_by_score": Tolerance(0.08, k_se=3.0, min_n=20),
    "tp_score_by_distance": Tolerance(1.0, k_se=3.0, min_n=20),
    # Metres and log ratios: a floor and a share of PointRCNN's value.
    "centre_error_by_distance": Tolerance(0.02, relative=0.2, k_se=3.0, min_n=20),
    "centre_error_p90_by_distance": Tolerance(0.04, relative=0.25, k_se=3.0, min_n=20),
    "size_error_by_distance": Tolerance(0.005, relative=0.2, k_se=3.0, min_n=20),
    "yaw_error_by_distance": Tolerance(0.008, relative=0.3, k_se=3.0, min_n=20),
    "yaw_flip_by_distance": Tolerance(0.03, k_se=3.0, min_n=20),
    # Per frame: PointRCNN has 2.0 false positives (1.99 background) and 0.002 duplicates.
    "per_frame": Tolerance(0.3, k_se=3.0, min_n=20),
}


@pytest.fixture(scope="module")
def pointrcnn(kitti_root: Path) -> DetectionRecords:
    return calibration.measure_kitti(kitti_root, "Car")


@pytest.fixture(scope="module")
def daytime_world(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("calibration") / "world", WORLD, progress=False,
                    workers=1)


def compare(reference: DetectionRecords, records: DetectionRecords) -> list[BinComparison]:
    weights, _ = composition_weights(records, reference)
    return compare_tables(detector_tables(reference), detector_tables(records, weights),
                          TOLERANCES)


def test_rendered_daytime_world_matches_pointrcnn_bin_by_bin(pointrcnn, daytime_world) -> None:
    seqs = calibration.load_world(daytime_world)
    assert [s.lighting for s in seqs] == ["day"]
    records = calibration.measure_world(seqs, "Car")
    _, coverage = composition_weights(records, pointrcnn)
    assert coverage > 0.95
    bins = compare(pointrcnn, records)
    compared = [c for c in bins if c.compared]
    # Every table takes part: recall, scores, box errors and false positives.
    assert {c.table for c in compared} == set(TOLERANCES)
    assert len(compared) >= 60
    failed = [f"{c.table} {c.bin}: PointRCNN {c.reference.value:.3f}, sim {c.other.value:.3f}, "
              f"allowed +-{c.allowed:.3f}" for c in compared if not c.ok]
    assert not failed, "\n".join(failed)


def test_the_comparison_fails_for_a_detector_unlike_pointrcnn(pointrcnn, daytime_world) -> None:
    """The same world redrawn with a detector whose boxes are three times noisier and whose true
    positives score 4 points lower fails the comparison in those tables (and only there: its
    recall is PointRCNN-like)."""
    seqs = calibration.load_world(daytime_world)
    car = detector.POINTRCNN_CAR
    unlike = detector.POINTRCNN_LIKE.with_model("Car", replace(
        car, score_near=car.score_near - 4.0, lateral_sigma_m=3 * car.lateral_sigma_m,
        lateral_sigma_per_m=3 * car.lateral_sigma_per_m))
    failed = {c.table for c in compare(pointrcnn, calibration.measure_world(seqs, "Car", unlike))
              if not c.ok}
    assert {"score_tp", "tp_score_by_distance", "centre_error_by_distance"} <= failed
    assert not any(name.startswith("recall") for name in failed)


def test_redetect_gives_the_generators_detections_back(daytime_world) -> None:
    """The refit path (labels + sim_truth + the generator's streams) reproduces the world's own
    detection files, so fitting on redrawn detections fits what the generator writes."""
    seq = calibration.load_world(daytime_world)[0]
    redrawn = calibration.redetect(seq)
    for cls in ("Car", "Pedestrian", "Cyclist"):
        written = load_detections(daytime_world / "detections" / "sim" / cls
                                              / f"{seq.name}.txt")
        mine = redrawn[redrawn.cls == cls]
        assert len(mine) == len(written) > 0
        np.testing.assert_array_equal(mine.frame, written.frame)
        np.testing.assert_allclose(mine.xyz_cam_m, written.xyz_cam_m, atol=1e-3)
        np.testing.assert_allclose(mine.score, written.score, atol=2e-3)


# --------------------------------------------------------------------------- the detector
def _street(n: int = 6) -> BoxesCam:
    """n cars ahead, 8-58 m, alternating lanes (camera frame)."""
    z = np.linspace(8.0, 58.0, n)
    x = np.where(np.arange(n) % 2 == 0, -3.5, 3.5)
    return BoxesCam.create(xyz_cam_m=np.stack([x, np.full(n, 1.65), z], axis=1),
                           hwl_m=np.tile([1.5, 1.7, 4.2], (n, 1)), rotation_y_rad=np.zeros(n),
                           frame=0, track_id=np.arange(n), cls_name="Car",
                           truncation=0.0, occlusion=0)


def _detect(labels: BoxesCam, config: detector.DetectorConfig, seed: int = 5,
            occluded=None) -> tuple[BoxesCam, np.ndarray]:
    n = len(labels)
    P2 = kitti_reference_calib().P2

    def ground(forward_m, left_m):
        return np.stack([-left_m, np.full_like(forward_m, 1.65), forward_m], axis=1)

    return detector.detect_with_conditions(
        0, labels, np.zeros(n) if occluded is None else occluded, np.zeros(n),
        np.full(n, 500), False, 1.0, ground, P2, (1242, 375), np.random.default_rng(seed),
        config)


def test_each_objects_draws_do_not_depend_on_other_outcomes() -> None:
    """A change that makes one object missed (here the third car is labelled a truck, which
    the detector never finds) leaves every other object's box and score and every false
    positive as they were: each object draws a fixed block of numbers, the false positives
    their own stream."""
    labels = _street()
    base, found = _detect(labels, detector.POINTRCNN_LIKE)
    assert found.all()
    truck = labels.replace(cls=np.where(np.arange(len(labels)) == 2, "Truck", labels.cls))
    hidden, found_hidden = _detect(truck, detector.POINTRCNN_LIKE)
    np.testing.assert_array_equal(found_hidden, np.arange(len(labels)) != 2)
    keep = np.arange(len(base)) != 2            # true positives come first, in label order
    assert len(base) > len(labels)              # and false positives after them
    np.testing.assert_array_equal(hidden.xyz_cam_m, base.xyz_cam_m[keep])
    np.testing.assert_array_equal(hidden.score, base.score[keep])
    np.testing.assert_array_equal(hidden.cls, base.cls[keep])


def test_scores_fall_with_distance_and_stay_in_pointrcnns_range() -> None:
    """Near cars score about PointRCNN's 12-13, far ones a few points; every score lies in
    [-0.85, 16.5], PointRCNN's released range."""
    d = np.array([15.0, 35.0, 45.0, 70.0])
    mean, _ = detector.score_mean_sd(d, np.zeros(4), np.zeros(4), np.zeros(4), "Car")
    assert 12.0 < mean[0] < 13.5 and 1.0 < mean[3] < 3.5
    assert np.all(np.diff(mean) < 0)
    u = np.linspace(0.0, 1.0, 101)
    s = detector.truncated_normal(np.full(101, -3.0), np.full(101, 2.0), u)
    assert s.min() >= detector.SCORE_MIN and s.max() <= detector.SCORE_MAX
    assert np.all(np.diff(s) >= 0)


def test_false_positives_are_not_drawn_on_labelled_objects() -> None:
    """PointRCNN's NMS leaves one box per object, so no false box overlaps a label."""
    labels = _street(12)
    many = detector.POINTRCNN_LIKE.with_model("Car", replace(
        detector.POINTRCNN_CAR, false_positives_per_frame=200.0, base=-20.0))
    dets, found = _detect(labels, many)
    assert not found.any() and len(dets) > 100
    assert not (iou_bev(dets, labels) > 0).any()


# --------------------------------------------------------------------------- the measurement
def _boxes(xyz, box2d, cls="Car", track_id=-1, score=-1.0, hwl=(1.5, 1.7, 4.2), frame=0,
           occlusion=0):
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    n = len(xyz)
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile(hwl, (n, 1)), rotation_y_rad=np.zeros(n),
                           frame=frame, track_id=track_id, cls_name=cls, score=score,
                           box2d_px=np.asarray(box2d, float).reshape(-1, 4),
                           truncation=0.0, occlusion=occlusion)


def test_measure_sequence_sorts_detections_into_kinds() -> None:
    """One frame, hand-built: cars A (10 m) and B (30 m, occluded 1), a van, a DontCare region.
    Detections: A's box 0.2 m off (TP), a second box on A (duplicate), B's 3D box with an image
    box that misses B's (mislocalised), the van's (neutral), one in the DontCare region, one on
    empty ground (background)."""
    labels = BoxesCam.concatenate([
        _boxes([[0.0, 1.6, 10.0], [4.0, 1.6, 30.0]], [[500, 150, 700, 250], [800, 170, 850, 200]],
               track_id=[1, 2], occlusion=[0, 1]),
        _boxes([[-4.0, 1.6, 20.0]], [[300, 160, 400, 220]], cls="Van", track_id=3),
        BoxesCam.create(xyz_cam_m=[[-1000.0, -1000.0, -1000.0]], hwl_m=[[-1.0, -1.0, -1.0]],
                        rotation_y_rad=[-10.0], cls_name="DontCare", box2d_px=[[0, 0, 100, 100]]),
    ])
    dets = _boxes([[0.2, 1.6, 10.0], [0.6, 1.6, 10.5], [4.0, 1.6, 30.0], [-4.0, 1.6, 20.0],
                   [-20.0, 1.6, 40.0], [20.0, 1.6, 60.0]],
                  [[505, 150, 705, 250], [530, 150, 720, 250], [700, 100, 760, 160],
                   [300, 160, 400, 220], [10, 10, 60, 60], [1100, 170, 1130, 190]],
                  score=[9.0, 2.0, 1.0, 8.0, 0.5, -0.5])
    rec = measure_sequence(labels, dets, 1, kitti_reference_calib().P2)
    kinds = [DETECTION_KINDS[k] for k in rec.det_kind]
    assert kinds == ["tp", "duplicate", "mislocalised", "neutral", "dontcare", "background"]
    np.testing.assert_array_equal(rec.gt_detected, [True, False])      # A and B (no van)
    np.testing.assert_allclose(rec.gt_centre_error_m[0], 0.2)
    np.testing.assert_allclose(rec.gt_lateral_error_m[0], -0.2)        # to the ray's right
    np.testing.assert_allclose(rec.gt_depth_error_m[0], 0.0, atol=1e-12)
    assert rec.gt_score[0] == 9.0 and np.isnan(rec.gt_score[1])
    np.testing.assert_array_equal(rec.det_gt, [0, -1, -1, -1, -1, -1])
    tables = detector_tables(rec)
    per_frame = {r.bin: r.value for r in tables.table("per_frame")}
    assert per_frame == {"false_positives": 3.0, "duplicates": 1.0, "mislocalised": 1.0,
                         "background": 1.0}


def test_weighted_statistics_equal_repeated_items() -> None:
    """A weight of 2 counts an item twice: rates and quantiles as if it were repeated."""
    values, hits = np.array([1.0, 2.0, 3.0, 10.0]), np.array([1.0, 0.0, 0.0, 1.0])
    w = np.array([2.0, 1.0, 1.0, 1.0])
    repeated = np.array([1.0, 1.0, 2.0, 3.0, 10.0])
    assert weighted_rate(hits, w)[1] == pytest.approx(3 / 5)
    assert weighted_quantile(values, w, 0.5)[1] == pytest.approx(
        weighted_quantile(repeated, np.ones(5), 0.5)[1])
    n, p, se = weighted_rate(np.ones(4), np.ones(4))
    assert (n, p) == (4, 1.0) and se == pytest.approx(0.125)     # floored: never exact


def test_composition_weights_give_the_references_mix() -> None:
    """Weighted, the records' objects per frame in each distance x occlusion cell are the
    reference's, and a cell the records lack lowers the coverage."""
    def records(distance, occlusion, n_frames):
        n = len(distance)
        nan = np.full(n, np.nan)
        return DetectionRecords(
            np.asarray(distance, float), np.asarray(occlusion), np.zeros(n), np.full(n, 50.0),
            np.ones(n, bool), nan, nan, nan, nan, nan, nan, np.zeros(n, bool),
            np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), n_frames)

    ref = records([15, 15, 15, 35, 75], [0, 0, 0, 2, 0], 10)
    sim = records([12, 35, 35, 36], [0, 2, 2, 2], 2)
    w, coverage = composition_weights(sim, ref)
    np.testing.assert_allclose(w, [3 / 10 / (1 / 2), 1 / 10 / (3 / 2), 1 / 10 / (3 / 2),
                                   1 / 10 / (3 / 2)])
    assert coverage == pytest.approx(4 / 5)


def test_compare_tables_judges_each_bin_by_its_tolerance() -> None:
    ref = DetectorTables((Row("t", "a", 100, 0.5, 0.01), Row("t", "b", 100, 0.5, 0.01),
                          Row("t", "c", 5, 0.5, 0.01)))
    other = DetectorTables((Row("t", "a", 100, 0.56, 0.01), Row("t", "b", 100, 0.62, 0.01),
                            Row("t", "c", 100, 0.9, 0.01)))
    bins = compare_tables(ref, other, {"t": Tolerance(0.05, k_se=1.0, min_n=10)})
    assert [(c.bin, c.compared, c.ok) for c in bins] == [
        ("a", True, True), ("b", True, False), ("c", False, True)]
    assert bins[0].allowed == pytest.approx(0.05 + np.hypot(0.01, 0.01))
