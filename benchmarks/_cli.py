"""How every benchmark runs and what it writes: ``python -m benchmarks.NAME [options] [--json]
[--out FILE]``.

Each benchmark module has a ``measure(args) -> dict`` (its figures; progress goes to stderr),
a ``table(figures) -> list[str]`` (the lines it prints) and a ``SUMMARY`` (which figures
``docs/benchmarks.md`` quotes, :mod:`benchmarks.summary`); :func:`run` does the rest:

- without ``--json`` or ``--out``: the table on stdout;
- ``--json``: the JSON document on stdout, the table on stderr (``> FILE`` keeps only the
  JSON);
- ``--out FILE``: the JSON document written to FILE (whole: a temporary file renamed onto it),
  the table on stdout. ``--out benchmarks/results/NAME.json`` refreshes the figures the docs
  quote (then ``python -m benchmarks.summary`` rewrites ``docs/benchmarks.md``).

The document: ``benchmark`` (NAME), ``command``, ``measured_at`` (UTC, ISO 8601), ``commit``
(``git describe --always --dirty`` of this checkout), ``machine`` (:func:`benchmarks._timing.
machine` before the runs, with ``load_average_before`` / ``load_average_after``) and
``figures`` (the benchmark's own keys; units in the names: ``_s``, ``_ms``, ``_mb``,
``_pct``, ``frames_per_s``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks._timing import load_average, machine

REPO = Path(__file__).resolve().parents[1]
#: The real KITTI train split beside the checkout (``../shared/kitti``), as the tests use it.
KITTI = REPO.parent / "shared" / "kitti"
#: The sample world, rendered on first use (``workbench.sim.sample_data``).
SAMPLE = REPO / "sample_data" / "rendered"
#: The figures the docs quote, one JSON document per benchmark.
RESULTS = REPO / "benchmarks" / "results"


def parser(name: str, doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the options every benchmark has (``--json``, ``--out``)."""
    summary = (doc or name).strip().splitlines()[0]
    p = argparse.ArgumentParser(prog=f"python -m benchmarks.{name}", description=summary)
    p.add_argument("--json", action="store_true",
                   help="print the figures as JSON on stdout (the table goes to stderr)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help=f"write the figures as JSON to FILE (e.g. benchmarks/results/{name}.json)")
    return p


def shown_path(path: Path) -> str:
    """``path`` relative to the checkout when it is inside it (figures name no machine's
    folders), else as given."""
    resolved = Path(path).resolve()
    return str(resolved.relative_to(REPO)) if resolved.is_relative_to(REPO) else str(path)


def progress(message: str) -> None:
    """A progress line on stderr (never part of the table or the JSON)."""
    print(message, file=sys.stderr, flush=True)


def commit() -> str | None:
    """``git describe --always --dirty`` of this checkout, None outside git."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO,
                             capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def run(name: str, argv: list[str] | None, args: argparse.Namespace,
        measure: Callable[[argparse.Namespace], dict[str, Any]],
        table: Callable[[dict[str, Any]], list[str]]) -> int:
    """Measure, print the table, write the JSON as the options say; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    before = machine()
    figures = measure(args)
    document = {
        "benchmark": name,
        "command": shlex.join(["python", "-m", f"benchmarks.{name}", *argv]),
        "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds"),
        "commit": commit(),
        "machine": {**{k: v for k, v in before.items() if k != "load_average"},
                    "load_average_before": before["load_average"],
                    "load_average_after": load_average()},
        "figures": figures,
    }
    stream = sys.stderr if args.json and args.out is None else sys.stdout
    m = document["machine"]
    lines = [*table(figures),
             f"({m['cpu_model']}, {m['cores_usable']} of {m['cores']} cores; load average "
             f"{m['load_average_before'][0]:.2f} before, {m['load_average_after'][0]:.2f} "
             f"after)"]
    print("\n".join(lines), file=stream, flush=True)
    text = json.dumps(document, indent=2) + "\n"
    if args.out is not None:
        write_json(args.out, text)
        print(f"wrote {args.out}", file=stream)
    elif args.json:
        sys.stdout.write(text)
    return 0


def write_json(path: Path, text: str) -> None:
    """Write ``text`` to a temporary sibling and rename it onto ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
