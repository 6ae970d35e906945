"""python -m tracker.train follows the writer rule: a folder it did not write is refused before
any work, its own run is continued (--resume, which needs the checkpoint) or replaced whole
(--overwrite); bad options and inputs are one line, exit 2. Also evaluate_matching's wording."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.commands import assert_user_error, listing, run_cli
from tests.synthetic import write_root
from tracker.outputs import read_stamp, write_stamp

WRITER = "python -m tracker.train"
QUICK = ("--epochs", "1", "--window", "8", "--branches", "geometry")


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> tuple[Path, Path]:
    """Two labelled 30-frame sequences: (root, detections folder)."""
    root = tmp_path_factory.mktemp("train") / "data"
    return root, write_root(root, {"0000": 30, "0001": 30}, labels=True)


def train(world, out, *args, dets=None):
    root, default_dets = world
    return run_cli("tracker.train", "--data", root, "--dets", dets or default_dets, "--out",
                   out, *args, timeout=600)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def fake_run(folder: Path, checkpoint: bool = True) -> Path:
    """A folder as an (interrupted) training run leaves it: stamped by tracker.train."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text('{"train": {}}\n')
    if checkpoint:
        (folder / "checkpoint.pt").write_bytes(b"not really")
    write_stamp(folder, WRITER, ["steps.jsonl", "model.npz"])
    return folder


def test_a_results_folder_is_refused_before_any_work(world, tmp_path):
    """It replaced a tracker.track folder's config.json. The folder is checked first: even a
    --dets that does not exist is not reached."""
    root, dets = world
    out = tmp_path / "results"
    assert run_cli("tracker.track", "--data", root, "--dets", dets, "--out",
                   out).returncode == 0
    before = snapshot(out)
    proc = train(world, out, dets=tmp_path / "nowhere")
    assert_user_error(proc, f"--out {out}", "written by python -m tracker.track",
                      "never replaces it")
    assert snapshot(out) == before


def test_an_earlier_run_needs_resume_or_overwrite(world, tmp_path):
    run = fake_run(tmp_path / "run")
    before = snapshot(run)
    assert_user_error(train(world, run), "holds an earlier run of python -m tracker.train",
                      "pass --resume to continue it, --overwrite to replace it whole")
    assert snapshot(run) == before
    (run / "notes.txt").write_text("mine")          # something the trainer never wrote
    assert_user_error(train(world, run, "--overwrite"), "holds notes.txt",
                      "never replaced")
    assert (run / "notes.txt").read_text() == "mine" and snapshot(run)["config.json"] == \
        before["config.json"]


def test_resume_refuses_a_missing_checkpoint(world, tmp_path):
    """--resume without a checkpoint silently started from scratch."""
    assert_user_error(train(world, tmp_path / "new", "--resume"),
                      f"--resume: {tmp_path / 'new' / 'checkpoint.pt'} not found",
                      "train without --resume to start")
    assert not (tmp_path / "new").exists()
    run = fake_run(tmp_path / "run", checkpoint=False)     # killed before its first epoch
    assert_user_error(train(world, run, "--resume"), "checkpoint.pt not found",
                      "pass --overwrite instead to start the run again")


@pytest.mark.parametrize("args, snippet", [
    (("--resume", "--overwrite"), "pass one of them"),
    (("--resume", "--cv", "2"), "keeps no checkpoint"),
    (("--cv", "1"), "--cv 1: needs at least 2 folds"),
    (("--lr", "-1"), "--lr must be >= 0, got -1"),
    (("--stride", "0"), "--stride must be >= 1"),
    (("--task-weights", "nan,1,1"), "--task-weights det must be a finite number"),
    (("--crop-px", "8"), "--crop-px must be"),
    (("--seqs", "0000,0003"), "0003.txt: label file not found (sequence 0003; training needs "
                              "labels; sequences with labels and detections: 0000, 0001)"),
    (("--val-seqs", "0000,0001"), "none is left to train on"),
])
def test_bad_options_are_one_line(world, tmp_path, args, snippet):
    assert_user_error(train(world, tmp_path / "run", *args), snippet)
    assert not (tmp_path / "run").exists()


def test_an_rrd_that_is_not_a_recording_is_never_replaced(world, tmp_path):
    notes = tmp_path / "notes.rrd"
    notes.write_text("precious")
    assert_user_error(train(world, tmp_path / "run", "--rrd", notes),
                      "exists and is not a Rerun recording")
    assert notes.read_text() == "precious"


