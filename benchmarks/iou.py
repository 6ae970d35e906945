"""N x M 3D, BEV and 2D IoU on random boxes (target: 200 x 200 3D IoU under 10 ms on 2 cores).

    python -m benchmarks.iou [--repeat 20] [--json | --out FILE]

Four cases: 200 x 200 boxes spread over 40 m, 10 m and 3 m (more overlapping pairs, more exact
polygon clipping), and 1000 x 1000 over 40 m; per case the best of ``--repeat`` calls of
:func:`tracker.geometry.iou_3d`, ``iou_bev`` and ``iou_2d``, in milliseconds.

The compiled kernel's break-even (where numba is installed), the figure behind
:data:`tracker.geometry.KERNEL_MIN_PAIRS`: its load as a whole-process cost (median CPU and
wall seconds of ``--load-runs`` processes that load it and call it once, minus processes that
import the same without it; its machine code is cached on disk, as in a run), the seconds per
pair of the numpy code and of the kernel on the footprint pairs the tracker clips on KITTI
0020 (200,000 random overlapping pairs without KITTI), and their quotient: the pairs after
which the kernel has paid for its load.
"""

from __future__ import annotations

import sys

from benchmarks import _cli
from benchmarks._timing import best_of

NAME = "iou"
CASES = [(200, 40.0), (200, 10.0), (200, 3.0), (1000, 40.0)]
SUMMARY = [
    ("200 x 200 3D IoU, boxes over 40 m", ("cases", "200x200, 40 m", "iou_3d_ms"), "{:.1f} ms"),
    ("200 x 200 3D IoU, boxes over 10 m", ("cases", "200x200, 10 m", "iou_3d_ms"), "{:.1f} ms"),
    ("200 x 200 3D IoU, boxes over 3 m", ("cases", "200x200, 3 m", "iou_3d_ms"), "{:.1f} ms"),
    ("overlapping pairs of the 3 m case", ("cases", "200x200, 3 m", "pairs_overlapping"),
     "{:,}"),
]


def random_boxes(rng, n: int, spread_m: float):
    import numpy as np

    from tracker.boxes import BoxesCam

    xyz = np.stack([rng.uniform(-spread_m, spread_m, n), rng.uniform(1, 2, n),
                    rng.uniform(0, 2 * spread_m, n)], axis=1)
    hwl = np.stack([rng.uniform(1.4, 1.8, n), rng.uniform(1.5, 2.0, n), rng.uniform(3.5, 5, n)], 1)
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=hwl, rotation_y_rad=rng.uniform(-np.pi, np.pi, n))


def measure(args) -> dict:
    import numpy as np

    from tracker.geometry import iou_2d, iou_3d, iou_bev

    rng = np.random.default_rng(0)
    cases = {}
    for n, spread in CASES:
        a, b = random_boxes(rng, n, spread), random_boxes(rng, n, spread)
        calls = {"iou_3d_ms": lambda a=a, b=b: iou_3d(a, b),
                 "iou_bev_ms": lambda a=a, b=b: iou_bev(a, b),
                 "iou_2d_ms": lambda a=a, b=b: iou_2d(a.box2d_px, b.box2d_px)}
        ms = {key: 1000 * best_of(call, args.repeat)[0] for key, call in calls.items()}
        cases[f"{n}x{n}, {spread:.0f} m"] = {"boxes": n, "spread_m": spread,
                                             "pairs_overlapping": int((iou_bev(a, b) > 0).sum()),
                                             **ms}
    return {"repeat": args.repeat, "cases": cases, "kernel": kernel_break_even(args)}


_LOAD = ("import numpy as np, tracker.geometry as g\n"
         "P = np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]], float)\n")


def _process_cost(code: str, runs: int) -> tuple[float, float]:
    """Median (CPU s, wall s) of ``runs`` processes running ``code`` (``os.wait4``)."""
    import os
    import statistics
    import subprocess
    import time

    cpu, wall = [], []
    for _ in range(runs):
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", code], cwd=_cli.REPO)
        _, status, usage = os.wait4(proc.pid, 0)
        wall.append(time.perf_counter() - start)
        if os.waitstatus_to_exitcode(status) != 0:
            raise SystemExit(f"python -c {code!r} failed")
        cpu.append(usage.ru_utime + usage.ru_stime)
    return statistics.median(cpu), statistics.median(wall)


