"""The command ``python -m workbench.generate``: the simulated sample world
(:mod:`workbench.sim.generate`) from its options, every one checked before any work, written
whole or not at all."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tracker.cli.common import run_command
from tracker.errors import DataError
from tracker.outputs import atomic_folder
from workbench.sim import generate as generator
from workbench.sim.generate import WRITER

EPILOG = """\
The world is written into a temporary folder beside --out and renamed into place when done:
an existing non-empty --out is refused before any work, unless it is an earlier world of this
command holding nothing else and --overwrite is given, which replaces it whole (no stale
sequence or frame survives). Exit codes: 0 written, 2 bad input or usage, 1 internal error,
130 interrupted."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=WRITER, description=generator.__doc__, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, type=Path, help="output dataset root")
    parser.add_argument("--seqs", type=int, default=3, help="number of sequences (default 3)")
    parser.add_argument("--frames", type=int, default=100, help="frames per sequence (100)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--lidar-density", type=float, default=1.0,
                        help="fraction of the HDL-64E's 2000 azimuth steps (default 1.0)")
    parser.add_argument("--masks", action="store_true",
                        help="also write per-pixel actor masks under sim_truth/masks/")
    parser.add_argument("--workers", type=int, default=2,
                        help="worker processes (default 2; output does not depend on it)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a non-empty --out (an earlier generated world) whole")
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    checks = (("--seqs", args.seqs, 1 <= args.seqs <= 9999, "an integer in 1..9999"),
              ("--frames", args.frames, args.frames >= 2, "an integer >= 2"),
              # numpy seeds its generators from non-negative integers only
              ("--seed", args.seed, args.seed >= 0, "an integer >= 0"),
              ("--workers", args.workers, args.workers >= 1, "an integer >= 1"),
              ("--lidar-density", args.lidar_density, 0 < args.lidar_density <= 4,
               "a number in (0, 4]"))
    for option, value, ok, expected in checks:
        if not ok:
            raise DataError(f"{option} must be {expected}, got {value}")
    config = generator.GenerateConfig(args.seqs, args.frames, args.seed, args.lidar_density,
                                      args.masks)
    start = time.perf_counter()
    with atomic_folder(args.out, args.overwrite, WRITER) as tmp:
        generator.generate(tmp, config, progress=not args.quiet, workers=args.workers)
    print(f"wrote {config.num_sequences} sequences x {config.num_frames} frames to {args.out} "
          f"in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0

