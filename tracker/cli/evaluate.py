"""Evaluate KITTI tracking result files with the devkit's CLEAR MOT metrics.

Usage::

    python -m tracker.evaluate --data ROOT --results DIR [--seqs 0000,0002] [--cls car]
                               [--mode 2d|3d] [--iou X] [--json]

ROOT holds ``training/label_02`` and ``training/calib``; DIR holds one ``00NN.txt`` result file
per sequence (KITTI tracking result format). The run's manifest decides
(:func:`tracker.metrics.io.results_settings`): a DIR written by ``tracker.track`` or
``workbench.batch`` names in its ``config.json`` the class it tracked and the sequences it wrote;
without ``--cls`` / ``--seqs`` those are evaluated (its sequences without labels are skipped,
with a note), and a ``--cls`` that contradicts it is refused (a Pedestrian run scored as Car
misses every object). Without a manifest: ``--cls`` (default car) and ``--seqs`` (default every
sequence with a label file; each needs a result file). Prints a table (one row per sequence and a
TOTAL row), or with ``--json`` the totals and per-sequence metrics as JSON (undefined ratios, e.g.
MOTA without GT, as null). Exit codes as in :mod:`tracker.cli.common` (2: bad input).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tracker.classes import TRACKED_CLASSES
from tracker.cli.common import run_command, sequence_names
from tracker.errors import DataError

if TYPE_CHECKING:
    from tracker.metrics import Evaluation

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset root holding training/")
    parser.add_argument("--results", required=True, help="folder of 00NN.txt result files")
    parser.add_argument("--seqs", help="comma-separated sequence names (default: those of the "
                                           "results' manifest, else every labelled one)")
    parser.add_argument("--cls", default=None, type=str.lower, choices=sorted(TRACKED_CLASSES),
                        help="class, any case (default: the class of the results' manifest, "
                             "else car)")
    parser.add_argument("--mode", default="2d", choices=("2d", "3d"))
    parser.add_argument("--iou", type=float, default=None,
                        help="IoU threshold (default 0.5 in 2d, 0.25 in 3d)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return parser


def to_json(evaluation: Evaluation) -> str:
    """Totals and per-sequence metrics as strict JSON (non-finite ratios as null)."""
    from tracker.metrics import finite_values

    payload = {
        "config": evaluation.config.as_dict(),
        "total": finite_values(evaluation.total.as_dict()),
        "per_sequence": {name: finite_values(m.as_dict())
                         for name, m in evaluation.per_sequence.items()},
    }
    return json.dumps(payload, indent=2, allow_nan=False)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from tracker.metrics import EvalConfig, evaluate_dirs
    from tracker.metrics.io import results_settings, unlisted_result_files
    from tracker.metrics.table import format_table
    from tracker.outputs import read_stamp
    from tracker.sequence import check_data_root, labelled_sequences, shown_names

    if args.iou is not None and not 0.0 < args.iou <= 1.0:
        raise DataError(f"--iou must be in (0, 1], got {args.iou}")
    available = check_data_root(args.data)
    labelled = labelled_sequences(args.data)
    names = sequence_names(args.seqs, available, hint=labelled)
    results = Path(args.results)
    if not results.is_dir():
        raise DataError(f"--results {results}: no such folder" if not results.exists()
                        else f"--results {results}: not a folder of result files")
    if not any(results.glob("*.txt")):
        stamp = read_stamp(results)
        what = f"it is an output of {stamp['written_by']}" if stamp else \
            "python -m tracker.track writes them"
        raise DataError(f"--results {results}: no result files (00NN.txt) in the folder; {what}")
    cls, names = results_settings(results, args.cls, names)
    if args.seqs is None and names is not None:       # the manifest's sequences
        unlabelled = [n for n in names if n not in labelled]
        names = [n for n in names if n in labelled]
        if not names:
            raise DataError(f"--data {args.data}: none of the sequences "
                            f"{results / 'config.json'} lists ({shown_names(unlabelled)}) has "
                            f"a label file; labelled sequences: {shown_names(labelled) or 'none'}")
        if unlabelled:
            print(f"note: no labels for {', '.join(unlabelled)} in {args.data}: evaluating "
                  f"the run's other {len(names)} sequence(s)", file=sys.stderr)
    elif names is None and not labelled:
        raise DataError(f"--data {args.data}: no label files (no "
                        f"{Path(args.data) / 'training' / 'label_02'}/*.txt)")
    try:
        config = EvalConfig(cls=cls, mode=args.mode, iou_threshold=args.iou)
    except ValueError as exc:
        raise DataError(f"{results / 'config.json'}: {exc}") from None
    stale = unlisted_result_files(results)
    evaluation = evaluate_dirs(args.data, results, names, config)
    for path in stale or []:
        what = f"it is evaluated as sequence {path.stem}" \
            if path.stem in evaluation.per_sequence else "it is not evaluated"
        print(f"warning: {path} is not listed in {results / 'config.json'} (a file left from "
              f"another run?); {what}", file=sys.stderr)
    no_gt = [name for name, counts in evaluation.counts.items() if counts.n_gt == 0]
    if no_gt:
        which = ("the sequences" if len(no_gt) == len(evaluation.counts)
                 else f"sequence(s) {', '.join(no_gt)}")
        print(f"note: no ground truth of class {config.cls} (none that counts: neutral, "
              f"occluded and truncated objects do not) in {which}: MOTA and the other ratios "
              f"over the ground truth are undefined there (n/a); false positives still count",
              file=sys.stderr)
    print(to_json(evaluation) if args.json else format_table(evaluation))
    return 0
