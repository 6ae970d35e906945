"""The tasks of a batch run: one step (``track``, ``replay`` or ``report``) on one sequence as a
plain function with picklable data in and out (:class:`TaskSpec`, :class:`TaskResult`), so any
executor runs it unchanged: this process, a pool worker, a Ray worker on another machine (no Ray
here). ``track`` writes what ``python -m tracker.track`` writes, to the byte (the same settings
function, tracker options and writer), ``replay`` runs ``python -m workbench.replay`` itself;
``report`` writes the sequence's report partial (``python -m workbench.report
--write-partials``, :mod:`workbench.report.partial`), which the batch's combined report
merges; all write whole or absent (:mod:`tracker.outputs`).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import resource
import signal
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracker.errors import DataError

STEPS = ("track", "replay", "report")
FAULT_ENV = "MOT_BATCH_KILL_ONCE"
RESULTS_DIR = "results"
RECORDINGS_DIR = "recordings"
PARTIALS_DIR = "partials"
#: Temporaries of tracker.outputs (``.NAME.tmp-PID[.EXT]``, ``.NAME.old-PID``) and the
#: replay's kept interrupted recordings: none may stay in OUT once the batch has stopped.
TEMPORARY = re.compile(r"\..+\.(?:tmp|old)-\d+(?:\..*)?|.+\.partial\.rrd")


@dataclass(frozen=True)
class TaskSpec:
    """One step on one sequence.

    step: ``track`` or ``replay``; sequence: its name; data: dataset root (holding ``training/``);
    dets: detections folder (None: the data's default, as the replay chooses it); model: cost
    model file (None: the class's shipped model); cls: KITTI class name; out: the batch folder
    (outputs go to ``out/results`` and ``out/recordings``); evaluate: evaluate the result file
    when the sequence has labels; fault: the :data:`FAULT_ENV` value or None; driver_pid: the
    batch's own process (fault injection never kills it); windows: for a part of a long
    sequence split into per-window tasks, the range [first, stop) of its tracker windows (the
    task solves them and returns their labels; the batch stitches them), None for the whole
    sequence. Paths are strings, absolute: on a cluster they must name the same files on every
    worker (shared storage).
    """

    step: str
    sequence: str
    data: str
    dets: str | None
    model: str | None
    cls: str
    out: str
    evaluate: bool = False
    fault: str | None = None
    driver_pid: int = 0
    windows: tuple[int, int] | None = None

    @property
    def key(self) -> str:
        part = f":windows {self.windows[0]}-{self.windows[1] - 1}" if self.windows else ""
        return f"{self.step}:{self.sequence}{part}"

    @property
    def target(self) -> Path:
        """The file this task writes."""
        if self.step == "track":
            return Path(self.out) / RESULTS_DIR / f"{self.sequence}.txt"
        if self.step == "report":
            return Path(self.out) / PARTIALS_DIR / f"{self.sequence}.json"
        return Path(self.out) / RECORDINGS_DIR / f"{self.sequence}.rrd"


@dataclass
class TaskResult:
    """What a task did.

    status: ``ok`` or ``failed``; error: None, ``input`` (bad input: the message names the file,
    line and field), ``internal`` (a bug), ``crash`` (the worker died more often than retried,
    set by the executor) or ``interrupted``; message: one line; seconds: wall time of the task
    body; pid, host: the process that ran it; peak_rss_mb: that process's peak resident memory
    so far (workers are reused: the peak of the worker, not of this task alone); output: the
    file written (None when none was); output_bytes; frames, frames_source: the sequence's
    frame count and where it came from; window, overlap: the window that tracked it; tracks:
    number of track ids; counts: the devkit counts (:class:`tracker.metrics.MotCounts`) of the
    result file, or None (not evaluated, no labels); attempts: runs of this task, retries
    included (known to the executor); log: the tail of what the command printed.
    """

    step: str
    sequence: str
    status: str = "ok"
    error: str | None = None
    message: str = ""
    seconds: float = 0.0
    pid: int = 0
    host: str = ""
    peak_rss_mb: float = 0.0
    output: str | None = None
    output_bytes: int = 0
    frames: int | None = None
    frames_source: str | None = None
    window: int | None = None
    overlap: int | None = None
    tracks: int | None = None
    counts: Any = None
    attempts: int = 1
    log: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def failed_result(spec: TaskSpec, error: str, message: str, attempts: int = 1) -> TaskResult:
    """A failed result made by the executor (a crashed worker), not by the task."""
    return TaskResult(spec.step, spec.sequence, status="failed", error=error, message=message,
                      attempts=attempts)


def run_task(spec: TaskSpec, window_labels: list | None = None) -> TaskResult:
    """Run one task. Bad input (a DataError, an unreadable file) and bugs come back as a failed
    result with a one-line message, so an executor neither retries them (they would fail again)
    nor stops the batch; only KeyboardInterrupt escapes (after the task's temporaries are
    removed), or the death of the process, which the executor retries.

    ``window_labels``: for a ``track`` task of a split sequence, every window's labels from
    its parts, in window order: the task stitches them instead of solving."""
    result = TaskResult(spec.step, spec.sequence, pid=os.getpid(), host=socket.gethostname())
    captured = io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            if spec.step == "track":
                _track(spec, result, window_labels)
            elif spec.step == "replay":
                _replay(spec, result)
            elif spec.step == "report":
                _report_partial(spec, result)
            else:
                raise DataError(f"unknown batch step {spec.step!r} (one of {', '.join(STEPS)})")
    except KeyboardInterrupt:
        _remove_partial(spec)
        raise
    except (DataError, OSError) as exc:
        result.status, result.error, result.message = "failed", "input", _one_line(exc)
    except CommandError as exc:
        result.status, result.error, result.message = "failed", exc.kind, exc.message
    except Exception as exc:            # a bug: one line here, the traceback in the log
        result.status, result.error = "failed", "internal"
        result.message = f"internal error: {type(exc).__name__}: {_one_line(exc)}"
        captured.write(traceback.format_exc())
    result.seconds = time.perf_counter() - start
    result.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    result.log = captured.getvalue()[-4000:]
    return result


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


class CommandError(Exception):
    """A command's main(argv) returned non-zero: kind (input / internal) and its message."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind, self.message = kind, message


# ----------------------------------------------------------------------------- the steps
def _track(spec: TaskSpec, result: TaskResult, window_labels: list | None = None) -> None:
    import numpy as np

    from tracker.costs import SequenceSensors
    from tracker.kitti import write_results
    from tracker.model_io import tracker_settings
    from tracker.outputs import frame_entry, remove_stale_temporaries, temporary_path
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker
    from tracker.windows import Assembly

    model, config, _ = tracker_settings(spec.cls, spec.model, {})
    seq = Sequence(spec.data, spec.sequence, spec.dets)
    if seq.detections_path is None or not seq.detections_path.exists():
        raise DataError(f"{seq.detections_path}: detection file not found (sequence "
                        f"{seq.name})")
    entry = frame_entry(seq, config)
    result.frames, result.frames_source = entry["num_frames"], entry["source"]
    result.window, result.overlap = entry["window"], entry["overlap"]
    # The options of python -m tracker.track: no duals, no per-window records.
    tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
    if spec.windows is not None or window_labels is not None:
        plan = _sequence_plan(tracker, seq)
    if spec.windows is not None:        # a part: its windows' labels, stitched by the batch
        sensors = SequenceSensors.for_tracking(seq, config)
        _maybe_kill(spec, None)
        result.extra["labels"] = [
            tracker.solve_window(plan, w, sensors.T_world_from_cam, sensors).track_id
            for w in range(*spec.windows)]
        return
    if window_labels is not None:       # the parts' labels: the tracker's own stitching
        if len(window_labels) != len(plan.windows):
            raise DataError(f"sequence {seq.name}: {len(window_labels)} window results for "
                            f"{len(plan.windows)} windows (did its input change meanwhile?)")
        assembly = Assembly(plan, config)
        for w, labels in enumerate(window_labels):
            assembly.add(w, labels)
        tracks = assembly.tracks()
    else:
        tracks = tracker.track_sequence(seq).tracks
    result.tracks = int(len(np.unique(tracks.track_id)))
    target = spec.target
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    tmp = temporary_path(target)
    try:
        write_results(tmp, tracks)
        _maybe_kill(spec, tmp)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    result.output, result.output_bytes = str(target), target.stat().st_size
    if spec.evaluate and seq.sensors["labels"]:
        from tracker.classes import TRACKED_CLASSES
        from tracker.metrics import EvalConfig, evaluate_dirs

        if spec.cls.lower() in TRACKED_CLASSES:
            evaluation = evaluate_dirs(spec.data, target.parent, [seq.name],
                                       EvalConfig(cls=spec.cls))
            result.counts = evaluation.counts[seq.name]


#: The last window plan this process made: (key, plan). A worker given several parts of one
#: long sequence (they are queued one after another) reads and checks its detection file once,
#: not once per part; one entry only, so memory stays one sequence's detections.
_LAST_PLAN: list = []


def _sequence_plan(tracker, seq):
    """``tracker.plan`` of the sequence, from :data:`_LAST_PLAN` when the same detection file
    (path, size, modification time) was planned with the same settings."""
    stat = seq.detections_path.stat()
    key = (str(seq.detections_path.resolve()), stat.st_size, stat.st_mtime_ns, seq.num_frames,
           tracker.config)
    if not _LAST_PLAN or _LAST_PLAN[0] != key:
        _LAST_PLAN[:] = [key, tracker.plan(seq.detections, seq.num_frames)]
    return _LAST_PLAN[1]


def _replay(spec: TaskSpec, result: TaskResult) -> None:
    from tracker.outputs import temporary_path
    from tracker.sequence import Sequence
    from workbench.replay.cli import main as replay_main

    target = spec.target
    target.parent.mkdir(parents=True, exist_ok=True)
    if _fault_applies(spec):
        temporary_path(target).write_bytes(b"partial recording")
        _maybe_kill(spec, temporary_path(target))
    argv = ["--data", spec.data, "--seq", spec.sequence, "--cls", spec.cls, "--save",
            str(target), *_inputs(spec)]
    run_main(replay_main, argv, "python -m workbench.replay")
    if not target.is_file():
        raise CommandError("internal", f"the replay exited 0 but wrote no {target}")
    result.output, result.output_bytes = str(target), target.stat().st_size
    seq = Sequence(spec.data, spec.sequence, spec.dets)
    result.frames, result.frames_source = seq.frame_count


def _inputs(spec: TaskSpec) -> list[str]:
    """The ``--dets`` and ``--model`` options of a command run for ``spec`` (where set)."""
    return [*(["--dets", spec.dets] if spec.dets is not None else []),
            *(["--model", spec.model] if spec.model is not None else [])]


def _report_partial(spec: TaskSpec, result: TaskResult) -> None:
    """The sequence's report partial, tracked and analysed here, as the combined report would
    (its sequences' options: data, detections, class, model)."""
    from workbench.report.cli import main as report_main

    target = spec.target
    argv = ["--data", spec.data, "--seqs", spec.sequence, "--cls", spec.cls,
            "--write-partials", str(target.parent), *_inputs(spec)]
    run_main(report_main, argv, "python -m workbench.report")
    if not target.is_file():
        raise CommandError("internal", f"the report exited 0 but wrote no {target}")
    result.output = str(target)
    result.output_bytes = target.stat().st_size + target.with_suffix(".npz").stat().st_size


def run_main(main, argv: list[str], command: str) -> None:
    """Run a command's ``main(argv)``; raise :class:`CommandError` with its one-line error
    when it fails, KeyboardInterrupt when it was interrupted (exit 130). Its output goes to
    the current ``sys.stdout`` / ``sys.stderr`` (captured by :func:`run_task`)."""
    stderr = sys.stderr
    mark = stderr.tell() if hasattr(stderr, "getvalue") else None
    try:
        code = main(argv)
    except SystemExit as exc:           # argparse's usage errors
        code = exc.code if isinstance(exc.code, int) else 2
    if code == 0:
        return
    if code == 130:
        raise KeyboardInterrupt
    text = stderr.getvalue()[mark:] if mark is not None else ""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(("error:", "internal error:"))]
    message = (errors or lines or [f"{command} exited {code}"])[-1]
    raise CommandError("input" if code == 2 else "internal", message)


def _remove_partial(spec: TaskSpec) -> None:
    """After an interrupt: no partial output of this task under any name (the replay keeps an
    interrupted recording as NAME.partial.rrd; a batch does not want it)."""
    from tracker.outputs import temporary_path

    temporary_path(spec.target).unlink(missing_ok=True)
    if spec.step == "replay":
        from workbench.replay.cli import partial_path

        partial_path(spec.target).unlink(missing_ok=True)


# ------------------------------------------------------------------------- fault injection
def _fault_applies(spec: TaskSpec) -> bool:
    """``spec.fault`` is ``STEP:SEQ:MARKER`` (:data:`FAULT_ENV`, read by the batch and handed to
    every task: Ray does not pass the driver's environment to a cluster's workers): it applies
    to that task, in a worker process, while the file MARKER does not exist."""
    if not spec.fault or os.getpid() == spec.driver_pid:
        return False
    step, _, rest = spec.fault.partition(":")
    sequence, _, marker = rest.partition(":")
    return step == spec.step and sequence == spec.sequence and bool(marker) \
        and not Path(marker).exists()


def _maybe_kill(spec: TaskSpec, partial: Path | None) -> None:
    """The injected fault: write this pid to MARKER (so the retry runs normally), leave
    ``partial`` behind (a part of a split sequence writes nothing), SIGKILL self."""
    if not _fault_applies(spec):
        return
    marker = Path(spec.fault.split(":", 2)[2])
    marker.write_text(f"{os.getpid()}\n")
    assert partial is None or partial.exists()
    os.kill(os.getpid(), signal.SIGKILL)


def remove_temporaries(out: Path) -> list[Path]:
    """Remove every temporary the batch's tasks may have left in ``out`` (killed workers,
    cancelled tasks). Only called once no task of the batch runs any more."""
    from tracker.outputs import remove_entry

    removed = []
    for folder in (out, out / RESULTS_DIR, out / RECORDINGS_DIR, out / PARTIALS_DIR):
        if not folder.is_dir():
            continue
        for entry in folder.iterdir():
            if TEMPORARY.fullmatch(entry.name):
                remove_entry(entry)
                removed.append(entry)
    return removed

