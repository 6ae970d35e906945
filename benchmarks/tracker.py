"""The tracker core: speed, solve times, scaling, memory, train-split quality.

    python -m benchmarks.tracker [--data ../shared/kitti] [--model PATH] [--max-dets 100000]
        [--repeat 3] [--quick] [--json | --out FILE]

1. tracking frames per second over the train-split Car detections (the model's settings,
   detections read beforehand: file reading excluded): with the BEV IoU in numpy, then with
   the compiled kernel (tracker.kernels, where numba is installed) in the CLI's configuration
   (reduced costs not computed), with reduced costs (the workbench's) and with the other
   solver; and the whole-process start-up of ``python -m tracker.track`` on a short sequence;
2. whole-sequence solve times of sequence 0020 with the LP (GLOP) and the min-cost flow;
3. solve time against the number of detections on synthetic graphs, and peak memory;
4. the devkit 2D MOTA / IDS (car) of the model on the train split, and the
   leave-one-sequence-out cross-validation figures stored with a spatial model by
   ``tracker.fit`` (skipped with ``--quick``).

The default ``--model`` is the shipped spatial Car model (``tracker/models/spatial_car.json``);
:mod:`benchmarks.learn` measures the learned one. Best of ``--repeat`` runs everywhere.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import best_of, peak_rss_mb

NAME = "tracker"
SUMMARY = [
    ("train split, spatial model, compiled BEV-IoU kernel (the CLI's settings)",
     ("speed", "cli", "frames_per_s"), "{:,.0f} frames/s"),
    ("the same, BEV IoU in numpy", ("speed", "numpy", "frames_per_s"), "{:,.0f} frames/s"),
    ("the same with the LP solver, duals included", ("speed", "lp", "frames_per_s"),
     "{:,.0f} frames/s"),
    ("`import tracker.cli.track`", ("startup", "import_s"), "{:.3f} s"),
    ("`python -m tracker.track --seqs 0017`, whole process, default (learned) model",
     ("startup", "track_0017_s"), "{:.2f} s"),
    ("train split, car, 2D, spatial model, one pass: MOTA", ("quality", "mota_pct"), "{:.2f} %"),
    ("the same: IDS", ("quality", "ids"), "{:d}"),
]


def synthetic_detections(n_det: int, per_frame: int = 10, seed: int = 0):
    """``per_frame`` cars on straight lanes plus 20 % clutter, ~n_det detections in all."""
    import numpy as np

    from tracker.boxes import BoxesCam

    rng = np.random.default_rng(seed)
    n_frames = max(1, n_det // per_frame)
    frames = np.repeat(np.arange(n_frames), per_frame)
    lane = np.tile(np.arange(per_frame), n_frames)
    z0 = rng.uniform(5, 60, per_frame)
    speed = rng.uniform(-1.0, 1.0, per_frame)
    z = (z0[lane] + speed[lane] * frames) % 70 + 2
    x = 3.5 * lane - 3.5 * per_frame / 2 + rng.normal(0, 0.1, len(frames))
    score = rng.normal(6, 2, len(frames))
    clutter = rng.random(len(frames)) < 0.2
    x[clutter] = rng.uniform(-20, 20, clutter.sum())
    score[clutter] = rng.normal(-1, 1.5, clutter.sum())
    n = len(frames)
    xyz = np.column_stack([x, np.full(n, 1.6), z])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)),
                           rotation_y_rad=np.zeros(n), frame=frames, cls_name=["Car"] * n,
                           box2d_px=np.tile([500.0, 150.0, 600.0, 220.0], (n, 1)), score=score)


def bench_speed(data: Path, model, config, repeat: int) -> dict:
    """Frames per second of ``Tracker.track_sequence`` over the train-split Car detections.

    Sequences (detections, poses, calibration) are read before the clock starts. The headline
    (``cli``) is the CLI's configuration (``python -m tracker.track``: the model's solver,
    final reduced costs not computed); ``workbench`` adds the reduced costs the workbench
    shows; the other solver's key is its name.
    """
    import tracker.geometry as geometry
    from tracker.sequence import Sequence
    from tracker.solve import SOLVERS
    from tracker.tracking import Tracker

    dets_dir = data / "detections" / "pointrcnn" / "Car"
    names = sorted(p.stem for p in dets_dir.glob("*.txt"))
    seqs = [Sequence(data, n, dets_dir) for n in names]
    dets = sum(len(s.detections) for s in seqs)
    _ = [s.calib for s in seqs if s.poses is not None]
    frames = sum(s.num_frames for s in seqs)
    out = {"frames": frames, "detections": dets, "solver": config.solver,
           "kernel": _numba_version()}

    def timed(tracker) -> dict:
        seconds, _ = best_of(lambda: [tracker.track_sequence(s) for s in seqs], repeat)
        return {"seconds": seconds, "frames_per_s": frames / seconds,
                "detections_per_s": dets / seconds}

    # The numpy BEV IoU first (the compiled kernel not loaded yet), then with the kernel.
    limit, geometry.KERNEL_MIN_PAIRS = geometry.KERNEL_MIN_PAIRS, 1 << 62
    try:
        out["numpy"] = timed(Tracker(model, config, reduced_costs=False))
    finally:
        geometry.KERNEL_MIN_PAIRS = limit
    out["cli"] = timed(Tracker(model, config, reduced_costs=False))
    out["workbench"] = timed(Tracker(model, config, reduced_costs=True))
    for other in SOLVERS:
        if other != config.solver:
            out[other] = timed(Tracker(model, replace(config, solver=other), reduced_costs=True))
    return out


def _numba_version() -> str | None:
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


def bench_startup(data: Path, repeat: int) -> dict:
    """Whole-process wall time of ``python -m tracker.track`` on one short sequence (0017,
    145 frames) with the default model, and of importing the command alone; best of N."""
    dets = data / "detections" / "pointrcnn" / "Car"
    out = {}
    for key, argv in (("import_s", ["-c", "import tracker.cli.track"]),
                      ("track_0017_s", ["-m", "tracker.track", "--data", str(data), "--dets",
                                        str(dets), "--seqs", "0017"])):
        times = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as tmp:
                extra = ["--out", str(Path(tmp) / "out")] if "-m" in argv else []
                start = time.perf_counter()
                subprocess.run([sys.executable, *argv, *extra], cwd=_cli.REPO, check=True,
                               capture_output=True)
                times.append(time.perf_counter() - start)
        out[key] = min(times)
    return out


def bench_sequence(data: Path, model, config, repeat: int, name: str = "0020") -> dict:
    from tracker.costs import CostContext
    from tracker.graph import build_graph
    from tracker.sequence import Sequence
    from tracker.solve import solve
    from tracker.tracking import Tracker

    seq = Sequence(data, name, data / "detections" / "pointrcnn" / "Car")
    dets = seq.detections
    record = Tracker(model, config).track_detections(dets, seq.num_frames).windows[0]
    graphs = [(f"final graph (velocity-gated, max gap {config.graph.max_gap})", record.graph,
               record.costs)]
    if record.first_pass_graph is not None:
        first = record.first_pass_graph
        graphs.append((f"first-pass graph (max gap {config.first_pass_max_gap})", first,
                       model.costs(first, CostContext())))
    one = build_graph(dets, replace(config.graph, max_gap=1))
    graphs.append(("consecutive links only", one, model.costs(one, CostContext())))
    build_s, _ = best_of(lambda: build_graph(dets, replace(config.graph, max_gap=1)), repeat)
    out = {"sequence": name, "frames": seq.num_frames, "detections": len(dets),
           "consecutive_graph_build_ms": 1e3 * build_s, "graphs": {}}
    for label, graph, costs in graphs:
        row = {"links": graph.n_link, "variables": graph.n_variables,
               "constraints": graph.n_constraints}
        for solver in ("mcf", "lp"):
            best = min((solve(graph, costs, solver) for _ in range(repeat)),
                       key=lambda sol: sol.solve_time_s)
            row[solver] = {"solve_ms": 1e3 * best.solve_time_s,
                           "dual_ms": 1e3 * best.dual_time_s, "objective": best.objective,
                           "detections_kept": int(best.y[graph.det_slice].sum())}
        out["graphs"][label] = row
    return out


def bench_scaling(model, config, max_dets: int, max_gap: int) -> dict:
    from tracker.costs import CostContext
    from tracker.graph import build_graph
    from tracker.solve import solve

    graph_config = replace(config.graph, max_gap=max_gap)
    rows = []
    for n in (n for n in (1_000, 3_000, 10_000, 30_000, 100_000) if n <= max_dets):
        dets = synthetic_detections(n)
        tracemalloc.start()
        start = time.perf_counter()
        graph = build_graph(dets, graph_config)
        graph_s = time.perf_counter() - start
        start = time.perf_counter()
        costs = model.costs(graph, CostContext())
        costs_s = time.perf_counter() - start
        _, py_peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        mcf = solve(graph, costs, "mcf")
        lp = solve(graph, costs, "lp")
        assert abs(mcf.objective - lp.objective) < 1e-6 * max(1.0, abs(lp.objective)) + 1e-3
        rows.append({"detections": graph.n_det, "links": graph.n_link, "graph_ms": 1e3 * graph_s,
                     "costs_ms": 1e3 * costs_s, "mcf_ms": 1e3 * mcf.solve_time_s,
                     "mcf_duals_ms": 1e3 * mcf.dual_time_s, "lp_ms": 1e3 * lp.solve_time_s,
                     "python_peak_mb": py_peak / 2**20, "peak_rss_mb": peak_rss_mb()})
    return {"max_gap": max_gap, "gate_base_m": graph_config.gate_base_m,
            "max_speed_mps": graph_config.max_speed_mps, "rows": rows}


def bench_quality(data: Path, model, config, model_path: Path) -> dict:
    """Devkit 2D CLEAR MOT (car) of one tracking pass over the labelled sequences with
    detections, as ``python -m tracker.track`` then ``python -m tracker.evaluate`` give it."""
    from tracker.metrics import EvalConfig, evaluate
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker

    dets_dir = data / "detections" / "pointrcnn" / "Car"
    names = sorted({p.stem for p in (data / "training" / "label_02").glob("*.txt")}
                   & {p.stem for p in dets_dir.glob("*.txt")})
    seqs = [Sequence(data, n, dets_dir) for n in names]
    tracker = Tracker(model, config, reduced_costs=False)
    tracks = {s.name: tracker.track_sequence(s).tracks for s in seqs}
    ev = evaluate({s.name: s.gt for s in seqs}, tracks, {s.name: s.num_frames for s in seqs},
                  EvalConfig(cls="car", mode="2d"))
    t = ev.total
    out = {"sequences": len(seqs), "mota_pct": 100 * t.mota, "ids": t.ids, "fp": t.fp,
           "fn": t.fn, "n_gt": t.n_gt, "per_sequence": {
               name: {"mota_pct": 100 * m.mota if m.n_gt else None, "ids": m.ids, "fp": m.fp,
                      "fn": m.fn} for name, m in ev.per_sequence.items()}}
    notes = json.loads(model_path.read_text()).get("notes", {}) \
        if model_path.suffix == ".json" else {}
    if "loso_cv_mota" in notes:
        out.update(loso_cv_mota_pct=100 * notes["loso_cv_mota"], loso_cv_ids=notes["loso_cv_ids"],
                   loso_candidates=notes.get("candidates"))
    return out


def measure(args) -> dict:
    from tracker.model_io import load_model

    data, model_path = Path(args.data), Path(args.model)
    model, config = load_model(model_path)
    out = {"model": _cli.shown_path(model_path), "solver": config.solver,
           "max_gap": config.graph.max_gap, "two_pass": config.two_pass,
           "window": config.window, "repeat": args.repeat}
    have_data = (data / "detections" / "pointrcnn" / "Car").is_dir()
    if have_data:
        _cli.progress("1. tracking speed over the train split")
        out["speed"] = bench_speed(data, model, config, args.repeat)
        out["startup"] = bench_startup(data, args.repeat)
        _cli.progress("2. whole-sequence solve, 0020")
        out["sequence"] = bench_sequence(data, model, config, args.repeat)
    else:
        _cli.progress(f"(no KITTI data at {data}: skipping 1, 2 and 4)")
    _cli.progress("3. scaling on synthetic graphs")
    out["scaling"] = [bench_scaling(model, config, args.max_dets, max_gap=1),
                      bench_scaling(model, config, min(args.max_dets, 30_000), max_gap=3)]
    if have_data and not args.quick:
        _cli.progress("4. quality on the train split")
        out["quality"] = bench_quality(data, model, config, model_path)
    return out


def table(f: dict) -> list[str]:
    lines = [f"model {f['model']}; solver {f['solver']}, max gap {f['max_gap']}, two-pass "
             f"{f['two_pass']}, window {f['window'] or 'whole sequence'}; best of {f['repeat']}"]
    if "speed" in f:
        s = f["speed"]
        lines.append(f"1. tracking speed, train split ({s['frames']} frames, {s['detections']} "
                     f"detections; file reading excluded)")
        labels = {"numpy": f"{s['solver']}, without reduced costs, BEV IoU in numpy",
                  "cli": f"{s['solver']}, without reduced costs (the CLI)",
                  "workbench": f"{s['solver']}, with reduced costs (the workbench)"}
        kernel = f", BEV IoU compiled (numba {s['kernel']})" if s["kernel"] else ", numpy"
        for key, r in s.items():
            if not isinstance(r, dict):
                continue
            label = labels.get(key, f"{key}, duals included")
            lines.append(f"   {r['frames_per_s']:7,.0f} frames/s ({r['detections_per_s']:,.0f} "
                         f"detections/s): {label}{'' if key == 'numpy' else kernel}")
        st = f["startup"]
        lines.append(f"   start-up: import tracker.cli.track {st['import_s']:.3f} s; python -m "
                     f"tracker.track --seqs 0017 (default model) {st['track_0017_s']:.3f} s")
        q = f["sequence"]
        lines.append(f"2. sequence {q['sequence']}: {q['frames']} frames, {q['detections']} "
                     f"detections; consecutive-link graph built in "
                     f"{q['consecutive_graph_build_ms']:.1f} ms")
        for label, g in q["graphs"].items():
            lines.append(f"   {label}: {g['links']} links, {g['variables']} variables, "
                         f"{g['constraints']} constraints")
            for solver in ("mcf", "lp"):
                r = g[solver]
                extra = (f" + {r['dual_ms']:.1f} ms node potentials" if solver == "mcf"
                         else " (duals included)")
                lines.append(f"     {solver}: {r['solve_ms']:7.1f} ms{extra}; objective "
                             f"{r['objective']:.4f}, {r['detections_kept']} detections kept")
    lines.append("3. scaling on synthetic graphs (10 cars per frame + 20 % clutter)")
    for sc in f["scaling"]:
        lines.append(f"   links up to {sc['max_gap']} frame(s), gate {sc['gate_base_m']} m + "
                     f"{sc['max_speed_mps']} m/s")
        lines.append(f"   {'detections':>10} {'links':>9} {'graph ms':>9} {'costs ms':>9} "
                     f"{'mcf ms':>9} {'mcf duals':>9} {'lp ms':>9} {'py peak MB':>10} "
                     f"{'rss MB':>8}")
        for r in sc["rows"]:
            lines.append(f"   {r['detections']:>10,} {r['links']:>9,} {r['graph_ms']:>9.1f} "
                         f"{r['costs_ms']:>9.1f} {r['mcf_ms']:>9.1f} {r['mcf_duals_ms']:>9.1f} "
                         f"{r['lp_ms']:>9.1f} {r['python_peak_mb']:>10.1f} "
                         f"{r['peak_rss_mb']:>8.0f}")
    if "quality" in f:
        q = f["quality"]
        lines.append(f"4. train split ({q['sequences']} sequences, one pass): MOTA "
                     f"{q['mota_pct']:.2f} %, IDS {q['ids']}, FP {q['fp']}, FN {q['fn']}, "
                     f"n_gt {q['n_gt']}")
        for name, r in q["per_sequence"].items():
            mota = f"{r['mota_pct']:6.2f} %" if r["mota_pct"] is not None else "   n/a  "
            lines.append(f"   {name}: MOTA {mota}  IDS {r['ids']:3d}  FP {r['fp']:4d}  "
                         f"FN {r['fn']:4d}")
        if "loso_cv_mota_pct" in q:
            lines.append(f"   leave-one-sequence-out CV (tracker.fit): MOTA "
                         f"{q['loso_cv_mota_pct']:.2f} %, IDS {q['loso_cv_ids']}")
    return lines


def main(argv: list[str] | None = None) -> int:
    from tracker.classes import tracked_class

    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--model", type=Path, default=tracked_class("car").spatial_model_path)
    p.add_argument("--max-dets", type=int, default=100_000)
    p.add_argument("--repeat", type=int, default=3, help="runs per figure; the fastest counts")
    p.add_argument("--quick", action="store_true", help="skip the quality evaluation")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
