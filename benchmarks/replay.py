"""The replay (tracking + Rerun logging) at its default settings: speed, file size, memory.

    python -m benchmarks.replay [--rows sample,kitti,sim-100,sim-1000] [--repeat N]
        [--frames A:B] [--cache DIR] [--json | --out FILE] [-- EXTRA REPLAY ARGS]

Rows, each replay in a fresh process so its peak RSS is its own:

- ``sample``: the rendered sample world, sequence 0000 (100 frames, LIDAR + images + oxts);
- ``kitti``: real KITTI sequence 0020, detections only (837 frames), when ``../shared/kitti``
  is there;
- ``sim-100`` / ``sim-1000``: generated one-sequence worlds of 100 and 1000 frames (peak RSS
  should stay flat: memory is bounded by the window, not by the sequence).

Per row: frames per second of the whole replay (tracking, evaluation, reading and logging
every frame, writing the file; the one-time Python imports are not timed), .rrd kB per frame,
LIDAR points per frame in the input, and peak RSS. With ``--repeat N`` each row runs N times
and the fastest run counts (the least disturbed one on a shared machine). ``--frames A:B``
logs only those frames (a quick check; the speed is then of those frames). Generated worlds
are cached (``--cache``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks import _cli

NAME = "replay"
SUMMARY = [
    ("sample 0000 (LIDAR + images): speed", ("rows", "sample", "frames_per_s"),
     "{:.1f} frames/s"),
    ("sample 0000: recording size", ("rows", "sample", "rrd_kb_per_frame"), "{:.0f} kB per frame"),
    ("sample 0000: peak RSS", ("rows", "sample", "peak_rss_mb"), "{:.0f} MB"),
    ("KITTI 0020, detections only: speed", ("rows", "kitti", "frames_per_s"),
     "{:.1f} frames/s"),
    ("KITTI 0020: recording size", ("rows", "kitti", "rrd_kb_per_frame"), "{:.0f} kB per frame"),
    ("KITTI 0020: peak RSS", ("rows", "kitti", "peak_rss_mb"), "{:.0f} MB"),
    ("generated 1000-frame world: speed", ("rows", "sim-1000", "frames_per_s"),
     "{:.1f} frames/s"),
    ("generated 1000-frame world: peak RSS", ("rows", "sim-1000", "peak_rss_mb"), "{:.0f} MB"),
]
CHILD = r"""
import json, resource, sys, time
import rerun, tracker.metrics, tracker.track, workbench.replay.logger   # imports are not timed
try:
    import pandas   # pyarrow imports it on its first numpy conversion (0.7 s): an import too
except ImportError:
    pass
from workbench.replay.cli import main
rrd, args = sys.argv[1], sys.argv[2:]
t0 = time.perf_counter()
code = main([*args, "--save", rrd])
seconds = time.perf_counter() - t0
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"code": code, "seconds": seconds, "peak_rss_mb": peak_mb}))
"""


def ensure_world(cache: Path, frames: int) -> Path:
    from workbench.sim.generate import GenerateConfig, generate

    root = cache / f"sim-1x{frames}"
    if not (root / "generator_config.json").is_file():
        generate(root, GenerateConfig(num_sequences=1, num_frames=frames, seed=0))
    return root


def points_per_frame(root: Path, seq: str) -> float:
    scans = sorted((root / "training/velodyne" / seq).glob("*.bin"))[:20]
    return sum(p.stat().st_size for p in scans) / 16 / max(len(scans), 1)


def frames_logged(root: Path, seq: str, frames: str | None) -> int:
    from tracker.sequence import Sequence

    n = Sequence(root, seq).num_frames
    if frames is None:
        return n
    a, b = frames.split(":")
    return len(range(n)[slice(int(a) if a else None, int(b) if b else None)])


def row_inputs(name: str, cache: Path) -> tuple[Path, str, list[str]] | None:
    """(data root, sequence, replay arguments) of a benchmark row, None when unavailable."""
    if name == "sample":
        from workbench.sim.sample_data import ensure_sample_data

        return ensure_sample_data(), "0000", []
    if name == "kitti":
        if not (_cli.KITTI / "training" / "label_02").is_dir():
            return None
        return _cli.KITTI, "0020", ["--dets", str(_cli.KITTI / "detections/pointrcnn/Car")]
    if name.startswith("sim-"):
        return ensure_world(cache, int(name[4:])), "0000", []
    raise SystemExit(f"unknown row {name!r}")


def measure(args) -> dict:
    args.cache.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name in args.rows.split(","):
        inputs = row_inputs(name, args.cache)
        if inputs is None:
            _cli.progress(f"{name}: data not found, skipped")
            continue
        root, seq, replay_args = inputs
        if args.frames is not None:
            replay_args = [*replay_args, "--frames", args.frames]
        rrd = args.cache / f"replay-{name}.rrd"
        load = os.getloadavg()[0]
        runs = []
        for i in range(args.repeat):
            _cli.progress(f"{name}: run {i + 1} of {args.repeat}")
            out = subprocess.run([sys.executable, "-c", CHILD, str(rrd), "--data", str(root),
                                  "--seq", seq, *replay_args, *args.extra],
                                 capture_output=True, text=True, check=True, cwd=_cli.REPO)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        best = min(runs, key=lambda r: r["seconds"])
        frames = frames_logged(root, seq, args.frames)
        rows[name] = {"sequence": seq, "frames": frames,
                      "points_per_frame": points_per_frame(root, seq),
                      "frames_per_s": frames / best["seconds"],
                      "rrd_kb_per_frame": rrd.stat().st_size / frames / 1e3,
                      "peak_rss_mb": best["peak_rss_mb"], "load_before": load}
    return {"repeat": args.repeat, "frames_option": args.frames, "extra_args": args.extra,
            "rows": rows}


def table(f: dict) -> list[str]:
    lines = ["replay at default settings (tracking + evaluation + logging + writing the file), "
             f"best of {f['repeat']}",
             f"{'row':>9} {'frames':>7} {'points/frame':>13} {'frames/s':>9} "
             f"{'rrd kB/frame':>13} {'peak RSS MB':>12} {'load before':>12}"]
    for name, r in f["rows"].items():
        lines.append(f"{name:>9} {r['frames']:>7} {r['points_per_frame']:>13.0f} "
                     f"{r['frames_per_s']:>9.1f} {r['rrd_kb_per_frame']:>13.0f} "
                     f"{r['peak_rss_mb']:>12.0f} {r['load_before']:>12.2f}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--rows", default="sample,kitti,sim-100,sim-1000")
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "mot-bench")
    p.add_argument("--repeat", type=int, default=1, help="runs per row; the fastest counts")
    p.add_argument("--frames", default=None, metavar="A:B", help="log only these frames")
    p.add_argument("extra", nargs="*", help="more replay arguments (after --)")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
