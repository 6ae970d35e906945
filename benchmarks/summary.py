"""The figures ``docs/benchmarks.md`` states, put there from ``benchmarks/results/*.json``.

    python -m benchmarks.summary            # rewrite the figures section of docs/benchmarks.md
    python -m benchmarks.summary --check    # exit 1 when it is not what the JSON files say

Every measured figure of the documentation is stated once, in that section, and comes from a
benchmark's JSON document (:mod:`benchmarks._cli`): per benchmark, the rows its ``SUMMARY``
names (label, key path into ``figures``, format), under a line saying when, at which commit and
on what machine (or, for a document that was not measured by the benchmark, its
``provenance``). A key path that a document does not hold is left out. A value that is a
string is quoted as it stands (figures carried over from an earlier text, e.g. a range over
several runs); a number is formatted with the row's format (``bytes`` and ``bytes/s``: SI
units).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import textwrap
from pathlib import Path
from typing import Any

from benchmarks import _cli

DOC = _cli.REPO / "docs" / "benchmarks.md"
BEGIN = "<!-- figures: begin (python -m benchmarks.summary writes this section) -->"
END = "<!-- figures: end -->"
#: The benchmarks, in the order the page lists them.
NAMES = ("tracker", "process", "learn", "replay", "report", "evaluate", "iou", "annotate", "memory",
         "batch", "scale", "generate", "detector")


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} EB"


def format_value(value: Any, fmt: str) -> str:
    if isinstance(value, str):
        return value
    if fmt == "bytes":
        return human_bytes(value)
    if fmt == "bytes/s":
        return f"{human_bytes(value)}/s"
    if fmt == "hours":                 # a duration in seconds, as hours
        return f"{value / 3600:.2f} h"
    return fmt.format(value)


def lookup(figures: dict, path: tuple[str, ...]) -> Any:
    value: Any = figures
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def conditions(doc: dict) -> str:
    """When, where and how loaded: the line above a benchmark's figures."""
    if doc.get("provenance"):
        return doc["provenance"]
    m = doc["machine"]
    before, after = m["load_average_before"][0], m["load_average_after"][0]
    return (f"Measured {doc['measured_at'][:10]} at commit `{doc['commit']}` with "
            f"`{doc['command']}` on {m['cpu_model']} ({m['cores_usable']} cores), load "
            f"average {before:.1f} before, {after:.1f} after.")


def render(results: Path = _cli.RESULTS) -> str:
    """The figures section, from the JSON documents under ``results``."""
    parts = [BEGIN]
    for name in NAMES:
        path = results / f"{name}.json"
        module = importlib.import_module(f"benchmarks.{name}")
        parts.append(f"\n### {name}\n")
        if not path.is_file():
            parts.append(f"No figures yet: `python -m benchmarks.{name} --out "
                         f"benchmarks/results/{name}.json`.")
            continue
        doc = json.loads(path.read_text())
        rows = [(label, format_value(value, fmt)) for label, key_path, fmt in module.SUMMARY
                if (value := lookup(doc["figures"], key_path)) is not None]
        parts.append(textwrap.fill(f"From [`benchmarks/results/{name}.json`](../benchmarks/"
                                   f"results/{name}.json). {conditions(doc)}", 100,
                                   break_on_hyphens=False, break_long_words=False))
        if doc.get("notes"):
            parts.append("\n" + textwrap.fill(" ".join(doc["notes"]), 100,
                                               break_on_hyphens=False, break_long_words=False))
        parts += ["", "| figure | value |", "| --- | --- |"]
        parts += [f"| {label} | {value} |" for label, value in rows]
    parts.append("\n" + END)
    return "\n".join(parts)


def rewrite(text: str, section: str) -> str:
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{DOC}: the markers {BEGIN!r} and {END!r} are missing")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return head + section + tail


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.summary",
                                description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="exit 1 when docs/benchmarks.md does not state the JSON's figures")
    args = p.parse_args(argv)
    text = DOC.read_text()
    new = rewrite(text, render())
    if args.check:
        if new != text:
            print(f"{DOC} does not state the figures of benchmarks/results/*.json: run python "
                  f"-m benchmarks.summary", file=sys.stderr)
            return 1
        return 0
    if new != text:
        DOC.write_text(new)
        print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
