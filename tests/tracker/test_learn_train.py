"""Training on a small simulated world: the loss and the matching error go down, runs are
reproducible and resumable, the command writes a model the tracker reads."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from tracker.config import TrackerConfig
from tracker.costs.learned import LearnedCostModel
from tracker.learn.data import load_sequences, make_windows
from tracker.learn.evaluate import sequence_counts, summarise, track_sequences
from tracker.learn.matching import candidate_pairs
from tracker.learn.train import TrainConfig, matching_error, new_net, train
from tracker.nets import NetConfig
from tracker.postprocess import PostprocessConfig

FRAMES = 30


pytestmark = [pytest.mark.usefixtures("one_torch_thread"), pytest.mark.slow]   # training


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """Two simulated sequences (day street, night) with images, oxts and labels; sparse LIDAR
    (training does not read it)."""
    from workbench.sim.generate import GenerateConfig, generate

    config = GenerateConfig(num_sequences=2, num_frames=FRAMES, seed=11, lidar_density=0.05)
    return generate(tmp_path_factory.mktemp("learn") / "world", config, progress=False,
                    workers=1)


@pytest.fixture(scope="module")
def sequences(world):
    return load_sequences(world, world / "detections" / "sim" / "Car", ["0000", "0001"],
                          crop_px=32)


TRACKER = TrackerConfig(graph=replace(TrackerConfig().graph, max_gap=3), first_pass_max_gap=3)


def small_config(branches=("geometry", "appearance"), **changes) -> TrainConfig:
    net = NetConfig(branches=branches, hidden=16, grid_hidden=4, crop_px=32)
    base = dict(epochs=3, window=8, batch_windows=2, val_every=0, net=net, tracker=TRACKER,
                lr=3e-3, fit_output=False)
    base.update(changes)
    return TrainConfig(**base)


def errors_before_and_after(sequences, config):
    """Match-net error on the sequences' candidate pairs (one threshold for all of them, the
    best one) before and after training, and the training result.

    The untrained error depends on the seed: a random net's geometry branch already separates
    some pairs (0.3 % to 8.2 % of these 292 pairs wrong at torch seeds 0-9, against 8.2 % for
    scoring every pair alike), so the tests state what training achieves as a ratio of it."""
    windows = make_windows(sequences, config.window, config.effective_stride, config.tracker,
                           config.velocity_modes)
    pairs = [candidate_pairs(s, TRACKER.graph) for s in sequences]
    before = matching_error(new_net(config, sequences, windows), pairs, pairs)
    result = train(sequences, config)
    # The untrained net errs (a ratio of its error measures the training) and, at the best
    # threshold, does no worse than scoring every pair alike (the minority class's share).
    negatives = 1 - np.concatenate([p.positive for p in pairs]).mean()
    assert 0 < before <= min(negatives, 1 - negatives) + 1e-9, before
    return before, matching_error(result.net, pairs, pairs), result


def mean_loss_per_epoch(result) -> list[float]:
    losses = np.array([s.loss for s in result.steps])
    epochs = np.array([s.epoch for s in result.steps])
    return [float(losses[epochs == e].mean()) for e in np.unique(epochs)]


def test_simulated_world_has_what_the_appearance_branches_need(sequences):
    for seq in sequences:
        assert seq.has_images and seq.inputs.frontal is not None
        assert seq.sensors.T_world_from_cam is not None          # pairs are ego-compensated
        assert (seq.gt_id >= 0).sum() > 50 and (seq.gt_id < 0).sum() > 0


def test_end2end_training_lowers_the_loss_and_the_matching_error(sequences):
    before, after, result = errors_before_and_after(sequences, small_config())
    assert "appearance" in result.net.config.branches        # the siamese trunk trained too
    per_epoch = mean_loss_per_epoch(result)
    assert per_epoch[2] < per_epoch[1] < per_epoch[0] and per_epoch[2] < 0.8 * per_epoch[0], \
        per_epoch
    assert after < 0.5 * before, (before, after)


def test_piecewise_training_of_every_branch_lowers_the_matching_error(sequences):
    config = small_config(("geometry", "bev", "frontal", "appearance"), mode="piecewise",
                          epochs=2)
    before, after, result = errors_before_and_after(sequences, config)
    assert set(result.net.config.branches) == {"geometry", "bev", "frontal", "appearance"}
    per_epoch = mean_loss_per_epoch(result)
    assert per_epoch[-1] < per_epoch[0], per_epoch
    assert after < 0.6 * before, (before, after)
    # new / end and the link scale were fitted after training
    assert float(result.net.theta_new.detach()) < 0 and float(result.net.theta_end.detach()) < 0


@pytest.mark.parametrize("branches,grid_pair", [
    (("geometry",), "concat"), (("bev",), "concat"), (("frontal",), "concat"),
    (("appearance",), "concat"), (("bev", "frontal"), "difference")],
    ids=["geometry", "bev", "frontal", "appearance", "bev+frontal-difference"])
def test_end2end_training_of_each_branch_alone_lowers_the_loss(sequences, branches, grid_pair):
    """Each branch can learn on its own through the LP: the hinge falls over three epochs
    (the detection and match nets of that branch only, plus the biases and new / end)."""
    config = small_config(branches, epochs=3)
    config = replace(config, net=replace(config.net, grid_pair=grid_pair))
    result = train(sequences, config)
    assert set(result.net.config.branches) == set(branches)
    per_epoch = mean_loss_per_epoch(result)
    assert per_epoch[-1] < 0.9 * per_epoch[0], per_epoch


def test_detections_only_training_drops_the_appearance_branch(world):
    boxes_only = load_sequences(world, world / "detections" / "sim" / "Car", ["0000"],
                                crop_px=None)
    result = train(boxes_only, small_config(epochs=1))
    assert "appearance" not in result.net.config.branches
    assert result.net.detection.trunk is None and result.net.match.trunk is None


def test_training_is_reproducible_and_resumes_where_it_stopped(sequences, tmp_path):
    data = [sequences[0]]
    config = small_config(("geometry", "bev"), epochs=2)
    straight = train(data, config)
    again = train(data, config)
    first = train(data, replace(config, epochs=1), checkpoint_dir=tmp_path)
    resumed = train(data, config, checkpoint_dir=tmp_path, resume=True)
    for a, b, c in zip(straight.net.state_dict().values(), again.net.state_dict().values(),
                       resumed.net.state_dict().values(), strict=True):
        assert torch.equal(a, b) and torch.equal(a, c)
    assert len(first.steps) < len(resumed.steps) == len(straight.steps)
    assert [s.loss for s in resumed.steps] == [s.loss for s in straight.steps]


def test_train_command_writes_a_model_the_tracker_uses(world, tmp_path, capsys):
    from tracker.cli.track import main as track_main
    from tracker.cli.train import main as train_main

    run = tmp_path / "run"
    dets = world / "detections" / "sim" / "Car"
    assert train_main(["--data", str(world), "--dets", str(dets), "--seqs", "0000",
                       "--val-seqs", "0001", "--out", str(run), "--epochs", "2",
                       "--window", "8", "--branches", "geometry", "--max-gap", "12"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["mode"] == "end2end" and config["validation"] == ["0001"]
    tracker = config["train"]["tracker"]            # --max-gap: both passes, and the gap filling
    assert (tracker["graph"]["max_gap"], tracker["first_pass_max_gap"]) == (12, 12)
    assert tracker["overlap"] == 12                 # was 10: windows overlap by a link's length
    assert config["command"].startswith("python -m tracker.train ")
    assert (run / "checkpoint.pt").is_file() and (run / "steps.jsonl").read_text().count("\n")
    results = tmp_path / "results"
    assert track_main(["--data", str(world), "--dets", str(dets), "--out", str(results),
                       "--model", str(run / "model.npz")]) == 0
    written = json.loads((results / "config.json").read_text())
    assert written["cost_model"]["kind"] == "learned"
    assert written["tracker"]["graph"]["max_gap"] == 12
    assert written["tracker"]["postprocess"]["interpolate_max_gap"] == 12
    assert written["cost_model"]["notes"]["trained_on"] == ["0000"]
    # The model says what it was trained on: the detector, the class, the one sequence.
    from tracker.model_io import read_training_data
    from tracker.sequence import Sequence

    training = read_training_data(run / "model.npz")
    assert (training.data, training.detector, training.cls, training.sequences) == \
        (world.name, "sim", "Car", 1)
    assert training.detections == len(Sequence(world, "0000", dets).detections.of_class("Car"))
    assert (results / "0000.txt").read_text().strip()
    # Resuming with other settings (a different window) is refused, naming the reason.
    assert train_main(["--data", str(world), "--dets", str(dets), "--seqs", "0000",
                       "--val-seqs", "0001", "--out", str(run), "--epochs", "3",
                       "--window", "6", "--resume", "--branches", "geometry"]) == 2
    assert "--resume needs the same configuration" in capsys.readouterr().err


def test_output_settings_are_the_best_of_the_grid_on_the_training_sequences(sequences):
    """The learned model's output settings come from the shared search: the best of every
    OUTPUT_GRID combination on the training sequences (first of equals), gaps filled up to the
    graph's longest link. Scored here by tracking with each candidate's full settings (the
    search post-processes one raw tracking instead)."""
    from tracker.learn.output_settings import OUTPUT_GRID
    from tracker.learn.train import complete_model

    result = train(sequences, small_config(("geometry",), epochs=1))
    chosen = complete_model(result.net, sequences, small_config(("geometry",),
                                                                fit_output=True)).tracker
    assert chosen.postprocess.interpolate_max_gap == TRACKER.graph.max_gap == 3
    assert chosen.graph == TRACKER.graph and chosen.two_pass == TRACKER.two_pass

    model = LearnedCostModel.from_net(result.net)

    def mota(config):
        tracks = track_sequences(model, sequences, config)
        return summarise(sequence_counts(sequences, tracks).values())["mota"]

    keys = list(OUTPUT_GRID)
    grid = [replace(TRACKER, postprocess=PostprocessConfig(
        interpolate_max_gap=3, **dict(zip(keys, values, strict=True))))
            for values in itertools.product(*OUTPUT_GRID.values())]
    scores = [mota(c) for c in grid]
    first_best = grid[scores.index(max(scores))]
    assert chosen.postprocess == first_best.postprocess
    assert mota(chosen) == max(scores)


def test_cv_command_writes_fold_models_with_their_held_out_sequences(world, tmp_path, capsys):
    from tracker.cli.train import main as train_main
    from tracker.costs.learned import read_learned_file

    run = tmp_path / "cv"
    dets = world / "detections" / "sim" / "Car"
    assert train_main(["--data", str(world), "--dets", str(dets), "--out", str(run),
                       "--cv", "2", "--epochs", "1", "--window", "8",
                       "--branches", "geometry"]) == 0
    report = json.loads((run / "cv.json").read_text())
    assert sorted(n for fold in report["folds"] for n in fold) == ["0000", "0001"]
    assert len(report["by_epoch"]) == 1 and report["nested"]["epochs"] == [1, 1]
    for k, fold in enumerate(report["folds"], start=1):
        notes = read_learned_file(run / f"fold_{k}" / "model.npz").notes
        assert notes["held_out"] == fold and not set(fold) & set(notes["trained_on"])
    out = capsys.readouterr().out
    assert f"--model {run / 'fold_1' / 'model.npz'} --seqs {','.join(report['folds'][0])}" in out
