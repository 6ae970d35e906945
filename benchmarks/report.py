"""The whole report (``python -m workbench.report``): wall time, peak memory, and its figures.

    python -m benchmarks.report [--data ../shared/kitti] [--seqs 0000,0002] [--skip-sample]
        [--skip-kitti] [--fleet 10,100,1000 [--fleet-batch 100]] [--json | --out FILE]

Two cases: the 3 sequences of the simulated sample (LIDAR, images: lighting and image crops)
and the KITTI train split (PointRCNN Car detections only: BEV sketches; ``--seqs`` for fewer
sequences). Each report runs in a fresh interpreter (imports, tracking, analysis, figures and
page all counted), once with blame and once with ``--no-blame``. Per case: wall time, peak
RSS, the stages' times from metrics.json (the blame re-solves apart), and what the report
found: MOTA, HOTA (2D and 3D), the oracle MOTAs, the error events and their blame.

``--fleet M1,M2,...``: the report as a map-reduce (:mod:`workbench.report.partial`) over M
sequences, the train sequences with detections replicated under new names in a temporary data
root (symlinks and a seqmap). The map step (``--write-partials``) runs once over the 10 in a
fresh interpreter (wall, peak RSS, per sequence); the M partials are those 10 renamed in turn
(the same content under each name); the reduce step (``--partials``: merge, figures, gallery,
page) runs over M in a fresh interpreter: its wall time and peak RSS, which grow with the error
rows the page lists, not with the analyses (45-60 MB each before). The whole local report (map
and reduce in one process) is measured over the 10. ``--fleet-batch M``: the same M sequences
through ``python -m workbench.batch --do track,evaluate,report --executor ray`` (2 workers):
report partials in the Ray tasks, the merge on the driver.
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
from benchmarks._timing import load_average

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
    ("fleet: map step per sequence (its task)", ("fleet", "map", "s_per_sequence"), "{:.2f} s"),
    ("fleet: reduce over 100 sequences: wall time", ("fleet", "reduce", "100", "wall_s"),
     "{:.1f} s"),
    ("fleet: reduce over 100 sequences: peak RSS", ("fleet", "reduce", "100", "peak_rss_mb"),
     "{:.0f} MB"),
    ("fleet: reduce over 1,000 sequences: wall time", ("fleet", "reduce", "1000", "wall_s"),
     "{:.1f} s"),
    ("fleet: reduce over 1,000 sequences: peak RSS", ("fleet", "reduce", "1000", "peak_rss_mb"),
     "{:.0f} MB"),
    ("fleet: reduce over 1,000 sequences: page size", ("fleet", "reduce", "1000", "page_mb"),
     "{:.1f} MB"),
    ("fleet: 100,000 sequences on 64 workers, report included (extrapolated)",
     ("fleet", "extrapolated", "rows", "100000 sequences, 64 workers", "wall_s"),
     "{:,.0f} s"),
]

# Runs the command in-process and prints its own peak RSS (kB) as the last line: VmHWM of
# /proc/self/status, not ru_maxrss, which a child started by a large process inherits (a child
# of the 600 MB scale benchmark reported 600 MB whatever it did); ru_maxrss without /proc.
_CHILD = ("import resource, sys; from workbench.report.cli import main; code = main(sys.argv[1:]);"
          " hwm = [line.split()[1] for line in open('/proc/self/status') if "
          "line.startswith('VmHWM')] if sys.platform == 'linux' else []; "
          "print('maxrss_kb', hwm[0] if hwm else "
          "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(code)")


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


def replicate(source: Path, dets: Path, root: Path, names: list[str], count: int
              ) -> list[str]:
    """A data root of ``count`` sequences ``0000``.. (each one of ``names`` in turn: its label,
    calib, oxts and detection files linked), with a seqmap of their lengths; the names."""
    from tracker.sequence import Sequence

    lengths = {n: Sequence(source, n, dets).num_frames for n in names}
    out_dets = root / "detections" / "pointrcnn" / "Car"
    out_dets.mkdir(parents=True)
    made, seqmap = [], []
    for i in range(count):
        base, name = names[i % len(names)], f"{i:04d}"
        for sub, suffix in (("label_02", ".txt"), ("calib", ".txt"), ("oxts", ".txt")):
            src = source / "training" / sub / f"{base}{suffix}"
            if src.is_file():
                (root / "training" / sub).mkdir(parents=True, exist_ok=True)
                (root / "training" / sub / f"{name}{suffix}").symlink_to(src)
        (out_dets / f"{name}.txt").symlink_to(dets / f"{base}.txt")
        seqmap.append(f"{name} empty 000000 {lengths[base]:06d}")
        made.append(name)
    (root / "training" / "seqmap.txt").write_text("\n".join(seqmap) + "\n")
    return made


def renamed_partials(source: Path, base: list[str], folder: Path, count: int) -> None:
    """``count`` partials ``0000``.. in ``folder``: those of ``base`` in turn, renamed (the
    sequence's name in its rows and event ids)."""
    from dataclasses import replace

    import numpy as np

    from workbench.report.partial_files import read_partial, write_partial

    parts = {n: read_partial(source, n) for n in base}
    for i in range(count):
        p, name = parts[base[i % len(base)]], f"{i:04d}"
        e = p.errors
        ids = np.array([f"{name}:{i.partition(':')[2]}" for i in e.event_id.tolist()],
                       dtype=str).reshape(len(e))
        errors = replace(e, records=replace(e.records, sequence=np.full(len(e), name)),
                         event_id=ids)
        fragile = p.decisions.fragile if p.decisions is not None else None
        decisions = None if p.decisions is None else replace(
            p.decisions, fragile=replace(fragile, sequence=np.full(len(fragile), name)))
        write_partial(folder, replace(p, name=name, errors=errors, decisions=decisions))


def fleet_batch(root: Path, names: list[str], out: Path, workers: int) -> dict:
    """``python -m workbench.batch --do track,report --executor ray`` over ``names`` of the
    replicated root: its wall time, the mean task time per step, the merge on the driver and
    the peak RSS of the driver's report and of the workers (from its summary.json)."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "workbench.batch", "--data", str(root),
                           "--dets", str(root / "detections" / "pointrcnn" / "Car"),
                           "--seqs", ",".join(names), "--do", "track,evaluate,report",
                           "--executor", "ray", "--workers", str(workers), "--out", str(out)],
                          cwd=_cli.REPO, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"batch failed ({proc.returncode}): {proc.stderr[-2000:]}")
    info = json.loads((out / "summary.json").read_text())
    steps: dict[str, list[float]] = {}
    for row in info["sequences"]:
        for step, r in row["steps"].items():
            steps.setdefault(step, []).append(r["seconds"])
    return {"sequences": len(names), "workers": workers, "wall_s": wall,
            "task_s": {k: sum(v) / len(v) for k, v in steps.items()},
            "report_merge_s": info["timings_s"].get("report"),
            "report_status": info["report"]["status"],
            "agrees_with_batch": info["report"].get("agrees_with_batch"),
            "peak_rss_mb_per_worker": max(info["peak_rss_mb_per_worker"].values(), default=0.0)}


def fleet(data: Path, counts: list[int], tmp: Path, batch: int = 0) -> dict:
    """The map-reduce report over ``counts`` sequences (module docstring)."""
    dets = data / "detections" / "pointrcnn" / "Car"
    base = sorted(p.stem for p in dets.glob("*.txt")
                  if (data / "training" / "label_02" / p.name).is_file())
    root = tmp / "fleet_data"
    names = replicate(data, dets, root, base, max(counts))
    first = names[:len(base)]
    _cli.progress(f"fleet: the map step over {len(first)} sequences")
    partials = tmp / "partials_map"
    load_before = load_average()
    wall, rss, _ = _run_child(["--data", str(root), "--seqs", ",".join(first),
                               "--write-partials", str(partials)])
    out = {"base_sequences": base, "load_before": load_before,
           "map": {"sequences": len(first), "wall_s": wall, "peak_rss_mb": rss,
                   "s_per_sequence": wall / len(first),
                   "partial_kb_per_sequence": sum(f.stat().st_size for f in partials.iterdir())
                   / 1024 / len(first)}}
    _cli.progress(f"fleet: the whole local report over {len(first)} sequences")
    wall, rss, _ = run_report(["--data", str(root), "--seqs", ",".join(first)], tmp / "local")
    out["local"] = {"sequences": len(first), "wall_s": wall, "peak_rss_mb": rss}
    out["reduce"] = {}
    for m in counts:
        folder = tmp / f"partials_{m}"
        renamed_partials(partials, first, folder, m)
        _cli.progress(f"fleet: the reduce step over {m} sequences")
        wall, rss, metrics = run_report(["--data", str(root), "--seqs", ",".join(names[:m]),
                                         "--partials", str(folder)], tmp / f"report_{m}")
        out["reduce"][str(m)] = {"wall_s": wall, "peak_rss_mb": rss,
                                 "events": sum(metrics["errors"].values()),
                                 "stages_s": metrics["timings_s"],
                                 "page_mb": (tmp / f"report_{m}" / "index.html").stat().st_size
                                 / 2**20}
    out["extrapolated"] = extrapolate(out)
    if batch:
        _cli.progress(f"fleet: workbench.batch --do track,report on Ray over {batch} sequences")
        out["batch"] = fleet_batch(root, names[:batch], tmp / "batch", workers=2)
    return out


def extrapolate(f: dict) -> dict:
    """The report over M sequences on N workers from the measured costs: the map step's time
    per sequence in the tasks, the reduce step's fixed part and its growth per sequence (the
    line through its two largest measured counts), on the driver:
    ``wall = M x map / N + reduce(M)``; its peak RSS the same way."""
    counts = sorted(int(m) for m in f["reduce"])
    if len(counts) < 2:
        return {}
    a, b = (f["reduce"][str(m)] for m in counts[-2:])
    span = counts[-1] - counts[-2]
    slope_s, slope_mb = (b["wall_s"] - a["wall_s"]) / span, \
        (b["peak_rss_mb"] - a["peak_rss_mb"]) / span
    fixed_s, fixed_mb = a["wall_s"] - slope_s * counts[-2], \
        a["peak_rss_mb"] - slope_mb * counts[-2]
    rows = {}
    for m in (1000, 100_000):
        for n in (1, 16, 64, 256):
            reduce_s = fixed_s + slope_s * m
            rows[f"{m} sequences, {n} workers"] = {
                "sequences": m, "workers": n, "map_s": m * f["map"]["s_per_sequence"] / n,
                "reduce_s": reduce_s, "wall_s": m * f["map"]["s_per_sequence"] / n + reduce_s,
                "driver_peak_rss_mb": fixed_mb + slope_mb * m}
    return {"reduce_s_per_sequence": slope_s, "reduce_fixed_s": fixed_s,
            "reduce_mb_per_sequence": slope_mb, "reduce_fixed_mb": fixed_mb, "rows": rows}


def _run_child(args: list[str]) -> tuple[float, float, str]:
    """(wall s, peak RSS MB, stdout) of the report command run with ``args``."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, *args], cwd=_cli.REPO,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"report failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall, float(proc.stdout.strip().splitlines()[-1].split()[1]) / 1024, proc.stdout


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
    out = {"cases": cases}
    if args.fleet:
        with tempfile.TemporaryDirectory() as tmp:
            out["fleet"] = fleet(args.data, [int(m) for m in args.fleet.split(",")], Path(tmp),
                                 args.fleet_batch)
    return out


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
    if "fleet" in f:
        g = f["fleet"]
        m, loc = g["map"], g["local"]
        lines += [f"fleet (the train sequences replicated; load before {g['load_before']}):",
                  f"  map step: {m['sequences']} sequences in {m['wall_s']:.1f} s "
                  f"({m['s_per_sequence']:.2f} s each), peak RSS {m['peak_rss_mb']:.0f} MB, "
                  f"partials {m['partial_kb_per_sequence']:.0f} kB per sequence",
                  f"  whole local report over {loc['sequences']}: {loc['wall_s']:.1f} s, peak "
                  f"RSS {loc['peak_rss_mb']:.0f} MB"]
        for count, r in g["reduce"].items():
            lines.append(f"  reduce step over {count:>5} sequences: {r['wall_s']:7.1f} s wall, "
                         f"peak RSS {r['peak_rss_mb']:5.0f} MB, {r['events']} error events, "
                         f"page {r['page_mb']:.1f} MB (matching "
                         f"{r['stages_s'].get('matching', 0):.1f} s)")
        if "batch" in g:
            bt = g["batch"]
            tasks = ", ".join(f"{k} {v:.2f} s" for k, v in bt["task_s"].items())
            lines.append(f"  workbench.batch --do track,evaluate,report on Ray, {bt['workers']} "
                         f"workers, {bt['sequences']} sequences: {bt['wall_s']:.1f} s wall "
                         f"(mean task: {tasks}; merge and page on the driver "
                         f"{bt['report_merge_s']:.1f} s; report {bt['report_status']}, MOTA "
                         f"agrees: {bt['agrees_with_batch']}; worker peak RSS "
                         f"{bt['peak_rss_mb_per_worker']:.0f} MB)")
        x = g.get("extrapolated")
        if x:
            lines.append(f"  extrapolated (reduce: {x['reduce_fixed_s']:.1f} s + "
                         f"{1000 * x['reduce_s_per_sequence']:.0f} ms and "
                         f"{x['reduce_mb_per_sequence']:.2f} MB per sequence; map "
                         f"{m['s_per_sequence']:.2f} s per sequence in the tasks):")
            for r in x["rows"].values():
                lines.append(f"    {r['sequences']:>7} sequences on {r['workers']:>3} workers: "
                             f"{r['wall_s'] / 3600:7.2f} h (map {r['map_s'] / 3600:.2f} h, "
                             f"reduce {r['reduce_s'] / 3600:.2f} h), driver peak RSS "
                             f"{r['driver_peak_rss_mb'] / 1024:.1f} GB")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--seqs", default=None, help="train-split sequences (default: all labelled)")
    p.add_argument("--skip-sample", action="store_true")
    p.add_argument("--skip-kitti", action="store_true")
    p.add_argument("--fleet", default=None, metavar="M1,M2",
                   help="the map-reduce report over M replicated sequences (e.g. 10,100,1000)")
    p.add_argument("--fleet-batch", type=int, default=0, metavar="M",
                   help="with --fleet: also workbench.batch --do track,evaluate,report on Ray "
                        "(2 workers) over M of them")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
