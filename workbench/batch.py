"""Run the project's commands over many sequences at once, in this process or on Ray.

    python -m workbench.batch --data ROOT [--seqs all|0000,0002] --do track,evaluate,replay,report
        [--dets DIR] [--model PATH] [--cls Car] --out DIR --executor local|ray
        [--address ray://HOST:PORT | auto] [--workers N] [--retries N] [--split-frames N]
        [--overwrite]

One task per sequence and step (:mod:`workbench.batch_tasks`), and, when tasks run in
parallel, for a sequence longer than ``--split-frames`` (default 2000) that the tracker solves
in windows, one ``track`` task per run of consecutive windows covering about that many frames:
the parts return their windows' labels and the batch stitches them (the tracker's own
stitching), so the file is the same. ``track`` writes
``OUT/results/NAME.txt`` byte for byte as ``python -m tracker.track`` would (and, with
``evaluate``, returns the devkit counts of that file); ``replay`` writes
``OUT/recordings/NAME.rrd`` by running ``python -m workbench.replay`` itself. Then, in this
process: ``OUT/results/config.json`` (the manifest of ``tracker.track``, from the same function,
listing the sequences tracked), the combined metrics (the per-sequence counts combined in
sequence order, exactly as ``tracker.evaluate`` combines them: equal to the ``python -m
tracker.evaluate`` command the batch prints, with ``--seqs`` when it evaluated other sequences
than every labelled one), ``OUT/report/`` (the report command over
every sequence of the batch that succeeded) and ``OUT/summary.json``.

The report tracks again, by its own tracking rather than from ``OUT/results``: its blame and
margins need the tracker's per-window records (costs, LP solution, residual network), which
result files do not hold, and tracking is a small share of its time (about a tenth on the train
split). The two runs use the same model and settings, so the summary states whether the
report's total MOTA agrees with the batch's combined MOTA.

Before any task: a ``--data`` or ``--dets`` that does not exist is named as such, and a batch
whose detection files hold no detection of ``--cls`` (Pedestrian files with the default Car)
is refused naming the classes they hold (:func:`check_class_in_batch`).

Executors. ``local``: in this process one task after another, or with ``--workers N > 1`` a
``ProcessPoolExecutor`` of N spawned processes (a worker that dies is replaced and the tasks it
lost are resubmitted, up to ``--retries`` times each). ``ray``: Ray tasks (``import ray`` happens
only here: the ``scale`` extra), on a local Ray instance started with N CPUs when no
``--address`` is given, else on the cluster at ``--address`` (``auto``: the one this machine
belongs to; ``ray://HOST:PORT``: through Ray Client). A worker that dies (SIGKILL, out of
memory, a lost node) is retried by Ray (``max_retries``); bad input is not retried (it would
fail again): it fails that sequence alone with its message. At most N tasks are in flight, so
"running" on the progress bar is what runs, and the driver's memory does not grow with the
number of sequences queued.

Outputs are whole or absent: every file is written to a temporary sibling and renamed when
complete (:mod:`tracker.outputs`); the report is written to ``OUT/.report.tmp-PID`` and renamed.
Ctrl-C (or SIGTERM) stops the whole batch within seconds: outstanding Ray tasks are cancelled
(``force``: their workers exit at once), pool workers are terminated, the temporaries they leave
are removed, and what was complete stays, listed in ``summary.json`` (``status:
interrupted``); the result files written so far get their manifest (``results/config.json``
listing exactly those sequences), and the last line says what ``OUT`` holds, counted on disk
(a completed part of a split sequence writes nothing). ``OUT`` must be new or empty;
``--overwrite`` replaces an earlier batch's folder (one this command wrote and that holds
nothing else, never another folder), deleting it when the new batch starts (after every option
and input check). Two batches cannot write one ``OUT`` at once.

Exit codes (:mod:`tracker.cli.common`): 0 every task succeeded; 2 bad input or usage, also
when some sequence failed on bad input (after the others finished); 1 a task failed on an
internal error or a worker crashed more often than retried; 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import io
import json
import multiprocessing
import os
import re
import shlex
import shutil
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tracker.cli.common import run_command, sequence_names
from tracker.errors import DataError
from tracker.outputs import write_stamp
from workbench.batch_tasks import (
    FAULT_ENV,
    RECORDINGS_DIR,
    RESULTS_DIR,
    TaskResult,
    TaskSpec,
    failed_result,
    run_main,
    run_task,
    worker_init,
)

DO_STEPS = ("track", "evaluate", "replay", "report")
SUMMARY = "summary.json"
WRITER = "python -m workbench.batch"
REPORT_DIR = "report"
DEFAULT_RETRIES = 3
#: Sequences longer than this, when the tracker solves them in windows (always beyond
#: tracker.windows.WHOLE_SEQUENCE_MAX_FRAMES = 2000 frames), run as several tasks of consecutive
#: windows covering about this many frames each.
SPLIT_FRAMES = 2000
#: The report runs in this process over every sequence at once (its analyses stay in memory
#: until the page is written): above this many sequences the batch says what that costs.
REPORT_NOTE_SEQUENCES = 100
REPORT_MB_PER_SEQUENCE = 45
#: Temporaries of tracker.outputs (``.NAME.tmp-PID[.EXT]``, ``.NAME.old-PID``) and the
#: replay's kept interrupted recordings: none may stay in OUT once the batch has stopped.
_TEMPORARY = re.compile(r"\..+\.(?:tmp|old)-\d+(?:\..*)?|.+\.partial\.rrd")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench.batch", description=__doc__,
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
    """Entry point; exit codes in the module docstring."""
    return run_command(build_parser(), _run, argv)


# --------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Plan:
    """The resolved options: what runs where."""

    data: Path
    dets: Path | None
    model: Path | None           # --model (None: each command's default)
    track_model: Path | None     # the model the track tasks use (None: untuned defaults)
    cls: str
    out: Path
    steps: tuple[str, ...]
    sequences: list[str]
    labelled: list[str]
    executor: str
    address: str | None
    workers: int | None
    retries: int
    fault: str | None
    parts: dict[str, list[tuple[int, int]]] = field(default_factory=dict)

    def spec(self, step: str, name: str, windows: tuple[int, int] | None = None) -> TaskSpec:
        model = self.track_model if step == "track" else self.model
        return TaskSpec(step=step, sequence=name, data=str(self.data),
                        dets=str(self.dets) if self.dets else None,
                        model=str(model) if model else None, cls=self.cls,
                        out=str(self.out), evaluate="evaluate" in self.steps and step == "track",
                        fault=self.fault, driver_pid=os.getpid(), windows=windows)

    def specs(self) -> list[TaskSpec]:
        """The tasks: per sequence and step, or per part of a split sequence (``parts``); the
        longest first (by detection file size over parts; replays before tracks, a replay costs
        far more): a long task started last would idle the others."""
        specs = []
        for step in ("replay", "track"):
            if step not in self.steps:
                continue
            for name in self.sequences:
                if step == "track" and name in self.parts:
                    specs += [self.spec(step, name, part) for part in self.parts[name]]
                else:
                    specs.append(self.spec(step, name))
        size = {name: (_size(self.dets / f"{name}.txt") if self.dets else 0)
                / (len(self.parts[name]) if name in self.parts else 1)
                for name in self.sequences}
        specs.sort(key=lambda s: (s.step != "replay", -size[s.sequence]))
        return specs


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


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
    if {"track", "replay", "report"} & set(steps):
        # A bad model file fails here, not per task. The tracking model is chosen once, as
        # python -m tracker.track chooses it: judged on the first sequence (the learned model
        # only where the detections have its inputs); the tasks get it by path.
        from tracker.sequence import Sequence

        first = Sequence(data, names[0], dets) if dets is not None else None
        _, _, chosen = tracker_settings(cls, model, {}, first)
        track_model = chosen if model is None else model
        if dets is not None:
            check_class_in_batch(data, dets, names, cls, first)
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


# ------------------------------------------------------------------------------ running
def _run(args: argparse.Namespace) -> int:
    plan = resolve(args)
    with _claim(plan.out, args.overwrite):
        batch = Batch(plan)
        return batch.run()


@contextlib.contextmanager
def _claim(out: Path, overwrite: bool) -> Iterator[None]:
    """Hold ``out`` for this batch (created; its earlier content deleted with ``overwrite``): a
    non-blocking flock on the folder, taken before anything is deleted, so a second batch
    writing the same folder at once is refused and never deletes the first one's outputs."""
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DataError(f"--out {out}: another batch is writing it right now") from None
        if overwrite:         # (resolve checked that the batch wrote all of it)
            for entry in out.iterdir():
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
        write_stamp(out, WRITER, extra=(RESULTS_DIR, RECORDINGS_DIR, REPORT_DIR, SUMMARY))
        yield
    finally:
        os.close(fd)


