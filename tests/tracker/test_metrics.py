"""Devkit-exact CLEAR MOT: hand-computed scenarios, perturbations, a literal devkit transcription
as oracle on random scenes, the real train split (shared/notes/kitti-eval.md sec. 10), the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.errors import DataError
from tracker.geometry import iou_2d, iou_3d, pairwise_iou_2d, pairwise_iou_3d
from tracker.kitti import load_tracking_file, write_results, write_seqmap, write_tracking_file
from tracker.metrics import (
    KINDS,
    ClearMot,
    EvalConfig,
    Evaluation,
    MotCounts,
    clear_mot,
    evaluate,
    evaluate_dirs,
)
from tracker.sequence import Sequence

REPO = Path(__file__).resolve().parents[2]
KITTI = REPO.parent / "shared" / "kitti"
TRAIN_SEQS = ("0000", "0002", "0003", "0004", "0005", "0007", "0009", "0011", "0017", "0020")
BOX = (100.0, 100.0, 200.0, 200.0)       # 100 x 100 px, well above the 25 px height rule
FAR_BOX = (600.0, 100.0, 700.0, 200.0)   # overlaps nothing near BOX


def make_boxes(frame, track_id, box2d, cls="Car", truncation=0.0, occlusion=0,
               xyz=None, hwl=(1.5, 1.8, 4.0), rotation_y=0.0, score=1.0) -> BoxesCam:
    """Boxes from per-row lists (scalars broadcast). 3D defaults: a car 10 m ahead per 2D box."""
    frame = np.atleast_1d(np.asarray(frame, np.int64))
    n = len(frame)
    box2d = np.asarray(box2d, np.float64).reshape(-1, 4)
    if len(box2d) == 1 and n > 1:
        box2d = np.repeat(box2d, n, axis=0)
    if xyz is None:
        xyz = np.stack([box2d[:, 0] / 10.0, np.full(n, 1.6), np.full(n, 10.0)], axis=1)
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if len(xyz) == 1 and n > 1:
        xyz = np.repeat(xyz, n, axis=0)
    hwl = np.asarray(hwl, np.float64).reshape(-1, 3)
    if len(hwl) == 1:
        hwl = np.repeat(hwl, n, axis=0)
    # A scalar class is broadcast here: BoxesCam.create broadcasts a scalar str as '<U1'.
    cls = [cls] * n if isinstance(cls, str) else cls
    return BoxesCam.create(frame=frame, track_id=track_id, cls_name=cls, truncation=truncation,
                           occlusion=occlusion, box2d_px=box2d, xyz_cam_m=xyz, hwl_m=hwl,
                           rotation_y_rad=rotation_y, score=score)


def run(gt: BoxesCam, results: BoxesCam, num_frames: int, **config) -> Evaluation:
    return evaluate({"s": gt}, {"s": results}, {"s": num_frames}, EvalConfig(**config))


def empty() -> BoxesCam:
    return BoxesCam.empty()


# ------------------------------------------------------------------------ trajectory table
def scenario_from_ids(text: str) -> tuple[BoxesCam, BoxesCam, int]:
    """One GT car (id 0) at BOX; per token: ``k`` matched by track k, ``-`` missed, ``[k]`` /
    ``[-]`` the same with the GT truncated (neutral), ``.`` GT absent in that frame."""
    gt_rows, res_rows = [], []
    tokens = text.split()
    for frame, token in enumerate(tokens):
        if token == ".":
            continue
        flagged = token.startswith("[")
        token = token.strip("[]")
        gt_rows.append((frame, 1.0 if flagged else 0.0))
        if token != "-":
            res_rows.append((frame, int(token)))
    gt = make_boxes([f for f, _ in gt_rows], 0, BOX, truncation=[t for _, t in gt_rows])
    results = (make_boxes([f for f, _ in res_rows], [k for _, k in res_rows], BOX)
               if res_rows else empty())
    return gt, results, len(tokens)


# Every row of the table of kitti-eval.md sec. 6, plus ML and the dropped trajectory.
TABLE = [
    ("1 2 2 2", 1, 1, "MT"), ("1 2 1 2", 3, 3, "MT"),
    ("1 - 1 1", 0, 1, "PT"), ("1 - 2 2", 0, 1, "PT"),
    ("1 - 1 -", 0, 0, "PT"), ("1 - 1", 0, 1, "PT"),
    ("- - 1", 0, 1, "PT"), ("- 1 1", 0, 0, "PT"),
    ("1 1 - -", 0, 0, "PT"), ("1 1 1 1 -", 0, 0, "PT"),
    ("1 - - - -", 0, 0, "PT"), ("1 [1] 2 2", 0, 0, "MT"),
    ("[1] 2", 1, 1, "MT"), ("[1] 1 1 - 1", 0, 1, "MT"),
    ("1 1 1 - 1", 0, 1, "PT"), ("1 1 . 2", 1, 1, "MT"),
    ("- - -", 0, 0, "ML"), ("1 - - - - -", 0, 0, "ML"), ("[-] [1]", 0, 0, None),
]


@pytest.mark.parametrize(("ids", "n_ids", "n_frag", "klass"), TABLE)
def test_trajectory_table(ids: str, n_ids: int, n_frag: int, klass: str | None) -> None:
    gt, results, n = scenario_from_ids(ids)
    total = run(gt, results, n).total
    assert (total.ids, total.frag) == (n_ids, n_frag)
    assert (total.n_mt, total.n_pt, total.n_ml) == (
        int(klass == "MT"), int(klass == "PT"), int(klass == "ML"))
    assert total.n_trajectories == (0 if klass is None else 1)
    assert total.n_trajectories_ignored == (1 if klass is None else 0)
    tokens = [t for t in ids.split() if t != "."]
    assert total.fn == sum(t == "-" for t in tokens)
    assert total.tp == sum(t.strip("[]") != "-" for t in tokens)
    assert total.tp_ignored == sum(t.startswith("[") and t != "[-]" for t in tokens)
    assert total.fp == 0


def test_ids_and_frag_records_carry_frames_and_ids() -> None:
    gt, results, n = scenario_from_ids("1 2 1 -")
    records = run(gt, results, n).records
    ids = records.of_kind("IDS")
    assert ids.frame.tolist() == [1, 2]
    assert ids.track_id.tolist() == [2, 1]
    assert ids.previous_track_id.tolist() == [1, 2]
    assert ids.gt_id.tolist() == [0, 0]
    # FRAG at frame 1 only: at frame 2 the next entry is a miss.
    assert records.of_kind("FRAG").frame.tolist() == [1]
    assert records.of_kind("FN").frame.tolist() == [3]


# --------------------------------------------------------------------- per-frame accounting
def test_iou_threshold_edge_exactly_half_matches() -> None:
    gt = make_boxes(0, 0, (0, 0, 100, 100))
    half = run(gt, make_boxes(0, 1, (0, 0, 100, 50)), 1).total          # IoU 0.5
    assert (half.tp, half.fp, half.fn) == (1, 0, 0)
    assert half.motp == 0.5
    below = run(gt, make_boxes(0, 1, (0, 0, 100, 49.99)), 1).total      # IoU 0.4999
    assert (below.tp, below.fp, below.fn) == (0, 1, 1)
    assert below.mota == -1.0


def test_extra_frame_n_counts_fp_and_later_frames_are_skipped() -> None:
    gt = make_boxes([0, 1, 2], 0, BOX)
    results = make_boxes([0, 1, 2, 3, 4], [1, 1, 1, 2, 3], BOX)   # N = 3: frame 3 is the extra
    total = run(gt, results, 3).total
    assert (total.tp, total.fp, total.fn, total.n_frames) == (3, 1, 0, 4)
    assert total.far == 1 / 4
    assert total.mota == 1 - 1 / 3
    assert total.modp == 1.0      # the extra frame has no TP: it counts 1


def test_neutral_ground_truth_is_never_fn_and_its_matches_are_ignored_tp() -> None:
    # Frame 0: van, occluded (3), truncated (1) and a fractional truncation 0.5 (read as level 0
    # by the devkit's int(float(text))): all missed. Frame 1: the same four, all matched.
    boxes = [(0, 0, 100, 100), (200, 0, 300, 100), (400, 0, 500, 100), (600, 0, 700, 100)]
    kw = dict(cls=["Van", "Car", "Car", "Car"], occlusion=[0, 3, 0, 0],
              truncation=[0, 0, 1, 0.5])
    gt = BoxesCam.concatenate([make_boxes([0] * 4, [0, 1, 2, 3], boxes, **kw),
                               make_boxes([1] * 4, [0, 1, 2, 3], boxes, **kw)])
    results = make_boxes([1] * 4, [5, 6, 7, 8], boxes)
    total = run(gt, results, 2).total
    assert (total.fn, total.fn_ignored) == (1, 3)
    assert (total.tp, total.tp_ignored, total.fp) == (4, 3, 0)
    assert total.n_gt == 2
    assert total.recall == 4 / 5          # TP_all / (TP_all + FN): neutral TPs count
    assert total.n_trajectories == 1 and total.n_trajectories_ignored == 3


def test_ground_truth_is_not_filtered_by_height() -> None:
    gt = make_boxes(0, 0, (0, 0, 100, 20))
    total = run(gt, empty(), 1).total
    assert (total.fn, total.n_gt) == (1, 1)


def test_unmatched_result_ignore_rules() -> None:
    gt = make_boxes(0, 0, BOX)
    dontcare = make_boxes(0, -1, (449, 0, 600, 100), cls="DontCare")
    gt = BoxesCam.concatenate([gt, dontcare])
    results = make_boxes(
        [0] * 6, [1, 2, 3, 4, 5, 6],
        [BOX,                    # matched TP, typed Van: a normal TP
         (600, 300, 700, 325),   # 25 px high: ignored
         (600, 300, 700, 325.01),  # 25.01 px high: FP
         (400, 0, 500, 100),     # DontCare covers 51 %: ignored
         (350, 0, 450, 100),     # DontCare covers 1 %: FP
         (800, 0, 900, 100)],    # typed Van, unmatched: ignored
        cls=["Van", "Car", "Car", "Car", "Car", "Van"])
    ev = run(gt, results, 1)
    assert (ev.total.tp, ev.total.fp, ev.total.fp_ignored, ev.total.fn) == (1, 2, 3, 0)
    assert sorted(ev.records.of_kind("FP").track_id.tolist()) == [3, 5]
    assert sorted(ev.records.of_kind("FP_IGNORED").track_id.tolist()) == [2, 4, 6]


def test_dontcare_cover_of_exactly_half_is_not_ignored() -> None:
    gt = make_boxes(0, -1, (50, 0, 200, 100), cls="DontCare")
    results = make_boxes(0, 1, (0, 0, 100, 100))
    assert run(gt, results, 1).total.fp == 1


def test_pedestrian_class_loading() -> None:
    # KITTI's sitting person is spelled "Person": never loaded, so a box on it is a plain FP.
    gt = make_boxes([0, 0], [0, 1], [(0, 0, 100, 100), (200, 0, 300, 100)],
                    cls=["Person", "Person_sitting"])
    results = make_boxes([0, 0, 0], [1, 2, 3], [(0, 0, 100, 100), (600, 0, 700, 100),
                                                 (800, 0, 900, 100)],
                         cls=["Pedestrian", "Person_sitting", "Car"])
    total = run(gt, results, 1, cls="pedestrian").total
    assert (total.fp, total.fp_ignored, total.fn, total.fn_ignored, total.n_gt) == (1, 1, 0, 1, 0)


def test_cyclist_has_no_neutral_class_and_ignores_other_types() -> None:
    gt = make_boxes([0, 0], [0, 1], [(0, 0, 100, 100), (200, 0, 300, 100)],
                    cls=["Cyclist", "Van"])
    results = make_boxes([0, 0], [1, 2], [(0, 0, 100, 100), (200, 0, 300, 100)],
                         cls=["Cyclist", "Van"])
    total = run(gt, results, 1, cls="cyclist").total
    assert (total.tp, total.tp_ignored, total.fp, total.fn, total.n_gt) == (1, 0, 0, 0, 1)


def test_track_id_minus_one_rows_are_dropped() -> None:
    gt = make_boxes([0, 0], [0, -1], [BOX, FAR_BOX])
    results = make_boxes([0, 0], [-1, 4], [BOX, FAR_BOX])
    total = run(gt, results, 1).total
    assert (total.tp, total.fp, total.fn, total.n_gt) == (0, 1, 1, 1)


def test_matching_maximises_the_number_of_valid_pairs() -> None:
    gt = make_boxes([0, 0], [0, 1], [(0, 0, 100, 100), (40, 0, 140, 100)])
    # r1 overlaps A best (0.818) but also B (7/13); r2 overlaps only A (7/13). A greedy match
    # r1-A leaves r2 unmatched; the assignment takes r1-B and r2-A.
    results = make_boxes([0, 0], [1, 2], [(10, 0, 110, 100), (-30, 0, 70, 100)])
    ev = run(gt, results, 1)
    assert (ev.total.tp, ev.total.fp, ev.total.fn) == (2, 0, 0)
    tp = ev.records.of_kind("TP")
    assert dict(zip(tp.gt_id.tolist(), tp.track_id.tolist(), strict=True)) == {0: 2, 1: 1}
    assert ev.total.motp == pytest.approx(7 / 13, abs=1e-15)


def test_motp_sums_pairs_and_modp_averages_frames() -> None:
    gt = make_boxes([0, 0, 0, 1], [0, 1, 2, 0],
                    [(0, 0, 100, 100), (200, 0, 300, 100), (400, 0, 500, 100), (0, 0, 100, 100)],
                    cls=["Car", "Car", "Van", "Car"])
    results = make_boxes([0, 0, 0, 1], [1, 2, 3, 1],
                         [(0, 0, 100, 100), (200, 0, 300, 60), (400, 0, 500, 50),
                          (0, 0, 100, 80)])
    total = run(gt, results, 2).total
    assert (total.tp, total.tp_ignored) == (4, 1)
    assert total.motp == pytest.approx((1.0 + 0.6 + 0.5 + 0.8) / 4, abs=1e-15)
    # MODP: frame 0 mean of non-neutral TPs (1, 0.6), frame 1 0.8, extra frame 2 counts 1.
    assert total.modp == pytest.approx((0.8 + 0.8 + 1.0) / 3, abs=1e-15)


def test_mota_is_not_clipped() -> None:
    gt = make_boxes(0, 0, BOX)
    results = make_boxes([0, 0, 0], [1, 2, 3], [FAR_BOX, (800, 0, 900, 100), (0, 300, 90, 370)])
    total = run(gt, results, 1).total
    assert (total.fp, total.fn) == (3, 1)
    assert total.mota == -3.0 and total.moda == -3.0
    assert total.motp == float("inf")         # no TP: the official devkit's inf
    assert (total.precision, total.recall, total.f1) == (0.0, 0.0, 0.0)


def test_motal_uses_log10_of_ids() -> None:
    gt, results, n = scenario_from_ids("1 2 1 2 1 2 1 2 1 2 1")   # 10 switches
    total = run(gt, results, n).total
    assert total.ids == 10
    assert total.motal == pytest.approx(1 - 1 / 11)
    assert total.mota == pytest.approx(1 - 10 / 11)


# -------------------------------------------------------------------------------- validation
def test_duplicated_frame_track_id_in_results_is_refused() -> None:
    gt = make_boxes(0, 0, BOX)
    results = make_boxes([0, 0], [7, 7], [BOX, FAR_BOX])
    with pytest.raises(DataError, match="track id 7 in frame 0"):
        run(gt, results, 1)
    # Only the loaded class counts: a duplicate among pedestrians does not refuse cars.
    results = make_boxes([0, 0, 0], [7, 8, 8], [BOX, FAR_BOX, FAR_BOX],
                         cls=["Car", "Pedestrian", "Pedestrian"])
    assert run(gt, results, 1).total.tp == 1


def test_sequence_without_results_is_all_fn() -> None:
    gt = make_boxes([0, 1, 2, 3], 0, BOX)
    total = run(gt, empty(), 4).total
    assert (total.tp, total.fp, total.fn, total.n_gt, total.n_ml) == (0, 0, 4, 4, 1)
    assert total.mota == 0.0


def test_empty_sequence_does_not_crash() -> None:
    ev = run(empty(), empty(), 0)
    assert ev.total.n_frames == 1       # N + 1 with N = 0
    assert ev.total.mota == float("-inf") and ev.total.motp == float("inf")
    assert (ev.total.tp, ev.total.fp, ev.total.fn, ev.total.n_trajectories) == (0, 0, 0, 0)
    assert len(ev.records) == 0


def test_frames_outside_the_sequence_are_errors() -> None:
    with pytest.raises(DataError, match="ground truth has frame 5"):
        run(make_boxes(5, 0, BOX), empty(), 3)
    with pytest.raises(DataError, match="results has frame -1"):
        run(make_boxes(0, 0, BOX), make_boxes(-1, 0, BOX), 3)


def test_mismatched_sequence_names_are_errors() -> None:
    gt = make_boxes(0, 0, BOX)
    with pytest.raises(DataError, match="no results"):
        evaluate({"a": gt}, {}, {"a": 1})
    with pytest.raises(DataError, match="without ground truth"):
        evaluate({"a": gt}, {"a": gt, "b": gt}, {"a": 1})
    with pytest.raises(DataError, match="number of frames"):
        evaluate({"a": gt}, {"a": gt}, {})


def test_config_validation() -> None:
    assert EvalConfig().threshold == 0.5 and EvalConfig(mode="3d").threshold == 0.25
    assert EvalConfig(mode="3d", iou_threshold=0.7).threshold == 0.7
    for bad in (dict(cls="truck"), dict(mode="bev"), dict(iou_threshold=0.0)):
        with pytest.raises(ValueError):
            EvalConfig(**bad)


# ---------------------------------------------------------------------- combining sequences
def test_total_comes_from_summed_counts_not_averages() -> None:
    gt_a, res_a, n_a = scenario_from_ids("1 1 1 1 1 1 1 1")
    gt_b, res_b, n_b = scenario_from_ids("1 - 2")
    ev = evaluate({"a": gt_a, "b": gt_b}, {"a": res_a, "b": res_b}, {"a": n_a, "b": n_b})
    a, b, total = ev.per_sequence["a"], ev.per_sequence["b"], ev.total
    assert (a.mota, b.mota) == (1.0, pytest.approx(2 / 3))
    assert (total.tp, total.fn, total.n_gt, total.frag) == (10, 1, 11, 1)
    assert total.mota == pytest.approx(1 - 1 / 11)
    assert total.mota != pytest.approx((a.mota + b.mota) / 2)
    assert total.n_frames == (n_a + 1) + (n_b + 1)
    assert total == clear_mot(MotCounts.combine([ev.counts["a"], ev.counts["b"]]))


# --------------------------------------------------------------------------------- records
def test_records_rows_frames_and_indices() -> None:
    gt = make_boxes([0, 1, 2, 2], [3, 3, 3, 4], [BOX, BOX, BOX, FAR_BOX])
    # Frame 0: TP (track 10). Frame 1: track 11 takes over (IDS, FRAG) and track 12 is an FP.
    # Frame 2: GT 3 is missed (FN), GT 4 matched by track 13.
    results = make_boxes([0, 1, 1, 2], [10, 11, 12, 13], [BOX, BOX, (800, 0, 900, 100),
                                                          FAR_BOX])
    ev = run(gt, results, 3)
    rec = ev.records
    assert set(rec.kind.tolist()) <= set(KINDS)
    ids = rec.of_kind("IDS")
    assert (ids.frame.tolist(), ids.gt_id.tolist(), ids.track_id.tolist(),
            ids.previous_track_id.tolist()) == ([1], [3], [11], [10])
    fp = rec.of_kind("FP")
    assert (fp.frame.tolist(), fp.track_id.tolist(), fp.gt_id.tolist()) == ([1], [12], [-1])
    assert fp.result_index.tolist() == [2] and fp.gt_index.tolist() == [-1]
    fn = rec.of_kind("FN")
    assert (fn.frame.tolist(), fn.gt_id.tolist(), fn.gt_index.tolist()) == ([2], [3], [2])
    assert fn.iou.tolist() == [0.0]          # nothing near the missed GT
    # No FRAG at frame 1: the next entry (frame 2) is a miss, and the last entry is unmatched.
    assert rec.in_frame("s", 1).kind.tolist() == ["TP", "FP", "IDS"]
    assert len(rec.of_kind("FRAG")) == 0
    tp = rec.of_kind("TP")
    assert (gt.track_id[tp.gt_index] == tp.gt_id).all()
    assert (results.track_id[tp.result_index] == tp.track_id).all()
    assert np.allclose(tp.distance_m, gt.distance_m[tp.gt_index])
    assert len(rec.of_kind("FP", "FN")) == 2
    with pytest.raises(ValueError, match="unknown record kind"):
        rec.of_kind("TPS")


def test_fp_record_iou_tells_near_misses() -> None:
    gt = make_boxes(0, 0, (0, 0, 100, 100))
    ev = run(gt, make_boxes(0, 1, (0, 0, 100, 40)), 1)     # IoU 0.4: FP and FN
    assert ev.records.of_kind("FP").iou.tolist() == [pytest.approx(0.4)]
    assert ev.records.of_kind("FN").iou.tolist() == [pytest.approx(0.4)]


# ---------------------------------------------------------------------------- perturbations
def synthetic_world(rng: np.random.Generator, n_objects: int = 6, n_frames: int = 40
                    ) -> BoxesCam:
    """Cars in separate image lanes (60 px apart, 50 px high, 80 px wide) and 3D lanes (5 m
    apart in x), each visible over a random frame interval: no two objects ever overlap."""
    parts = []
    for k in range(n_objects):
        start = int(rng.integers(0, n_frames // 3))
        end = int(rng.integers(2 * n_frames // 3, n_frames + 1))
        frames = np.arange(start, end)
        x1 = 50.0 + 8.0 * frames + rng.uniform(0, 100)
        box2d = np.stack([x1, np.full(len(frames), 10.0 + 60 * k), x1 + 80,
                          np.full(len(frames), 60.0 + 60 * k)], axis=1)
        xyz = np.stack([np.full(len(frames), 5.0 * k), np.full(len(frames), 1.6),
                        10.0 + 0.5 * frames], axis=1)
        parts.append(make_boxes(frames, k, box2d, xyz=xyz))
    return BoxesCam.concatenate(parts)


@pytest.fixture
def world() -> BoxesCam:
    return synthetic_world(np.random.default_rng(7))


def test_gt_as_results_is_perfect(world: BoxesCam) -> None:
    total = run(world, world, 40).total
    assert (total.mota, total.motp, total.ids, total.frag, total.fp, total.fn) == (
        1.0, 1.0, 0, 0, 0, 0)
    assert total.tp == total.n_gt == len(world)
    assert total.n_mt == total.n_trajectories == 6


def test_dropping_boxes_raises_fn_and_lowers_mota(world: BoxesCam) -> None:
    rng = np.random.default_rng(1)
    order = rng.permutation(len(world))
    previous = 1.0
    for n_drop in (5, 20, 60):
        keep = np.ones(len(world), dtype=bool)
        keep[order[:n_drop]] = False
        total = run(world, world[keep], 40).total
        assert (total.fn, total.fp, total.ids) == (n_drop, 0, 0)
        assert total.mota == pytest.approx(1 - n_drop / len(world))
        assert total.mota < previous
        previous = total.mota


def test_swapping_ids_mid_track_counts_switches(world: BoxesCam) -> None:
    t0 = 20                              # objects 0 and 1 are both visible at 19 and 20
    swap = (world.frame >= t0) & np.isin(world.track_id, [0, 1])
    swapped = world.replace(track_id=np.where(swap, 1 - world.track_id, world.track_id))
    ev = run(world, swapped, 40)
    assert (ev.total.ids, ev.total.frag, ev.total.fp, ev.total.fn) == (2, 2, 0, 0)
    assert ev.total.mota == pytest.approx(1 - 2 / len(world))
    switches = ev.records.of_kind("IDS")
    assert switches.frame.tolist() == [t0, t0]
    assert sorted(zip(switches.gt_id.tolist(), switches.previous_track_id.tolist(),
                      switches.track_id.tolist(), strict=True)) == [(0, 0, 1), (1, 1, 0)]


def test_shifting_boxes_lowers_motp_then_breaks_matches(world: BoxesCam) -> None:
    previous = 1.01
    for dx in (0.0, 5.0, 10.0, 20.0, 26.0):
        box2d = world.box2d_px + np.array([dx, 0, dx, 0])
        total = run(world, world.replace(box2d_px=box2d), 40).total
        assert total.motp == pytest.approx((80 - dx) / (80 + dx))     # same-height boxes
        assert total.motp < previous and total.tp == len(world)
        previous = total.motp
    shifted = world.replace(box2d_px=world.box2d_px + np.array([27.0, 0, 27.0, 0]))
    total = run(world, shifted, 40).total         # IoU 53/107 < 0.5: nothing matches
    assert (total.tp, total.fp, total.fn) == (0, len(world), len(world))


# --------------------------------------------------------------------------------------- 3D
@pytest.mark.parametrize("threshold", [0.25, 0.5, 0.7])
def test_3d_gt_as_results_is_perfect(world: BoxesCam, threshold: float) -> None:
    total = run(world, world, 40, mode="3d", iou_threshold=threshold).total
    assert (total.mota, total.ids, total.fp, total.fn) == (1.0, 0, 0, 0)
    assert total.motp == 1.0


def test_3d_threshold_on_a_shifted_box() -> None:
    gt = make_boxes(0, 0, BOX, xyz=(0.0, 1.6, 10.0))
    # Shifted 1 m along its length (l = 4): IoU3D = 3 / 5 (the 2D boxes stay identical).
    res = make_boxes(0, 1, BOX, xyz=(1.0, 1.6, 10.0))
    assert run(gt, res, 1, mode="3d").total.motp == pytest.approx(0.6)
    assert run(gt, res, 1, mode="3d", iou_threshold=0.5).total.tp == 1
    assert run(gt, res, 1, mode="3d", iou_threshold=0.7).total.tp == 0


def test_3d_ignore_rules_use_the_2d_boxes() -> None:
    gt = make_boxes(0, 0, BOX, xyz=(0.0, 1.6, 10.0))
    far = make_boxes(0, 1, (0, 0, 0, 0), xyz=(30.0, 1.6, 40.0))   # 2D box zeroed: height 0
    total = run(gt, far, 1, mode="3d").total
    assert (total.fp, total.fp_ignored, total.fn) == (0, 1, 1)


def test_pair_ious_equal_the_geometry_matrices() -> None:
    rng = np.random.default_rng(3)
    n = 40
    box2d = np.sort(rng.uniform(0, 200, (n, 2, 2)), axis=1).transpose(0, 2, 1).reshape(n, 4)
    box2d = box2d[:, [0, 1, 2, 3]]
    a, b = box2d[: n // 2], box2d[n // 2:]
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    pairs = pairwise_iou_2d(a[ia.ravel()], b[ib.ravel()])
    assert np.array_equal(pairs, iou_2d(a, b).ravel())
    boxes = make_boxes(np.zeros(n), np.arange(n), box2d,
                       xyz=np.c_[rng.uniform(-3, 3, n), rng.uniform(0, 1, n),
                                 rng.uniform(5, 11, n)],
                       hwl=rng.uniform(1, 4, (n, 3)), rotation_y=rng.uniform(-np.pi, np.pi, n))
    a3, b3 = boxes[: n // 2], boxes[n // 2:]
    pairs3 = pairwise_iou_3d(a3, b3, ia.ravel(), ib.ravel())
    matrix = iou_3d(a3, b3).ravel()
    assert (matrix > 0).sum() > 10
    assert np.allclose(pairs3, matrix, rtol=0, atol=1e-12)
    assert np.array_equal(pairwise_iou_3d(a3, a3, np.arange(n // 2), np.arange(n // 2)),
                          np.ones(n // 2))


# ------------------------------------------------------------------------ devkit as an oracle
def devkit_reference(gt: BoxesCam, res: BoxesCam, num_frames: int, cls: str) -> dict:
    """A literal, loop-by-loop transcription of the devkit's compute3rdPartyMetrics for one
    sequence (scipy's assignment on every frame's full matrix instead of Munkres)."""
    from scipy.optimize import linear_sum_assignment

    loaded = {"car": ("car", "van"), "pedestrian": ("pedestrian", "person_sitting"),
              "cyclist": ("cyclist",)}[cls] + ("dontcare",)
    n_frames = num_frames + 1

    def load(boxes: BoxesCam) -> list[list[dict]]:
        frames: list[list[dict]] = [[] for _ in range(n_frames)]
        for i in range(len(boxes)):
            kind = str(boxes.cls[i]).lower()
            if not any(s in kind for s in loaded):
                continue
            if boxes.track_id[i] == -1 and kind != "dontcare":
                continue
            if boxes.frame[i] < n_frames:
                x1, y1, x2, y2 = (float(v) for v in boxes.box2d_px[i])
                frames[boxes.frame[i]].append(dict(
                    id=int(boxes.track_id[i]), type=kind, trunc=int(boxes.truncation[i]),
                    occ=int(boxes.occlusion[i]), x1=x1, y1=y1, x2=x2, y2=y2))
        return frames

    def overlap(a: dict, b: dict, criterion: str = "union") -> float:
        w = min(a["x2"], b["x2"]) - max(a["x1"], b["x1"])
        h = min(a["y2"], b["y2"]) - max(a["y1"], b["y1"])
        if w <= 0.0 or h <= 0.0:
            return 0.0
        inter = w * h
        aarea = (a["x2"] - a["x1"]) * (a["y2"] - a["y1"])
        barea = (b["x2"] - b["x1"]) * (b["y2"] - b["y1"])
        return inter / float(aarea + barea - inter) if criterion == "union" else inter / aarea

    def neutral(gg: dict) -> bool:
        return (gg["occ"] > 2 or gg["trunc"] > 0 or (cls == "car" and gg["type"] == "van")
                or (cls == "pedestrian" and gg["type"] == "person_sitting"))

    all_gt, tracker = load(gt), load(res)
    out = defaultdict(int)
    total_cost, modp_t = 0, []
    trajectories, ignored = defaultdict(list), defaultdict(list)
    for f in range(n_frames):
        g = [x for x in all_gt[f] if x["type"] != "dontcare"]
        dc = [x for x in all_gt[f] if x["type"] == "dontcare"]
        t = tracker[f]
        out["n_gt"] += len(g)
        cost_matrix = []
        for gg in g:
            row = []
            for tt in t:
                c = 1 - overlap(tt, gg)
                row.append(c if c <= 0.5 else 1e9)
            cost_matrix.append(row)
            trajectories[gg["id"]].append(-1)
            ignored[gg["id"]].append(False)
        assoc = []
        if g and t:
            rows, cols = linear_sum_assignment(np.array(cost_matrix))
            assoc = list(zip(rows.tolist(), cols.tolist(), strict=True))
        tmptp, tmpc, tmpcs = 0, 0, [0] * len(g)
        tracker_of, valid = [-1] * len(g), [False] * len(t)
        for row, col in assoc:
            c = cost_matrix[row][col]
            if c < 1e9:
                tracker_of[row] = t[col]["id"]
                valid[col] = True
                total_cost += 1 - c
                tmpc += 1 - c
                tmpcs[row] = 1 - c
                trajectories[g[row]["id"]][-1] = t[col]["id"]
                out["tp"] += 1
                tmptp += 1
            else:
                out["fn"] += 1
        nignoredtracker = 0
        for j, tt in enumerate(t):
            if ((cls == "car" and tt["type"] == "van")
                    or (cls == "pedestrian" and tt["type"] == "person_sitting")
                    or abs(tt["y1"] - tt["y2"]) <= 25) and not valid[j]:
                nignoredtracker += 1
                continue
            for d in dc:
                if overlap(tt, d, "a") > 0.5 and not valid[j]:
                    nignoredtracker += 1
                    break
        ignoredfn = nignoredtp = 0
        for gi, gg in enumerate(g):
            if neutral(gg):
                ignored[gg["id"]][-1] = True
                if tracker_of[gi] < 0:
                    ignoredfn += 1
                else:
                    nignoredtp += 1
                    tmpc -= tmpcs[gi]
        tmptp -= nignoredtp
        out["tp_ignored"] += nignoredtp
        out["n_gt"] -= ignoredfn + nignoredtp
        out["fn"] += len(g) - len(assoc) - ignoredfn
        out["fp"] += len(t) - tmptp - nignoredtracker - nignoredtp
        modp_t.append(tmpc / float(tmptp) if tmptp != 0 else 1)
    for g, ign in zip(trajectories.values(), ignored.values(), strict=True):
        if all(ign):
            continue
        if all(x == -1 for x in g):
            out["n_ml"] += 1
            continue
        last_id, tracked = g[0], 1 if g[0] >= 0 else 0
        for f in range(1, len(g)):
            if ign[f]:
                last_id = -1
                continue
            if last_id != g[f] and last_id != -1 and g[f] != -1 and g[f - 1] != -1:
                out["ids"] += 1
            if (f < len(g) - 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1
                    and g[f + 1] != -1):
                out["frag"] += 1
            if g[f] != -1:
                tracked += 1
                last_id = g[f]
        f = len(g) - 1
        if len(g) > 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and not ign[f]:
            out["frag"] += 1
        ratio = tracked / float(len(g) - sum(ign))
        out["n_mt" if ratio > 0.8 else "n_ml" if ratio < 0.2 else "n_pt"] += 1
    out["motp"] = total_cost / float(out["tp"]) if out["tp"] else float("inf")
    out["modp"] = sum(modp_t) / float(n_frames)
    return dict(out)


def random_scene(rng: np.random.Generator, n_frames: int) -> tuple[BoxesCam, BoxesCam]:
    """Crowded random frames: overlapping GT of mixed types and flags, jittered and swapped
    results, spurious small / Van / DontCare-covered boxes."""
    gt_parts, res_parts = [], []
    for f in range(n_frames):
        k = int(rng.integers(0, 7))
        ids = rng.choice(12, size=k, replace=False)
        x1 = 60.0 * (ids % 6) + rng.normal(0, 8, k)
        y1 = 40.0 * (ids // 6) + rng.normal(0, 5, k)
        box = np.c_[x1, y1, x1 + rng.uniform(60, 110, k), y1 + rng.uniform(20, 90, k)]
        cls = rng.choice(["Car", "Car", "Car", "Van", "Pedestrian"], size=k)
        gt_parts.append(make_boxes(np.full(k, f), ids, box, cls=cls,
                                   truncation=rng.choice([0, 0, 0, 1, 2], size=k),
                                   occlusion=rng.choice([0, 1, 2, 3], size=k)))
        n_dc = int(rng.integers(0, 3))
        dc_x = rng.uniform(0, 400, n_dc)
        gt_parts.append(make_boxes(np.full(n_dc, f), -1, np.c_[dc_x, np.zeros(n_dc),
                                                               dc_x + 80, np.full(n_dc, 90)],
                                   cls="DontCare"))
        seen = rng.random(k) < 0.8
        jitter = rng.normal(0, 12, (k, 4))
        track = ids + 100 * (rng.random(k) < 0.15)
        res_parts.append(make_boxes(np.full(seen.sum(), f), track[seen], (box + jitter)[seen],
                                    cls=rng.choice(["Car", "Van"], size=int(seen.sum()))))
        n_fp = int(rng.integers(0, 4))
        fp_x = rng.uniform(0, 400, n_fp)
        res_parts.append(make_boxes(np.full(n_fp, f), 1000 + np.arange(n_fp),
                                    np.c_[fp_x, np.full(n_fp, 10.0), fp_x + 70,
                                          10.0 + rng.uniform(15, 80, n_fp)],
                                    cls=rng.choice(["Car", "Van", "Pedestrian"], size=n_fp)))
    return BoxesCam.concatenate(gt_parts), BoxesCam.concatenate(res_parts)


@pytest.mark.parametrize("seed", range(25))
def test_matches_a_literal_devkit_transcription(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gt, res = random_scene(rng, n_frames=30)
    for cls in ("car", "pedestrian"):
        expected = devkit_reference(gt, res, 30, cls)
        ev = run(gt, res, 30, cls=cls)
        total, records = ev.total, ev.records
        for kind, count in (("TP", total.tp - total.tp_ignored), ("FP", total.fp),
                            ("FP_IGNORED", total.fp_ignored), ("FN", total.fn),
                            ("IDS", total.ids), ("FRAG", total.frag)):
            assert len(records.of_kind(kind)) == count, kind
        assert (np.diff(records.frame) >= 0).all()
        for field in ("tp", "tp_ignored", "fp", "fn", "ids", "frag", "n_gt", "n_mt", "n_pt",
                      "n_ml"):
            assert getattr(total, field) == expected.get(field, 0), field
        assert total.motp == expected["motp"]           # bit-exact, not approximate
        assert total.modp == expected["modp"]


# ------------------------------------------------------------------------ real train split
@pytest.fixture(scope="module")
def kitti() -> Path:
    if not (KITTI / "training" / "label_02").is_dir():
        pytest.skip(f"real KITTI data not found at {KITTI}")
    return KITTI


def write_gt_as_results(kitti: Path, out: Path, keep_classes: tuple[str, ...] | None = None
                        ) -> Path:
    """Every non-DontCare label line (or only ``keep_classes``) as a result file with a score."""
    out.mkdir(parents=True, exist_ok=True)
    for name in TRAIN_SEQS:
        labels = load_tracking_file(kitti / "training" / "label_02" / f"{name}.txt")
        keep = (labels.cls != "DontCare") if keep_classes is None else np.isin(labels.cls,
                                                                               keep_classes)
        rows = labels[keep]
        write_results(out / f"{name}.txt", rows.replace(score=np.ones(len(rows))))
    return out


@pytest.fixture(scope="module")
def gt_results(kitti: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_gt_as_results(kitti, tmp_path_factory.mktemp("gt_as_results"))


@pytest.mark.parametrize(("cls", "tp_all", "tp_ignored", "n_gt"), [
    ("car", 19751, 4060, 15691), ("pedestrian", 1346, 24, 1322), ("cyclist", 529, 18, 511)])
def test_real_gt_as_results(kitti: Path, gt_results: Path, cls: str, tp_all: int,
                            tp_ignored: int, n_gt: int) -> None:
    ev = evaluate_dirs(kitti, gt_results, None, EvalConfig(cls=cls))
    t = ev.total
    assert (t.tp, t.tp_ignored, t.n_gt) == (tp_all, tp_ignored, n_gt)
    assert (t.mota, t.motp, t.ids, t.frag, t.fp, t.fn, t.mt) == (1.0, 1.0, 0, 0, 0, 0, 1.0)
    assert t.n_frames == 4110
    assert list(ev.per_sequence) == list(TRAIN_SEQS)
    if cls == "car":
        assert (t.n_trajectories, t.n_trajectories + t.n_trajectories_ignored) == (379, 426)
    for kind, count in (("TP", t.tp - t.tp_ignored), ("TP_IGNORED", t.tp_ignored),
                        ("FP", 0), ("FN", 0), ("IDS", 0)):
        assert len(ev.records.of_kind(kind)) == count


def test_real_car_lines_only(kitti: Path, tmp_path: Path) -> None:
    results = write_gt_as_results(kitti, tmp_path / "cars", keep_classes=("Car",))
    t = evaluate_dirs(kitti, results).total
    assert (t.tp, t.tp_ignored, t.n_gt, t.fn, t.fp, t.mota) == (17750, 2059, 15691, 0, 0, 1.0)
    assert t.fn_ignored == 2001      # the unboxed vans


@pytest.mark.parametrize("threshold", [0.25, 0.5, 0.7])
def test_real_gt_as_results_3d(kitti: Path, gt_results: Path, threshold: float) -> None:
    t = evaluate_dirs(kitti, gt_results, ["0000", "0020"],
                      EvalConfig(mode="3d", iou_threshold=threshold)).total
    assert (t.mota, t.motp, t.ids, t.fp, t.fn) == (1.0, 1.0, 0, 0, 0)


def test_real_dropped_result_line_is_one_fn_record(kitti: Path, gt_results: Path,
                                                   tmp_path: Path) -> None:
    labels = Sequence(kitti, "0000").gt
    counted = np.flatnonzero((labels.cls == "Car") & (labels.truncation == 0)
                             & (labels.occlusion <= 2))
    victim = int(counted[len(counted) // 2])
    rows = load_tracking_file(gt_results / "0000.txt")
    keep = ~((rows.frame == labels.frame[victim]) & (rows.track_id == labels.track_id[victim]))
    assert keep.sum() == len(rows) - 1
    write_results(tmp_path / "0000.txt", rows[keep])
    baseline = evaluate_dirs(kitti, gt_results, ["0000"]).total
    ev = evaluate_dirs(kitti, tmp_path, ["0000"])
    assert (ev.total.fn, ev.total.tp, ev.total.fp) == (1, baseline.tp - 1, 0)
    assert ev.total.mota == pytest.approx(1 - 1 / baseline.n_gt)
    missed = ev.records.of_kind("FN")
    assert missed.gt_index.tolist() == [victim]
    assert missed.frame.tolist() == [int(labels.frame[victim])]
    assert missed.gt_id.tolist() == [int(labels.track_id[victim])]


def test_real_duplicate_track_id_file_is_refused(kitti: Path, gt_results: Path,
                                                 tmp_path: Path) -> None:
    lines = (gt_results / "0000.txt").read_text().splitlines()
    car = next(i for i, line in enumerate(lines) if line.split()[2] == "Car")
    (tmp_path / "0000.txt").write_text("\n".join([*lines, lines[car]]) + "\n")
    with pytest.raises(DataError, match=rf"0000.txt:{len(lines) + 1}: track \d+ \(Car\) is "
                                        rf"already in frame \d+ \(line {car + 1}\)"):
        evaluate_dirs(kitti, tmp_path, ["0000"])
    # The devkit's own rule (checked in memory too, e.g. for the replay's tracks).
    from tracker.metrics.matching import check_unique_ids

    with pytest.raises(DataError, match="track ids must be unique"):
        check_unique_ids("0000", np.array([3, 3]), np.array([7, 7]))


# ------------------------------------------------------------------------------------- CLI
CALIB = ("P2: 700 0 600 0 0 700 170 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
         "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n")


@pytest.fixture
def dataset(tmp_path: Path, world: BoxesCam) -> tuple[Path, Path]:
    """A two-sequence dataset (labels + calib) and a results folder with GT as results, except
    that sequence 0101's results miss their first 3 lines."""
    root, results = tmp_path / "data", tmp_path / "results"
    for name, shift in (("0100", 0), ("0101", 3)):
        write_tracking_file(root / "training" / "label_02" / f"{name}.txt", world,
                            with_score=False)
        (root / "training" / "calib").mkdir(parents=True, exist_ok=True)
        (root / "training" / "calib" / f"{name}.txt").write_text(CALIB)
        order = np.argsort(world.frame, kind="stable")
        write_results(results / f"{name}.txt", world[order][shift:])
    # The frame counts come from the data's frame table, never from the labels.
    write_seqmap(root / "training" / "seqmap.txt",
                 {name: int(world.frame.max()) + 1 for name in ("0100", "0101")})
    return root, results


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tracker.evaluate", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_cli_table_and_json(dataset: tuple[Path, Path], world: BoxesCam) -> None:
    root, results = dataset
    table = run_cli("--data", str(root), "--results", str(results))
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    total_row = next(line for line in lines if line.startswith("TOTAL"))
    assert any(line.startswith("0100") for line in lines)
    assert any(line.startswith("0101") for line in lines)
    assert total_row.split()[6:9] == [str(2 * len(world) - 3), "0", "3"]     # TP FP FN

    out = run_cli("--data", str(root), "--results", str(results), "--seqs", "0101", "--json")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert list(payload["per_sequence"]) == ["0101"]
    assert payload["config"] == {"cls": "car", "mode": "2d", "iou_threshold": 0.5}
    assert (payload["total"]["fn"], payload["total"]["tp"]) == (3, len(world) - 3)
    assert payload["total"]["mota"] == pytest.approx(1 - 3 / len(world))
    assert set(payload["total"]) == {f for f in ClearMot.__dataclass_fields__}


def test_cli_missing_result_file_is_a_clear_error(dataset: tuple[Path, Path]) -> None:
    root, results = dataset
    (results / "0101.txt").unlink()
    out = run_cli("--data", str(root), "--results", str(results), "--mode", "3d")
    assert out.returncode == 2
    assert "0101.txt: result file not found" in out.stderr
    assert out.stdout == "" and "Traceback" not in out.stderr
    unknown = run_cli("--data", str(root), "--results", str(results), "--seqs", "0100,0999")
    assert unknown.returncode == 2 and "0999.txt: label file not found" in unknown.stderr


def test_empty_result_file_is_all_fn(dataset: tuple[Path, Path], world: BoxesCam) -> None:
    root, results = dataset
    (results / "0100.txt").write_text("")
    total = evaluate_dirs(root, results, ["0100"]).total
    assert (total.tp, total.fn) == (0, len(world))
