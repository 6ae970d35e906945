"""``mot-workbench COMMAND [options]``: one console script over every command of the project.

Each subcommand runs the same ``main(argv)`` as its ``python -m`` module, so options, output
and exit codes are the same (:mod:`tracker.cli.common`).
"""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module with main(argv), the python -m command it equals)
COMMANDS = {
    "track": ("tracker.cli.track", "python -m tracker.track"),
    "evaluate": ("tracker.cli.evaluate", "python -m tracker.evaluate"),
    "fit": ("tracker.cli.fit", "python -m tracker.fit"),
    "train": ("tracker.cli.train", "python -m tracker.train"),
    "evaluate-matching": ("tracker.cli.evaluate_matching", "python -m tracker.evaluate_matching"),
    "replay": ("workbench.replay.cli", "python -m workbench.replay"),
    "generate": ("workbench.sim.cli.generate", "python -m workbench.generate"),
    "fit-detector": ("workbench.sim.cli.fit_detector", "python -m workbench.sim.fit_detector"),
    "report": ("workbench.report.cli", "python -m workbench.report"),
    "annotate": ("workbench.annotate.cli", "python -m workbench.annotate"),
    "review": ("workbench.review.cli", "python -m workbench.review"),
    "batch": ("workbench.batch.cli", "python -m workbench.batch"),
}


def main(argv: list[str] | None = None) -> int:
    """The console script: ``COMMAND ARGS...`` returns that command's ``main(ARGS)``; no command
    lists them (exit 2), as ``--help`` does (exit 0); an unknown one is one line, exit 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        lines = ["usage: mot-workbench COMMAND [options]   (COMMAND --help for its options)", "",
                 "commands:"]
        lines += [f"  {name:<18} same as {entry[1]}" for name, entry in COMMANDS.items()]
        print("\n".join(lines))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r} (one of {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    return int(importlib.import_module(COMMANDS[name][0]).main(rest) or 0)
