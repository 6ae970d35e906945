"""The domain check (tracker.domain): its statistics on hand-made data, the training-data record,
and on real data: silent for the shipped models on KITTI's PointRCNN detections, firing when
the detections are not what the model was trained on."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.domain import (
    CHECKED_FEATURES,
    OUTSIDE_MAX,
    SCORE_KS_MAX,
    SCORE_PROBABILITIES,
    THETA_RANK_MIN,
    TrainingData,
    check_domain,
    detector_name,
    rank_correlation,
    score_ks_distance,
)
from tracker.errors import DataError
from tracker.model_io import check_model_domain, choose_model, read_training_data
from tracker.sequence import Sequence

MODELS = Path(__file__).resolve().parents[2] / "tracker" / "models"
CAR = "detections/pointrcnn/Car"
#: Transformations of KITTI's scores that no longer mean what PointRCNN's did.
FOREIGN_SCORES = {"halved": lambda s: 0.5 * s, "shifted down 3": lambda s: s - 3.0,
                  "shifted up 3": lambda s: s + 3.0, "doubled": lambda s: 2.0 * s,
                  "a probability": lambda s: 1.0 / (1.0 + np.exp(-s))}


# ------------------------------------------------------------------------ the statistics
def test_ks_distance_of_a_sample_against_its_own_quantiles_is_small_and_of_a_shift_large():
    rng = np.random.default_rng(0)
    train = rng.normal(3.0, 2.0, 50_000)
    quantiles = np.quantile(train, SCORE_PROBABILITIES)
    assert score_ks_distance(rng.normal(3.0, 2.0, 5_000), quantiles) < 0.03
    # N(3, 2) against N(5, 2): the largest CDF gap is at the midpoint, 2 * Phi(0.5) - 1.
    assert score_ks_distance(rng.normal(5.0, 2.0, 20_000), quantiles) == \
        pytest.approx(0.383, abs=0.02)
    assert score_ks_distance(np.full(10, -100.0), quantiles) == 1.0      # all below
    assert score_ks_distance(np.zeros(0), quantiles) == 0.0


def test_ks_distance_takes_a_repeated_quantile_as_a_jump():
    # Half the training mass at -1 exactly (an atom), the other half uniform on (0, 1].
    p = SCORE_PROBABILITIES
    quantiles = np.where(p <= 0.5, -1.0, 2.0 * (p - 0.5))
    sample = np.r_[np.full(500, -1.0), np.linspace(0.002, 1.0, 500)]
    assert score_ks_distance(sample, quantiles) < 0.01
    # Without the atom (every score of the sample at 0.5): the CDFs differ by 0.5 below it.
    assert score_ks_distance(np.full(100, 0.5), quantiles) == pytest.approx(0.75)
    assert score_ks_distance(np.full(100, -1.0), quantiles) == pytest.approx(0.5)


def test_rank_correlation_with_ties_and_degenerate_input():
    x = np.array([1.0, 2.0, 2.0, 3.0, 10.0])
    assert rank_correlation(x, x ** 3) == pytest.approx(1.0)
    assert rank_correlation(x, -x) == pytest.approx(-1.0)
    assert rank_correlation(x, np.ones(5)) is None
    assert rank_correlation(x[:2], x[:2]) is None
    # Hand-computed: ranks (1, 2.5, 2.5, 4, 5) and (5, 4, 1, 2, 3): -4.5 / sqrt(9.5 * 10).
    assert rank_correlation(x, np.array([9.0, 8.0, 1.0, 2.0, 3.0])) == \
        pytest.approx(-4.5 / np.sqrt(95.0))


def record(scores: np.ndarray) -> TrainingData:
    quantiles = tuple(float(v) for v in np.quantile(scores, SCORE_PROBABILITIES))
    return TrainingData("world", "det", "Car", 1, len(scores), quantiles,
                        {"score": (float(scores.min()), float(scores.max())),
                         "log_height_px": (3.0, 5.0), "range_10m": (0.5, 8.0)})


def test_each_test_fails_alone_and_the_warning_names_it():
    rng = np.random.default_rng(1)
    scores = rng.normal(4.0, 2.0, 2000)
    features = np.column_stack([scores, np.full(2000, 4.0), np.full(2000, 3.0)])
    training = record(scores)
    fits = check_domain("m.json", training, "det", scores, features, scores)
    assert fits.fits and fits.warning() is None and fits.score_ks < 0.05
    assert fits.outside == {"score": 0.0, "log_height_px": 0.0, "range_10m": 0.0}
    far = features.copy()
    far[:300, 2] = 9.0                                  # 15 % beyond 80 m
    outside = check_domain("m.json", training, "det", scores, far, scores)
    assert outside.outside["range_10m"] == pytest.approx(0.15)
    assert len(outside.failures) == 1 and "range_10m" in outside.failures[0]
    shifted = scores - 3.0
    ks = check_domain("m.json", training, "det", shifted, features, shifted)
    assert ks.score_ks > SCORE_KS_MAX and "KS distance" in ks.warning()
    unrelated = check_domain("m.json", training, "det", scores, features,
                             rng.normal(0, 1, 2000))
    assert unrelated.failures == [f"its theta_det follows their score with rank correlation "
                                  f"{unrelated.theta_rank:.2f} (< {THETA_RANK_MIN:g})"]
    assert unrelated.warning().startswith("warning: model m.json was trained on det Car "
                                          "detections of world: 1 sequences, 2,000 detections"
                                          "; these detections (det 2,000) do not fit it: ")
    unrecorded = check_domain("m.json", None, None, shifted, features, shifted)
    assert unrecorded.fits and unrecorded.score_ks is None      # only the rank is checked


def test_a_recorded_training_rank_sets_the_rank_bound():
    """A model that follows the score less on its own training data (rank 0.5 there) is held
    to 0.6 x that rank, never to more than THETA_RANK_MIN."""
    rng = np.random.default_rng(2)
    scores = rng.normal(4.0, 2.0, 2000)
    features = np.column_stack([scores, np.full(2000, 4.0), np.full(2000, 3.0)])
    theta = scores + rng.normal(0.0, 4.0, 2000)                 # rank about 0.44
    plain = check_domain("m.json", record(scores), "det", scores, features, theta)
    assert 0.3 < plain.theta_rank < THETA_RANK_MIN and not plain.fits
    own = replace(record(scores), theta_rank=0.5)
    assert own.rank_bound == pytest.approx(0.3)
    loose = check_domain("m.json", own, "det", scores, features, theta)
    assert loose.fits and loose.to_dict()["thresholds"]["theta_rank_min"] == pytest.approx(0.3)
    worse = check_domain("m.json", own, "det", scores, features, rng.normal(0, 1, 2000))
    assert worse.failures == [f"its theta_det follows their score with rank correlation "
                              f"{worse.theta_rank:.2f} (< 0.3)"]
    assert replace(record(scores), theta_rank=0.95).rank_bound == THETA_RANK_MIN


def test_the_record_round_trips_and_a_bad_one_is_refused():
    training = record(np.linspace(-1, 9, 500))
    assert TrainingData.from_dict(json.loads(json.dumps(training.to_dict()))) == training
    bad = training.to_dict()
    bad["score_quantiles"] = bad["score_quantiles"][::-1]
    with pytest.raises(DataError, match="non-decreasing"):
        TrainingData.from_dict(bad)
    with pytest.raises(DataError, match="feature_ranges must name"):
        TrainingData.from_dict({**training.to_dict(), "feature_ranges": {"score": [0, 1]}})
    with pytest.raises(DataError, match="unknown setting"):
        TrainingData.from_dict({**training.to_dict(), "extra": 1})
    ranked = replace(training, theta_rank=0.57)
    assert TrainingData.from_dict(json.loads(json.dumps(ranked.to_dict()))) == ranked
    assert "theta_rank" not in training.to_dict()
    with pytest.raises(DataError, match="theta_rank must be a number in"):
        TrainingData.from_dict({**training.to_dict(), "theta_rank": 1.5})


def test_the_detector_is_the_folder_above_the_class(tmp_path):
    assert detector_name(tmp_path / "detections" / "pointrcnn" / "Car", "car") == "pointrcnn"
    assert detector_name(tmp_path / "my_dets", "Car") == "my_dets"


# -------------------------------------------------------------------------- real data
def kitti_sequences(kitti_root: Path, folder: str = CAR) -> list[Sequence]:
    dets = kitti_root / folder
    return [Sequence(kitti_root, p.stem, dets) for p in sorted(dets.glob("*.txt"))]


#: The sample world's model and its training world, rendered by (learned_car_sim.md):
#: python -m workbench.generate --out DIR/simtrain --seqs 9 --frames 100 --seed 101
SIM_MODEL = MODELS / "learned_car_sim.npz"
SIM_WORLD = {"num_sequences": 9, "num_frames": 100, "seed": 101}


def test_every_shipped_model_records_what_it_was_trained_on(kitti_root):
    """KITTI's models' records recomputed from ../shared/kitti; the sample world's model's
    record names its generated world (recomputed in the slow test below)."""
    for path in sorted([*MODELS.glob("*.json"), *MODELS.glob("*.npz")]):
        training = read_training_data(path)
        if path == SIM_MODEL:
            assert (training.data, training.detector, training.cls, training.sequences) == \
                ("simtrain", "sim", "Car", SIM_WORLD["num_sequences"])
            assert 0.5 < training.theta_rank < 0.7
            continue
        cls = {"car": "Car", "pedestrian": "Pedestrian", "cyclist": "Cyclist"}[
            path.stem.split("_")[1]]
        assert (training.data, training.detector, training.cls, training.sequences) == \
            ("kitti", "pointrcnn", cls, 10), path
        # The record is that of the training detections, recomputed here.
        seqs = kitti_sequences(kitti_root, f"detections/pointrcnn/{cls}")
        boxes = BoxesCam.concatenate([s.detections.of_class(cls) for s in seqs])
        assert training == TrainingData.of(boxes, kitti_root,
                                           kitti_root / f"detections/pointrcnn/{cls}", cls,
                                           10), path
        assert set(training.feature_ranges) == set(CHECKED_FEATURES)


@pytest.mark.slow
def test_the_sample_worlds_model_is_what_its_command_makes_of_its_generated_world(tmp_path):
    """learned_car_sim.npz's record, its training-time rank included, recomputed from its
    training world rendered again, and its weights and settings made again by the command it
    records (about 2.5 minutes on 2 cores)."""
    from tracker.cli.train import main as train_main
    from tracker.cli.train import training_rank
    from tracker.learn.data import load_sequences
    from workbench.sim.generate import GenerateConfig, generate

    world = generate(tmp_path / "simtrain", GenerateConfig(**SIM_WORLD), progress=False,
                     workers=2)
    dets = world / "detections" / "sim" / "Car"
    names = [f"{i:04d}" for i in range(SIM_WORLD["num_sequences"])]
    boxes = BoxesCam.concatenate([Sequence(world, n, dets).detections.of_class("Car")
                                  for n in names])
    recorded = read_training_data(SIM_MODEL)
    assert replace(recorded, theta_rank=None) == TrainingData.of(boxes, world, dets, "Car",
                                                                 len(names))
    assert training_rank(SIM_MODEL, load_sequences(world, dets, names, "Car")) == \
        recorded.theta_rank
    shipped = np.load(SIM_MODEL)
    notes = json.loads(str(shipped["__model__"]))["notes"]
    args = notes["command"].replace("runs/simtrain", str(world)).split()[3:]
    assert args[args.index("--out") + 1] == "runs/learned_car_sim"
    args[args.index("--out") + 1] = str(tmp_path / "run")
    assert train_main(args) == 0
    made = np.load(tmp_path / "run" / "model.npz")
    assert made.files == shipped.files
    for key in made.files:
        if key != "__model__":
            assert np.array_equal(made[key], shipped[key]), key
    record, again = (json.loads(str(z["__model__"])) for z in (shipped, made))
    assert (again["tracker"], again["training_data"]) == (record["tracker"],
                                                          record["training_data"])


@pytest.mark.parametrize("model", ["learned_car.npz", "spatial_car.json"])
def test_the_shipped_car_models_fit_kittis_pointrcnn_detections(kitti_root, model):
    choice = choose_model("Car", MODELS / model)
    check = check_model_domain(choice, "Car", kitti_sequences(kitti_root))
    assert check.fits, check.failures
    assert check.detections == 28_022 and check.detector == "pointrcnn"
    assert check.score_ks < 0.01                     # the training detections themselves
    assert max(check.outside.values()) < 0.02        # 1 % lies outside by construction
    assert check.theta_rank > (0.99 if model.endswith(".json") else 0.8)


@pytest.mark.parametrize("change", sorted(FOREIGN_SCORES))
def test_the_learned_model_warns_on_scores_that_mean_something_else(kitti_root, change):
    """KITTI's own detections with their scores transformed: each test may catch it, and at
    least one does."""
    from tracker.costs import SequenceSensors
    from tracker.domain import detection_sample

    choice = choose_model("Car", MODELS / "learned_car.npz")
    tables = []
    for seq in kitti_sequences(kitti_root):
        boxes = seq.detections.of_class("Car")
        tables.append((boxes.replace(score=FOREIGN_SCORES[change](boxes.score)),
                       SequenceSensors.from_sequence(seq)))
    check = check_domain(choice.name, choice.training, "pointrcnn",
                         *detection_sample(choice.model, tables))
    assert not check.fits
    assert check.score_ks > SCORE_KS_MAX or max(check.outside.values()) > OUTSIDE_MAX
    assert check.warning().startswith("warning: model learned_car.npz was trained on "
                                      "pointrcnn Car detections of kitti")


def test_the_check_and_the_tracking_after_it_compute_each_sequences_inputs_once(
        kitti_root, monkeypatch, tmp_path):
    """tracker.track checks the domain over every sequence, then tracks them (two passes each):
    the model's input cache (tracker.costs.learned.InputCache) serves the tracking the inputs
    the check computed, and the result files are those of a model that computes them anew."""
    import tracker.costs.learned as learned
    from tracker.cli.track import main

    calls = []
    real = learned.detection_inputs

    def counted(detections, *args, **kwargs):
        calls.append(len(detections))
        return real(detections, *args, **kwargs)

    monkeypatch.setattr(learned, "detection_inputs", counted)
    seqs = ["0003", "0005", "0017"]
    args = ["--data", str(kitti_root), "--dets", str(kitti_root / CAR), "--seqs", ",".join(seqs)]
    assert main([*args, "--out", str(tmp_path / "cached")]) == 0
    assert len(calls) == len(seqs)                   # each sequence's once, by the check
    monkeypatch.setattr(learned, "INPUT_CACHE_BYTES", 0)    # the most recent entry only
    calls.clear()
    assert main([*args, "--out", str(tmp_path / "recent")]) == 0
    assert len(calls) == 2 * len(seqs)               # the check's, then the tracking's again
    for name in seqs:
        assert (tmp_path / "cached" / f"{name}.txt").read_bytes() == \
            (tmp_path / "recent" / f"{name}.txt").read_bytes()


def test_the_input_cache_keeps_the_most_recent_and_older_entries_within_its_bytes(
        monkeypatch):
    import tracker.costs.learned as learned
    from tracker.nets.inputs import DetectionInputs

    def inputs(rows):                    # 8 float64 features a row: 64 bytes a row
        return DetectionInputs(np.zeros((rows, 8)), None, None, None)

    monkeypatch.setattr(learned, "INPUT_CACHE_BYTES", 64 * 100)
    cache = learned.InputCache()
    cache.put(b"a", inputs(40))
    cache.put(b"b", inputs(40))
    assert cache.get(b"a") is not None and len(cache) == 2           # 80 rows fit
    cache.put(b"c", inputs(40))          # 120 rows: the least recently used (b) goes
    assert cache.get(b"b") is None and cache.get(b"a") is not None and len(cache) == 2
    big = inputs(500)
    cache.put(b"d", big)                 # over the budget alone: kept, every other one goes
    assert len(cache) == 1 and cache.get(b"d") is big
