"""The review server's recordings: one ``.rrd`` per sequence of the report, rendered on demand.

:class:`RecordingJobs` knows where each sequence's recording of the report's run belongs
(``FOLDER/SEQ.rrd``), whether it is there, and renders a missing one with the replay itself
(``python -m workbench.replay`` in a child process, with the report's data root, class,
detections and results), one job per sequence however many clicks ask for it. Progress is
the replay's own progress bar (``frame k/n`` parsed from its stderr). The replay writes its
file whole or not at all, so a file that is there is complete; a failed job keeps the
replay's last line of error for the page to show.

The folder: ``--recordings DIR`` of ``python -m workbench.review``, else
``recordings/review/NAME-HASH`` under the current folder (NAME the report folder's name, HASH
12 hex digits of the SHA-256 of the report's path and the replay's arguments: two reports,
or one report made on another run, never share recordings). Only the standard library: the
review page runs without rerun loaded (``tests/test_layering.py``); the replay, in its own
process, loads it.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

#: The replay's progress bar: ``replay 0020:  45%|####5     | 380/837 [...]``.
PROGRESS = re.compile(r"replay \S+:.*?(\d+)/(\d+)")
DEFAULT_FOLDER = Path("recordings") / "review"


@dataclass(frozen=True)
class RecordingStatus:
    """Where one sequence's recording stands: ``state`` is ``ready``, ``rendering``,
    ``failed`` or ``missing``; ``done`` / ``total`` frames logged while rendering;
    ``message`` the replay's error when it failed."""

    state: str
    done: int = 0
    total: int = 0
    message: str = ""

    def as_dict(self) -> dict:
        return {"state": self.state, "done": self.done, "total": self.total,
                "message": self.message}


def replay_arguments(metrics: dict) -> list[str]:
    """The replay's options for the report's run, from its ``metrics.json`` (data root,
    class, detections, results, model when it names one)."""
    data = metrics.get("data_root") or metrics.get("data")
    args = ["--data", str(data)] if data else []
    if metrics.get("class"):
        args += ["--cls", str(metrics["class"])]
    for key, option in (("detections", "--dets"), ("results", "--results"),
                        ("model", "--model")):
        if metrics.get(key):
            args += [option, str(metrics[key])]
    return args


def default_folder(report: Path, arguments: list[str]) -> Path:
    """``recordings/review/NAME-HASH`` (module docstring)."""
    key = hashlib.sha256("\0".join([str(Path(report).resolve()), *arguments]).encode())
    return DEFAULT_FOLDER / f"{Path(report).resolve().name}-{key.hexdigest()[:12]}"


class RecordingJobs:
    """The recordings of a report's sequences, rendered on demand (module docstring).

    ``on_ready(sequence, path)`` is called (in the job's thread) once a rendered recording is
    in place, and by :meth:`status` for one found there.
    """

    def __init__(self, folder: Path, arguments: list[str], sequences: set[str],
                 on_ready: Callable[[str, Path], None] | None = None,
                 python: str = sys.executable):
        self.folder = Path(folder)
        self.arguments = list(arguments)
        self.sequences = set(sequences)
        self.on_ready = on_ready
        self.python = python
        self._lock = threading.Lock()
        self._jobs: dict[str, RecordingStatus] = {}
        self._announced: set[str] = set()

    def path(self, sequence: str) -> Path:
        return self.folder / f"{sequence}.rrd"

    def status(self, sequence: str) -> RecordingStatus:
        """The recording's state (a ready one is announced to ``on_ready`` once)."""
        with self._lock:
            job = self._jobs.get(sequence)
            if job is not None and job.state in ("rendering", "failed"):
                return job
        if self.path(sequence).is_file():
            self._announce(sequence)
            return RecordingStatus("ready")
        return RecordingStatus("missing")

    def ensure(self, sequence: str) -> RecordingStatus:
        """The recording's state, starting its rendering when it is missing (or failed
        before: a click asks again)."""
        if sequence not in self.sequences:
            raise KeyError(sequence)
        status = self.status(sequence)
        if status.state in ("ready", "rendering"):
            return status
        with self._lock:
            if self._jobs.get(sequence, RecordingStatus("missing")).state == "rendering":
                return self._jobs[sequence]
            self._jobs[sequence] = RecordingStatus("rendering")
        threading.Thread(target=self._render, args=(sequence,), daemon=True).start()
        return RecordingStatus("rendering")

    def _announce(self, sequence: str) -> None:
        with self._lock:
            first = sequence not in self._announced
            self._announced.add(sequence)
        if first and self.on_ready is not None:
            self.on_ready(sequence, self.path(sequence))

    def _render(self, sequence: str) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        command = [self.python, "-m", "workbench.replay", *self.arguments, "--seq", sequence,
                   "--save", str(self.path(sequence))]
        env = {k: v for k, v in os.environ.items() if k != "RERUN"}   # RERUN=off writes nothing
        last = ""
        try:
            process = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.PIPE, env=env)
            buffer = b""
            while chunk := process.stderr.read1(4096):
                buffer += chunk
                *lines, buffer = re.split(rb"[\r\n]", buffer)
                for raw in lines:
                    line = raw.decode(errors="replace").strip()
                    if not line:
                        continue
                    match = PROGRESS.search(line)
                    if match:
                        with self._lock:
                            self._jobs[sequence] = RecordingStatus(
                                "rendering", int(match[1]), int(match[2]))
                    else:
                        last = line
            code = process.wait()
        except OSError as exc:
            code, last = -1, str(exc)
        if code == 0 and self.path(sequence).is_file():
            with self._lock:
                self._jobs.pop(sequence, None)
            try:
                self._announce(sequence)
            except Exception as exc:          # the catalog refused it: say so on the page
                with self._lock:
                    self._announced.discard(sequence)
                    self._jobs[sequence] = RecordingStatus("failed", message=str(exc))
            return
        with self._lock:
            self._jobs[sequence] = RecordingStatus(
                "failed", message=last or f"the replay exited with code {code}")
