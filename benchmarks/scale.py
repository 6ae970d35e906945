"""What a batch costs per sequence, and what that means for 1,000 and 100,000 sequences.

    python -m benchmarks.scale [--data ../shared/kitti] [--price 0.05]
        [--workers 1,2,16,64,256,1024] [--no-replay] [--no-report] [--no-ray]
        [--reduce-counts 1000,3000]
        [--json | --out FILE]

Measured on this machine (each figure from the function the batch's executors run,
:func:`workbench.batch.tasks.run_task`, in this process after one warm-up task, so a worker's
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
- ``report`` tasks of the 10 labelled sequences with detections: the map step of the report
  (the sequence's partial, :mod:`workbench.report.partial`), its time and bytes;
- the serial part (Amdahl), which stays on the driver however many workers there are:
  combining the per-sequence counts into the combined metrics, and the report's reduce step
  (``python -m workbench.report --partials``: merge, figures, gallery, page, in a fresh
  process) over the 10 partials renamed to ``--reduce-counts`` sequences (default 1,000 and
  3,000, beyond the matching table's sample of 500,
  :data:`workbench.report.partial.MATCHING_SEQUENCES`): its fixed part and its growth per
  sequence (the line through the two), wall time and peak memory;
- Ray's start-up and its per-task cost at the driver (a local instance; no-op tasks submitted
  and collected as the batch does, at most N in flight).

Model, per workload (``--do track``; ``track,report``; and with the replay, detections only or
with sensors, all three steps): ``wall(M, N) = Ray start-up + M * t_tasks / N + serial(M)``,
``serial(M) = M * (t_combine + tasks * t_ray) + reduce_fixed + M * reduce_per_sequence`` (the reduce
only with the report; it starts when the last task is done, as in ``workbench.batch``);
speed-up against N = 1; bytes moved = M * (bytes read + bytes written + bytes to the driver);
cost = N workers held for the whole wall time (they idle through the serial tail unless
released) at ``--price`` dollars per vCPU-hour (default 0.05, about an on-demand cloud vCPU;
an assumption, change it). The
machine is shared: its load average is recorded with the figures.
"""

from __future__ import annotations

import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import peak_rss_mb

NAME = "scale"
SAMPLE = _cli.SAMPLE
SUMMARY = [
    ("track + evaluate task, per KITTI-length sequence", ("workloads", "track + evaluate",
                                                         "task_s"), "{:.2f} s"),
    ("bytes it moves (detections and labels in, results out)",
     ("workloads", "track + evaluate", "mb"), "{:.1f} MB"),
    ("full-sensor replay task, scaled to a KITTI-length sequence",
     ("workloads", "+ replay with sensors", "task_s"), "{:.1f} s"),
    ("bytes it moves (LIDAR and images in, the recording out)",
     ("workloads", "+ replay with sensors", "mb"), "{:,.0f} MB"),
    ("the report's map step (a task), per KITTI-length sequence",
     ("serial", "report_map_s_per_sequence"), "{:.2f} s"),
    ("the report's reduce step on the driver, per sequence", ("serial", "reduce_s_per_sequence"),
     "{:.3f} s"),
    ("the reduce step's memory per sequence", ("serial", "reduce_mb_per_sequence"),
     "{:.2f} MB"),
    ("Ray: start-up of a local instance", ("ray", "startup_s"), "{:.1f} s"),
    ("Ray: driver cost per task", ("ray", "task_ms"), "{:.2f} ms"),
    ("100,000 sequences tracked + evaluated: CPU-hours", (
        "extrapolated", "track + evaluate", "100000 sequences, 1 workers", "cpu_hours"),
     "{:,.1f}"),
    ("100,000 sequences tracked, reported and replayed with sensors: CPU-hours", (
        "extrapolated", "+ replay with sensors", "100000 sequences, 1 workers", "cpu_hours"),
     "{:,.0f}"),
    ("the same: bytes moved", (
        "extrapolated", "+ replay with sensors", "100000 sequences, 1 workers", "moved_bytes"),
     "bytes"),
    ("the same on 1,024 workers: storage throughput", (
        "extrapolated", "+ replay with sensors", "100000 sequences, 1024 workers",
        "io_bytes_per_s"), "bytes/s"),
    ("the same: speed-up", (
        "extrapolated", "+ replay with sensors", "100000 sequences, 1024 workers", "speed_up"),
     "{:.0f}x"),
    ("100,000 sequences tracked and reported (map-reduce) on 64 workers: wall", (
        "extrapolated", "+ report (map-reduce)", "100000 sequences, 64 workers", "wall_s"),
     "hours"),
    ("the same: of it the reduce step on the driver", (
        "extrapolated", "+ report (map-reduce)", "100000 sequences, 64 workers", "reduce_s"),
     "hours"),
    ("the same: the reduce step's peak memory", (
        "extrapolated", "+ report (map-reduce)", "100000 sequences, 64 workers",
        "reduce_peak_rss_mb"), "{:,.0f} MB"),
]


