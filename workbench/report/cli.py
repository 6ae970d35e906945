"""Write the error-analysis report of a run: index.html, metrics.json, errors.csv, PNGs.

    python -m workbench.report                 # the sample data, all its sequences
    python -m workbench.report --data ../shared/kitti --out report/kitti

Options: ``--data ROOT`` (default: the bundled sample, rendered on first use), ``--seqs
0000,0001`` (default: every sequence with labels), ``--dets DIR`` (default: the data's
``detections/{sim,pointrcnn}/CLS``), ``--cls Car``, ``--results DIR`` (report saved tracks
instead of running the tracker: no blame or margins then), ``--model PATH``, ``--compare DIR2``
(another report folder, or a folder of result files), ``--mode 2d|3d`` (CLEAR MOT and the
errors; HOTA is given in both), ``--out DIR`` (default ``report/``; written whole or not at all:
beside it, then renamed into place, replacing a previous report there, never another non-empty
folder), ``--gallery N`` (items per
failure group), ``--no-blame`` (skip the oracle re-solves), ``--no-images`` (skip reading
images: no lighting conditions, BEV sketches only), ``--db PATH`` (the annotation database
whose tags are shown; default: the data root's, :mod:`workbench.annotate`). Exit codes as in
:mod:`tracker.cli.common`; the last line printed names the report.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tracker.cli.common import run_command, split_names
from tracker.errors import DataError

WRITER = "python -m workbench.report"   # a report replaces its own previous report

DEFAULT_OUT = Path("report")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=None,
                        help="dataset root holding training/ (default: the sample data)")
    parser.add_argument("--seqs", default=None,
                        help="comma-separated sequences (default: every labelled one)")
    parser.add_argument("--dets", type=Path, default=None, help="detections folder (00NN.txt)")
    parser.add_argument("--cls", default="Car", help="class (default Car; any case)")
    parser.add_argument("--results", type=Path, default=None,
                        help="report saved result files instead of running the tracker")
    parser.add_argument("--model", type=Path, default=None, help="cost model JSON")
    parser.add_argument("--compare", type=Path, default=None,
                        help="a second run: its report folder or its result files")
    parser.add_argument("--mode", choices=("2d", "3d"), default="2d",
                        help="CLEAR MOT and error mode (default 2d; HOTA is given in both)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output folder (default {DEFAULT_OUT}/); a previous report there "
                        "is replaced whole, another non-empty folder refused")
    parser.add_argument("--gallery", type=int, default=8, help="gallery items per group")
    parser.add_argument("--no-blame", action="store_true", help="skip the oracle re-solves")
    parser.add_argument("--no-images", action="store_true",
                        help="do not read images (no lighting, BEV sketches only)")
    parser.add_argument("--db", type=Path, default=None,
                        help="annotation database whose tags to show (default: the data "
                             "root's, when it exists)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), run, argv)


def _resolve(args: argparse.Namespace):
    from tracker.classes import kitti_class
    from tracker.sequence import list_sequences
    from workbench.report.build import ReportOptions

    cls = kitti_class(args.cls)
    if cls is None:
        raise DataError(f"--cls {args.cls!r}: not a KITTI class")
    root, default_root = args.data, args.data is None
    if default_root:
        from workbench.sim.sample_data import ensure_sample_data

        root = ensure_sample_data()
    available = list_sequences(root)
    if not available:
        raise DataError(f"{root / 'training' / 'calib'}: no sequences")
    seqs = split_names(args.seqs)
    if seqs is None:
        labelled = {p.stem for p in (root / "training" / "label_02").glob("*.txt")}
        seqs = [s for s in available if s in labelled] or available
    unknown = [s for s in seqs if s not in available]
    if unknown:
        raise DataError(f"sequence(s) {', '.join(unknown)} not found under "
                        f"{root / 'training'} (available: {', '.join(available)})")
    from workbench.analysis.run import default_detections

    dets = args.dets if args.dets is not None else default_detections(root, cls)
    if dets is None and args.results is None:
        raise DataError(f"no detections of {cls} under {root / 'detections'}: pass --dets DIR "
                        f"or --results DIR")
    for path, option in ((args.results, "--results"), (args.compare, "--compare"),
                         (args.dets, "--dets")):
        if path is not None and not path.exists():
            raise DataError(f"{option} {path}: not found")
    if args.gallery < 0:
        raise DataError("--gallery must be >= 0")
    from workbench.annotate.store import default_db_path

    db = args.db if args.db is not None else default_db_path(root)
    if args.db is not None and not db.is_file():
        raise DataError(f"--db {db}: no annotation database there")
    return ReportOptions(root=Path(root), seqs=tuple(seqs), dets=dets, cls=cls,
                         results=args.results, model=args.model, mode=args.mode,
                         compare=args.compare, blame=not args.no_blame,
                         images=not args.no_images, root_is_default=default_root,
                         db=db if db.is_file() else None)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tracker.outputs import atomic_folder, check_output_folder
    from workbench.report.write import write_report

    check_output_folder(args.out, overwrite=True, writer=WRITER)   # before the long work
    options = _resolve(args)
    start = time.perf_counter()
    bar = tqdm(total=len(options.seqs), desc="report: track + analyse", unit="seq",
               file=sys.stderr, disable=None if sys.stderr.isatty() else False,
               mininterval=0.5)

    def step(stage: str, total: int | None = None) -> None:
        if total is not None:             # a new stage with its own count
            bar.set_description(f"report: {stage}", refresh=False)
            bar.set_postfix_str("", refresh=False)
            bar.unit = "item"
            bar.reset(total=total)
        else:
            bar.update(1)
            bar.set_postfix_str(stage, refresh=False)

    # Whole or absent: written beside the target and renamed into place; a previous report
    # there is replaced (tracker.outputs: the rule), any other non-empty folder refused.
    with atomic_folder(args.out, overwrite=True, writer=WRITER) as tmp:
        index, data = write_report(options, tmp, args.gallery, progress=step)
    bar.close()
    index = Path(os.path.abspath(args.out)) / index.name
    t = data.timings_s
    print(f"{len(options.seqs)} sequence(s), {len(data.errors)} error events in "
          f"{time.perf_counter() - start:.1f} s (blame re-solves {t.get('blame', 0.0):.1f} s)")
    print(f"report: {index}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
