"""Wall time and output size of the simulated sample world at default settings (3 x 100 frames).

    python -m benchmarks.generate [--seqs 3 --frames 100 --lidar-density 1.0 --workers 2]
        [--keep DIR] [--json | --out FILE]

Generates into a temporary folder (or ``--keep DIR``, kept), then reports the wall time, the
time per frame, the CPU time of all processes, the size of each modality and the mean LIDAR
points per scan. The generator is CPU bound: compare figures taken at similar loads.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import cpu_seconds

NAME = "generate"
SUMMARY = [
    ("3 x 100 frames, full LIDAR density, 2 workers: wall time", ("wall_s",), "{:.1f} s"),
    ("CPU time, all processes", ("cpu_s",), "{:.0f} s"),
    ("size of the world", ("mb", "total"), "{:.0f} MB"),
]


def folder_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def measure(args) -> dict:
    from workbench.sim.generate import GenerateConfig, generate

    config = GenerateConfig(args.seqs, args.frames, 0, args.lidar_density)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep if args.keep is not None else Path(tmp) / "world"
        start, cpu_start = time.perf_counter(), cpu_seconds()
        generate(out, config, progress=False, workers=args.workers)
        wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu_start
        training = out / "training"
        scans = list((training / "velodyne").rglob("*.bin"))
        points = sum(p.stat().st_size for p in scans) / 16 / max(len(scans), 1)
        mb = {name: folder_mb(training / name) for name in ("image_02", "velodyne", "label_02")}
        mb["detections"] = folder_mb(out / "detections")
        mb["total"] = folder_mb(out)
    return {"seqs": args.seqs, "frames": args.frames, "lidar_density": args.lidar_density,
            "workers": args.workers, "wall_s": wall, "ms_per_frame": 1000 * wall / (
                args.seqs * args.frames), "cpu_s": cpu, "mb": mb,
            "lidar_points_per_scan": points}


def table(f: dict) -> list[str]:
    lines = [f"generate {f['seqs']} x {f['frames']} frames, LIDAR density {f['lidar_density']}, "
             f"{f['workers']} workers",
             f"  wall time      {f['wall_s']:8.1f} s   ({f['ms_per_frame']:.0f} ms per frame)",
             f"  CPU time       {f['cpu_s']:8.1f} s   (all processes; the wall time on idle "
             f"cores is about CPU / workers)"]
    lines += [f"  {name:<14} {mb:8.1f} MB" for name, mb in f["mb"].items()]
    lines.append(f"  LIDAR points   {f['lidar_points_per_scan']:8.0f} per scan")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--seqs", type=int, default=3)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--lidar-density", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="generate into DIR and keep it")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
