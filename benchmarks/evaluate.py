"""Wall time of the devkit-exact evaluation on the KITTI train split (car, 2D, GT as results).

    python -m benchmarks.evaluate [--data ../shared/kitti] [--repeat 3] [--json | --out FILE]

Writes every non-DontCare label line as a result file (in a temporary folder), then times the
best of ``--repeat`` runs of :func:`tracker.metrics.evaluate_dirs` (file reading included) and
of :func:`tracker.metrics.evaluate` on boxes already in memory (file reading excluded).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import best_of

NAME = "evaluate"
SUMMARY = [
    ("train split, reading the files included", ("with_file_reading_s",), "{:.2f} s"),
    ("train split, boxes in memory", ("in_memory_s",), "{:.3f} s"),
]


def measure(args) -> dict:
    import numpy as np

    from tracker.kitti import load_tracking_file, write_results
    from tracker.metrics import EvalConfig, evaluate, evaluate_dirs
    from tracker.sequence import Sequence

    label_dir = args.data / "training" / "label_02"
    seqs = sorted(p.stem for p in label_dir.glob("*.txt"))
    if not seqs:
        raise SystemExit(f"no label files in {label_dir}")
    config = EvalConfig(cls="car", mode="2d")
    with tempfile.TemporaryDirectory() as tmp:
        results_dir = Path(tmp)
        for name in seqs:
            labels = load_tracking_file(label_dir / f"{name}.txt")
            rows = labels[labels.cls != "DontCare"]
            write_results(results_dir / f"{name}.txt", rows.replace(score=np.ones(len(rows))))
        with_io, ev = best_of(lambda: evaluate_dirs(args.data, results_dir, seqs, config),
                              args.repeat)
        sequences = {name: Sequence(args.data, name) for name in seqs}
        gt = {name: s.gt for name, s in sequences.items()}
        num_frames = {name: s.num_frames for name, s in sequences.items()}
        results = {name: load_tracking_file(results_dir / f"{name}.txt") for name in seqs}
        without_io, _ = best_of(lambda: evaluate(gt, results, num_frames, config), args.repeat)
    total = ev.total
    return {"sequences": len(seqs), "frames": int(total.n_frames), "tp": int(total.tp),
            "mota_pct": 100 * float(total.mota), "records": len(ev.records),
            "repeat": args.repeat, "with_file_reading_s": with_io, "in_memory_s": without_io}


def table(f: dict) -> list[str]:
    return [f"{f['sequences']} sequences, {f['frames']} frames, TP_all {f['tp']}, "
            f"MOTA {f['mota_pct']:.2f}% (GT as results), {f['records']} records",
            f"evaluate_dirs (reading files included): {f['with_file_reading_s']:.3f} s "
            f"(best of {f['repeat']})",
            f"evaluate (boxes in memory):            {f['in_memory_s']:.3f} s "
            f"(best of {f['repeat']})"]


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--repeat", type=int, default=3)
    args: argparse.Namespace = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
