"""N x M 3D, BEV and 2D IoU on random boxes (target: 200 x 200 3D IoU under 10 ms on 2 cores).

    python -m benchmarks.iou [--repeat 20] [--json | --out FILE]

Four cases: 200 x 200 boxes spread over 40 m, 10 m and 3 m (more overlapping pairs, more exact
polygon clipping), and 1000 x 1000 over 40 m; per case the best of ``--repeat`` calls of
:func:`tracker.geometry.iou_3d`, ``iou_bev`` and ``iou_2d``, in milliseconds.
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
    return {"repeat": args.repeat, "cases": cases}


def table(figures: dict) -> list[str]:
    lines = [f"N x M IoU, best of {figures['repeat']} (ms)",
             f"{'boxes':>11} {'spread_m':>9} {'pairs_overlapping':>18} {'3d':>8} {'bev':>8} "
             f"{'2d':>8}"]
    for c in figures["cases"].values():
        lines.append(f"{c['boxes']:>4} x {c['boxes']:<4} {c['spread_m']:>9.0f} "
                     f"{c['pairs_overlapping']:>18} {c['iou_3d_ms']:>8.2f} {c['iou_bev_ms']:>8.2f} "
                     f"{c['iou_2d_ms']:>8.2f}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--repeat", type=int, default=20, help="calls per case; the fastest counts")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