@dataclass
class Progress:
    """Counts for the one progress bar over all tasks."""

    done: int = 0
    failed: int = 0
    running: int = 0
    retried: int = 0

    def postfix(self) -> str:
        text = f"done={self.done} failed={self.failed} running={self.running}"
        return text + (f" retried={self.retried}" if self.retried else "")


@dataclass
class Batch:
    """One batch run: executes the plan's tasks, then the serial tail (manifest, combined
    metrics, report, summary)."""

    plan: Plan
    results: dict[str, TaskResult] = field(default_factory=dict)
    report: dict[str, Any] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    status: str = "running"
    tasks_run: int = 0
    started: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat())

    def run(self) -> int:
        from tqdm import tqdm

        plan, start = self.plan, time.perf_counter()
        specs = plan.specs()
        self._write_summary()
        total = len(specs) + ("report" in plan.steps)
        bar = tqdm(total=total, desc="batch", unit="task", file=sys.stderr, mininterval=0.5,
                   dynamic_ncols=True)
        progress = Progress()
        bar.set_postfix_str(progress.postfix())
        previous = signal.signal(signal.SIGTERM, _interrupt)
        try:
            with contextlib.closing(self._execute(specs)) as events:
                for event, spec, result in events:
                    if event == "start":
                        progress.running += 1
                    elif event == "retry":
                        progress.running -= 1
                        progress.retried += 1
                    elif event == "done":
                        progress.running -= 1
                        self.tasks_run += 1
                        self.results[spec.key] = result
                        if result.ok:
                            progress.done += 1
                        else:
                            progress.failed += 1
                            bar.write(f"failed: {spec.step} {spec.sequence}: {result.message}",
                                      file=sys.stderr)
                        bar.update(1)
                    # refresh=False: the bar redraws at most every mininterval (update).
                    bar.set_postfix_str(progress.postfix(), refresh=False)
                    bar.update(0)
            self._stitch_parts(lambda name: bar.set_postfix_str(
                f"{progress.postfix()} stitching={name}"))
            self.timings_s["tasks"] = time.perf_counter() - start
            self._write_manifest()
            if "report" in plan.steps:
                progress.running += 1
                bar.set_postfix_str(progress.postfix())
                self._run_report()
                progress.running -= 1
                if self.report["status"] == "ok":
                    progress.done += 1
                else:
                    progress.failed += 1
                bar.update(1)
                bar.set_postfix_str(progress.postfix())
            self.status = "complete" if progress.failed == 0 else "failed"
        except KeyboardInterrupt:
            self.status = "interrupted"
            # The result files written so far form a run of their own: its manifest lists
            # exactly those sequences, so replay, report and evaluate read them as that run.
            with contextlib.suppress(Exception):
                self._write_manifest()
            with contextlib.suppress(Exception):
                print(self.table())
            raise
        except BaseException:
            self.status = "failed"          # e.g. no Ray cluster at --address
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
            bar.close()
            remove_temporaries(plan.out)
            self.timings_s["wall"] = time.perf_counter() - start
            self._write_summary()
            if self.status == "interrupted":
                print(self._interrupted_line(len(specs)), file=sys.stderr)
        print(self.table())
        print(f"wrote {plan.out}: {self._written()}")
        failures = [r for r in self.results.values() if not r.ok]
        if self.report is not None and self.report["status"] != "ok":
            failures.append(TaskResult("report", "-", "failed", self.report["error"]))
        if not failures:
            return 0
        return 2 if all(r.error == "input" for r in failures) else 1

    # ------------------------------------------------------------------ executors
    def _execute(self, specs: list[TaskSpec]) -> Iterator[tuple[str, TaskSpec, Any]]:
        plan = self.plan
        if plan.executor == "ray":
            yield from run_ray(specs, plan.workers, plan.retries, plan.address, self.info)
        elif (plan.workers or 1) > 1:
            yield from run_pool(specs, plan.workers, plan.retries)
        else:
            yield from run_serial(specs)

    # ------------------------------------------------------------------ serial tail
    def _stitch_parts(self, shown: Callable[[str], None] = lambda name: None) -> None:
        """Each split sequence's track task, in this process, from its parts' window labels:
        the tracker's stitching, the result file and its evaluation (a part that failed fails
        the sequence with its message). The parts' results give way to the sequence's."""
        for name, ranges in self.plan.parts.items():
            keys = [self.plan.spec("track", name, part).key for part in ranges]
            parts = [self.results.pop(key) for key in keys if key in self.results]
            if len(parts) < len(keys):
                continue                                # interrupted before every part ran
            failed = [r for r in parts if not r.ok]
            if failed:
                result = failed[0]
                result.message = f"{len(failed)} of {len(parts)} parts failed: {result.message}"
            else:
                shown(name)
                labels = [labels for r in parts for labels in r.extra.pop("labels")]
                result = run_task(self.plan.spec("track", name), window_labels=labels)
                result.seconds += sum(r.seconds for r in parts)
            result.sequence = name
            result.attempts = max(r.attempts for r in parts)
            result.extra["parts"] = [
                {"windows": list(part), "seconds": round(r.seconds, 3), "pid": r.pid,
                 "host": r.host, "attempts": r.attempts, "peak_rss_mb": round(r.peak_rss_mb, 1)}
                for part, r in zip(ranges, parts, strict=True)]
            self.results[f"track:{name}"] = result

    def _track_results(self) -> list[TaskResult]:
        """The track results that wrote a file, in the batch's sequence order."""
        found = [self.results.get(f"track:{name}") for name in self.plan.sequences]
        return [r for r in found if r is not None and r.output is not None]

    def _write_manifest(self) -> None:
        """OUT/results/config.json: tracker.track's manifest over the sequences tracked."""
        if "track" not in self.plan.steps:
            return
        from tracker.model_io import tracker_settings
        from tracker.outputs import MANIFEST, build_manifest, write_manifest

        tracked = self._track_results()
        if not tracked:
            return
        with contextlib.redirect_stderr(io.StringIO()):  # its notes were printed once
            model, config, model_path = tracker_settings(self.plan.cls, self.plan.track_model,
                                                         {})
        frames = {r.sequence: {"num_frames": r.frames, "source": r.frames_source,
                               "window": r.window, "overlap": r.overlap} for r in tracked}
        payload = build_manifest("python -m workbench.batch", config, model, model_path,
                                 self.plan.data, self.plan.dets, [r.sequence for r in tracked],
                                 frames)
        write_manifest(self.plan.out / RESULTS_DIR, MANIFEST, payload)

    def evaluation(self):
        """The combined evaluation (a :class:`tracker.metrics.Evaluation` without event rows)
        of the evaluated sequences, in the batch's order; None when none was evaluated."""
        from tracker.metrics import ClearMot, EvalConfig, Evaluation, MotCounts, clear_mot
        from tracker.metrics.records import ErrorRecords

        evaluated = [r for r in self._track_results() if r.ok and r.counts is not None]
        if not evaluated:
            return None
        counts = {r.sequence: r.counts for r in evaluated}
        per_sequence: dict[str, ClearMot] = {n: clear_mot(c) for n, c in counts.items()}
        return Evaluation(config=EvalConfig(cls=self.plan.cls), per_sequence=per_sequence,
                          total=clear_mot(MotCounts.combine(counts.values())), counts=counts,
                          records=ErrorRecords.empty())

    def _report_sequences(self) -> list[str]:
        """The report covers every sequence all of whose tasks succeeded; only the labelled
        ones when any is labelled (the report's own default)."""
        failed = {r.sequence for r in self.results.values() if not r.ok}
        done = [n for n in self.plan.sequences if n not in failed]
        labelled = [n for n in done if n in self.plan.labelled]
        return labelled or done

    def _run_report(self) -> None:
        from tracker.metrics import finite_or_none
        from tracker.outputs import temporary_path
        from workbench.report.cli import main as report_main

        plan = self.plan
        seqs = self._report_sequences()
        self.report = {"status": "failed", "error": "input", "sequences": seqs, "message": ""}
        if not seqs:
            self.report["message"] = "no sequence succeeded: no report"
            return
        if len(seqs) > REPORT_NOTE_SEQUENCES:
            print(f"note: the report holds every sequence's analysis in memory (about "
                  f"{REPORT_MB_PER_SEQUENCE} MB per KITTI-length sequence, benchmarks/"
                  f"bench_scale.py): {len(seqs)} sequences need about "
                  f"{len(seqs) * REPORT_MB_PER_SEQUENCE / 1000:.0f} GB, on this process",
                  file=sys.stderr)
        target = plan.out / REPORT_DIR
        # The report writes its folder whole (beside its --out, then renamed, under a lock on
        # the folder holding it): not straight into OUT, which this batch holds locked.
        tmp = temporary_path(target)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        argv = ["--data", str(plan.data), "--seqs", ",".join(seqs), "--cls", plan.cls,
                "--out", str(tmp / REPORT_DIR)]
        if plan.dets is not None:
            argv += ["--dets", str(plan.dets)]
        if plan.model is not None:
            argv += ["--model", str(plan.model)]
        start = time.perf_counter()
        captured = io.StringIO()
        try:
            with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
                run_main(report_main, argv, "python -m workbench.report")
            os.rename(tmp / REPORT_DIR, target)
            self.report.update(status="ok", error=None, output=str(target / "index.html"))
        except Exception as exc:                    # CommandError: the report's own message
            self.report["error"] = getattr(exc, "kind", "internal")
            self.report["message"] = getattr(exc, "message", f"{type(exc).__name__}: {exc}")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            self.timings_s["report"] = time.perf_counter() - start
        if self.report["status"] == "ok":
            self.report["mota"] = _report_mota(target)
            evaluation = self.evaluation()
            if evaluation is not None and set(evaluation.per_sequence) == set(seqs):
                self.report["agrees_with_batch"] = self.report["mota"] == finite_or_none(
                    evaluation.total.mota)

    # ------------------------------------------------------------------ summary
    def sequence_rows(self) -> list[dict[str, Any]]:
        from tracker.metrics import finite_or_none

        rows = []
        evaluation = self.evaluation()
        for name in self.plan.sequences:
            steps = {step: self.results.get(f"{step}:{name}") for step in ("track", "replay")
                     if step in self.plan.steps}
            ran = [r for r in steps.values() if r is not None]
            frames = next((r.frames for r in ran if r.frames is not None), None)
            track = steps.get("track")
            metrics = (evaluation.per_sequence.get(name)
                       if evaluation is not None else None)
            failed = [r for r in ran if not r.ok]
            status = ("failed" if failed else "ok" if len(ran) == len(steps) else
                      "not run")
            rows.append({
                "sequence": name, "status": status, "frames": frames,
                "tracks": track.tracks if track is not None else None,
                "mota": finite_or_none(metrics.mota) if metrics is not None else None,
                "message": "; ".join(f"{r.step}: {r.message}" for r in failed),
                "steps": {step: _result_dict(r) for step, r in steps.items() if r is not None},
            })
        return rows

    def summary(self) -> dict[str, Any]:
        from tracker.metrics import finite_values

        plan = self.plan
        evaluation = self.evaluation()
        workers: dict[str, float] = {}
        for r in self.results.values():
            for run in [{"pid": r.pid, "host": r.host, "peak_rss_mb": r.peak_rss_mb},
                        *r.extra.get("parts", [])]:
                if run["pid"]:
                    key = f"{run['host']}:{run['pid']}"
                    workers[key] = max(workers.get(key, 0.0), round(run["peak_rss_mb"], 1))
        return {
            "written_by": WRITER, "status": self.status,
            "started": self.started, "pid": os.getpid(),
            "finished": None if self.status == "running"
            else datetime.now(timezone.utc).isoformat(),
            "executor": plan.executor, "address": plan.address,
            "workers": self.info.get("workers", plan.workers or 1),
            "retries": plan.retries, "do": list(plan.steps), "data": str(plan.data),
            "dets": str(plan.dets) if plan.dets else None,
            "model": str(plan.model) if plan.model else None, "cls": plan.cls,
            "sequences": self.sequence_rows(),
            "combined": (None if evaluation is None else
                         {"config": evaluation.config.as_dict(),
                          "sequences": list(evaluation.per_sequence),
                          "total": finite_values(evaluation.total.as_dict())}),
            "report": self.report,
            "peak_rss_mb_per_worker": workers,
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
            "ray_startup_s": (round(self.info["ray_startup_s"], 3)
                              if "ray_startup_s" in self.info else None),
        }

    def _write_summary(self) -> None:
        from tracker.outputs import write_file_atomically

        write_file_atomically(self.plan.out / SUMMARY,
                              json.dumps(self.summary(), indent=1, allow_nan=False) + "\n")

    def table(self) -> str:
        """Per sequence: frames, tracks, MOTA, seconds per step, status; then the combined
        metrics as python -m tracker.evaluate prints them."""
        header = ["seq", "frames", "tracks", "MOTA%"]
        steps = [s for s in ("track", "replay") if s in self.plan.steps]
        header += [f"{s} s" for s in steps] + ["status"]
        lines = [header]
        for row in self.sequence_rows():
            cells = [row["sequence"], _text(row["frames"]), _text(row["tracks"]),
                     "n/a" if row["mota"] is None else f"{100 * row['mota']:.2f}"]
            for step in steps:
                info = row["steps"].get(step)
                cells.append(f"{info['seconds']:.2f}" if info else "-")
            cells.append(row["status"] + (f": {row['message']}" if row["message"] else ""))
            lines.append(cells)
        widths = [max(len(r[i]) for r in lines) for i in range(len(header) - 1)]
        text = ["  ".join(c.rjust(w) if i else c.ljust(w)
                          for i, (c, w) in enumerate(zip(r[:-1], widths, strict=True)))
                + "  " + r[-1] for r in lines]
        text.insert(1, "-" * max(len(t) for t in text[:1]))
        evaluation = self.evaluation()
        if evaluation is not None:
            from tracker.metrics.table import format_table

            text += ["", f"combined metrics ({len(evaluation.per_sequence)} sequences with "
                         f"labels; the same as {self.evaluate_command(evaluation)}):",
                     format_table(evaluation)]
        if self.report is not None:
            text.append("")
            if self.report["status"] == "ok":
                agree = self.report.get("agrees_with_batch")
                note = ("" if agree is None else " (its MOTA agrees with the combined metrics)"
                        if agree else " (its MOTA differs from the combined metrics!)")
                text.append(f"report over {len(self.report['sequences'])} sequences: "
                            f"{self.report['output']}{note}")
            else:
                text.append(f"report failed: {self.report['message']}")
        t = self.timings_s
        text.append(f"{self.tasks_run} tasks in {t.get('tasks', 0):.1f} s"
                    + (f" (Ray start-up {self.info['ray_startup_s']:.1f} s)"
                       if "ray_startup_s" in self.info else "")
                    + (f", report {t['report']:.1f} s" if "report" in t else ""))
        return "\n".join(text)

    def _written(self) -> str:
        """What OUT holds now, counted on disk (not taken from the tasks' word): the result
        files and whether their manifest is there, the recordings, the report, the summary."""
        out = self.plan.out
        parts = []
        results = [p for p in (out / RESULTS_DIR).glob("*.txt") if not p.name.startswith(".")]
        if results:
            manifest = (out / RESULTS_DIR / "config.json").is_file()
            parts.append(f"{RESULTS_DIR}/ ({len(results)} result file(s)"
                         f"{' and config.json' if manifest else ', no config.json'})")
        recordings = [p for p in (out / RECORDINGS_DIR).glob("*.rrd")
                      if not _TEMPORARY.fullmatch(p.name)]
        if recordings:
            parts.append(f"{RECORDINGS_DIR}/ ({len(recordings)} recording(s))")
        if (out / REPORT_DIR / "index.html").is_file():
            parts.append(f"{REPORT_DIR}/index.html")
        return ", ".join(parts + [SUMMARY])

    def _interrupted_line(self, n_tasks: int) -> str:
        """The truth after Ctrl-C: how many tasks had completed and what OUT holds (counted on
        disk: a completed part of a split sequence writes nothing until every part is done,
        and a task that failed wrote nothing)."""
        out = self.plan.out
        done = [key for key, r in self.results.items() if r.ok]
        parts = sum(":windows" in key for key in done)
        written = self._written()
        lost = (f"; {parts} completed part(s) of split sequences are not kept (a split sequence "
                f"is written when all its parts are done)" if parts else "")
        if written == SUMMARY:
            return (f"interrupted: {len(done)} of {n_tasks} tasks had completed, but no output "
                    f"was written: {out} holds only {SUMMARY} (status interrupted){lost}")
        return (f"interrupted: {len(done)} of {n_tasks} tasks had completed; {out} holds "
                f"{written} ({SUMMARY} lists them); nothing partial is left{lost}")

    def evaluate_command(self, evaluation) -> str:
        """The ``python -m tracker.evaluate`` command that prints the combined metrics, to copy:
        ``--seqs`` when the evaluated sequences are not every labelled sequence of ``--data``
        (evaluate's default: a batch over some sequences, or one where some failed, would
        otherwise fail on a missing result file), ``--cls`` for a class other than Car."""
        plan = self.plan
        names = list(evaluation.per_sequence)
        labelled = sorted(p.stem for p in (plan.data / "training" / "label_02").glob("*.txt"))
        argv = ["python", "-m", "tracker.evaluate", "--data", str(plan.data), "--results",
                str(plan.out / RESULTS_DIR)]
        if plan.cls.lower() != "car":
            argv += ["--cls", plan.cls]
        if names != labelled:
            argv += ["--seqs", ",".join(names)]
        return shlex.join(argv)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _report_mota(folder: Path) -> float | None:
    try:
        payload = json.loads((folder / "metrics.json").read_text())
        return (payload.get("total") or {}).get("mota")
    except (OSError, ValueError):
        return None


