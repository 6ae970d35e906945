"""The command ``python -m workbench.sim.fit_detector``: fit the simulated detector to PointRCNN
on KITTI (:mod:`workbench.sim.detector_fit`).

Usage::

    python -m workbench.generate --out /tmp/calib --seqs 6 --frames 100 --seed 11
    python -m workbench.sim.fit_detector --world /tmp/calib --kitti ../shared/kitti

Prints the fitted :class:`~workbench.sim.detector.ClassModel` of each class as Python source
(to replace the ``POINTRCNN_*`` constants of :mod:`workbench.sim.detector`), then the largest
residuals of the refit world (the detector redrawn with the fitted parameters on the world's
daytime sequences, tables standardised to KITTI's composition) in standard errors. Takes about
a minute per class on two cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench.sim.fit_detector",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", required=True, type=Path,
                        help="a generated world (python -m workbench.generate), not the sample")
    parser.add_argument("--kitti", required=True, type=Path,
                        help="KITTI root with training/label_02, calib and detections/pointrcnn")
    parser.add_argument("--cls", nargs="+", default=["Car", "Pedestrian", "Cyclist"],
                        help="classes to fit (default all three)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command; exit codes as in :mod:`tracker.cli.common`."""
    from tracker.cli.common import run_command

    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from workbench.analysis.detector_comparison import COMPARED_TABLES, Tolerance, compare_tables
    from workbench.analysis.detector_tables import composition_weights, detector_tables
    from workbench.sim import calibration, detector, detector_fit

    seqs = calibration.load_world(args.world)
    config = detector.POINTRCNN_LIKE
    for cls in args.cls:
        print(f"fitting {cls} on {len(seqs)} daytime sequences of {args.world}", file=sys.stderr)
        ref = calibration.measure_kitti(args.kitti, cls)
        model = detector_fit.fit_class(seqs, ref, cls, config.model(cls))
        config = config.with_model(cls, model)
        print(detector_fit.model_source(f"POINTRCNN_{cls.upper()}", model))
        rec = calibration.measure_world(seqs, cls, config)
        weights, coverage = composition_weights(rec, ref)
        bins = compare_tables(detector_tables(ref), detector_tables(rec, weights),
                              {name: Tolerance(0.0, k_se=1.0, min_n=20)
                               for name in COMPARED_TABLES})
        bins = sorted((c for c in bins if c.compared), key=lambda c: -c.excess)
        print(f"# {cls}: KITTI objects covered {coverage:.3f}; largest residuals in standard "
              f"errors:")
        for c in bins[:8]:
            print(f"#   {c.table} {c.bin}: PointRCNN {c.reference.value:.3f}, sim "
                  f"{c.other.value:.3f} ({c.excess:.1f} se)")
    return 0