def test_empty_detection_files_are_refused_naming_the_file(world, tmp_path):
    """Training on empty detection files was an internal error (exit 1)."""
    dets = tmp_path / "dets"
    dets.mkdir()
    for name in ("0000", "0001"):
        (dets / f"{name}.txt").write_text("")
    assert_user_error(train(world, tmp_path / "run", dets=dets),
                      f"--dets {dets} (2 sequences): no detections at all, so nothing of "
                      f"class Car")
    assert_user_error(train(world, tmp_path / "run", "--seqs", "0001", dets=dets),
                      f"--dets {dets / '0001.txt'}: no detections at all")
    assert not (tmp_path / "run").exists()


def test_evaluate_matching_says_what_it_needs(world, tmp_path):
    root, dets = world
    proc = run_cli("tracker.evaluate_matching", "--data", root, "--dets", dets, "--seqs",
                   "0000,0004")
    line = assert_user_error(proc, "0004.txt: label file not found",
                             "the matching evaluation needs labels")
    assert "training needs" not in line


@pytest.mark.slow
def test_a_run_is_stamped_resumed_and_overwritten_whole(world, tmp_path):
    run = tmp_path / "run"
    first = train(world, run, *QUICK)
    assert first.returncode == 0, first.stderr
    stamp = read_stamp(run)
    assert stamp["written_by"] == WRITER
    assert set(stamp["entries"]) == set(listing(run)) >= {"config.json", "checkpoint.pt",
                                                          "steps.jsonl", "model.npz"}
    root, dets = world
    assert_user_error(run_cli("tracker.track", "--data", root, "--dets", dets, "--out", run),
                      "written by python -m tracker.train")
    steps = (run / "steps.jsonl").read_text().splitlines()
    resumed = train(world, run, "--resume", "--epochs", "2", "--window", "8", "--branches",
                    "geometry")
    assert resumed.returncode == 0, resumed.stderr
    more = (run / "steps.jsonl").read_text().splitlines()
    assert more[:len(steps)] == steps and len(more) > len(steps)     # continued, not redone
    cv = train(world, tmp_path / "cv", "--cv", "2", *QUICK)
    assert cv.returncode == 0, cv.stderr
    assert {"cv.json", "fold_1", "fold_2"} <= set(listing(tmp_path / "cv"))
    again = train(world, tmp_path / "cv", "--overwrite", *QUICK)
    assert again.returncode == 0, again.stderr
    assert listing(tmp_path / "cv") == sorted(stamp["entries"])     # nothing of the CV left
    assert len((tmp_path / "cv" / "steps.jsonl").read_text().splitlines()) == len(steps)
    assert json.loads((tmp_path / "cv" / "config.json").read_text())["sequences"] == \
        ["0000", "0001"]


def kitti_cv(kitti_root: Path, out: Path, seqs: str, epochs: int):
    """A quick 2-fold cross-validation of the geometry nets on KITTI ``seqs`` into ``out``
    (checked to succeed); the finished process."""
    proc = run_cli("tracker.train", "--data", kitti_root, "--dets",
                   kitti_root / "detections" / "pointrcnn" / "Car", "--seqs", seqs, "--out",
                   out, "--cv", "2", "--epochs", str(epochs), "--pretrain-epochs", "1",
                   "--branches", "geometry", timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def cv_two(kitti_root, tmp_path_factory) -> Path:
    """The 2-fold cross-validation of KITTI 0000 and 0003 (2 epochs): its folder."""
    out = tmp_path_factory.mktemp("cv_two") / "cv"
    kitti_cv(kitti_root, out, "0000,0003", epochs=2)
    return out


@pytest.mark.slow
def test_the_cross_validations_matching_table_is_evaluate_matchings_on_its_folds(kitti_root,
                                                                                   cv_two):
    """On two KITTI sequences, cv.json's matching table is what ``tracker.evaluate_matching
    --model CV_DIR`` gives: both score the net on the velocities of each fold model's first
    pass; without them (``--velocity none``) the net's table differs."""
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    out = cv_two
    matching = json.loads((out / "cv.json").read_text())["matching"]

    def table(*extra):
        proc = run_cli("tracker.evaluate_matching", "--data", kitti_root, "--dets", dets,
                       "--seqs", "0000,0003", "--model", out, "--json", *extra)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)

    first_pass, without = table(), table("--velocity", "none")
    assert first_pass["counts"]["pairs"] == matching["match_net"]["pairs"] > 100
    for method in ("match_net", "iou_2d", "centre_distance"):
        assert first_pass[method] == pytest.approx(matching[method]["error"], abs=1e-12), method
        assert first_pass["thresholds"][method] == pytest.approx(
            matching[method]["thresholds"], abs=1e-9), method
    assert first_pass["thresholds"]["match_net"] != without["thresholds"]["match_net"]
    assert first_pass["iou_2d"] == without["iou_2d"]


