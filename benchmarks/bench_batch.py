"""Serial commands against ``python -m workbench.batch``: wall time, speed-up, peak memory.

Usage: ``python benchmarks/bench_batch.py [--data ../shared/kitti] [--skip-sample]
[--skip-train] [--skip-long] [--workers 2]``

Four cases, each run three or four ways in fresh processes (imports, start-up, everything
counted):

- the 10 KITTI train sequences, track + evaluate: serial = ``python -m tracker.track`` then
  ``python -m tracker.evaluate`` (what a user types); ``batch --executor local`` (one process);
  ``batch --executor ray --workers N``;
- the 3 sample sequences (LIDAR, images), track + replay: serial = ``tracker.track`` then one
  ``python -m workbench.replay`` per sequence; the same two batches with ``--do track,replay``;
- one long sequence (KITTI 0020 twelve times over, 10,044 frames, 9 detections a frame) and
  one dense one (synthetic, ``bench_memory.py``'s generator: 4,000 frames, 50 detections a
  frame), track: serial = ``python -m tracker.track``; the batch as one task
  (``--split-frames 0``), and split into per-window parts on a local pool and on Ray (each
  result file checked equal to the serial one). Every worker reads and plans the whole
  detection file once (its later parts of the sequence reuse that plan), so parts pay off where
  solving costs more than reading: dense sequences, many workers.

Printed per run: wall time, speed-up over serial (and net of Ray's start-up, which the batch
measures around ``ray.init`` and reports in summary.json), the peak resident memory of the
whole process tree (sampled every 0.1 s: the driver plus Ray's raylet, GCS and workers, or the
pool), and the peak per worker (each task's ``ru_maxrss``, from summary.json). The machine is
shared: the load average before and after each case is printed, compare figures taken at
similar loads.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "kitti"
SAMPLE = REPO / "sample_data" / "rendered"


def run(commands: list[list[str]]) -> tuple[float, float]:
    """Run ``commands`` one after another; (wall s, peak RSS MB of any one command's tree)."""
    peak, start = 0.0, time.perf_counter()
    for command in commands:
        proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        root = psutil.Process(proc.pid)
        while proc.poll() is None:
            peak = max(peak, tree_rss_mb(root))
            time.sleep(0.1)
        stderr = proc.stderr.read()
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(command)} failed ({proc.returncode}): {stderr[-2000:]}")
    return time.perf_counter() - start, peak


def tree_rss_mb(root: psutil.Process) -> float:
    total = 0
    try:
        for p in [root, *root.children(recursive=True)]:
            try:
                total += p.memory_info().rss
            except psutil.Error:
                pass
    except psutil.Error:
        pass
    return total / 1e6


def python(*args: str) -> list[str]:
    return [sys.executable, "-m", *args]


