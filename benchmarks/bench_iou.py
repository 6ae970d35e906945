"""Benchmark: N x M 3D / BEV IoU (target: 200 x 200 3D IoU under 10 ms on 2 cores).

Run: python benchmarks/bench_iou.py
"""

from __future__ import annotations

import time

import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import iou_2d, iou_3d, iou_bev


def random_boxes(rng: np.random.Generator, n: int, spread_m: float) -> BoxesCam:
    xyz = np.stack([rng.uniform(-spread_m, spread_m, n), rng.uniform(1, 2, n),
                    rng.uniform(0, 2 * spread_m, n)], axis=1)
    hwl = np.stack([rng.uniform(1.4, 1.8, n), rng.uniform(1.5, 2.0, n), rng.uniform(3.5, 5, n)], 1)
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=hwl, rotation_y_rad=rng.uniform(-np.pi, np.pi, n))


def best_ms(fn, repeat: int = 20) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    print("N x M IoU, best of 20 (ms)")
    print(f"{'boxes':>10} {'spread_m':>9} {'pairs_overlapping':>18} {'3d':>8} {'bev':>8} {'2d':>8}")
    for n, spread in [(200, 40.0), (200, 10.0), (200, 3.0), (1000, 40.0)]:
        a, b = random_boxes(rng, n, spread), random_boxes(rng, n, spread)
        overlapping = int((iou_bev(a, b) > 0).sum())
        ms_3d = best_ms(lambda a=a, b=b: iou_3d(a, b))
        ms_bev = best_ms(lambda a=a, b=b: iou_bev(a, b))
        ms_2d = best_ms(lambda a=a, b=b: iou_2d(a.box2d_px, b.box2d_px))
        print(f"{n:>4} x {n:<4} {spread:>9.0f} {overlapping:>18} {ms_3d:>8.2f} {ms_bev:>8.2f}"
              f" {ms_2d:>8.2f}")


if __name__ == "__main__":
    main()
