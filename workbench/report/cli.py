"""Write the error-analysis report of a run: index.html, metrics.json, errors.csv, PNGs.

    python -m workbench.report                 # the sample data, all its sequences -> report/sample
    python -m workbench.report --data ../shared/kitti    # -> report/kitti

Options: ``--data ROOT`` (default: the bundled sample, rendered on first use), ``--seqs
0000,0001`` (default: every sequence with labels), ``--dets DIR`` (default: the data's
``detections/{sim,pointrcnn}/CLS``), ``--cls Car``, ``--results DIR`` (report saved tracks
instead of running the tracker: no blame or margins then; the run's ``config.json`` gives the
class and the sequences, and a ``--cls`` or ``--seqs`` that contradicts it is refused),
``--model PATH``, ``--compare DIR2`` (another report folder, or a folder of result files),
``--mode 2d|3d`` (CLEAR MOT and the errors; HOTA is given in both), ``--out DIR`` (default
``report/sample`` for the sample, ``report/NAME`` for ``--data .../NAME``, so reports of two
datasets never replace each other; written whole or not at all: beside it, then renamed into
place, replacing a previous report there, never another non-empty folder nor a report that
holds anything the report did not write), ``--gallery N`` (items per failure group),
``--no-blame`` (skip the oracle re-solves), ``--no-images`` (skip reading images: no lighting
conditions, BEV sketches only), ``--db PATH`` (the annotation database
whose tags are shown; default: the data root's, :mod:`workbench.annotate`). Exit codes as in
:mod:`tracker.cli.common`; the last line printed names the report.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tracker.cli.common import run_command, sequence_names, split_names
from tracker.errors import DataError

WRITER = "python -m workbench.report"   # a report replaces its own previous report

DEFAULT_OUT = Path("report")


def build_parser() -> argparse.ArgumentParser:
    from workbench.report.partial import MATCHING_SEQUENCES

    parser = argparse.ArgumentParser(prog="python -m workbench.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=None,
                        help="dataset root holding training/ (default: the sample data)")
    parser.add_argument("--seqs", default=None,
                        help="comma-separated sequences (default: every labelled one; with "
                             "--results, every labelled one the run wrote)")
    parser.add_argument("--dets", type=Path, default=None, help="detections folder (00NN.txt)")
    parser.add_argument("--cls", default=None,
                        help="class (any case; default: with --results the class of the run, "
                             "from its config.json, else Car)")
    parser.add_argument("--results", type=Path, default=None,
                        help="report saved result files instead of running the tracker")
    parser.add_argument("--model", type=Path, default=None, help="cost model JSON")
    parser.add_argument("--compare", type=Path, default=None,
                        help="a second run: its report folder or its result files")
    parser.add_argument("--mode", choices=("2d", "3d"), default="2d",
                        help="CLEAR MOT and error mode (default 2d; HOTA is given in both)")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"output folder (default {DEFAULT_OUT}/sample for the sample, "
                             f"{DEFAULT_OUT}/NAME for --data .../NAME); a previous report "
                             f"there is replaced whole, another non-empty folder refused")
    parser.add_argument("--gallery", type=int, default=8, help="gallery items per group")
    parser.add_argument("--no-blame", action="store_true", help="skip the oracle re-solves")
    parser.add_argument("--no-images", action="store_true",
                        help="do not read images (no lighting, BEV sketches only)")
    parser.add_argument("--write-partials", type=Path, default=None, metavar="DIR",
                        help="the map step: write each sequence's partial (NAME.json + "
                             "NAME.npz) into DIR, no page (workbench.batch runs one per "
                             "sequence)")
    parser.add_argument("--partials", type=Path, default=None, metavar="DIR",
                        help="the reduce step: merge the sequences' partials from DIR "
                             "(written by --write-partials) instead of analysing them here")
    parser.add_argument("--matching-sequences", type=int, default=MATCHING_SEQUENCES,
                        metavar="N",
                        help=f"the matching table covers at most N labelled sequences, those "
                             f"whose names hash lowest (default {MATCHING_SEQUENCES}; 0: all; "
                             f"about 64 KB of memory each)")
    parser.add_argument("--db", type=Path, default=None,
                        help="annotation database whose tags to show (default: the data "
                             "root's, when it exists)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), run, argv)


def default_out(data: Path | None) -> Path:
    """The report folder when ``--out`` is not given: ``report/sample`` for the sample world,
    ``report/NAME`` for ``--data .../NAME`` (``report/kitti`` for ``../shared/kitti``).

    One folder per dataset, so the README's two report commands (the sample, then real KITTI)
    write side by side and never replace each other; a report holding another report inside
    it would be refused by the writer rule (:mod:`tracker.outputs`)."""
    from workbench.sim.sample_data import default_root

    if data is None:
        return DEFAULT_OUT / "sample"
    resolved = Path(os.path.abspath(data))
    if resolved == Path(os.path.abspath(default_root())):
        return DEFAULT_OUT / "sample"
    return DEFAULT_OUT / (resolved.name or "data")


def _resolve(args: argparse.Namespace):
    from tracker.metrics.io import results_settings
    from tracker.sequence import list_sequences
    from workbench.analysis.run import (
        check_class_present,
        check_data_root,
        check_detections_folder,
        check_results,
        default_detections,
    )
    from workbench.report.build import ReportOptions

    for path, option in ((args.results, "--results"), (args.compare, "--compare")):
        if path is not None and not path.exists():
            raise DataError(f"{option} {path}: no such file or folder")
    # The class and sequences: the options, else the saved run's manifest; an option that
    # contradicts it is refused (tracker.metrics.io.results_settings).
    cls, run_seqs = results_settings(args.results, args.cls, split_names(args.seqs))
    root, default_root = args.data, args.data is None
    if default_root:
        from workbench.sim.sample_data import ensure_sample_data

        root = ensure_sample_data()
        available = list_sequences(root)
    else:
        available = check_data_root(root)
    seqs = sequence_names(args.seqs, available)
    labelled = {p.stem for p in (root / "training" / "label_02").glob("*.txt")}
    if seqs is None:
        # Every labelled sequence (of the run, with --results), else every sequence.
        pool = run_seqs if run_seqs is not None else available
        seqs = [s for s in pool if s in labelled] or list(pool)
    unknown = [s for s in seqs if s not in available]
    if unknown:
        raise DataError(f"sequence(s) {', '.join(unknown)} not found under "
                        f"{root / 'training'} (available: {', '.join(available)})")
    check_detections_folder(args.dets, seqs if args.results is None else [])
    check_results(args.results, seqs, cls)
    dets = args.dets if args.dets is not None else default_detections(root, cls)
    if dets is None and args.results is None:
        raise DataError(f"no detections of {cls} under {root / 'detections'}: pass --dets DIR "
                        f"or --results DIR")
    if args.results is None and args.partials is None:
        from tracker.sequence import Sequence

        # A run with no detection of its class would report every object missed. (Not in the
        # reduce step: its map step checked, and reading every sequence's detections again
        # would cost the merge about 10 ms a sequence.)
        check_class_present({name: Sequence(root, name, dets).detections for name in seqs},
                            cls, dets)
    if args.gallery < 0:
        raise DataError("--gallery must be >= 0")
    matching = args.matching_sequences
    if matching < 0 or matching == 1:
        raise DataError(f"--matching-sequences {matching}: give 0 (all) or at least 2 (each "
                        f"sequence's thresholds are chosen on the others)")
    from workbench.annotate.store import default_db_path

    db = args.db if args.db is not None else default_db_path(root)
    if args.db is not None and not db.is_file():
        raise DataError(f"--db {db}: no annotation database there")
    return ReportOptions(root=Path(root), seqs=tuple(seqs), dets=dets, cls=cls,
                         results=args.results, model=args.model, mode=args.mode,
                         compare=args.compare, blame=not args.no_blame,
                         images=not args.no_images, root_is_default=default_root,
                         db=db if db.is_file() else None, matching_sequences=matching)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tracker.outputs import atomic_folder, check_output_folder
    from workbench.report.write import write_report

    if args.write_partials is not None and args.partials is not None:
        raise DataError("--write-partials and --partials: one step at a time (the map step "
                        "writes the partials, the reduce step merges them)")
    if args.write_partials is not None:
        return _write_partials(args)
    if args.partials is not None and not args.partials.is_dir():
        raise DataError(f"--partials {args.partials}: no such folder")
    out = args.out if args.out is not None else default_out(args.data)
    check_output_folder(out, overwrite=True, writer=WRITER)   # before the long work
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
    with atomic_folder(out, overwrite=True, writer=WRITER) as tmp:
        index, data = write_report(options, tmp, args.gallery, progress=step,
                                   partials=args.partials)
    bar.close()
    index = Path(os.path.abspath(out)) / index.name
    for model in data.models:                # which model ran and why; a domain warning
        if model["model_choice"]:
            print(model["model_choice"])
        if (model["domain_check"] or {}).get("warning"):
            print(model["domain_check"]["warning"], file=sys.stderr)
    t = data.timings_s
    print(f"{len(options.seqs)} sequence(s), {data.error_counts.rows} error events in "
          f"{time.perf_counter() - start:.1f} s (blame re-solves {t.get('blame', 0.0):.1f} s)")
    print(f"report: {index}")
    return 0



def _write_partials(args: argparse.Namespace) -> int:
    """The map step: each sequence's partial into ``--write-partials DIR``
    (:func:`workbench.report.build.write_partials`); DIR holds partials only."""
    from workbench.report.build import write_partials
    from workbench.report.partial_files import check_partials_folder

    folder = check_partials_folder(args.write_partials)
    options = _resolve(args)
    start = time.perf_counter()
    write_partials(options, folder)
    print(f"{len(options.seqs)} partial(s) in {time.perf_counter() - start:.1f} s: {folder}")
    return 0
