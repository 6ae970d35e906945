"""The whole report (``python -m workbench.report``): wall time, peak memory, and its figures.

    python -m benchmarks.report [--data ../shared/kitti] [--seqs 0000,0002] [--skip-sample]
        [--skip-kitti] [--json | --out FILE]

Two cases: the 3 sequences of the simulated sample (LIDAR, images: lighting and image crops)
and the KITTI train split (PointRCNN Car detections only: BEV sketches; ``--seqs`` for fewer
sequences). Each report runs in a fresh interpreter (imports, tracking, analysis, figures and
page all counted), once with blame and once with ``--no-blame``. Per case: wall time, peak
RSS, the stages' times from metrics.json (the blame re-solves apart), and what the report
found: MOTA, HOTA (2D and 3D), the oracle MOTAs, the error events and their blame.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli

NAME = "report"
SUMMARY = [
    ("train split (10 sequences, detections only): wall time", ("cases", "kitti", "wall_s"),
     "{:.1f} s"),
    ("train split: peak RSS", ("cases", "kitti", "peak_rss_mb"), "{:.0f} MB"),
    ("train split: of it the blame re-solves", ("cases", "kitti", "stages_s", "blame"),
     "{:.1f} s"),
    ("sample (3 sequences, LIDAR + images): wall time", ("cases", "sample", "wall_s"),
     "{:.1f} s"),
    ("sample: peak RSS", ("cases", "sample", "peak_rss_mb"), "{:.0f} MB"),
    ("train split, car, 2D, shipped learned model: MOTA", ("cases", "kitti", "found", "mota_pct"),
     "{:.2f} %"),
    ("train split: HOTA (2D)", ("cases", "kitti", "found", "hota_2d_pct"), "{:.2f} %"),
    ("train split: HOTA (3D)", ("cases", "kitti", "found", "hota_3d_pct"), "{:.2f} %"),
    ("train split: oracle MOTA, detector scoring", ("cases", "kitti", "found", "oracle_mota_pct",
                                                    "detector"), "{:.2f} %"),
    ("train split: oracle MOTA, matching", ("cases", "kitti", "found", "oracle_mota_pct",
                                            "matching"), "{:.2f} %"),
    ("train split: oracle MOTA, entry/exit", ("cases", "kitti", "found", "oracle_mota_pct",
                                              "entry_exit"), "{:.2f} %"),
    ("train split: oracle MOTA, all three", ("cases", "kitti", "found", "oracle_mota_pct", "all"),
     "{:.2f} %"),
    ("train split: error events (FP, FN, IDS, FRAG)", ("cases", "kitti", "found", "events"),
     "{:,}"),
    ("train split: FNs that are detector misses", ("cases", "kitti", "found", "blame",
                                                   "detector miss"), "{:,}"),
    ("train split: errors blamed on the detector scoring", ("cases", "kitti", "found", "blame",
                                                            "detector scoring"), "{:,}"),
    ("train split: errors blamed on the matching", ("cases", "kitti", "found", "blame",
                                                    "matching"), "{:,}"),
]

# Runs the command in-process and prints its peak RSS (kB on Linux) as the last line.
_CHILD = ("import resource, sys; from workbench.report.cli import main; code = main(sys.argv[1:]);"
          " print('maxrss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); "
          "sys.exit(code)")


def run_report(args: list[str], out: Path) -> tuple[float, float, dict]:
    """(wall s, peak RSS MB, metrics.json) of one report written to ``out``."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, *args, "--out", str(out)],
                          cwd=_cli.REPO, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"report failed ({proc.returncode}): {proc.stderr[-2000:]}")
    rss_kb = float(proc.stdout.strip().splitlines()[-1].split()[1])
    return wall, rss_kb / 1024, json.loads((out / "metrics.json").read_text())


def found(metrics: dict) -> dict:
    """What a report's metrics.json says about the run: the figures the docs quote."""
    pct = {k: 100 * v for k, v in metrics.get("oracle_mota", {}).items()}
    blame = {part: sum(counts.values()) for part, counts in metrics.get("blame", {}).items()}
    hota = metrics.get("hota", {})
    return {"mota_pct": 100 * metrics["total"]["mota"],
            "hota_2d_pct": 100 * hota["2d"]["total"]["hota"] if "2d" in hota else None,
            "hota_3d_pct": 100 * hota["3d"]["total"]["hota"] if "3d" in hota else None,
            "oracle_mota_pct": pct, "events": sum(metrics["errors"].values()),
            "errors": metrics["errors"], "blame": blame}


def bench(args: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        load_before = os.getloadavg()[0]
        wall, rss, metrics = run_report(args, Path(tmp) / "with")
        wall_nb, rss_nb, _ = run_report([*args, "--no-blame"], Path(tmp) / "without")
    return {"args": args, "load_before": load_before, "wall_s": wall, "peak_rss_mb": rss,
            "stages_s": metrics["timings_s"], "no_blame_wall_s": wall_nb,
            "no_blame_peak_rss_mb": rss_nb, "found": found(metrics)}


def measure(args) -> dict:
    cases = {}
    if not args.skip_sample:
        _cli.progress("report on the sample")
        cases["sample"] = bench([])
    if args.skip_kitti:
        pass
    elif (args.data / "training" / "label_02").is_dir():
        _cli.progress("report on the KITTI train split")
        cases["kitti"] = bench(["--data", str(args.data)]
                               + (["--seqs", args.seqs] if args.seqs else []))
    else:
        _cli.progress(f"no KITTI data at {args.data}: train-split case skipped")
    return {"cases": cases}


def table(f: dict) -> list[str]:
    lines = []
    for name, c in f["cases"].items():
        stages = ", ".join(f"{k} {v:.2f}" for k, v in c["stages_s"].items())
        q = c["found"]
        lines += [f"{name}: {c['wall_s']:.1f} s wall, peak RSS {c['peak_rss_mb']:.0f} MB "
                  f"(load before {c['load_before']:.1f})",
                  f"  stages (s): {stages}",
                  f"  blame re-solves: {c['stages_s'].get('blame', 0.0):.2f} s; without blame "
                  f"(--no-blame) {c['no_blame_wall_s']:.1f} s, peak RSS "
                  f"{c['no_blame_peak_rss_mb']:.0f} MB",
                  f"  found: MOTA {q['mota_pct']:.2f} %, {q['events']} error events, blame "
                  + ", ".join(f"{k} {v}" for k, v in q["blame"].items()),
                  "  oracle MOTA: " + ", ".join(f"{k} {v:.2f} %"
                                                for k, v in q["oracle_mota_pct"].items())]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--seqs", default=None, help="train-split sequences (default: all labelled)")
    p.add_argument("--skip-sample", action="store_true")
    p.add_argument("--skip-kitti", action="store_true")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