def _text(value: Any) -> str:
    return "-" if value is None else str(value)


def _result_dict(r: TaskResult) -> dict[str, Any]:
    return {"status": r.status, "error": r.error, "message": r.message,
            "seconds": round(r.seconds, 3), "output": r.output, "output_bytes": r.output_bytes,
            "attempts": r.attempts, "pid": r.pid, "host": r.host,
            "peak_rss_mb": round(r.peak_rss_mb, 1),
            **({"parts": r.extra["parts"]} if "parts" in r.extra else {}),
            **({"log": r.log} if not r.ok and r.log else {})}     # e.g. a bug's traceback


def remove_temporaries(out: Path) -> list[Path]:
    """Remove every temporary the batch's tasks may have left in ``out`` (killed workers,
    cancelled tasks). Only called once no task of the batch runs any more."""
    from tracker.outputs import remove_entry

    removed = []
    for folder in (out, out / RESULTS_DIR, out / RECORDINGS_DIR):
        if not folder.is_dir():
            continue
        for entry in folder.iterdir():
            if _TEMPORARY.fullmatch(entry.name):
                remove_entry(entry)
                removed.append(entry)
    return removed


# ------------------------------------------------------------------------------ executors
# Each executor is a generator of events: ("start", spec, None) when a task is handed to a
# worker, ("retry", spec, None) when its worker died and it is queued again, ("done", spec,
# result) when it ended, ("tick", None, None) now and then while waiting (to refresh the bar).
# Closing the generator (Ctrl-C in the consumer) or an exception inside it stops every task.
Events = Iterator[tuple[str, Any, Any]]


