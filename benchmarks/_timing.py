"""The one timing helper of the benchmarks: best-of-N wall time, peak memory, the machine.

The benchmarks run on a shared machine, so every figure travels with the conditions it was
measured under: :func:`machine` describes the CPU and its load, and a benchmark records it
before and after its runs (:mod:`benchmarks._cli` puts both into the JSON).

- :func:`best_of`: the fastest of N calls (the least disturbed run on a loaded machine) and
  the last call's result;
- :func:`peak_rss_mb`: the peak resident set of this process or of its finished children
  (``resource.getrusage``: for children, the largest of any one child so far, so run the
  smallest case first);
- :func:`run_sampled`: run a command, sampling the resident memory of its whole process tree
  (psutil), for commands whose workers are not its children's children in ``getrusage``
  terms (Ray's raylet, a process pool);
- :func:`machine`: CPU model, cores usable by this process, load average, Python, platform.
"""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def best_of(fn: Callable[[], T], repeat: int = 3) -> tuple[float, T]:
    """(fastest wall time in seconds, result of the last call) of ``repeat`` calls of
    ``fn()``."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def peak_rss_mb(who: str = "self") -> float:
    """Peak resident set size in MB (2**20 bytes) of this process (``who="self"``) or of the
    largest finished child so far (``"children"``); Linux reports ``ru_maxrss`` in kB."""
    usage = resource.getrusage(resource.RUSAGE_SELF if who == "self"
                               else resource.RUSAGE_CHILDREN)
    return usage.ru_maxrss / 1024


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def tree_rss_mb(pid: int) -> float:
    """Resident memory in MB of process ``pid`` and all its descendants now (0 when gone)."""
    import psutil

    total = 0
    try:
        root = psutil.Process(pid)
        processes = [root, *root.children(recursive=True)]
    except psutil.Error:
        return 0.0
    for p in processes:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total / 2**20


def run_sampled(command: list[str], cwd: Path, interval_s: float = 0.1
                ) -> tuple[float, float, str]:
    """Run ``command``; (wall s, peak MB of its process tree sampled every ``interval_s``,
    stdout). Raises SystemExit with the end of its stderr when it fails."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    peak = 0.0
    while proc.poll() is None:
        peak = max(peak, tree_rss_mb(proc.pid))
        time.sleep(interval_s)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({proc.returncode}): {stderr[-2000:]}")
    return wall, peak, stdout


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages, rounded to 2 decimals."""
    return [round(x, 2) for x in os.getloadavg()]


def machine() -> dict[str, Any]:
    """What the figures were measured on: CPU model, cores (this process may use / the
    machine has), the load average now, Python and platform."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:              # not Linux
        usable = os.cpu_count()
    return {"cpu_model": cpu_model(), "cores_usable": usable, "cores": os.cpu_count(),
            "load_average": load_average(), "python": sys.version.split()[0],
            "platform": platform.platform()}
