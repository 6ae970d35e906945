"""The simulated detector beside PointRCNN: the detector tables of both, side by side.

Usage: ``python -m benchmarks.bench_detector [--world DIR] [--kitti DIR] [--cls Car] [--json]``

Measures PointRCNN's detections against the labels of the KITTI train split (``--kitti``,
default ``../shared/kitti``) and the simulated detector's against the daytime sequences of a
generated world (``--world``, default the sample, rendered on first use) with the same function
(:mod:`workbench.analysis.detector_stats`), and prints every table bin by bin: PointRCNN, the
simulated detector standardised to KITTI's mix of distances and occlusion levels
(:func:`~workbench.analysis.detector_stats.composition_weights`) and, last column, its raw
value. Timings: the measurement of each side and the detector's cost per frame (redrawn from
the world's conditions, :func:`workbench.sim.calibration.redetect`). ``--json`` prints all of it
as one JSON object instead.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

DEFAULT_KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "kitti"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, default=None,
                        help="a generated world (default: the sample, rendered if needed)")
    parser.add_argument("--kitti", type=Path, default=DEFAULT_KITTI)
    parser.add_argument("--cls", default="Car")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    from workbench.analysis import detector_stats as stats
    from workbench.sim import calibration
    from workbench.sim.sample_data import ensure_sample_data

    if not (args.kitti / "training" / "label_02").is_dir():
        raise SystemExit(f"no KITTI train split at {args.kitti} (--kitti)")
    world = args.world if args.world is not None else ensure_sample_data()
    seqs = calibration.load_world(world)
    if not seqs:
        raise SystemExit(f"{world}: no daytime sequence")

    start = time.perf_counter()
    ref = calibration.measure_kitti(args.kitti, args.cls)
    kitti_s = time.perf_counter() - start
    start = time.perf_counter()
    sim = calibration.measure_world(seqs, args.cls)
    sim_s = time.perf_counter() - start
    frames = sum(s.n_frames for s in seqs)
    start = time.perf_counter()
    for seq in seqs:
        calibration.redetect(seq)
    detect_ms = 1000 * (time.perf_counter() - start) / frames

    weights, coverage = stats.composition_weights(sim, ref)
    kitti_tables = stats.detector_tables(ref)
    standardised = stats.detector_tables(sim, weights)
    raw = stats.detector_tables(sim)
    timings = {"kitti_measure_s": round(kitti_s, 3), "kitti_frames": ref.n_frames,
               "sim_measure_s": round(sim_s, 3), "sim_frames": frames,
               "detector_ms_per_frame": round(detect_ms, 3)}
    if args.json:
        print(json.dumps({"class": args.cls, "kitti": str(args.kitti), "world": str(world),
                          "sequences": [s.name for s in seqs], "coverage": coverage,
                          "timings": timings, "pointrcnn": kitti_tables.as_dict(),
                          "sim_standardised": standardised.as_dict(),
                          "sim_raw": raw.as_dict()}, indent=1))
        return 0
    print(f"{args.cls}: PointRCNN on {ref.n_frames} KITTI frames ({ref.num_labels} objects) vs "
          f"the simulated detector on {world} sequences {', '.join(s.name for s in seqs)} "
          f"({frames} frames, {sim.num_labels} objects; standardised to KITTI's distance x "
          f"occlusion mix, which covers {100 * coverage:.1f} % of KITTI's objects)")
    print(stats.format_side_by_side(kitti_tables, standardised, ("PointRCNN", "sim"),
                                    extra=("sim raw", raw)))
    print(f"timings: measure KITTI {kitti_s:.2f} s ({ref.n_frames} frames), measure sim "
          f"{sim_s:.2f} s ({frames} frames), detector {detect_ms:.2f} ms per frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