def file_bytes(*paths: Path) -> int:
    return sum(p.stat().st_size for p in paths if p.is_file())


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) \
        if folder.is_dir() else 0


def measure_tasks(data: Path, tmp: Path, replay: bool, report: bool) -> dict:
    from tracker.sequence import KITTI_TRAIN_FRAMES
    from workbench.batch.tasks import PARTIALS_DIR, TaskSpec, run_task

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
    if report:
        labelled = [r for r in rows if not r["empty"] and
                    (data / "training" / "label_02" / f"{r['name']}.txt").is_file()]
        run_task(spec("report", labelled[0]["name"], tmp / "warm"))
        reports = []
        for row in labelled:
            result = run_task(spec("report", row["name"], tmp / "out"))
            assert result.ok, result.message
            written = sum(f.stat().st_size for f in (tmp / "out" / PARTIALS_DIR).glob(
                f"{row['name']}.*"))
            reports.append({"name": row["name"], "frames": row["frames"],
                            "seconds": result.seconds, "written": written,
                            "to_driver": len(pickle.dumps(result))})
        out["report"] = reports
        out["partials"] = str(tmp / "out" / PARTIALS_DIR)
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


def measure_reduce(data: Path, tmp: Path, partials: Path, base: list[str], counts: list[int]
                   ) -> dict:
    """The reduce step (fresh process) over each of ``counts`` sequences: the partials of
    ``base`` renamed in turn, a data root of as many sequences (benchmarks.report's fleet)."""
    from benchmarks.report import renamed_partials, replicate, run_report

    dets = data / "detections" / "pointrcnn" / "Car"
    names = replicate(data, dets, tmp / "fleet", base, max(counts))
    rows = {}
    for m in counts:
        folder = tmp / f"partials_{m}"
        renamed_partials(partials, base, folder, m)
        _cli.progress(f"the reduce step over {m} sequences")
        wall, rss, _ = run_report(["--data", str(tmp / "fleet"), "--seqs", ",".join(names[:m]),
                                   "--partials", str(folder)], tmp / f"report_{m}")
        rows[str(m)] = {"wall_s": wall, "peak_rss_mb": rss}
    (a, b), (ma, mb) = (rows[str(m)] for m in counts[-2:]), counts[-2:]
    slope_s = (b["wall_s"] - a["wall_s"]) / (mb - ma)
    slope_mb = (b["peak_rss_mb"] - a["peak_rss_mb"]) / (mb - ma)
    return {"rows": rows, "s_per_sequence": slope_s, "fixed_s": a["wall_s"] - slope_s * ma,
            "mb_per_sequence": slope_mb, "fixed_mb": a["peak_rss_mb"] - slope_mb * ma}


def measure_ray(workers: int = 2, tasks: int = 400) -> tuple[float, float]:
    """(start-up s, driver seconds per task) of a local Ray instance, no-op tasks submitted and
    collected with at most ``workers`` in flight, as workbench.batch does."""
    import ray

    from workbench.batch.executors import start_ray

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


def extrapolate(workloads: dict, combine_s: float, reduce: dict | None, ray_startup: float,
                ray_task_s: float, workers: list[int], price: float) -> dict:
    """Per workload, per M sequences and N workers (module docstring's model)."""
    out = {}
    for label, w in workloads.items():
        rows = {}
        for m in (1000, 100_000):
            base = None
            for n in workers:
                parallel = m * w["task_s"] / n
                serial = m * (combine_s + w["tasks"] * ray_task_s)
                reduce_s = reduce_mb = 0.0
                if w["report"] and reduce is not None:
                    reduce_s = reduce["fixed_s"] + m * reduce["s_per_sequence"]
                    reduce_mb = reduce["fixed_mb"] + m * reduce["mb_per_sequence"]
                wall = ray_startup + parallel + serial + reduce_s
                base = base or wall
                cpu_h = n * wall / 3600
                rows[f"{m} sequences, {n} workers"] = {
                    "sequences": m, "workers": n, "wall_s": wall, "parallel_s": parallel,
                    "serial_s": serial + reduce_s, "reduce_s": reduce_s,
                    "reduce_peak_rss_mb": reduce_mb, "speed_up": base / wall,
                    "efficiency": base / wall / n, "cpu_hours": cpu_h, "cost_usd": cpu_h * price,
                    "moved_bytes": m * w["bytes"], "io_bytes_per_s": m * w["bytes"] / parallel}
        out[label] = rows
    return out


