"""Benchmark of the tracker core: speed, solve times, scaling, memory, train-split quality.

    python benchmarks/bench_tracker.py [--data ../shared/kitti] [--max-dets 100000] [--quick]

Prints:
1. tracking frames per second over the train-split Car detections (shipped spatial model,
   detections read beforehand: file reading excluded): with the BEV IoU in numpy, then with
   the compiled kernel (tracker.kernels, where numba is installed) in the CLI's configuration
   (reduced costs not computed), with reduced costs (the workbench's) and with the LP; and the
   whole-process start-up of ``python -m tracker.track`` on a short sequence;
2. whole-sequence solve times of sequence 0020 with the LP (GLOP) and the min-cost flow;
3. solve time against the number of detections on synthetic graphs, and peak memory;
4. the devkit 2D MOTA / IDS (car) of the shipped model on the train split, and the
   leave-one-sequence-out cross-validation figures stored with the model by ``tracker.fit``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tracker.boxes import BoxesCam  # noqa: E402
from tracker.classes import tracked_class  # noqa: E402
from tracker.graph import build_graph  # noqa: E402
from tracker.model_io import load_model  # noqa: E402
from tracker.solve import SOLVERS, solve  # noqa: E402
from tracker.track import Tracker  # noqa: E402


def synthetic_detections(n_det: int, per_frame: int = 10, seed: int = 0) -> BoxesCam:
    """``per_frame`` cars on straight lanes plus 20 % clutter, ~n_det detections in all."""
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


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_fps(data: Path, model, config) -> None:
    """Frames per second of ``Tracker.track_sequence`` over the train-split Car detections.

    Sequences (detections, poses, calibration) are read before the clock starts. The headline
    figure is the CLI's configuration (``python -m tracker.track``: the model's solver, final
    reduced costs not computed); the other lines add the reduced costs the workbench shows and
    the LP solver. Best of three runs.
    """
    from tracker.sequence import Sequence

    dets_dir = data / "detections" / "pointrcnn" / "Car"
    names = sorted(p.stem for p in dets_dir.glob("*.txt"))
    seqs = [Sequence(data, n, dets_dir) for n in names]
    # File reading excluded: what track_sequence reads is read (and cached) before the clock.
    dets = sum(len(s.detections) for s in seqs)
    _ = [s.calib for s in seqs if s.poses is not None]
    frames = sum(s.num_frames for s in seqs)
    import tracker.geometry as geometry

    # The numpy BEV IoU first (the compiled kernel not loaded yet), then with the kernel.
    kernel = _numba_version()
    limit, geometry.KERNEL_MIN_PAIRS = geometry.KERNEL_MIN_PAIRS, 1 << 62
    numpy_run = Tracker(model, config, reduced_costs=False)
    seconds = best_of(lambda: [numpy_run.track_sequence(s) for s in seqs], 3)
    geometry.KERNEL_MIN_PAIRS = limit
    print(f"                 {frames / seconds:7,.0f} frames/s ({frames} frames in "
          f"{seconds:.3f} s): {config.solver}, without reduced costs, BEV IoU in numpy")
    runs = [(f"{config.solver}, without reduced costs (the CLI)", config.solver, False),
            (f"{config.solver}, with reduced costs (the workbench)", config.solver, True)]
    runs += [(f"{other}, duals included", other, True) for other in SOLVERS
             if other != config.solver]
    for i, (label, solver, reduced_costs) in enumerate(runs):
        tracker = Tracker(model, replace(config, solver=solver), reduced_costs=reduced_costs)
        seconds = best_of(lambda t=tracker: [t.track_sequence(s) for s in seqs], 3)
        headline = "TRACKING SPEED " if i == 0 else "               "
        print(f"  {headline}{frames / seconds:7,.0f} frames/s ({dets / seconds:,.0f} "
              f"detections/s; {frames} frames in {seconds:.3f} s): {label}"
              + (f", BEV IoU compiled (numba {kernel})" if kernel else ", numpy"))


def _numba_version() -> str | None:
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


def bench_startup(data: Path, repeat: int = 5) -> None:
    """Whole-process wall time of ``python -m tracker.track`` on one short sequence (0017,
    145 frames) with the default model, and of importing the command alone; best of N."""
    import subprocess
    import tempfile

    dets = data / "detections" / "pointrcnn" / "Car"
    for label, argv in (("import tracker.cli.track", ["-c", "import tracker.cli.track"]),
                        ("python -m tracker.track --seqs 0017 (default model)",
                         ["-m", "tracker.track", "--data", str(data), "--dets", str(dets),
                          "--seqs", "0017"])):
        times = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as tmp:
                extra = ["--out", str(Path(tmp) / "out")] if "-m" in argv else []
                start = time.perf_counter()
                subprocess.run([sys.executable, *argv, *extra], cwd=REPO, check=True,
                               capture_output=True)
                times.append(time.perf_counter() - start)
        print(f"  {min(times):6.3f} s  {label}")


def bench_sequence(data: Path, model, config, name: str = "0020") -> None:
    from tracker.costs import CostContext
    from tracker.sequence import Sequence

    seq = Sequence(data, name, data / "detections" / "pointrcnn" / "Car")
    dets = seq.detections
    record = Tracker(model, config).track_detections(dets, seq.num_frames).windows[0]
    graphs = [("tracker's final graph (velocity-gated, max gap "
               f"{config.graph.max_gap})", record.graph, record.costs)]
    if record.first_pass_graph is not None:
        first = record.first_pass_graph
        graphs.append((f"first-pass graph (max gap {config.first_pass_max_gap})", first,
                       model.costs(first, CostContext())))
    one = build_graph(dets, replace(config.graph, max_gap=1))
    graphs.append(("consecutive links only", one, model.costs(one, CostContext())))
    build_s = best_of(lambda: build_graph(dets, replace(config.graph, max_gap=1)))
    print(f"  sequence {name}: {seq.num_frames} frames, {len(dets)} detections; building the "
          f"consecutive-link graph takes {1e3 * build_s:.1f} ms")
    for label, graph, costs in graphs:
        print(f"    {label}: {graph.n_link} links, {graph.n_variables} variables, "
              f"{graph.n_constraints} constraints")
        for solver in ("mcf", "lp"):
            best = min((solve(graph, costs, solver) for _ in range(3)),
                       key=lambda sol: sol.solve_time_s)
            extra = (f" + {1e3 * best.dual_time_s:.1f} ms node potentials (reduced costs)"
                     if solver == "mcf" else " (duals included)")
            print(f"      {solver}: {1e3 * best.solve_time_s:7.1f} ms{extra}; objective "
                  f"{best.objective:.4f}, {int(best.y[graph.det_slice].sum())} detections kept")


def bench_scaling(model, config, max_dets: int, max_gap: int = 1) -> None:
    from tracker.costs import CostContext

    graph_config = replace(config.graph, max_gap=max_gap)
    print(f"  graph: links up to {max_gap} frame(s), gate {graph_config.gate_base_m} m + "
          f"{graph_config.max_speed_mps} m/s")
    print(f"  {'detections':>10} {'links':>9} {'graph ms':>9} {'costs ms':>9} {'mcf ms':>9} "
          f"{'mcf duals':>9} {'lp ms':>9} {'py peak MB':>10} {'rss MB':>8}")
    sizes = [n for n in (1_000, 3_000, 10_000, 30_000, 100_000) if n <= max_dets]
    for n in sizes:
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
        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"  {graph.n_det:>10,} {graph.n_link:>9,} {1e3 * graph_s:>9.1f} "
              f"{1e3 * costs_s:>9.1f} {1e3 * mcf.solve_time_s:>9.1f} "
              f"{1e3 * mcf.dual_time_s:>9.1f} {1e3 * lp.solve_time_s:>9.1f} "
              f"{py_peak / 2**20:>10.1f} {rss_mb:>8.0f}")
    print("  (py peak: tracemalloc peak of graph + costs; rss: the process's peak resident set so "
          "far, ortools included)")


def bench_quality(data: Path, model, config, model_path: Path) -> None:
    from tracker.fit import evaluate_counts, load_train, mota_of

    train = load_train(data, data / "detections" / "pointrcnn" / "Car")
    tracker = Tracker(model, config)
    tracks = {t.name: tracker.track_detections(t.detections, t.num_frames).tracks for t in train}
    counts = evaluate_counts(train, tracks)
    mota, ids, fp, fn, n_gt = mota_of(counts.values())
    print(f"  full train ({len(train)} sequences, one pass, shipped model): MOTA "
          f"{100 * mota:.2f} %, IDS {ids}, FP {fp}, FN {fn}, n_gt {n_gt}")
    for name, c in counts.items():
        m = mota_of([c])
        mota_text = f"{100 * m[0]:6.2f} %" if c.n_gt else "   n/a  (no GT car)"
        print(f"    {name}: MOTA {mota_text}  IDS {m[1]:3d}  FP {m[2]:4d}  FN {m[3]:4d}")
    notes = json.loads(model_path.read_text()).get("notes", {})
    if "loso_cv_mota" in notes:
        print(f"  leave-one-sequence-out CV (tracker.fit, {notes.get('candidates')} candidates): "
              f"MOTA {100 * notes['loso_cv_mota']:.2f} %, IDS {notes['loso_cv_ids']}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "kitti"))
    parser.add_argument("--model", default=str(tracked_class("car").spatial_model_path))
    parser.add_argument("--max-dets", type=int, default=100_000)
    parser.add_argument("--quick", action="store_true", help="skip the quality evaluation")
    args = parser.parse_args()
    data, model_path = Path(args.data), Path(args.model)
    model, config = load_model(model_path)
    print(f"model {model_path}; solver {config.solver}, max gap {config.graph.max_gap}, "
          f"two-pass {config.two_pass}, window {config.window or 'whole sequence'}")
    have_data = (data / "detections" / "pointrcnn" / "Car").is_dir()
    if have_data:
        print("1. tracking speed, train-split Car detections (file reading excluded)")
        bench_fps(data, model, config)
        print("   start-up (whole process, best of 5)")
        bench_startup(data)
        print("2. whole-sequence solve, sequence 0020")
        bench_sequence(data, model, config)
    else:
        print(f"(no KITTI data at {data}: skipping 1, 2 and 4)")
    print("3. scaling on synthetic graphs (10 cars per frame + 20 % clutter)")
    bench_scaling(model, config, args.max_dets, max_gap=1)
    bench_scaling(model, config, min(args.max_dets, 30_000), max_gap=3)
    if have_data and not args.quick:
        print("4. quality, devkit 2D CLEAR MOT, class car")
        bench_quality(data, model, config, model_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
