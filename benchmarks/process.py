"""``python -m tracker.track`` as a whole process, paired against an earlier commit.

    python -m benchmarks.process [--data ../shared/kitti] [--against fd6b775] [--rounds 5]
        [--json | --out FILE]

The workload is the tracker's whole job on the train split: every Car detection file of
``--data`` (PointRCNN), the default model, results written. Each round runs the two trees
back to back, in alternating order (A B, B A, ...), so a change of the machine's load falls on
both; the figures are the medians over rounds of

- wall seconds, CPU seconds (user + system of the process, ``wait4``) and peak resident set;
(``this``, and ``base`` for the ``--against`` tree);
- the paired ratios this / against (wall and CPU), each round's pair divided;
- frames per second net of interpreter start-up: frames / (wall - the wall time of
  ``python -c pass``, measured in the same rounds);

and the result files are compared byte for byte: this tree's against the ``--against`` tree's
(``identical``: false where the tracker's output changed on purpose between the two, e.g. the
output smoothing added after ``fd6b775``), and this tree's default run against one with the
compiled BEV-IoU kernel on from the first pair (``identical_with_kernel``: the accelerator
decision never changes a byte).

Both trees' packages are byte-compiled first (``compileall``, as an installation does), so
neither run compiles modules from source, even where ``PYTHONDONTWRITEBYTECODE`` is set (this
machine's environment sets it: about 70 ms of every run would otherwise be compiling 33 modules).

``--against`` is a git revision of this checkout (default ``fd6b775``, the code when the
fixed-cost issue was filed: the compiled kernel loaded for any batch of 20,000 pairs, BLAS
threads at the library's default), checked out into a temporary worktree; ``--against none``
times this checkout alone.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli

NAME = "process"
SUMMARY = [
    ("`python -m tracker.track`, train split, default model: wall, whole process",
     ("this", "wall_s"), "{:.2f} s"),
    ("the same: frames/s net of interpreter start-up", ("this", "frames_per_s_net"),
     "{:,.0f} frames/s"),
    ("the same, paired wall ratio against the code when issue 24 was filed",
     ("paired", "wall_ratio"), "{:.3f}x"),
    ("the same, paired CPU ratio", ("paired", "cpu_ratio"), "{:.3f}x"),
]


def _run(argv: list[str], cwd: Path) -> dict:
    """Wall, CPU and peak RSS of one child process (``os.wait4``: its own rusage)."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["PYTHONPATH"] = str(cwd)
    start = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} (in {cwd}) failed:\n{err[-2000:]}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_rss_mb": usage.ru_maxrss / 1024}


def _track(tree: Path, data: Path, out: Path, kernel_always: bool = False) -> dict:
    start = ["-c", _KERNEL_ALWAYS] if kernel_always else ["-m", "tracker.track"]
    return _run([sys.executable, *start, "--data", str(data), "--dets",
                 str(data / "detections" / "pointrcnn" / "Car"), "--out", str(out)], tree)


#: ``python -m tracker.track`` with the compiled kernel on every batch (where numba is installed).
_KERNEL_ALWAYS = ("import runpy, sys, tracker.geometry as g; g.KERNEL_MIN_PAIRS = 0; "
                  "sys.argv[0] = 'tracker.track'; runpy.run_module('tracker.track', "
                  "run_name='__main__')")


def _same_files(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.glob("*.txt"))
    return names == sorted(p.name for p in b.glob("*.txt")) and bool(names) and all(
        (a / n).read_bytes() == (b / n).read_bytes() for n in names)


def _frames(data: Path) -> int:
    from tracker.sequence import Sequence

    dets = data / "detections" / "pointrcnn" / "Car"
    return sum(Sequence(data, p.stem, dets).num_frames for p in sorted(dets.glob("*.txt")))


def _median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def measure(args) -> dict:
    data = Path(args.data).resolve()
    frames = _frames(data)
    against = None if args.against.lower() == "none" else args.against
    with tempfile.TemporaryDirectory(prefix="bench-process-") as tmp:
        tmp = Path(tmp)
        trees = {"this": _cli.REPO}
        if against is not None:
            trees["base"] = tmp / "against"
            subprocess.run(["git", "worktree", "add", "--detach", "-q", str(trees["base"]),
                            against], cwd=_cli.REPO, check=True)
        try:
            for tree in trees.values():
                subprocess.run([sys.executable, "-m", "compileall", "-q", "tracker"],
                               cwd=tree, check=True, stdout=subprocess.DEVNULL)
            runs: dict[str, list[dict]] = {k: [] for k in trees}
            startup = []
            identical = True
            for r in range(args.rounds):
                order = list(trees) if r % 2 == 0 else list(trees)[::-1]
                for key in order:
                    out = tmp / f"{key}-{r}"
                    _cli.progress(f"round {r + 1}/{args.rounds}: {key}")
                    runs[key].append(_track(trees[key], data, out))
                startup.append(_run([sys.executable, "-c", "pass"], _cli.REPO)["wall_s"])
                if against is not None:
                    identical &= _same_files(tmp / f"this-{r}", tmp / f"base-{r}")
            _cli.progress("this tree, compiled kernel on every batch")
            _track(trees["this"], data, tmp / "kernel", kernel_always=True)
            with_kernel = _same_files(tmp / "this-0", tmp / "kernel")
        finally:
            if against is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(trees["base"])],
                               cwd=_cli.REPO, check=False)
    python_s = statistics.median(startup)
    figures: dict = {"frames": frames, "rounds": args.rounds, "against": against,
                     "python_startup_s": python_s, "identical_with_kernel": with_kernel}
    for key, rows in runs.items():
        wall = _median(rows, "wall_s")
        figures[key] = {"wall_s": wall, "cpu_s": _median(rows, "cpu_s"),
                        "peak_rss_mb": _median(rows, "peak_rss_mb"),
                        "frames_per_s_net": frames / max(wall - python_s, 1e-9)}
    if against is not None:
        pairs = list(zip(runs["this"], runs["base"], strict=True))
        figures["paired"] = {
            "wall_ratio": statistics.median(a["wall_s"] / b["wall_s"] for a, b in pairs),
            "cpu_ratio": statistics.median(a["cpu_s"] / b["cpu_s"] for a, b in pairs),
            "identical": identical}
    return figures


def table(f: dict) -> list[str]:
    lines = [f"python -m tracker.track, {f['frames']:,} frames, median of {f['rounds']} rounds "
             f"(python -c pass: {f['python_startup_s']:.3f} s)",
             f"{'tree':<10}{'wall s':>9}{'CPU s':>9}{'peak MB':>9}{'frames/s net':>14}"]
    for key in ("this", "base"):
        if key in f:
            r = f[key]
            name = key if key == "this" else f["against"]
            lines.append(f"{name:<10}{r['wall_s']:>9.3f}{r['cpu_s']:>9.3f}"
                         f"{r['peak_rss_mb']:>9.0f}{r['frames_per_s_net']:>14,.0f}")
    lines.append("result files with the compiled kernel on every batch: "
                 f"{'identical' if f.get('identical_with_kernel') else 'DIFFER'}")
    if "paired" in f:
        p = f["paired"]
        lines.append(f"paired this/{f['against']}: wall {p['wall_ratio']:.3f}x, CPU "
                     f"{p['cpu_ratio']:.3f}x; result files "
                     f"{'identical' if p['identical'] else 'DIFFER'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--against", default="fd6b775",
                   help="git revision to pair against ('none': this checkout alone)")
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
