"""The learned cost model: training and inference speed, and the cross-validation table.

    python -m benchmarks.learn [--data ../shared/kitti] [--model PATH] [--cv-dirs DIR ...]
        [--run-cv K] [--repeat 3] [--steps 60] [--skip-speed] [--json | --out FILE]

Measured with a single torch thread, as the commands run it:

1. seconds per end2end training step on one 10-frame window of the train split (forward,
   loss-augmented inference, backward, Adam), averaged over ``--steps`` of the split's windows;
2. network inference milliseconds per frame (inputs + nets, the tracker's two passes);
3. whole-split tracking frames per second with the learned model (Car, PointRCNN; the
   sequences' tables are read beforehand, so file reading is excluded) on the backend
   tracking uses (numpy for the shipped model), the same weights on the torch backend, and
   the spatial model, for comparison (best of ``--repeat``, the models interleaved);
4. the paper's first table, end2end vs piecewise, cross-validated on the train split: MOTA,
   MOTP, MT, ML, IDS, FRAG, FP, FN and the matching error, read from the ``cv.json`` of
   ``python -m tracker.train --cv K`` runs (by default those of ``docs/experiments.md``, kept
   in ``benchmarks/cv_runs``; ``--run-cv K`` first runs their commands again here, out under
   ``runs/``: slow), plus the spatial model's leave-one-sequence-out figures stored with it
   by ``tracker.fit``. ``--skip-speed`` gives this table alone.
5. ``--sample``: the sample world's model (the shipped model chosen for the sample's ``sim``
   detections, or ``--sample-model``) on the sample
   (``sample_data/rendered``, rendered on first use): seconds per end2end training step with
   its branches (``tracker.train``'s batch: 4 windows of 10 frames, its crop size where it has
   the appearance branch), network inference milliseconds per frame and tracking frames per
   second on the backend tracking uses.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

from benchmarks import _cli

NAME = "learn"
COLUMNS = ("mota", "motp", "mt", "ml", "ids", "frag", "fp", "fn")
SUMMARY = [
    ("end2end training step, one 10-frame window", ("speed", "training_step_ms"), "{:.1f} ms"),
    ("network inference (inputs + nets, both passes)", ("speed", "inference_ms_per_frame"),
     "{:.3f} ms per frame"),
    ("train-split tracking with the shipped learned model (numpy)",
     ("speed", "frames_per_s", "learned"), "{:,.0f} frames/s"),
    ("the same weights on torch", ("speed", "frames_per_s", "learned on torch"),
     "{:,.0f} frames/s"),
    ("sample model (learned_car_sim.npz, geometry + BEV + frontal view): end2end training "
     "step, 4 windows", ("sample", "training_step_ms"), "{:.1f} ms"),
    ("sample model: network inference on the sample", ("sample", "inference_ms_per_frame"),
     "{:.3f} ms per frame"),
    ("sample model: tracking the sample (3 sequences)", ("sample", "frames_per_s"),
     "{:,.0f} frames/s"),
]
#: The cross-validation runs of docs/experiments.md's table (their cv.json and config.json; the
#: fold models are not kept): end2end as shipped (detection-weighted task loss), end2end with
#: the plain Hamming loss, end2end as in the paper, piecewise.
SHIPPED_CV_RUNS = [_cli.REPO / "benchmarks" / "cv_runs" / name
                   for name in ("cv_end2end_task_weights_2_1_1", "cv_end2end", "cv_end2end_pure",
                                "cv_piecewise")]


def training_step_seconds(sequences, tracker, steps: int, net_config=None, batch: int = 1
                          ) -> tuple[float, int]:
    """(seconds per end2end step of ``batch`` 10-frame windows, mean detections per window);
    ``net_config``: the architecture (None: the default)."""
    import numpy as np
    import torch

    from tracker.learn.data import make_windows
    from tracker.learn.train import TrainConfig, _step, new_net

    extra = {} if net_config is None else {"net": net_config}
    config = TrainConfig(tracker=tracker, window=10, batch_windows=batch, **extra)
    windows = make_windows(sequences, 10, 10, tracker, ("gt",))
    net = new_net(config, sequences, windows)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.lr)
    rng = np.random.default_rng(0)
    chosen = rng.choice(len(windows), min(steps * batch, len(windows)), replace=False)
    batches = [chosen[i:i + batch] for i in range(0, len(chosen) - batch + 1, batch)]
    _step(net, optimiser, [windows[i] for i in batches[0]], config)            # warm-up
    start = time.perf_counter()
    for b in batches:
        _step(net, optimiser, [windows[i] for i in b], config)
    return (time.perf_counter() - start) / len(batches), int(np.mean(
        [windows[i].graph.n_det for i in chosen]))


def timed_model(inner):
    """A cost model that adds up the time its ``costs`` take (the network part of tracking)."""
    from tracker.costs import CostModel

    class TimedModel(CostModel):
        def __init__(self):
            self.seconds = 0.0

        def costs(self, graph, context):
            start = time.perf_counter()
            out = inner.costs(graph, context)
            self.seconds += time.perf_counter() - start
            return out

        def surely_dominated(self, graph, context):
            return inner.surely_dominated(graph, context)

    return TimedModel()


def tracking_speed(model, config, sequences) -> tuple[float, float]:
    """(frames per second, cost-model milliseconds per frame) over ``sequences``."""
    from tracker.costs import SequenceSensors
    from tracker.tracking import Tracker

    for seq in sequences:                     # read the tables first: no file reading timed
        _ = seq.detections, seq.num_frames, seq.T_world_from_cam
    sensors = [SequenceSensors.from_sequence(s, config.use_ego_motion) for s in sequences]
    timed = timed_model(model)
    tracker = Tracker(timed, config, reduced_costs=False)
    start = time.perf_counter()
    for seq, sens in zip(sequences, sensors, strict=True):
        tracker.track_detections(seq.detections, seq.num_frames, sens.T_world_from_cam,
                                 sensors=sens)
    elapsed = time.perf_counter() - start
    frames = sum(s.num_frames for s in sequences)
    return frames / elapsed, 1000 * timed.seconds / frames


def measure_speed(args, model_path: Path) -> dict:
    from tracker.classes import tracked_class
    from tracker.costs.learned import load_learned_model
    from tracker.learn.data import load_sequences
    from tracker.model_io import load_model
    from tracker.sequence import Sequence

    dets = args.data / "detections" / "pointrcnn" / "Car"
    model, config = load_model(model_path)
    spatial, spatial_config = load_model(tracked_class("Car").spatial_model_path)
    names = sorted(p.stem for p in dets.glob("*.txt"))
    _cli.progress("loading the train split")
    sequences = load_sequences(args.data, dets, names)
    _cli.progress(f"1. {args.steps} training steps")
    seconds, n_det = training_step_seconds(sequences, config, args.steps)
    raw = [Sequence(args.data, n, dets) for n in names]
    runs = {"learned": (model, config), "spatial": (spatial, spatial_config)}
    if model.backend != "torch":
        runs["learned on torch"] = (load_learned_model(model_path, backend="torch")[0], config)
    best: dict[str, tuple[float, float]] = {}
    for i in range(args.repeat):
        _cli.progress(f"2-3. tracking, pass {i + 1} of {args.repeat}")
        for name, (m, c) in runs.items():
            fps, net_ms = tracking_speed(m, c, raw)
            if fps > best.get(name, (0.0, 0.0))[0]:
                best[name] = (fps, net_ms)
    return {"sequences": len(names), "frames": sum(s.num_frames for s in sequences),
            "backend": model.backend, "steps": args.steps, "repeat": args.repeat,
            "training_step_ms": 1000 * seconds, "window_detections": n_det,
            "inference_ms_per_frame": best["learned"][1],
            "frames_per_s": {name: fps for name, (fps, _) in best.items()},
            "cost_model_ms_per_frame": {name: ms for name, (_, ms) in best.items()}}


def measure_sample(args) -> dict:
    """Section 5 of the module docstring."""
    from tracker.learn.data import load_sequences
    from tracker.model_io import choose_model
    from tracker.sequence import Sequence
    from workbench.sim.sample_data import ensure_sample_data

    root = ensure_sample_data()
    dets = root / "detections" / "sim" / "Car"
    choice = choose_model("Car", args.sample_model, detector="sim")
    model, config = choice.model, choice.config
    net = model.config
    crop_px = net.crop_px if "appearance" in net.branches else None
    names = sorted(p.stem for p in dets.glob("*.txt"))
    _cli.progress("5. the sample model: loading the sample")
    sequences = load_sequences(root, dets, names, "Car", crop_px)
    steps = max(1, min(args.steps, 10))
    _cli.progress(f"5. the sample model: {steps} training steps")
    seconds, n_det = training_step_seconds(sequences, config, steps, net, batch=4)
    raw = [Sequence(root, n, dets) for n in names]
    best = (0.0, 0.0)
    for _ in range(args.repeat):
        fps, net_ms = tracking_speed(model, config, raw)
        best = max(best, (fps, net_ms))
    return {"model": _cli.shown_path(choice.path), "branches": list(net.branches),
            "crop_px": crop_px, "backend": model.backend, "sequences": len(names),
            "frames": sum(s.num_frames for s in sequences), "batch_windows": 4,
            "training_step_ms": 1000 * seconds, "window_detections": n_det,
            "inference_ms_per_frame": best[1], "frames_per_s": best[0]}


def run_cv_again(args) -> list[Path]:
    """The table's runs again, each with the command in its config.json (K folds, out under
    runs/)."""
    from tracker.cli.train import main as train_main

    dets = args.data / "detections" / "pointrcnn" / "Car"
    dirs = []
    for shipped in SHIPPED_CV_RUNS:
        argv = shlex.split(json.loads((shipped / "config.json").read_text())["command"])[3:]
        out = _cli.REPO / "runs" / shipped.name
        for option, value in (("--out", str(out)), ("--cv", str(args.run_cv)),
                              ("--data", str(args.data)), ("--dets", str(dets))):
            argv[argv.index(option) + 1] = value
        train_main(argv)
        dirs.append(out)
    return dirs


def cv_table(dirs: list[Path]) -> dict:
    from tracker.classes import tracked_class

    rows = {}
    for d in dirs:
        path = d / "cv.json"
        if not path.is_file():
            rows[d.name] = {"missing": str(path)}
            continue
        report = json.loads(path.read_text())
        mode = json.loads((d / "config.json").read_text())["train"]["mode"]
        row = report["nested"]
        match = report["matching"]
        best_error, best_name = min((v["error"], k) for k, v in match.items()
                                    if k != "match_net")
        rows[d.name] = {"mode": mode, **{c: row[c] for c in COLUMNS},
                        "matching_error": match["match_net"]["error"],
                        "best_classic": best_name, "best_classic_error": best_error}
    notes = json.loads(tracked_class("Car").spatial_model_path.read_text()).get("notes", {})
    spatial = ({"loso_cv_mota": notes["loso_cv_mota"], "loso_cv_ids": notes["loso_cv_ids"]}
               if "loso_cv_mota" in notes else None)
    return {"runs": rows, "spatial": spatial}


def measure(args) -> dict:
    import torch

    from tracker.classes import tracked_class

    torch.set_num_threads(1)
    model_path = args.model or tracked_class("Car").learned_model_path
    out = {"model": _cli.shown_path(model_path)}
    if not args.skip_speed:
        out["speed"] = measure_speed(args, model_path)
    if args.sample:
        out["sample"] = measure_sample(args)
    dirs = args.cv_dirs or (run_cv_again(args) if args.run_cv else SHIPPED_CV_RUNS)
    out["cv"] = cv_table(dirs)
    return out


def table(f: dict) -> list[str]:
    lines = []
    if "speed" in f:
        s = f["speed"]
        fps = s["frames_per_s"]
        lines += [f"learned model {f['model']}; {s['sequences']} train sequences, {s['frames']} "
                  f"frames",
                  f"1. training step (end2end, one 10-frame window, ~{s['window_detections']} "
                  f"detections): {s['training_step_ms']:.1f} ms",
                  f"2. network inference: {s['inference_ms_per_frame']:.3f} ms per frame (the "
                  f"cost model's share of tracking; {s['backend']} backend)",
                  f"3. whole-split tracking with the learned model: {fps['learned']:.0f} "
                  f"frames/s ({s['backend']} backend; best of {s['repeat']})"]
        if "learned on torch" in fps:
            lines.append(f"   the same weights on the torch backend: "
                         f"{fps['learned on torch']:.0f} frames/s")
        lines.append(f"   the spatial model, same run: {fps['spatial']:.0f} frames/s")
    cv = f["cv"]
    lines.append("4. cross-validated on the train split (held-out sequences; epochs and output "
                 "settings chosen without them)")
    w = max([28] + [len(name) + len(r.get("mode", "")) + 3 for name, r in cv["runs"].items()])
    lines.append(f"   {'model':{w}s}" + "".join(f"{c.upper():>8s}" for c in COLUMNS))
    for name, r in cv["runs"].items():
        if "missing" in r:
            lines.append(f"   {name:{w}s} (no {r['missing']})")
            continue
        cells = "".join(f"{100 * r[c]:8.2f}" if c in ("mota", "motp", "mt", "ml")
                        else f"{int(r[c]):8d}" for c in COLUMNS)
        lines.append(f"   {r['mode'] + ' (' + name + ')':{w}s}{cells}")
        lines.append(f"   {'':{w}s}matching error {100 * r['matching_error']:.2f} % (best "
                     f"classic: {r['best_classic']} {100 * r['best_classic_error']:.2f} %, ratio "
                     f"{r['matching_error'] / r['best_classic_error']:.2f})")
    if cv["spatial"]:
        sp = cv["spatial"]
        lines.append(f"   {'spatial (LOSO, tracker.fit)':{w}s}{100 * sp['loso_cv_mota']:8.2f}"
                     f"{'':24s}{sp['loso_cv_ids']:8d}   (other fields not stored)")
    if "sample" in f:
        s = f["sample"]
        crop = f", {s['crop_px']} px crops" if s["crop_px"] else ""
        lines += [f"5. the sample model {s['model']} ({', '.join(s['branches'])}{crop}; "
                  f"{s['backend']} backend) on the sample's {s['sequences']} sequences, "
                  f"{s['frames']} frames",
                  f"   training step (end2end, {s['batch_windows']} 10-frame windows, "
                  f"~{s['window_detections']} detections each): {s['training_step_ms']:.1f} ms",
                  f"   network inference: {s['inference_ms_per_frame']:.3f} ms per frame; "
                  f"tracking {s['frames_per_s']:.0f} frames/s"]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--model", type=Path, default=None,
                   help="learned model (default: the shipped one)")
    p.add_argument("--cv-dirs", type=Path, nargs="*", default=None,
                   help="--cv run folders (default: the runs of docs/experiments.md, "
                        "benchmarks/cv_runs; with --run-cv: the new runs)")
    p.add_argument("--run-cv", type=int, default=0, metavar="K",
                   help="first run the table's runs again with K folds (their commands, out "
                        "under runs/; about 5 minutes each)")
    p.add_argument("--repeat", type=int, default=3,
                   help="tracking passes per model (the best counts)")
    p.add_argument("--steps", type=int, default=60, help="training steps timed")
    p.add_argument("--skip-speed", action="store_true", help="only the CV table")
    p.add_argument("--sample", action="store_true",
                   help="also time the sample world's model on the sample (section 5)")
    p.add_argument("--sample-model", type=Path, default=None,
                   help="with --sample: this model instead of the one chosen for the sample")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
