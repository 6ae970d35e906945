"""The project's commands in tests: as real subprocesses (exit codes, signals, what a shell
sees), in this process through the same ``main(argv)`` (the ``call`` fixture of
``tests/conftest.py``), and what a user error looks like."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from tracker.outputs import STAMP

REPO = Path(__file__).resolve().parents[1]
#: ``python -m`` module -> the module whose ``main(argv)`` it runs.
MAINS = {"tracker.track": "tracker.cli.track", "tracker.evaluate": "tracker.cli.evaluate",
         "tracker.fit": "tracker.cli.fit", "workbench.replay": "workbench.replay.cli",
         "workbench.generate": "workbench.sim.cli.generate"}


def _environment() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "RERUN"}    # RERUN=off writes nothing


def run_cli(module: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO,
                          env=_environment(), capture_output=True, text=True, timeout=timeout)


def start_cli(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=REPO,
                            env=_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def listing(folder: Path) -> list[str]:
    """The entries of an output folder, without the writer's stamp (tracker.outputs.STAMP)."""
    return sorted(p.name for p in folder.iterdir() if p.name != STAMP)


def assert_user_error(proc: subprocess.CompletedProcess, *snippets: str) -> str:
    """Exit 2, one ``error:`` line naming every snippet, no traceback; returns the line."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    for snippet in snippets:
        assert snippet in errors[0], (snippet, errors[0])
    return errors[0]


def wait_for(condition, timeout: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)
