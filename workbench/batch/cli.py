"""The command ``python -m workbench.batch``: its options, their checks and the plan they
resolve to (:class:`workbench.batch.plan.Plan`), all before anything is written."""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
from pathlib import Path
from typing import Any

from tracker.cli.common import run_command, sequence_names
from tracker.errors import DataError
from workbench.batch.plan import Plan
from workbench.batch.run import WRITER, Batch, claim
from workbench.batch.tasks import FAULT_ENV

DO_STEPS = ("track", "evaluate", "replay", "report")
DEFAULT_RETRIES = 3
#: Sequences longer than this, when the tracker solves them in windows (always beyond
#: tracker.windows.WHOLE_SEQUENCE_MAX_FRAMES = 2000 frames), run as several tasks of consecutive
#: windows covering about this many frames each.
SPLIT_FRAMES = 2000
DESCRIPTION = """\
Run the project's commands over many sequences at once: one task per sequence and step (and per
run of windows of a long sequence), in this process, in a local process pool or on Ray.
OUT/results/ holds python -m tracker.track's files to the byte, OUT/recordings/ the replays,
OUT/report/ the report, OUT/summary.json what ran. Reference: docs/batch.md."""
EPILOG = """\
exit codes: 0 every task succeeded; 2 bad input or usage, also when a sequence failed on bad
input (after the others finished); 1 a task failed on an internal error or a worker crashed
more often than retried; 130 interrupted."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench.batch", description=DESCRIPTION,
                                     epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, type=Path, help="dataset root holding training/")
    parser.add_argument("--seqs", default="all",
                        help="'all' (every sequence of --data with a detection file) or a "
                             "comma-separated list")
    parser.add_argument("--do", default="track,evaluate",
                        help=f"comma-separated steps, of {', '.join(DO_STEPS)}")
    parser.add_argument("--dets", type=Path, default=None,
                        help="detections folder (default: the data's detections/{sim,"
                             "pointrcnn}/CLS)")
    parser.add_argument("--model", type=Path, default=None,
                        help="cost model JSON (default: the shipped model of --cls)")
    parser.add_argument("--cls", default="Car", help="class to track (any case)")
    parser.add_argument("--out", required=True, type=Path, help="batch output folder")
    parser.add_argument("--executor", choices=("local", "ray"), default="local")
    parser.add_argument("--address", default=None,
                        help="Ray cluster to join: 'auto' or ray://HOST:PORT (default: start a "
                             "local Ray instance)")
    parser.add_argument("--workers", type=int, default=None,
                        help="tasks at once (default: local 1, ray local 2, ray cluster: its "
                             "CPUs)")
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES,
                        help="retries of a task whose worker died")
    parser.add_argument("--split-frames", type=int, default=SPLIT_FRAMES,
                        help="a sequence of more frames that the tracker solves in windows "
                             "runs as tasks of about this many frames each, stitched after, "
                             "when tasks run in parallel (Ray, or --workers > 1) "
                             f"(default {SPLIT_FRAMES}; 0: one task per sequence)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier batch's --out folder")
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command; exit codes in :data:`EPILOG` (:mod:`tracker.cli.common`)."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    plan = resolve(args)
    with claim(plan.out, args.overwrite):
        return Batch(plan).run()


def parse_steps(text: str) -> tuple[str, ...]:
    steps = [part.strip().lower() for part in text.split(",") if part.strip()]
    unknown = [s for s in steps if s not in DO_STEPS]
    if unknown or not steps:
        raise DataError(f"--do {text!r}: unknown step(s) {', '.join(unknown) or '(none given)'}"
                        f" (choose from {', '.join(DO_STEPS)})")
    if "evaluate" in steps and "track" not in steps:
        raise DataError("--do evaluate needs track: the batch evaluates the result files it "
                        "writes (python -m tracker.evaluate evaluates saved ones)")
    return tuple(s for s in DO_STEPS if s in steps)


def resolve(args: argparse.Namespace) -> Plan:
    """Every option checked (DataError naming it) before anything is written."""
    from tracker.classes import kitti_class
    from tracker.model_io import tracker_settings
    from tracker.outputs import check_output_folder

    steps = parse_steps(args.do)
    cls = kitti_class(args.cls)
    if cls is None:
        raise DataError(f"--cls {args.cls!r}: not a KITTI class")
    if args.workers is not None and args.workers < 1:
        raise DataError(f"--workers must be >= 1, got {args.workers}")
    if args.retries < 0:
        raise DataError(f"--retries must be >= 0, got {args.retries}")
    if args.address is not None:
        if args.executor != "ray":
            raise DataError("--address joins a Ray cluster: it needs --executor ray")
        if args.address != "auto" and not re.fullmatch(r"(ray://)?[\w.\-\[\]:]+:\d+",
                                                       args.address):
            raise DataError(f"--address {args.address!r}: expected 'auto' or ray://HOST:PORT")
    _check_extras(steps, args.executor)
    from workbench.analysis.run import (
        check_data_root,
        check_detections_folder,
        default_detections,
    )

    available = check_data_root(args.data)
    data = Path(os.path.abspath(args.data))
    check_detections_folder(args.dets, [])
    dets = args.dets if args.dets is not None else default_detections(data, cls)
    if dets is not None:
        dets = Path(os.path.abspath(dets))
        if not dets.is_dir():
            raise DataError(f"--dets {args.dets}: not a folder (a folder of NNNN.txt files)")
    elif {"track", "replay", "report"} & set(steps):
        raise DataError(f"no detections of {cls} under {data / 'detections'}: pass --dets DIR")
    if args.seqs.strip().lower() == "all":
        have = {p.stem for p in dets.glob("*.txt")} if dets is not None else set(available)
        names = [n for n in available if n in have]
        if not names:
            raise DataError(f"--dets {dets}: no detection file of a sequence of --data "
                            f"({', '.join(available[:5])} ...)")
    else:
        names = sequence_names(args.seqs, available)
        missing = [n for n in names if n not in available]
        if missing:
            raise DataError(f"--seqs: sequence(s) {', '.join(missing)} not found under "
                            f"{data / 'training'} (available: {', '.join(available)})")
    model = Path(os.path.abspath(args.model)) if args.model is not None else None
    if model is not None and not model.is_file():
        raise DataError(f"--model {args.model}: not found")
    track_model = model
    notes = io.StringIO()
    if {"track", "replay", "report"} & set(steps):
        # A bad model file fails here, not per task. The tracking model is chosen once, as
        # python -m tracker.track chooses it: judged on the first sequence (the learned model
        # only where the detections have its inputs); the tasks get it by path.
        from tracker.sequence import Sequence

        first = Sequence(data, names[0], dets) if dets is not None else None
        if dets is not None:
            check_class_in_batch(data, dets, names, cls, first)
        with contextlib.redirect_stderr(notes):   # said once every option has passed
            _, _, chosen = tracker_settings(cls, model, {}, first)
        track_model = chosen if model is None else model
    out = check_output_folder(args.out, args.overwrite, WRITER)
    for inside, option in ((data, "--data"), (dets, "--dets")):
        if inside is not None and (out == inside or out in inside.parents):
            raise DataError(f"--out {out}: inside {option} {inside} (--overwrite would delete "
                            f"the input)")
    labelled = [n for n in names if (data / "training" / "label_02" / f"{n}.txt").is_file()]
    if args.split_frames < 0:
        raise DataError(f"--split-frames must be >= 0, got {args.split_frames}")
    parts = {}
    parallel = args.executor == "ray" or (args.workers or 1) > 1
    if "track" in steps and args.split_frames and parallel:     # one at a time: no gain
        parts = split_parts(data, dets, names, cls, track_model, args.split_frames)
    sys.stderr.write(notes.getvalue())
    return Plan(data=data, dets=dets, model=model, track_model=track_model, cls=cls, out=out,
                steps=steps,
                sequences=names, labelled=labelled, executor=args.executor,
                address=args.address, workers=args.workers, retries=args.retries,
                fault=os.environ.get(FAULT_ENV) or None, parts=parts)


def check_class_in_batch(data: Path, dets: Path, names: list[str], cls: str,
                         first: Any = None) -> None:
    """DataError when no detection file of the batch holds a detection of ``cls``
    (:func:`workbench.analysis.run.check_class_present`: a batch of Pedestrian files with the
    default ``--cls Car`` would track nothing and report every object missed), before any task
    starts.

    Files are read in order until one holds the class, so a usual batch reads one (``first``,
    already read to choose the model) and only a batch that would be refused reads them all.
    A file that is missing or cannot be read is left to its task (it fails that sequence alone
    with its message)."""
    from tracker.sequence import Sequence
    from workbench.analysis.run import check_class_present

    tables = {}
    for name in names:
        try:
            seq = first if first is not None and first.name == name else Sequence(data, name,
                                                                                  dets)
            if seq.detections_path is None or not seq.detections_path.is_file():
                continue
            table = seq.detections
        except (DataError, OSError):
            continue
        if table.is_class(cls).any():
            return
        tables[name] = table
    if tables:
        check_class_present(tables, cls, dets)


def split_parts(data: Path, dets: Path | None, names: list[str], cls: str, model: Path | None,
                split_frames: int) -> dict[str, list[tuple[int, int]]]:
    """For each sequence of more than ``split_frames`` frames that the tracker solves in
    several windows: consecutive window ranges [first, stop) covering about ``split_frames``
    frames each (at least one window). A sequence whose frame count cannot be read here is
    left whole (its task reports the problem)."""
    from tracker.config import effective_window
    from tracker.model_io import tracker_settings
    from tracker.sequence import Sequence
    from tracker.windows import window_ranges

    with contextlib.redirect_stderr(io.StringIO()):     # its notes are printed by the tasks
        _, config, _ = tracker_settings(cls, model, {})
    parts = {}
    for name in names:
        try:
            frames = Sequence(data, name, dets).frame_count[0]
        except (DataError, OSError):
            continue
        window, overlap = effective_window(config, frames)
        windows = window_ranges(frames, window, overlap)
        if frames <= split_frames or len(windows) < 2:
            continue
        per_part = max(1, split_frames // (window - overlap))
        parts[name] = [(w, min(w + per_part, len(windows)))
                       for w in range(0, len(windows), per_part)]
    return parts


def _check_extras(steps: tuple[str, ...], executor: str) -> None:
    import importlib.util

    def missing(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is None
        except (ImportError, ValueError):
            return True

    needs = [("replay" in steps, "rerun", "--do replay", "viz"),
             ("report" in steps, "matplotlib", "--do report", "report"),
             (executor == "ray", "ray", "--executor ray", "scale")]
    for wanted, module, option, extra in needs:
        if wanted and missing(module):
            raise DataError(f"{option} needs {module}, which is not installed: pip install "
                            f"'mot-workbench[{extra}]'")

