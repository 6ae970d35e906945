"""What a batch costs per sequence, and what that means for 1,000 and 100,000 sequences.

Usage: ``python benchmarks/bench_scale.py [--data ../shared/kitti] [--price 0.05]
[--workers 1,2,16,64,256,1024] [--no-replay] [--no-report] [--no-ray]``

Measured on this machine (each figure from the function the batch's executors run,
:func:`workbench.batch_tasks.run_task`, in this process after one warm-up task, so a worker's
imports are counted once, apart):

- per sequence of the 21 KITTI train sequences (calib and the devkit's frame table exist for
  all 21): the ``track`` task with evaluation: wall time, result-file bytes, bytes read
  (detections, calib, labels) and the pickled result the driver receives. The 11 sequences
  without PointRCNN detections here are tracked from an **empty** detection file: they measure
  the fixed cost of a task, are shown apart, and do not enter the extrapolation (real logs have
  detections), which uses the 10 with detections;
- ``replay`` tasks of those 10 (detections only: no LIDAR or images here) and of one sample
  sequence (LIDAR + image per frame; its time, input and recording bytes per frame are scaled
  to the mean KITTI sequence length): the full-sensor replay is what moves bytes;
- the serial part (Amdahl), which stays on the driver however many workers there are:
  combining the per-sequence counts into the combined metrics (per sequence) and the report
  over the 10 sequences (per frame; in a fresh process, with its peak memory);
- Ray's start-up and its per-task cost at the driver (a local instance; no-op tasks submitted
  and collected as the batch does, at most N in flight).

Model, per workload: ``wall(M, N) = start-up + M * t_task / N + M * (t_driver + t_serial)``,
with t_serial the combined evaluation and the report per sequence; speed-up against N = 1;
bytes moved = M * (bytes read + bytes written + bytes to the driver); cost = N workers held for
the whole wall time (they idle through the serial tail unless released) at ``--price`` dollars
per vCPU-hour (default 0.05, about an on-demand cloud vCPU; an assumption, change it). The
machine is shared: its load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import pickle
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "kitti"
SAMPLE = REPO / "sample_data" / "rendered"
sys.path.insert(0, str(REPO))

def file_bytes(*paths: Path) -> int:
    return sum(p.stat().st_size for p in paths if p.is_file())


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) \
        if folder.is_dir() else 0


def measure_tasks(data: Path, tmp: Path, replay: bool) -> dict:
    from tracker.sequence import KITTI_TRAIN_FRAMES
    from workbench.batch_tasks import TaskSpec, run_task

    real = data / "detections" / "pointrcnn" / "Car"
    dets = tmp / "dets"
    dets.mkdir()
    names = sorted(p.stem for p in (data / "training" / "calib").glob("*.txt"))
    for name in names:
        if (real / f"{name}.txt").is_file():
            (dets / f"{name}.txt").symlink_to(real / f"{name}.txt")
        else:
            (dets / f"{name}.txt").write_text("")

    def spec(step: str, name: str, out: Path, root: Path = data, detections: Path = dets):
        return TaskSpec(step=step, sequence=name, data=str(root), dets=str(detections),
                        model=None, cls="Car", out=str(out), evaluate=step == "track")

    run_task(spec("track", names[0], tmp / "warm"))                 # imports, caches
    rows = []
    for name in names:
        result = run_task(spec("track", name, tmp / "out"))
        assert result.ok, result.message
        read = file_bytes(real / f"{name}.txt",
                          data / "training" / "calib" / f"{name}.txt",
                          data / "training" / "label_02" / f"{name}.txt")
        rows.append({"name": name, "frames": KITTI_TRAIN_FRAMES[name],
                     "empty": not (real / f"{name}.txt").is_file(), "seconds": result.seconds,
                     "written": result.output_bytes, "read": read,
                     "to_driver": len(pickle.dumps(result)), "counts": result.counts})
    out = {"track": rows}
    if replay:
        run_task(spec("replay", names[0], tmp / "warm"))
        replays = []
        for row in rows:
            if row["empty"]:
                continue
            result = run_task(spec("replay", row["name"], tmp / "out"))
            assert result.ok, result.message
            replays.append({"name": row["name"], "frames": row["frames"],
                            "seconds": result.seconds, "written": result.output_bytes,
                            "read": row["read"], "to_driver": len(pickle.dumps(result))})
        out["replay"] = replays
        if SAMPLE.is_dir():
            name = "0002"
            result = run_task(spec("replay", name, tmp / "sample", SAMPLE,
                                   SAMPLE / "detections" / "sim" / "Car"))
            assert result.ok, result.message
            frames = result.frames
            sensors = (folder_bytes(SAMPLE / "training" / "velodyne" / name)
                       + folder_bytes(SAMPLE / "training" / "image_02" / name))
            out["sensor_replay"] = {"frames": frames, "seconds": result.seconds,
                                    "written": result.output_bytes, "read": sensors,
                                    "to_driver": len(pickle.dumps(result))}
    return out


def measure_combine(rows: list[dict]) -> float:
    """Seconds per sequence to combine the counts into the combined metrics."""
    from tracker.metrics import MotCounts, clear_mot

    counts = [r["counts"] for r in rows if r["counts"] is not None]
    repeat = 200
    start = time.perf_counter()
    for _ in range(repeat):
        clear_mot(MotCounts.combine(counts))
    return (time.perf_counter() - start) / repeat / len(counts)


def measure_report(data: Path, tmp: Path) -> tuple[float, float, int]:
    """(wall s, peak RSS MB, frames) of the report over the 10 train sequences."""
    from bench_report import run_report  # benchmarks/ is this script's folder

    from tracker.sequence import KITTI_TRAIN_FRAMES

    labelled = sorted(p.stem for p in (data / "training" / "label_02").glob("*.txt"))
    wall, rss_mb, _ = run_report(["--data", str(data)], tmp / "report")
    return wall, rss_mb, sum(KITTI_TRAIN_FRAMES[n] for n in labelled)


def measure_ray(workers: int = 2, tasks: int = 400) -> tuple[float, float]:
    """(start-up s, driver seconds per task) of a local Ray instance, no-op tasks submitted and
    collected with at most ``workers`` in flight, as workbench.batch does."""
    import ray

    from workbench.batch import start_ray

    _, startup, workers = start_ray(None, workers)
    try:
        noop = ray.remote(num_cpus=1)(lambda: None)
        ray.get([noop.remote() for _ in range(2 * workers)])         # workers started
        start = time.perf_counter()
        running = []
        for _ in range(tasks):
            if len(running) >= workers:
                ready, running = ray.wait(running, num_returns=1)
                ray.get(ready)
            running.append(noop.remote())
        ray.get(running)
        return startup, (time.perf_counter() - start) / tasks
    finally:
        ray.shutdown()


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} EB"


def hours(seconds: float) -> str:
    if seconds < 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--price", type=float, default=0.05, help="dollars per vCPU-hour")
    parser.add_argument("--workers", default="1,2,16,64,256,1024")
    parser.add_argument("--no-replay", action="store_true")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        measured = measure_tasks(args.data, tmp, not args.no_replay)
        rows = measured["track"]
        combine_s = measure_combine(rows)
        report = None if args.no_report else measure_report(args.data, tmp)
    ray_startup, ray_task_s = (0.0, 0.0) if args.no_ray else measure_ray()
    load_after = os.getloadavg()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(f"load average {load_before[0]:.1f} / {load_before[1]:.1f} (1 / 5 min) before, "
          f"{load_after[0]:.1f} / {load_after[1]:.1f} after; {os.cpu_count()} CPUs; this "
          f"process's peak RSS {peak:.0f} MB")
    print("\nper task: track + evaluate (warm worker)")
    print(f"  {'seq':<5} {'frames':>6} {'s':>6} {'ms/frame':>8} {'result B':>9} {'read B':>9} "
          f"{'to driver B':>11}")
    for r in rows:
        print(f"  {r['name']:<5} {r['frames']:6d} {r['seconds']:6.3f} "
              f"{1000 * r['seconds'] / r['frames']:8.3f} {r['written']:9d} {r['read']:9d} "
              f"{r['to_driver']:11d}{'  (no detections: empty file)' if r['empty'] else ''}")
    real = [r for r in rows if not r["empty"]]
    empty = [r for r in rows if r["empty"]]
    if empty:
        print(f"  the {len(empty)} empty ones: {statistics.mean(r['seconds'] for r in empty):.3f}"
              f" s per task on average (the fixed cost of a task)")
    mean_frames = statistics.mean(r["frames"] for r in real)

    workloads = {"track + evaluate": {
        "task_s": statistics.mean(r["seconds"] for r in real),
        "bytes": statistics.mean(r["read"] + r["written"] + r["to_driver"] for r in real)}}
    if "replay" in measured:
        replays = measured["replay"]
        print("\nper task: replay, detections only (KITTI here has no LIDAR or images)")
        for r in replays:
            print(f"  {r['name']:<5} {r['frames']:6d} {r['seconds']:6.2f} s "
                  f"{human_bytes(r['written']):>9} recording")
        workloads["+ replay (detections only)"] = {
            "task_s": workloads["track + evaluate"]["task_s"]
            + statistics.mean(r["seconds"] for r in replays),
            "bytes": workloads["track + evaluate"]["bytes"]
            + statistics.mean(r["written"] + r["to_driver"] for r in replays)}
    if "sensor_replay" in measured:
        s = measured["sensor_replay"]
        scale = mean_frames / s["frames"]
        print(f"\nper task: replay with LIDAR + image (sample 0002, {s['frames']} frames): "
              f"{s['seconds']:.1f} s, reads {human_bytes(s['read'])}, writes "
              f"{human_bytes(s['written'])}; scaled to {mean_frames:.0f} frames: "
              f"{s['seconds'] * scale:.1f} s, {human_bytes((s['read'] + s['written']) * scale)}")
        workloads["+ replay with sensors"] = {
            "task_s": workloads["track + evaluate"]["task_s"] + s["seconds"] * scale,
            "bytes": workloads["track + evaluate"]["bytes"]
            + (s["read"] + s["written"]) * scale + s["to_driver"]}

    report_s = 0.0
    print(f"\nserial part: combined evaluation {1e6 * combine_s:.1f} us per sequence", end="")
    if report is not None:
        wall, rss, frames = report
        report_s = wall / frames * mean_frames
        print(f"; report over the 10 sequences {wall:.1f} s ({1000 * wall / frames:.2f} ms per "
              f"frame = {report_s:.2f} s per mean sequence), peak RSS {rss:.0f} MB (it holds "
              f"every sequence's analysis: about {rss / 10:.0f} MB per sequence)", end="")
    print()
    if not args.no_ray:
        print(f"Ray (local, 2 CPUs): start-up {ray_startup:.1f} s, {1000 * ray_task_s:.2f} ms per "
              f"task at the driver")
    workers = [int(w) for w in args.workers.split(",")]
    for label, w in workloads.items():
        print(f"\nextrapolated: {label}; {w['task_s']:.2f} s per task of {mean_frames:.0f} "
              f"frames, {human_bytes(w['bytes'])} moved per task")
        print(f"  {'sequences':>9} {'N':>5} {'wall':>9} {'parallel':>9} {'serial':>9} "
              f"{'speed-up':>8} {'effic.':>6} {'CPU-h held':>10} {'cost $':>9} {'moved':>9} "
              f"{'I/O':>10} | {'wall*':>9} {'speed-up*':>9}")
        for m in (1000, 100_000):
            base = base_distributed = None
            for n in workers:
                parallel = m * w["task_s"] / n
                serial = m * (combine_s + report_s + ray_task_s)
                wall = ray_startup + parallel + serial
                base = base or wall
                # * the report's per-sequence analysis moved into the tasks: only combining
                # (counts, histograms) stays serial.
                distributed = (ray_startup + m * (w["task_s"] + report_s) / n
                               + m * (combine_s + ray_task_s))
                base_distributed = base_distributed or distributed
                cpu_h = n * wall / 3600
                rate = f"{human_bytes(m * w['bytes'] / parallel)}/s"
                print(f"  {m:9d} {n:5d} {hours(wall):>9} {hours(parallel):>9} "
                      f"{hours(serial):>9} {base / wall:7.1f}x {base / wall / n:6.2f} "
                      f"{cpu_h:10.1f} {cpu_h * args.price:9.2f} "
                      f"{human_bytes(m * w['bytes']):>9} {rate:>10} | {hours(distributed):>9} "
                      f"{base_distributed / distributed:8.1f}x")
    print("\nwall = Ray start-up + parallel (M x task / N) + serial (M x (combined evaluation + "
          "report + Ray's driver cost per task)); CPU-h held = N x wall; I/O = the storage "
          "throughput the parallel part needs; * = the same with the report's per-sequence "
          "analysis run inside the tasks (only its combination serial).")


if __name__ == "__main__":
    main()
