"""One batch run: the plan's tasks through an executor under one progress bar, then the serial
tail in this process (the split sequences stitched, the results' manifest, the combined metrics,
the report merged from the report tasks' partials) and ``summary.json``; the output folder held
for the run and left without temporaries however the run ends."""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import shlex
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tracker.errors import DataError
from tracker.outputs import write_stamp
from workbench.batch.executors import execute
from workbench.batch.plan import Plan
from workbench.batch.tasks import (
    PARTIALS_DIR,
    RECORDINGS_DIR,
    RESULTS_DIR,
    TEMPORARY,
    TaskResult,
    remove_temporaries,
    run_main,
    run_task,
)

SUMMARY = "summary.json"
WRITER = "python -m workbench.batch"
REPORT_DIR = "report"


@contextlib.contextmanager
def claim(out: Path, overwrite: bool) -> Iterator[None]:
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
        write_stamp(out, WRITER, extra=(RESULTS_DIR, RECORDINGS_DIR, PARTIALS_DIR, REPORT_DIR,
                                        SUMMARY))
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
            with contextlib.closing(execute(plan, specs, self.info)) as events:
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
        payload = build_manifest(WRITER, config, model, model_path,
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
        return [n for n in self.plan.report_sequences() if n not in failed
                and f"report:{n}" in self.results]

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
        target = plan.out / REPORT_DIR
        # The report writes its folder whole (beside its --out, then renamed, under a lock on
        # the folder holding it): not straight into OUT, which this batch holds locked.
        tmp = temporary_path(target)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        argv = ["--data", str(plan.data), "--seqs", ",".join(seqs), "--cls", plan.cls,
                "--out", str(tmp / REPORT_DIR), "--partials", str(plan.out / PARTIALS_DIR)]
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
        reported = set(self.plan.report_sequences())
        for name in self.plan.sequences:
            steps = {step: self.results.get(f"{step}:{name}")
                     for step in ("track", "replay", "report") if step in self.plan.steps
                     and (step != "report" or name in reported)}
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
        steps = [s for s in ("track", "replay", "report") if s in self.plan.steps]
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
                      if not TEMPORARY.fullmatch(p.name)]
        if recordings:
            parts.append(f"{RECORDINGS_DIR}/ ({len(recordings)} recording(s))")
        partials = [p for p in (out / PARTIALS_DIR).glob("*.json")
                    if not TEMPORARY.fullmatch(p.name)]
        if partials:
            parts.append(f"{PARTIALS_DIR}/ ({len(partials)} report partial(s))")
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
