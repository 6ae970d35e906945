"""Blame and margins on a small simulated world: the oracles, an injected error, exact margins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tracker.kitti import write_detections
from tracker.metrics import EvalConfig, evaluate
from tracker.model_io import default_model_path, load_model, save_model
from tracker.sequence import Sequence
from tracker.solve import solve_theta
from workbench.analysis.blame import (
    ORACLES,
    assign_blame,
    blame_sequence,
    candidate_graphs,
    oracle_mota,
    oracle_theta,
    replay_tracks,
)
from workbench.analysis.errors import error_events, event_boxes, persisting_in
from workbench.analysis.margins import flip_margins
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import RunData, prepare_run

CONFIG = EvalConfig("car")


@pytest.fixture(scope="module")
def model():
    return load_model(default_model_path("Car", learned=False))     # the spatial model


@pytest.fixture(scope="module")
def run(world_root):
    seq = Sequence(world_root, "0000", detections=world_root / "detections" / "sim" / "Car")
    return prepare_run(seq, "Car", model=default_model_path("Car", learned=False))


def test_resolving_with_the_model_reproduces_the_run_and_all_oracles_give_y_star(run, model):
    candidates = candidate_graphs(run, model[0])
    blame = blame_sequence(run, model[0], CONFIG, candidates)
    assert blame.baseline_reproduced
    assert blame.evaluations["none"].total.mota == run.evaluation.total.mota
    for c in candidates:
        g = c.graph
        # y* is feasible (flow conservation) and selects exactly the true detections.
        assert not np.any(g.A @ c.target)
        gt_id = run.detection_gt_id[c.detection_index]
        assert np.array_equal(c.target[g.det_slice] > 0, gt_id >= 0)
        theta = oracle_theta(g, c.theta, gt_id, c.target, ORACLES)
        assert np.array_equal(solve_theta(g, theta, "lp").y, c.target)
    # Every oracle improves on the run here (the sample detector misses and mis-scores).
    mota = oracle_mota([blame])
    assert all(mota[name] > mota["none"] for name in ("detector", "matching", "all"))


def test_ground_truth_as_detections_leaves_nothing_to_blame(world_root, model, tmp_path):
    """GT Car boxes as confident detections, and no post-processing that invents boxes
    (extending track starts): no errors, so no blame, and every oracle run is perfect too."""
    cost_model, config = model
    model_path = tmp_path / "model.json"
    save_model(model_path, cost_model, dataclasses.replace(
        config, postprocess=dataclasses.replace(config.postprocess, extend_start_frames=0)))
    dets = tmp_path / "dets"
    dets.mkdir()
    for name in ("0000", "0001"):
        gt = Sequence(world_root, name).gt
        cars = gt[gt.cls == "Car"]
        write_detections(dets / f"{name}.txt", cars.replace(score=np.full(len(cars), 20.0)))
    blames = []
    for name in ("0000", "0001"):
        run = prepare_run(Sequence(world_root, name, detections=dets), "Car", model=model_path)
        analysis = analyse_sequence(run, CONFIG, cost_model, margins=False, images=False)
        assert len(analysis.errors) == 0 and set(analysis.errors.blame) == set()
        blames.append(analysis.blame)
    assert oracle_mota(blames) == {name: 1.0 for name in ("none", *ORACLES, "all")}


def test_3d_association_finds_each_box_of_the_ground_truth(world_root):
    from workbench.analysis.pipeline import association_3d

    gt = Sequence(world_root, "0001").gt
    cars = gt[gt.cls == "Car"]
    shuffled = cars[np.lexsort((-cars.track_id, cars.frame))]     # another order within frames
    assert np.array_equal(association_3d(shuffled, gt, "Car", 0.25), shuffled.track_id)
    moved = shuffled.replace(xyz_cam_m=shuffled.xyz_cam_m + [0.0, 0.0, 30.0])
    assert (association_3d(moved, gt, "Car", 0.25) == -1).mean() > 0.9


def test_a_flipped_link_cost_is_blamed_on_matching(run, model):
    """A false link between two selected true detections gets the opposite sign of its (very
    negative) cost, so the LP takes it; every error this creates is blamed on the matching,
    which alone (with entry/exit) sees the link is wrong; the detector's oracle cannot help."""
    cost_model = model[0]
    candidates = candidate_graphs(run, cost_model)
    clean = analyse_sequence(run, CONFIG, cost_model, margins=False, images=False)
    c = candidates[0]
    g = c.graph
    gt_id = run.detection_gt_id[c.detection_index]
    selected = c.baseline.y[g.det_slice] > 0
    src, dst = g.link_src, g.link_dst
    false = np.flatnonzero((gt_id[src] >= 0) & (gt_id[dst] >= 0) & (gt_id[src] != gt_id[dst])
                           & selected[src] & selected[dst])
    seq = run.sequence
    # The most negative false links first; the first whose flip creates errors is used.
    for link in false[np.argsort(c.theta[g.n_det + false])][:20].tolist():
        theta = c.theta.copy()
        theta[g.n_det + link] *= -1.0
        solution = solve_theta(g, theta, "mcf")
        flipped = [dataclasses.replace(c, theta=theta, baseline=solution)] + candidates[1:]
        tracks = replay_tracks(run, cost_model, flipped, ()).tracks
        bad_run = RunData(seq, run.cls, tracks, run.detections, run.tracking, run.config,
                          evaluate({seq.name: seq.gt}, {seq.name: tracks},
                                   {seq.name: seq.num_frames}, CONFIG), run.detection_gt_id)
        bad = analyse_sequence(bad_run, CONFIG, cost_model, blame=False, margins=False,
                               images=False)
        introduced = ~np.isin(bad.errors.event_id, clean.errors.event_id)
        if solution.y[g.n_det + link] and introduced.any():
            break
    else:
        pytest.fail("no flipped link created an error")
    # Blame the flipped run on its own (flipped) windows.
    blame = blame_sequence(bad_run, cost_model, CONFIG, flipped)
    removed = {}
    for name in ("detector", "matching", "entry_exit", "all"):
        other = error_events(blame.evaluations[name].records)
        removed[name] = ~persisting_in(bad.errors, other,
                                       event_boxes(other, seq.gt, blame.tracks[name]))
    modes = assign_blame(bad.errors.records.kind, removed, bad.errors.detection < 0)
    assert set(modes[introduced]) == {"matching"}
    assert removed["matching"][introduced].all() and not removed["detector"][introduced].any()