@pytest.mark.slow
def test_each_folds_figures_are_its_models_on_its_sequences_and_their_spread(kitti_root,
                                                                             cv_two, tmp_path):
    """cv.json's fold rows: each fold model (fold_K/model.npz, its chosen epoch) run by
    ``tracker.track`` on its held-out sequence scores the row's MOTA and HOTA; the pooled
    HOTA and the matching error are the folds' together, the spread their mean and sd."""
    import numpy as np

    from tracker.kitti import load_tracking_file
    from tracker.metrics import EvalConfig, evaluate
    from tracker.metrics.hota import HotaCounts, evaluate_hota, hota_from_counts
    from tracker.sequence import Sequence

    report = json.loads((cv_two / "cv.json").read_text())
    rows, spread = report["fold_rows"], report["spread"]
    assert [r["held_out"] for r in rows] == report["folds"]
    assert [r["epoch"] for r in rows] == report["nested"]["epochs"]
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    hota_counts = []
    for k, row in enumerate(rows, start=1):
        (name,) = row["held_out"]
        out = tmp_path / f"fold_{k}"
        proc = run_cli("tracker.track", "--data", kitti_root, "--dets", dets, "--seqs", name,
                       "--model", cv_two / f"fold_{k}" / "model.npz", "--out", out)
        assert proc.returncode == 0, proc.stderr
        seq = Sequence(kitti_root, name)
        gt, tracks = {name: seq.gt}, {name: load_tracking_file(out / f"{name}.txt")}
        ev = evaluate(gt, tracks, {name: seq.num_frames}, EvalConfig(cls="car", mode="2d"))
        hota = evaluate_hota(ev, gt, tracks)
        hota_counts.append(hota.counts[name])
        assert row["mota"] == pytest.approx(ev.total.mota, abs=1e-12), name
        assert row["hota"] == pytest.approx(hota.total.hota, abs=1e-12), name
        assert row["ids"] == ev.total.ids
    pooled = hota_from_counts(HotaCounts.combine(hota_counts))
    assert report["nested"]["hota"] == pytest.approx(pooled.hota, abs=1e-12)
    net = report["matching"]["match_net"]
    errors = [r["matching_error"] for r in rows]
    assert all(e is not None for e in errors) and len(set(errors)) == 2
    # The folds' errors weighted by their pairs are the table's error.
    pairs = [r["matching_pairs"] for r in rows]
    assert sum(pairs) == net["pairs"]
    assert np.dot(errors, pairs) / sum(pairs) == pytest.approx(net["error"], abs=1e-12)
    for key in ("mota", "hota", "matching_error"):
        values = [r[key] for r in rows]
        assert spread[key]["mean"] == pytest.approx(np.mean(values), abs=1e-12), key
        assert spread[key]["sd"] == pytest.approx(np.std(values, ddof=1), abs=1e-12), key
        assert (spread[key]["min"], spread[key]["max"]) == (min(values), max(values))


@pytest.mark.slow
def test_a_cross_validation_with_one_sequence_of_pairs_still_writes_its_report(kitti_root,
                                                                                tmp_path):
    """KITTI 0017 has no candidate pair of the class: the folds train and track, cv.json is
    written with an empty matching table, and the command says why (it used to end in an
    internal error after all the training)."""
    out = tmp_path / "cv"
    proc = kitti_cv(kitti_root, out, "0003,0017", epochs=1)
    report = json.loads((out / "cv.json").read_text())
    assert report["matching"] == {} and report["nested"]["mota"] is not None
    # 0017's fold has no labelled car: its MOTA (-inf) and HOTA (0) stay out of the spread.
    gt = {row["held_out"][0]: row["gt"] for row in report["fold_rows"]}
    assert gt["0017"] == 0 < gt["0003"]
    assert report["spread"]["mota"]["folds"] == report["spread"]["hota"]["folds"] == 1
    assert "matching_error" not in report["spread"]
    assert "no matching table: fewer than two sequences have candidate pairs" in proc.stdout
