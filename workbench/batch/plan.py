"""The plan of a batch run: its resolved options (what runs where) and the tasks they make.

Built by :func:`workbench.batch.cli.resolve`, carried out by :class:`workbench.batch.run.Batch`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from workbench.batch.tasks import TaskSpec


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
        longest first (by detection file size over parts; replays, then report partials, before
        tracks: each costs far more than a track): a long task started last would idle the
        others."""
        specs = []
        for step in ("replay", "report", "track"):
            if step not in self.steps:
                continue
            for name in self.report_sequences() if step == "report" else self.sequences:
                if step == "track" and name in self.parts:
                    specs += [self.spec(step, name, part) for part in self.parts[name]]
                else:
                    specs.append(self.spec(step, name))
        size = {name: (_size(self.dets / f"{name}.txt") if self.dets else 0)
                / (len(self.parts[name]) if name in self.parts else 1)
                for name in self.sequences}
        order = {"replay": 0, "report": 1, "track": 2}
        specs.sort(key=lambda s: (order[s.step], -size[s.sequence]))
        return specs

    def report_sequences(self) -> list[str]:
        """The sequences the report covers: the labelled ones when any is (the report's own
        default), else all."""
        return [n for n in self.sequences if n in self.labelled] or list(self.sequences)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0

