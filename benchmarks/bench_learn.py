"""Benchmark of the learned cost model: training and inference speed, and the CV table.

    python benchmarks/bench_learn.py [--data ../shared/kitti] [--model PATH]
        [--cv-dirs DIR ...] [--run-cv K] [--repeat N]

Prints (single torch thread, as the commands run it):
1. seconds per end2end training step on one 10-frame window of the train split (forward,
   loss-augmented inference, backward, Adam), averaged over the split's windows;
2. network inference milliseconds per frame (inputs + nets, the tracker's two passes);
3. whole-split tracking frames per second with the learned model (Car, PointRCNN; the
   sequences' tables are read beforehand, so file reading is excluded) on the backend
   tracking uses (numpy for the shipped model), the same weights on the torch backend, and
   the spatial model, for comparison;
4. the paper's first table, end2end vs piecewise, cross-validated on the train split: MOTA,
   MOTP, MT, ML, IDS, FRAG, FP, FN, read from the ``cv.json`` of
   ``python -m tracker.train --cv K`` runs (by default the README's, kept in
   ``benchmarks/cv_runs``; ``--run-cv K`` first runs their commands again here: slow), plus the
   spatial model's leave-one-sequence-out figures stored with it by ``tracker.fit``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tracker.classes import tracked_class  # noqa: E402
from tracker.costs import CostModel, SequenceSensors  # noqa: E402
from tracker.costs.learned import load_learned_model  # noqa: E402
from tracker.learn.data import load_sequences, make_windows  # noqa: E402
from tracker.learn.train import TrainConfig, _step, new_net  # noqa: E402
from tracker.model_io import load_model  # noqa: E402
from tracker.sequence import Sequence  # noqa: E402
from tracker.track import Tracker  # noqa: E402

COLUMNS = ("mota", "motp", "mt", "ml", "ids", "frag", "fp", "fn")


def training_step_seconds(sequences, tracker, steps: int = 60) -> tuple[float, int]:
    config = TrainConfig(tracker=tracker, window=10, batch_windows=1)
    windows = make_windows(sequences, 10, 10, tracker, ("gt",))
    net = new_net(config, sequences, windows)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.lr)
    rng = np.random.default_rng(0)
    chosen = rng.choice(len(windows), min(steps, len(windows)), replace=False)
    _step(net, optimiser, [windows[chosen[0]]], config)            # warm-up
    start = time.perf_counter()
    for i in chosen:
        _step(net, optimiser, [windows[i]], config)
    return (time.perf_counter() - start) / len(chosen), int(np.mean(
        [windows[i].graph.n_det for i in chosen]))


class TimedModel(CostModel):
    """A cost model that adds up the time its ``costs`` take (the network part of tracking)."""

    def __init__(self, inner: CostModel):
        self.inner = inner
        self.seconds = 0.0

    def costs(self, graph, context):
        start = time.perf_counter()
        out = self.inner.costs(graph, context)
        self.seconds += time.perf_counter() - start
        return out

    def surely_dominated(self, graph, context):
        return self.inner.surely_dominated(graph, context)


def tracking_speed(model, config, sequences: list[Sequence]) -> tuple[float, float]:
    """(frames per second, cost-model milliseconds per frame) over ``sequences``."""
    for seq in sequences:                     # read the tables first: no file reading timed
        _ = seq.detections, seq.num_frames, seq.T_world_from_cam
    sensors = [SequenceSensors.from_sequence(s, config.use_ego_motion) for s in sequences]
    timed = TimedModel(model)
    tracker = Tracker(timed, config, reduced_costs=False)
    start = time.perf_counter()
    for seq, sens in zip(sequences, sensors, strict=True):
        tracker.track_detections(seq.detections, seq.num_frames, sens.T_world_from_cam,
                                 sensors=sens)
    elapsed = time.perf_counter() - start
    frames = sum(s.num_frames for s in sequences)
    return frames / elapsed, 1000 * timed.seconds / frames


#: The cross-validation runs behind the README's table (their cv.json and config.json; the fold
#: models are not kept): end2end as shipped (detection-weighted task loss), end2end with the
#: plain Hamming loss, end2end as in the paper, piecewise.
SHIPPED_CV_RUNS = [REPO / "benchmarks" / "cv_runs" / name
                   for name in ("cv_end2end_task_weights_2_1_1", "cv_end2end", "cv_end2end_pure",
                                "cv_piecewise")]


def print_cv_table(dirs: list[Path], spatial_notes: dict) -> None:
    print("\n4. cross-validated on the train split (held-out sequences; epochs and output "
          "settings chosen without them)")
    w = max([28] + [len(d.name) + 11 for d in dirs])     # "piecewise (NAME)" fits
    print(f"   {'model':{w}s}" + "".join(f"{c.upper():>8s}" for c in COLUMNS))
    for d in dirs:
        path = d / "cv.json"
        if not path.is_file():
            print(f"   {d.name:{w}s} (no {path}; run python -m tracker.train --cv 5 --out {d})")
            continue
        report = json.loads(path.read_text())
        mode = json.loads((d / "config.json").read_text())["train"]["mode"]
        row = report["nested"]
        cells = "".join(f"{100 * row[c]:8.2f}" if c in ("mota", "motp", "mt", "ml")
                        else f"{int(row[c]):8d}" for c in COLUMNS)
        print(f"   {mode + ' (' + d.name + ')':{w}s}{cells}")
        match = report["matching"]
        best_classic = min((v["error"], k) for k, v in match.items() if k != "match_net")
        print(f"   {'':{w}s}matching error {100 * match['match_net']['error']:.2f} % "
              f"(best classic: {best_classic[1]} {100 * best_classic[0]:.2f} %, ratio "
              f"{match['match_net']['error'] / best_classic[0]:.2f})")
    if spatial_notes:
        print(f"   {'spatial (LOSO, tracker.fit)':{w}s}{100 * spatial_notes['loso_cv_mota']:8.2f}"
              f"{'':24s}{spatial_notes['loso_cv_ids']:8d}   (other fields not stored)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "kitti")
    parser.add_argument("--model", type=Path, default=None,
                        help="learned model (default: the shipped one)")
    parser.add_argument("--cv-dirs", type=Path, nargs="*", default=None,
                        help="--cv run folders (default: the runs behind the README's table, "
                             "benchmarks/cv_runs; with --run-cv: the new runs)")
    parser.add_argument("--run-cv", type=int, default=0, metavar="K",
                        help="first run the table's runs again with K folds (their commands, "
                             "out under runs/; about 5 minutes each)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="tracking passes per model (the best is printed)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cls = tracked_class("Car")
    dets = args.data / "detections" / "pointrcnn" / "Car"
    model_path = args.model or cls.learned_model_path
    model, config = load_model(model_path)
    spatial, spatial_config = load_model(cls.spatial_model_path)
    names = sorted(p.stem for p in dets.glob("*.txt"))
    sequences = load_sequences(args.data, dets, names)
    print(f"learned model {model_path}; {len(names)} train sequences, "
          f"{sum(s.num_frames for s in sequences)} frames")

    seconds, n_det = training_step_seconds(sequences, config)
    print(f"1. training step (end2end, one 10-frame window, ~{n_det} detections): "
          f"{seconds:.4f} s")
    raw = [Sequence(args.data, n, dets) for n in names]
    runs = {"learned": (model, config), "spatial": (spatial, spatial_config)}
    if model.backend != "torch":
        runs["learned on torch"] = (load_learned_model(model_path, backend="torch")[0], config)
    # Best of --repeat passes, the models interleaved: the machine's load changes meanwhile.
    best: dict[str, tuple[float, float]] = {}
    for _ in range(args.repeat):
        for name, (m, c) in runs.items():
            fps, net_ms = tracking_speed(m, c, raw)
            if fps > best.get(name, (0.0, 0.0))[0]:
                best[name] = (fps, net_ms)
    fps, net_ms = best["learned"]
    print(f"2. network inference: {net_ms:.3f} ms per frame (the cost model's share of "
          f"tracking: inputs + nets, both passes; {model.backend} backend)")
    print(f"3. whole-split tracking with the learned model: {fps:.0f} frames/s "
          f"({model.backend} backend; goal >= 300; best of {args.repeat})")
    if "learned on torch" in best:
        torch_fps, torch_ms = best["learned on torch"]
        print(f"   the same weights on the torch backend: {torch_fps:.0f} frames/s "
              f"({torch_ms:.3f} ms per frame in the cost model)")
    print(f"   the spatial model, same run: {best['spatial'][0]:.0f} frames/s")

    if args.run_cv:
        # The table's runs again, each with the command in its config.json (K folds, out under
        # runs/), then the table of the new runs.
        import shlex

        from tracker.cli.train import main as train_main

        dirs = []
        for shipped in SHIPPED_CV_RUNS:
            argv = shlex.split(json.loads((shipped / "config.json").read_text())["command"])[3:]
            out = REPO / "runs" / shipped.name
            for option, value in (("--out", str(out)), ("--cv", str(args.run_cv)),
                                  ("--data", str(args.data)), ("--dets", str(dets))):
                i = argv.index(option)
                argv[i + 1] = value
            train_main(argv)
            dirs.append(out)
        args.cv_dirs = args.cv_dirs or dirs
    args.cv_dirs = args.cv_dirs or SHIPPED_CV_RUNS
    notes = json.loads(cls.spatial_model_path.read_text()).get("notes", {})
    print_cv_table(args.cv_dirs, notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