def measure(args) -> dict:
    reduce = None
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        _cli.progress("per-task costs")
        measured = measure_tasks(args.data, tmp, not args.no_replay, not args.no_report)
        rows = measured["track"]
        combine_s = measure_combine(rows)
        if "report" in measured:
            counts = sorted(int(c) for c in args.reduce_counts.split(","))
            reduce = measure_reduce(args.data, tmp, Path(measured.pop("partials")),
                                    [r["name"] for r in measured["report"]], counts)
    ray_startup, ray_task_s = (0.0, 0.0)
    if not args.no_ray:
        _cli.progress("Ray start-up and per-task cost")
        ray_startup, ray_task_s = measure_ray()
    real = [r for r in rows if not r["empty"]]
    mean_frames = statistics.mean(r["frames"] for r in real)
    track = {"task_s": statistics.mean(r["seconds"] for r in real),
             "bytes": statistics.mean(r["read"] + r["written"] + r["to_driver"] for r in real),
             "report": False, "tasks": 1}
    workloads = {"track + evaluate": track}
    base = track
    if "report" in measured:
        reports = measured["report"]
        base = workloads["+ report (map-reduce)"] = {
            "task_s": track["task_s"] + statistics.mean(r["seconds"] for r in reports),
            "bytes": track["bytes"] + statistics.mean(r["written"] + r["to_driver"]
                                                      for r in reports),
            "report": True, "tasks": 2}
    if "replay" in measured:
        replays = measured["replay"]
        workloads["+ replay (detections only)"] = {
            "task_s": base["task_s"] + statistics.mean(r["seconds"] for r in replays),
            "bytes": base["bytes"] + statistics.mean(r["written"] + r["to_driver"]
                                                     for r in replays),
            "report": base["report"], "tasks": base["tasks"] + 1}
    if "sensor_replay" in measured:
        s = measured["sensor_replay"]
        scale = mean_frames / s["frames"]
        workloads["+ replay with sensors"] = {
            "task_s": base["task_s"] + s["seconds"] * scale,
            "bytes": base["bytes"] + (s["read"] + s["written"]) * scale + s["to_driver"],
            "report": base["report"], "tasks": base["tasks"] + 1}
    for w in workloads.values():
        w["mb"] = w["bytes"] / 1e6
    serial = {"combine_s_per_sequence": combine_s}
    if reduce is not None:
        serial.update(report_map_s_per_sequence=statistics.mean(
                          r["seconds"] for r in measured["report"]),
                      reduce_s_per_sequence=reduce["s_per_sequence"],
                      reduce_fixed_s=reduce["fixed_s"],
                      reduce_mb_per_sequence=reduce["mb_per_sequence"],
                      reduce_fixed_mb=reduce["fixed_mb"], reduce_rows=reduce["rows"])
    for r in rows:
        r.pop("counts")
    workers = [int(w) for w in args.workers.split(",")]
    return {"price_usd_per_cpu_hour": args.price, "mean_frames": mean_frames,
            "tasks": measured, "workloads": workloads, "serial": serial,
            "ray": None if args.no_ray else {"startup_s": ray_startup,
                                             "task_ms": 1000 * ray_task_s},
            "driver_peak_rss_mb": peak_rss_mb(),
            "extrapolated": extrapolate(workloads, combine_s, reduce, ray_startup, ray_task_s,
                                        workers, args.price)}