def _tracker_pairs():
    """(P, Q, where from): the footprint pairs the tracker clips on KITTI 0020 (the default
    model; recorded where the tracker hands them to the area code), else 200,000 overlapping
    random pairs."""
    import numpy as np

    import tracker.geometry as g

    if _cli.KITTI.is_dir():
        from tracker.model_io import tracker_settings
        from tracker.sequence import Sequence
        from tracker.tracking import Tracker

        dets = _cli.KITTI / "detections" / "pointrcnn" / "Car"
        seq = Sequence(_cli.KITTI, "0020", dets)
        model, config, _ = tracker_settings("Car", None, {})
        seen, dispatch = [], g.convex_intersection_area
        g.convex_intersection_area = lambda P, Q: (seen.append((P, Q)), dispatch(P, Q))[1]
        try:
            Tracker(model, config, reduced_costs=False).track_sequence(seq)
        finally:
            g.convex_intersection_area = dispatch
        return (np.ascontiguousarray(np.concatenate([p for p, _ in seen])),
                np.ascontiguousarray(np.concatenate([q for _, q in seen])), "KITTI 0020")
    rng = np.random.default_rng(1)
    a, b = random_boxes(rng, 2000, 10.0), random_boxes(rng, 2000, 10.0)
    i, j = g._candidate_pairs(a, b)        # the pairs the tracker clips: circles overlap
    pick = rng.choice(len(i), size=min(200_000, len(i)), replace=False)
    return (np.ascontiguousarray(g.bev_corners(a)[i[pick]]),
            np.ascontiguousarray(g.bev_corners(b)[j[pick]]), "random boxes")


def kernel_break_even(args) -> dict | None:
    """The kernel's load against its saving per pair (None without numba)."""

    import importlib.util

    import tracker.geometry as g

    if importlib.util.find_spec("numba") is None:
        return None
    P, Q, source = _tracker_pairs()
    with_kernel = _process_cost(_LOAD + "g._kernel()(P, P)\n", args.load_runs)
    without = _process_cost(_LOAD + "g.convex_intersection_area_numpy(P, P)\n", args.load_runs)
    numpy_s = best_of(lambda: g.convex_intersection_area_numpy(P, Q), 3)[0] / len(P)
    kernel = g._kernel()
    kernel_s = best_of(lambda: kernel(P, Q), 3)[0] / len(P)
    load_cpu, load_wall = (with_kernel[0] - without[0]), (with_kernel[1] - without[1])
    saving = numpy_s - kernel_s
    return {"load_cpu_s": load_cpu, "load_wall_s": load_wall, "pairs": len(P),
            "pairs_from": source,
            "numpy_us_per_pair": 1e6 * numpy_s, "kernel_us_per_pair": 1e6 * kernel_s,
            "break_even_pairs_cpu": load_cpu / saving if saving > 0 else None,
            "break_even_pairs_wall": load_wall / saving if saving > 0 else None,
            "kernel_min_pairs": g.KERNEL_MIN_PAIRS}


def table(figures: dict) -> list[str]:
    lines = [f"N x M IoU, best of {figures['repeat']} (ms)",
             f"{'boxes':>11} {'spread_m':>9} {'pairs_overlapping':>18} {'3d':>8} {'bev':>8} "
             f"{'2d':>8}"]
    for c in figures["cases"].values():
        lines.append(f"{c['boxes']:>4} x {c['boxes']:<4} {c['spread_m']:>9.0f} "
                     f"{c['pairs_overlapping']:>18} {c['iou_3d_ms']:>8.2f} {c['iou_bev_ms']:>8.2f} "
                     f"{c['iou_2d_ms']:>8.2f}")
    k = figures.get("kernel")
    if k is None:
        lines.append("compiled kernel: numba not installed")
        return lines
    lines += [f"compiled kernel: load {k['load_cpu_s']:.3f} s CPU / {k['load_wall_s']:.3f} s wall "
              f"per process; {k['numpy_us_per_pair']:.3f} us per pair in numpy, "
              f"{k['kernel_us_per_pair']:.3f} us compiled ({k['pairs']:,} pairs of "
              f"{k['pairs_from']})",
              f"break-even: {k['break_even_pairs_cpu']:,.0f} pairs (CPU), "
              f"{k['break_even_pairs_wall']:,.0f} (wall); KERNEL_MIN_PAIRS = "
              f"{k['kernel_min_pairs']:,}"]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--repeat", type=int, default=20, help="calls per case; the fastest counts")
    p.add_argument("--load-runs", type=int, default=7,
                   help="processes per side for the kernel's load cost")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