def test_flip_margins_equal_forced_resolves(run, model):
    """The margin of a variable is what the objective loses when it is forced to flip."""
    c = candidate_graphs(run, model[0])[0]
    g, y = c.graph, c.baseline.y
    rng = np.random.default_rng(1)
    chosen, rejected = np.flatnonzero(y > 0), np.flatnonzero(y == 0)
    variables = np.r_[rng.choice(chosen, 6, replace=False), rng.choice(rejected, 6,
                                                                       replace=False)]
    margins = flip_margins(g, y, c.baseline.reduced_cost, variables, limit=1e3)
    optimum = float(c.theta @ y)
    for i, margin in zip(variables.tolist(), margins.tolist(), strict=True):
        forced = c.theta.copy()
        forced[i] += -1e3 if y[i] else 1e3            # the other value is then always taken
        other = solve_theta(g, forced, "lp").y
        assert other[i] != y[i]
        assert margin == pytest.approx(optimum - float(c.theta @ other), abs=1e-5)
        assert margin >= abs(c.baseline.reduced_cost[i]) - 1e-9   # rc: a lower bound


def test_error_sources_split_the_false_positives_as_the_explanations_do(run, model):
    """Each oracle run's FP split adds up to its FP count; the run's own (``none``) FP on boxes
    post-processing made are its explained ``filled_box`` FPs (an independent path: the
    explanation reads the detection behind each box from the run's records)."""
    blame = blame_sequence(run, model[0], CONFIG, candidate_graphs(run, model[0]))
    for name, sources in blame.sources.items():
        t = blame.evaluations[name].total
        assert sources["fp_made_box"] + sources["fp_duplicate"] + sources["fp_other"] == t.fp
        assert (sources["fn"], sources["ids"]) == (t.fn, t.ids)
    table = analyse_sequence(run, CONFIG, blame=False, margins=False, images=False).errors
    assert blame.sources["none"]["fp_made_box"] == int(np.sum(table.cause == "filled_box"))


def test_a_combination_below_a_single_oracle_is_said_with_its_sources():
    """Hand-made oracle runs: all three together lose two boxes the detector oracle alone
    kept, on boxes post-processing made: the note names both MOTAs and the grown source."""
    from tracker.boxes import BoxesCam
    from workbench.analysis.blame import SequenceBlame, combination_notes

    gt = BoxesCam.create(xyz_cam_m=np.zeros((10, 3)) + [0, 1.6, 20], hwl_m=np.ones((10, 3)),
                         rotation_y_rad=np.zeros(10), frame=np.arange(10), track_id=1,
                         box2d_px=np.tile([100.0, 100, 200, 200], (10, 1)))
    results = gt.replace(score=np.ones(10))
    def evaluation(n_boxes):
        return evaluate({"s": gt}, {"s": results[:n_boxes]}, {"s": 10}, CONFIG)
    zero = {"fp_made_box": 0, "fp_duplicate": 0, "fp_other": 0, "fn": 0, "ids": 0}
    runs = {"none": 6, "detector": 10, "matching": 7, "entry_exit": 7, "all": 8}
    sources = {name: dict(zero, fn=10 - n) for name, n in runs.items()}
    sources["all"]["fp_made_box"] = 3
    blame = SequenceBlame("s", {name: evaluation(n) for name, n in runs.items()}, {}, True, 0.0,
                          sources)
    notes = combination_notes([blame])
    assert len(notes) == 1
    assert notes[0].startswith("all (detector scoring, matching, entry/exit) scores 80.00 % "
                               "MOTA, below the detector scoring oracle alone (100.00 %)")
    assert "FP on boxes post-processing made (interpolated or extrapolated) 3 against 0" in \
        notes[0] and "FN 2 against 0" in notes[0] and "skip links" in notes[0]
    sources["all"] = dict(sources["detector"])
    runs["all"] = 10
    blame = SequenceBlame("s", {name: evaluation(n) for name, n in runs.items()}, {}, True, 0.0,
                          sources)
    assert combination_notes([blame]) == []