def table(f: dict) -> list[str]:
    lines = ["per task: track + evaluate (warm worker)",
             f"  {'seq':<5} {'frames':>6} {'s':>6} {'ms/frame':>8} {'result B':>9} "
             f"{'read B':>9} {'to driver B':>11}"]
    rows = f["tasks"]["track"]
    for r in rows:
        lines.append(f"  {r['name']:<5} {r['frames']:6d} {r['seconds']:6.3f} "
                     f"{1000 * r['seconds'] / r['frames']:8.3f} {r['written']:9d} {r['read']:9d} "
                     f"{r['to_driver']:11d}{'  (no detections: empty file)' if r['empty'] else ''}")
    empty = [r for r in rows if r["empty"]]
    if empty:
        lines.append(f"  the {len(empty)} empty ones: "
                     f"{statistics.mean(r['seconds'] for r in empty):.3f} s per task on average "
                     f"(the fixed cost of a task)")
    if "replay" in f["tasks"]:
        lines.append("per task: replay, detections only (KITTI here has no LIDAR or images)")
        lines += [f"  {r['name']:<5} {r['frames']:6d} {r['seconds']:6.2f} s "
                  f"{human_bytes(r['written']):>9} recording" for r in f["tasks"]["replay"]]
    if "sensor_replay" in f["tasks"]:
        s = f["tasks"]["sensor_replay"]
        lines.append(f"per task: replay with LIDAR + image (sample 0002, {s['frames']} frames): "
                     f"{s['seconds']:.1f} s, reads {human_bytes(s['read'])}, writes "
                     f"{human_bytes(s['written'])}")
    if "report" in f["tasks"]:
        lines.append("per task: report map step (the sequence's partial)")
        lines += [f"  {r['name']:<5} {r['frames']:6d} {r['seconds']:6.2f} s "
                  f"{human_bytes(r['written']):>9} partial" for r in f["tasks"]["report"]]
    sr = f["serial"]
    lines.append(f"serial part: combined evaluation {1e6 * sr['combine_s_per_sequence']:.1f} us "
                 f"per sequence")
    if "reduce_rows" in sr:
        lines.append("  the report's reduce step (fresh process): " + ", ".join(
            f"{m} sequences {r['wall_s']:.1f} s / {r['peak_rss_mb']:.0f} MB"
            for m, r in sr["reduce_rows"].items())
            + f"; {1000 * sr['reduce_s_per_sequence']:.1f} ms and "
              f"{sr['reduce_mb_per_sequence']:.2f} MB per sequence beyond "
              f"{sr['reduce_fixed_s']:.1f} s / {sr['reduce_fixed_mb']:.0f} MB")
    if f["ray"]:
        lines.append(f"Ray (local): start-up {f['ray']['startup_s']:.1f} s, "
                     f"{f['ray']['task_ms']:.2f} ms per task at the driver")
    for label, rows in f["extrapolated"].items():
        w = f["workloads"][label]
        lines += ["", f"extrapolated: {label}; {w['task_s']:.2f} s of tasks per sequence of "
                      f"{f['mean_frames']:.0f} frames, {human_bytes(w['bytes'])} moved",
                  f"  {'sequences':>9} {'N':>5} {'wall':>9} {'parallel':>9} {'serial':>9} "
                  f"{'reduce':>9} {'reduce MB':>9} {'speed-up':>8} {'effic.':>6} "
                  f"{'CPU-h held':>10} {'cost $':>9} {'moved':>9} {'I/O':>10}"]
        for r in rows.values():
            lines.append(f"  {r['sequences']:9d} {r['workers']:5d} {hours(r['wall_s']):>9} "
                         f"{hours(r['parallel_s']):>9} {hours(r['serial_s']):>9} "
                         f"{hours(r['reduce_s']):>9} {r['reduce_peak_rss_mb']:9,.0f} "
                         f"{r['speed_up']:7.1f}x {r['efficiency']:6.2f} {r['cpu_hours']:10.1f} "
                         f"{r['cost_usd']:9.2f} {human_bytes(r['moved_bytes']):>9} "
                         f"{human_bytes(r['io_bytes_per_s']) + '/s':>10}")
    lines.append("wall = Ray start-up + parallel (M x tasks / N) + serial (M x (combined "
                 "evaluation + Ray's driver cost per task x tasks per sequence) + the report's "
                 "reduce step, which "
                 "starts when the last task is done); CPU-h held = N x wall; I/O = the storage "
                 "throughput the parallel part needs.")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--price", type=float, default=0.05, help="dollars per vCPU-hour")
    p.add_argument("--workers", default="1,2,16,64,256,1024")
    p.add_argument("--no-replay", action="store_true")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("--no-ray", action="store_true")
    p.add_argument("--reduce-counts", default="1000,3000", metavar="M1,M2",
                   help="sequences the reduce step is measured over (the line through the "
                        "last two)")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
