"""Peak memory of ``python -m tracker.track`` against the sequence length, at a fixed density.

    python -m benchmarks.memory [--frames 2000,20000] [--per-frame 50] [--json | --out FILE]

Writes a synthetic detection-only dataset per length (calib, seqmap, one PointRCNN detection
file: objects crossing a 200 m x 200 m area at constant velocity for 10-40 s each, plus 10 %
false positives) and runs the tracker on it in a fresh process: its wall time and peak RSS
(``ru_maxrss`` of the child: the largest child so far, so the lengths run shortest first). The
design's bound: memory grows with the window, not with the sequence; what still grows is the
input and the output (about 0.3 kB per detection). :func:`write_dataset` is also the dense
sequence of :mod:`benchmarks.batch`.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli
from benchmarks._timing import peak_rss_mb

NAME = "memory"
SUMMARY = [
    ("2,000 frames x 50 detections (100,000): peak RSS", ("runs", "2000", "peak_rss_mb"),
     "{:,.0f} MB"),
    ("20,000 frames x 50 detections (1,000,000): peak RSS", ("runs", "20000", "peak_rss_mb"),
     "{:,.0f} MB"),
    ("20,000 frames x 50 detections: wall time", ("runs", "20000", "wall_s"), "{:.0f} s"),
]
CALIB = ("P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
         "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n")


def write_dataset(root: Path, frames: int, per_frame: int, seed: int = 0) -> Path:
    """A dataset with one sequence ``0000`` of ``frames`` frames; returns the detections dir."""
    import numpy as np

    rng = np.random.default_rng(seed)
    (root / "training" / "calib").mkdir(parents=True)
    (root / "training" / "calib" / "0000.txt").write_text(CALIB)
    (root / "training" / "seqmap.txt").write_text(f"0000 empty 000000 {frames:06d}\n")
    dets = root / "dets"
    dets.mkdir()
    lifetime = rng.integers(100, 400, size=10 * frames * per_frame // 250 + 10)
    start = np.sort(rng.integers(-300, frames, size=len(lifetime)))
    p0 = rng.uniform([-100, 5], [100, 200], size=(len(lifetime), 2))
    velocity = rng.uniform(-0.3, 0.3, size=(len(lifetime), 2))     # metres per frame
    with (dets / "0000.txt").open("w") as out:
        for f in range(frames):
            alive = np.flatnonzero((start <= f) & (f < start + lifetime))
            alive = alive[: int(per_frame * 0.9)]
            xz = p0[alive] + velocity[alive] * (f - start[alive])[:, None]
            xz += rng.normal(0, 0.1, xz.shape)
            fp = rng.uniform([-100, 5], [100, 200], size=(per_frame - len(alive), 2))
            xz = np.concatenate([xz, fp])
            score = np.concatenate([rng.normal(6, 2, len(alive)), rng.normal(-0.3, 0.3, len(fp))])
            for (x, z), s in zip(xz, score, strict=True):
                out.write(f"{f},2,100,150,200,250,{s:.4f},1.5,1.6,3.9,{x:.3f},1.6,{z:.3f},0.1,0.1\n")
    return dets


def run_once(frames: int, per_frame: int) -> dict:
    """Wall time, peak RSS and detection count of one tracking run on a fresh dataset."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        dets = write_dataset(root, frames, per_frame)
        n = sum(1 for _ in (dets / "0000.txt").open())
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tracker.track", "--data", str(root), "--dets",
                        str(dets), "--out", str(root / "out")], cwd=_cli.REPO, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - start
    return {"frames": frames, "detections": n, "wall_s": wall,
            "peak_rss_mb": peak_rss_mb("children")}


def measure(args) -> dict:
    runs = {}
    for frames in sorted(int(f) for f in args.frames.split(",")):
        _cli.progress(f"tracking {frames} frames x {args.per_frame} detections")
        runs[str(frames)] = run_once(frames, args.per_frame)
    return {"per_frame": args.per_frame, "runs": runs}


def table(f: dict) -> list[str]:
    return [f"{r['frames']:>6} frames, {r['detections']:>8} detections: {r['wall_s']:6.1f} s, "
            f"peak RSS {r['peak_rss_mb']:7.0f} MB" for r in f["runs"].values()]


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--frames", default="2000,20000", help="comma-separated sequence lengths")
    p.add_argument("--per-frame", type=int, default=50, help="detections per frame")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
