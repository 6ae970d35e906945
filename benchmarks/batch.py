"""Serial commands against ``python -m workbench.batch``: wall time, speed-up, peak memory.

    python -m benchmarks.batch [--data ../shared/kitti] [--skip-sample] [--skip-train]
        [--skip-long] [--no-ray] [--workers 2] [--json | --out FILE]

Four cases, each run three or four ways in fresh processes (imports, start-up, everything
counted):

- the 10 KITTI train sequences, track + evaluate: serial = ``python -m tracker.track`` then
  ``python -m tracker.evaluate`` (what a user types); ``batch --executor local`` (one process);
  ``batch --executor ray --workers N``;
- the 3 sample sequences (LIDAR, images), track + replay: serial = ``tracker.track`` then one
  ``python -m workbench.replay`` per sequence; the same two batches with ``--do track,replay``;
- one long sequence (KITTI 0020 twelve times over, 10,044 frames, 9 detections a frame) and
  one dense one (synthetic, :func:`benchmarks.memory.write_dataset`: 4,000 frames, 50 detections a
  frame), track: serial = ``python -m tracker.track``; the batch as one task
  (``--split-frames 0``), and split into per-window parts on a local pool and on Ray (each
  result file checked equal to the serial one). Every worker reads and plans the whole
  detection file once (its later parts of the sequence reuse that plan), so parts pay off where
  solving costs more than reading: dense sequences, many workers.

Printed per run: wall time, speed-up over serial (and net of Ray's start-up, which the batch
measures around ``ray.init`` and reports in summary.json), the peak resident memory of the
whole process tree (sampled every 0.1 s: the driver plus Ray's raylet, GCS and workers, or the
pool), and the peak per worker (each task's ``ru_maxrss``, from summary.json). ``--no-ray``
leaves out the Ray runs. The machine is shared: the load average before and after each case is
recorded with it; compare figures taken at similar loads.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import run_sampled

NAME = "batch"
SUMMARY = [
    ("train split, track + evaluate: serial commands", ("cases", "train", "runs", "serial",
                                                        "wall_s"), "{:.1f} s"),
    ("the same, `workbench.batch` in one process", ("cases", "train", "runs", "local",
                                                    "wall_s"), "{:.1f} s"),
    ("the same, Ray with 2 workers", ("cases", "train", "runs", "ray", "wall_s"), "{:.1f} s"),
    ("of it Ray's start-up", ("cases", "train", "runs", "ray", "ray_startup_s"), "{:.1f} s"),
    ("sample, track + replay: serial commands", ("cases", "sample", "runs", "serial", "wall_s"),
     "{:.1f} s"),
    ("the same, `workbench.batch` in one process", ("cases", "sample", "runs", "local",
                                                    "wall_s"), "{:.1f} s"),
    ("the same, Ray with 2 workers", ("cases", "sample", "runs", "ray", "wall_s"), "{:.1f} s"),
    ("dense sequence (4,000 frames x 50 detections), track: serial", ("cases", "dense", "runs",
                                                                      "serial", "wall_s"),
     "{:.1f} s"),
    ("the same, per-window parts on 2 local processes", ("cases", "dense", "runs", "parts",
                                                         "wall_s"), "{:.1f} s"),
    ("KITTI 0020 x 12 (10,044 frames), track: serial", ("cases", "long", "runs", "serial",
                                                        "wall_s"), "{:.1f} s"),
    ("the same, per-window parts on 2 local processes", ("cases", "long", "runs", "parts",
                                                         "wall_s"), "{:.1f} s"),
]


def python(*args: str) -> list[str]:
    return [sys.executable, "-m", *args]


def run(commands: list[list[str]]) -> tuple[float, float]:
    """Run ``commands`` one after another; (wall s, peak MB of any one command's tree)."""
    wall, peak = 0.0, 0.0
    for command in commands:
        w, p, _ = run_sampled(command, _cli.REPO)
        wall, peak = wall + w, max(peak, p)
    return wall, peak


def bench_case(label: str, serial: list[list[str]], batch: list[str], runs: list[tuple],
               tmp: Path, same_as: tuple[Path, str] | None = None) -> dict:
    """``runs``: (key, label, batch options) of each batch run; ``same_as``: (serial result
    folder, file) the batches must equal."""
    _cli.progress(label)
    load_before = os.getloadavg()[0]
    wall_serial, peak = run(serial)
    out_runs = {"serial": {"label": "serial commands", "wall_s": wall_serial,
                           "tree_peak_mb": peak}}
    for i, (key, run_label, extra) in enumerate(runs):
        out = tmp / f"run{i}"
        wall, peak = run([python("workbench.batch", *batch, "--out", str(out), *extra)])
        if same_as is not None:
            folder, file = same_as
            if (out / "results" / file).read_bytes() != (folder / file).read_bytes():
                raise SystemExit(f"{run_label}: results/{file} differs from the serial file")
        info = json.loads((out / "summary.json").read_text())
        if info["status"] != "complete":
            raise SystemExit(f"{run_label}: {info['status']}")
        workers_mb = info["peak_rss_mb_per_worker"]
        out_runs[key] = {"label": run_label, "wall_s": wall,
                         "ray_startup_s": info.get("ray_startup_s"), "tree_peak_mb": peak,
                         "worker_peak_mb": [min(workers_mb.values()), max(workers_mb.values())]
                         if workers_mb else None}
    return {"label": label, "load_before": load_before, "load_after": os.getloadavg()[0],
            "runs": out_runs}


def long_sequence(kitti: Path, root: Path, copies: int) -> Path:
    """A data root with one sequence, 0100: KITTI 0020's Car detections ``copies`` times over
    (837 frames each), its calibration, a seqmap giving the length."""
    (root / "training" / "calib").mkdir(parents=True)
    (root / "training" / "calib" / "0100.txt").write_bytes(
        (kitti / "training" / "calib" / "0020.txt").read_bytes())
    source = kitti / "detections" / "pointrcnn" / "Car" / "0020.txt"
    rows = [line.split(",", 1) for line in source.read_text().splitlines() if line.strip()]
    (root / "dets").mkdir()
    (root / "dets" / "0100.txt").write_text("".join(
        f"{int(frame) + 837 * k},{rest}\n" for k in range(copies) for frame, rest in rows))
    (root / "training" / "seqmap.txt").write_text(f"0100 empty 000000 {837 * copies}\n")
    return root


def measure(args) -> dict:
    from benchmarks.memory import write_dataset

    w = str(args.workers)
    ray = [] if args.no_ray else [("ray", f"batch ray, {w} workers",
                                   ["--executor", "ray", "--workers", w])]
    whole = [("local", "batch local (1 process)", ["--executor", "local"]), *ray]
    parts = [("one_task", "batch local, 1 task", ["--split-frames", "0"]),
             ("parts", f"batch local, {w} processes, parts", ["--workers", w])]
    if not args.no_ray:
        parts.append(("ray", f"batch ray, {w} workers, parts",
                      ["--executor", "ray", "--workers", w]))
    cases = {}
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        if not args.skip_train:
            if not (args.data / "training" / "label_02").is_dir():
                _cli.progress(f"no KITTI data at {args.data}: train-split case skipped")
            else:
                data, dets = str(args.data), str(args.data / "detections/pointrcnn/Car")
                serial = [python("tracker.track", "--data", data, "--dets", dets, "--out",
                                 str(tmp / "serial-train")),
                          python("tracker.evaluate", "--data", data, "--results",
                                 str(tmp / "serial-train"))]
                cases["train"] = bench_case(
                    "KITTI train split, 10 sequences, track + evaluate", serial,
                    ["--data", data, "--do", "track,evaluate"], whole, tmp / "train")
        if not args.skip_long:
            if not (args.data / "training" / "calib").is_dir():
                _cli.progress(f"no KITTI data at {args.data}: long-sequence case skipped")
            else:
                root = long_sequence(args.data, tmp / "long", copies=12)
                data, dets = str(root), str(root / "dets")
                serial = [python("tracker.track", "--data", data, "--dets", dets, "--out",
                                 str(tmp / "serial-long"))]
                cases["long"] = bench_case(
                    "one long sequence (KITTI 0020 x 12, 10,044 frames: windows of 500), track",
                    serial, ["--data", data, "--dets", dets, "--do", "track"], parts,
                    tmp / "long-runs", same_as=(tmp / "serial-long", "0100.txt"))
            dense = tmp / "dense"
            dets = str(write_dataset(dense, 4000, 50))
            serial = [python("tracker.track", "--data", str(dense), "--dets", dets, "--out",
                             str(tmp / "serial-dense"))]
            cases["dense"] = bench_case(
                "one dense long sequence (synthetic, 4,000 frames x 50 detections: windows of "
                "500), track", serial, ["--data", str(dense), "--dets", dets, "--do", "track"],
                parts, tmp / "dense-runs", same_as=(tmp / "serial-dense", "0000.txt"))
        if not args.skip_sample:
            sample = _cli.SAMPLE
            if not sample.is_dir():
                subprocess.run(python("workbench.replay", "--seq", "0000", "--save",
                                      str(tmp / "render.rrd")), cwd=_cli.REPO, check=True)
            data = str(sample)
            seqs = sorted(p.stem for p in (sample / "training" / "calib").glob("*.txt"))
            serial = [python("tracker.track", "--data", data, "--dets",
                             str(sample / "detections/sim/Car"), "--out",
                             str(tmp / "serial-sample"))]
            serial += [python("workbench.replay", "--data", data, "--seq", s, "--save",
                              str(tmp / "serial-rrd" / f"{s}.rrd")) for s in seqs]
            cases["sample"] = bench_case(
                f"sample, {len(seqs)} sequences, track + replay", serial,
                ["--data", data, "--do", "track,replay"], whole, tmp / "sample")
    return {"workers": args.workers, "cases": cases}


def table(f: dict) -> list[str]:
    lines = []
    for case in f["cases"].values():
        serial = case["runs"]["serial"]["wall_s"]
        lines += ["", f"{case['label']} (load average {case['load_before']:.1f} before, "
                      f"{case['load_after']:.1f} after)",
                  f"  {'run':<34} {'wall s':>7} {'speed-up':>8} {'Ray start s':>11} "
                  f"{'net speed-up':>12} {'tree peak MB':>12} {'per worker MB':>13}"]
        for r in case["runs"].values():
            startup = r.get("ray_startup_s")
            net = f"{serial / (r['wall_s'] - startup):.2f}x" if startup else ""
            per_worker = (f"{r['worker_peak_mb'][0]:.0f}-{r['worker_peak_mb'][1]:.0f}"
                          if r.get("worker_peak_mb") else "(one process)")
            lines.append(f"  {r['label']:<34} {r['wall_s']:7.1f} {serial / r['wall_s']:7.2f}x "
                         f"{'' if startup is None else f'{startup:.1f}':>11} {net:>12} "
                         f"{r['tree_peak_mb']:12.0f} {per_worker:>13}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--skip-train", action="store_true")
    p.add_argument("--skip-sample", action="store_true")
    p.add_argument("--skip-long", action="store_true", help="skip the two long cases")
    p.add_argument("--no-ray", action="store_true", help="leave out the Ray runs")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