def bench_case(name: str, serial: list[list[str]], batch: list[str], workers: int,
               tmp: Path, runs: list[tuple[str, list[str]]] | None = None,
               same_as: tuple[Path, str] | None = None) -> None:
    """``runs``: (label, batch options) of each batch run (default: local in one process, and
    Ray with ``workers``); ``same_as``: (serial result folder, file) the batches must equal."""
    load_before = os.getloadavg()[0]
    rows = []
    wall_serial, peak = run(serial)
    rows.append(("serial commands", wall_serial, None, peak, None))
    runs = runs or [("batch local (1 process)", ["--executor", "local"]),
                    (f"batch ray, {workers} workers",
                     ["--executor", "ray", "--workers", str(workers)])]
    for i, (label, extra) in enumerate(runs):
        out = tmp / f"run{i}"
        wall, peak = run([python("workbench.batch", *batch, "--out", str(out), *extra)])
        if same_as is not None:
            folder, file = same_as
            if (out / "results" / file).read_bytes() != (folder / file).read_bytes():
                raise SystemExit(f"{label}: results/{file} differs from the serial file")
        info = json.loads((out / "summary.json").read_text())
        if info["status"] != "complete":
            raise SystemExit(f"{label}: {info['status']}")
        workers_mb = info["peak_rss_mb_per_worker"]
        per_worker = (f"{min(workers_mb.values()):.0f}-{max(workers_mb.values()):.0f}"
                      if workers_mb else "-")
        rows.append((label, wall, info.get("ray_startup_s"), peak, per_worker))
    load_after = os.getloadavg()[0]
    print(f"\n{name} (load average {load_before:.1f} before, {load_after:.1f} after, "
          f"{os.cpu_count()} CPUs)")
    print(f"  {'run':<34} {'wall s':>7} {'speed-up':>8} {'Ray start s':>11} "
          f"{'net speed-up':>12} {'tree peak MB':>12} {'per worker MB':>13}")
    for label, wall, startup, peak, per_worker in rows:
        net = (f"{wall_serial / (wall - startup):.2f}x" if startup else "")
        print(f"  {label:<34} {wall:7.1f} {wall_serial / wall:7.2f}x "
              f"{'' if startup is None else f'{startup:.1f}':>11} {net:>12} {peak:12.0f} "
              f"{per_worker or '(one process)':>13}")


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip-train", action="store_true")
    parser.add_argument("--skip-sample", action="store_true")
    parser.add_argument("--skip-long", action="store_true", help="skip the two long cases")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        if not args.skip_train:
            if not (args.data / "training" / "label_02").is_dir():
                print(f"no KITTI data at {args.data}: train-split case skipped")
            else:
                data, dets = str(args.data), str(args.data / "detections/pointrcnn/Car")
                serial = [python("tracker.track", "--data", data, "--dets", dets, "--out",
                                 str(tmp / "serial-train")),
                          python("tracker.evaluate", "--data", data, "--results",
                                 str(tmp / "serial-train"))]
                bench_case("KITTI train split, 10 sequences, track + evaluate", serial,
                           ["--data", data, "--do", "track,evaluate"], args.workers,
                           tmp / "train")
        if not args.skip_long:
            w = str(args.workers)
            runs = [("batch local, 1 task", ["--split-frames", "0"]),
                    (f"batch local, {w} processes, parts", ["--workers", w]),
                    (f"batch ray, {w} workers, parts", ["--executor", "ray", "--workers", w])]
            if not (args.data / "training" / "calib").is_dir():
                print(f"no KITTI data at {args.data}: long-sequence case skipped")
            else:
                root = long_sequence(args.data, tmp / "long", copies=12)
                data, dets = str(root), str(root / "dets")
                serial = [python("tracker.track", "--data", data, "--dets", dets, "--out",
                                 str(tmp / "serial-long"))]
                bench_case("one long sequence (KITTI 0020 x 12, 10,044 frames: windows of 500), "
                           "track", serial, ["--data", data, "--dets", dets, "--do", "track"],
                           args.workers, tmp / "long-runs", runs=runs,
                           same_as=(tmp / "serial-long", "0100.txt"))
            sys.path.insert(0, str(REPO / "benchmarks"))
            from bench_memory import write_dataset

            dense = tmp / "dense"
            dets = str(write_dataset(dense, 4000, 50))
            serial = [python("tracker.track", "--data", str(dense), "--dets", dets, "--out",
                             str(tmp / "serial-dense"))]
            bench_case("one dense long sequence (synthetic, 4,000 frames x 50 detections: "
                       "windows of 500), track", serial,
                       ["--data", str(dense), "--dets", dets, "--do", "track"], args.workers,
                       tmp / "dense-runs", runs=runs, same_as=(tmp / "serial-dense", "0000.txt"))
        if not args.skip_sample:
            if not SAMPLE.is_dir():
                subprocess.run(python("workbench.replay", "--seq", "0000", "--save",
                                      str(tmp / "render.rrd")), cwd=REPO, check=True)
            data = str(SAMPLE)
            seqs = sorted(p.stem for p in (SAMPLE / "training" / "calib").glob("*.txt"))
            serial = [python("tracker.track", "--data", data, "--dets",
                             str(SAMPLE / "detections/sim/Car"), "--out",
                             str(tmp / "serial-sample"))]
            serial += [python("workbench.replay", "--data", data, "--seq", s, "--save",
                              str(tmp / "serial-rrd" / f"{s}.rrd")) for s in seqs]
            bench_case(f"sample, {len(seqs)} sequences, track + replay", serial,
                       ["--data", data, "--do", "track,replay"], args.workers, tmp / "sample")


if __name__ == "__main__":
    main()