def run_serial(specs: list[TaskSpec]) -> Events:
    """In this process, one task after another (no retries: a crash here is the batch's)."""
    for spec in specs:
        yield "start", spec, None
        yield "done", spec, run_task(spec)


def run_pool(specs: list[TaskSpec], workers: int, retries: int) -> Events:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (spawn: no fork of a process
    holding threads). A worker that dies breaks the whole pool in concurrent.futures, which
    cannot tell which task killed it: every task in flight then is charged an attempt and
    resubmitted to a fresh pool (up to ``retries`` retries each; with ``--retries 0`` they all
    fail); tasks not started yet are unaffected. Ray retries only the task whose worker died."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")
    pending = deque(specs)
    attempts: dict[str, int] = {}
    running: dict[Any, TaskSpec] = {}
    pool = None
    broken = False
    try:
        while pending or running:
            if pool is None:
                pool = ProcessPoolExecutor(workers, mp_context=context, initializer=worker_init,
                                           initargs=(os.getpid(),))
                broken = False
            while pending and len(running) < workers and not broken:
                spec = pending[0]
                try:
                    future = pool.submit(run_task, spec)
                except BrokenProcessPool:       # a worker died since the last wait
                    broken = True
                    break
                pending.popleft()
                attempts[spec.key] = attempts.get(spec.key, 0) + 1
                running[future] = spec
                yield "start", spec, None
            done, _ = wait(list(running), timeout=0.5, return_when=FIRST_COMPLETED)
            for future in done:
                spec = running.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken = True
                    if attempts[spec.key] <= retries:
                        pending.appendleft(spec)
                        yield "retry", spec, None
                        continue
                    result = failed_result(spec, "crash", f"its worker died ({attempts[spec.key]} "
                                           f"attempt(s); a local pool cannot tell which task "
                                           f"in flight killed it)", attempts[spec.key])
                result.attempts = attempts[spec.key]
                yield "done", spec, result
            if broken and not running:
                pool.shutdown(wait=True)
                pool = None
            if not done:
                yield "tick", None, None
    finally:
        if pool is not None:
            _terminate_pool(pool)


