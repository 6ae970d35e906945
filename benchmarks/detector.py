"""The simulated detector beside PointRCNN: the detector tables of both, side by side.

    python -m benchmarks.detector [--world DIR] [--kitti DIR] [--cls Car] [--json | --out FILE]

Measures PointRCNN's detections against the labels of the KITTI train split (``--kitti``,
default ``../shared/kitti``) and the simulated detector's against the daytime sequences of a
generated world (``--world``, default the sample, rendered on first use) with the same function
(:mod:`workbench.analysis.detector_records`), and prints every table bin by bin: PointRCNN, the
simulated detector standardised to KITTI's mix of distances and occlusion levels
(:func:`~workbench.analysis.detector_tables.composition_weights`) and, last column, its raw
value. Timings: the measurement of each side and the detector's cost per frame (redrawn from
the world's conditions, :func:`workbench.sim.calibration.redetect`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from benchmarks import _cli

NAME = "detector"
SUMMARY = [
    ("the simulated detector's cost per frame", ("timings", "detector_ms_per_frame"),
     "{:.2f} ms"),
    ("measuring PointRCNN on the KITTI train split", ("timings", "kitti_measure_s"), "{:.2f} s"),
]


def measure(args) -> dict:
    from workbench.analysis.detector_tables import composition_weights, detector_tables
    from workbench.sim import calibration
    from workbench.sim.sample_data import ensure_sample_data

    if not (args.kitti / "training" / "label_02").is_dir():
        raise SystemExit(f"no KITTI train split at {args.kitti} (--kitti)")
    world = args.world if args.world is not None else ensure_sample_data()
    seqs = calibration.load_world(world)
    if not seqs:
        raise SystemExit(f"{world}: no daytime sequence")
    _cli.progress("measuring PointRCNN on KITTI and the simulated detector")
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
    weights, coverage = composition_weights(sim, ref)
    return {"class": args.cls, "kitti": _cli.shown_path(args.kitti),
            "world": _cli.shown_path(world), "sequences": [s.name for s in seqs],
            "kitti_objects": ref.num_labels, "sim_objects": sim.num_labels,
            "coverage": coverage,
            "timings": {"kitti_measure_s": kitti_s, "kitti_frames": ref.n_frames,
                        "sim_measure_s": sim_s, "sim_frames": frames,
                        "detector_ms_per_frame": detect_ms},
            "pointrcnn": detector_tables(ref).as_dict(),
            "sim_standardised": detector_tables(sim, weights).as_dict(),
            "sim_raw": detector_tables(sim).as_dict()}


def table(figures: dict) -> list[str]:
    from workbench.analysis.detector_comparison import format_side_by_side
    from workbench.analysis.detector_tables import DetectorTables

    t = figures["timings"]
    tables = [DetectorTables.from_dict(figures[key])
              for key in ("pointrcnn", "sim_standardised", "sim_raw")]
    return [f"{figures['class']}: PointRCNN on {t['kitti_frames']} KITTI frames "
            f"({figures['kitti_objects']} objects) vs the simulated detector on "
            f"{figures['world']} sequences {', '.join(figures['sequences'])} "
            f"({t['sim_frames']} frames, {figures['sim_objects']} objects; standardised to "
            f"KITTI's distance x occlusion mix, which covers {100 * figures['coverage']:.1f} % "
            f"of KITTI's objects)",
            format_side_by_side(tables[0], tables[1], ("PointRCNN", "sim"),
                                extra=("sim raw", tables[2])),
            f"timings: measure KITTI {t['kitti_measure_s']:.2f} s, measure sim "
            f"{t['sim_measure_s']:.2f} s, detector {t['detector_ms_per_frame']:.2f} ms per "
            f"frame"]


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--world", type=Path, default=None,
                   help="a generated world (default: the sample, rendered if needed)")
    p.add_argument("--kitti", type=Path, default=_cli.KITTI)
    p.add_argument("--cls", default="Car")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