def _terminate_pool(pool) -> None:
    """Stop a pool now: SIGTERM its workers (running tasks die; their temporaries are removed
    by the batch), then let concurrent.futures clean up. ``_processes`` is private, but the
    public ``shutdown`` would wait for the running tasks to finish."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)
    # The workers are gone: the pool's manager thread sees it at once, so waiting is short,
    # and it closes the pool's queues (no "leaked semaphore" warning at exit).
    pool.shutdown(wait=True, cancel_futures=True)


def code_root() -> Path:
    """The folder holding the ``workbench`` and ``tracker`` packages this process imports."""
    import workbench

    return Path(workbench.__file__).resolve().parents[1]


def start_ray(address: str | None, workers: int | None) -> tuple[bool, float, int]:
    """Connect to Ray: (started here, start-up seconds, workers).

    Already initialised in this process (a test's or a notebook's instance): used as it is.
    No ``address``: a new local instance with ``workers`` CPUs (default 2; never another
    cluster of this machine, nor one ``RAY_ADDRESS`` names) whose workers import
    this process's code (PYTHONPATH = :func:`code_root`, so a checkout run in place behaves as
    the installed package); a small object store, the results are tiny. ``address``: join that
    cluster, whose workers must have this package installed (same version) and reach the data
    and output paths (README, "Batch runs and Ray"); ``workers`` defaults to its CPUs.
    """
    import logging

    import ray

    if ray.is_initialized():
        cpus = int(ray.cluster_resources().get("CPU", 1))
        return False, 0.0, workers or cpus
    start = time.perf_counter()
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                               "logging_level": logging.WARNING}
    if address is None:
        workers = workers or 2
        path = os.pathsep.join(p for p in (str(code_root()), os.environ.get("PYTHONPATH"))
                               if p)
        # address="local": a new instance even where /tmp/ray/ray_current_cluster names
        # another (or a dead) one, which a bare ray.init() would try to join.
        options.update(address="local", num_cpus=workers, object_store_memory=128 * 1024 ** 2,
                       runtime_env={"env_vars": {"PYTHONPATH": path}})
    else:
        options["address"] = address
    try:
        ray.init(**options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise DataError(f"--address {address}: cannot connect to Ray ({exc})") from None
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    return True, time.perf_counter() - start, workers


def run_ray(specs: list[TaskSpec], workers: int | None, retries: int, address: str | None,
            info: dict[str, Any]) -> Events:
    """Ray tasks, at most ``workers`` in flight. ``max_retries`` covers a worker's death;
    ``retry_exceptions`` stays off: a task reports its sequence's errors as a failed result
    (batch_tasks), and an exception escaping it is a bug that would recur. Ctrl-C cancels the
    tasks in flight with ``force`` (a task ignores a polite cancel while in native code) and
    waits briefly for their workers to go, so no worker writes into OUT after the batch."""
    import ray
    from ray.exceptions import RayError

    started, seconds, workers = start_ray(address, workers)
    info.update(ray_startup_s=seconds, workers=workers)
    remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(run_task)
    pending = deque(specs)
    running: dict[Any, TaskSpec] = {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                spec = pending.popleft()
                running[remote.remote(spec)] = spec
                yield "start", spec, None
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
            for ref in ready:
                spec = running.pop(ref)
                try:
                    result = ray.get(ref)
                except RayError as exc:
                    lines = [line for line in str(exc).splitlines() if line.strip()]
                    result = failed_result(spec, "crash", f"{type(exc).__name__}: "
                                           f"{lines[0] if lines else exc} (after {retries} "
                                           f"retries)", retries + 1)
                yield "done", spec, result
            if not ready:
                yield "tick", None, None
    finally:
        if running:
            for ref in running:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            with contextlib.suppress(Exception):
                ray.wait(list(running), num_returns=len(running), timeout=5)
        if started:
            ray.shutdown()


if __name__ == "__main__":
    sys.exit(main())
