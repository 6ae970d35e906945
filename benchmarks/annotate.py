"""The annotation store under two concurrent writers, and ``list`` over 100,000 tags.

    python -m benchmarks.annotate [--data ../shared/kitti] [--tags 10000] [--list-tags 100000]
        [--batch 1] [--json | --out FILE]

1. ``--tags`` tags added from 2 processes at once (half each) to a fresh database, every tag
   checked against the data (:func:`workbench.annotate.references.check_annotation`) and
   committed in its own transaction (``--batch 1``: as that many ``annotate add`` or
   review-page saves would; WAL, ``synchronous=FULL``, so each commit is an fsync). Prints the
   wall time from the start signal to the last commit and tags per second, and checks that
   every tag is there.
2. ``list`` over ``--list-tags`` tags (inserted in one transaction, not timed): the wall time
   of ``python -m workbench.annotate list`` (a fresh process, imports included, output to
   /dev/null), of ``list --json`` and of ``list --tag occlusion`` (best of 3 each), and of the
   query alone in this process. Goal: under 1 s.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _cli

NAME = "annotate"
SUMMARY = [
    ("10,000 tags from 2 processes at once, one transaction each", ("writers", "wall_s"),
     "{:.1f} s"),
    ("the same, tags per second", ("writers", "tags_per_s"), "{:,.0f}"),
    ("`annotate list` over 100,000 tags (fresh process)", ("list", "list", "wall_s"),
     "{:.2f} s"),
    ("`annotate list --json` over 100,000 tags", ("list", "list --json", "wall_s"), "{:.2f} s"),
]

WRITER = r"""
import sys, time
from pathlib import Path
from workbench.annotate.references import DataIndex, check_annotation
from workbench.annotate.store import Annotation, AnnotationStore
db, root, seq, frame, gt_id, count, batch, name, start = sys.argv[1:10]
index = DataIndex(root)
tags = ["occlusion", "truncation", "distance", "other"]
annotations = [Annotation(data_root=str(index.root), seq=seq, frame=int(frame), target="gt",
                          gt_id=int(gt_id), tag=tags[i % 4], note=f"{name} {i}")
               for i in range(int(count))]
with AnnotationStore(db) as store:
    while not Path(start).exists():
        time.sleep(0.001)
    for i in range(0, len(annotations), int(batch)):
        chunk = annotations[i:i + int(batch)]
        for a in chunk:
            check_annotation(index, a)
        store.add(chunk)
print(time.time())
"""


def a_reference(root: Path) -> tuple[str, int, int]:
    from tracker.sequence import Sequence, list_sequences

    for seq in list_sequences(root):
        gt = Sequence(root, seq).gt
        gt = gt[~gt.is_dontcare]
        if len(gt):
            return seq, int(gt.frame[0]), int(gt.track_id[0])
    raise SystemExit(f"{root}: no labelled object to tag")


def bench_writers(root: Path, folder: Path, n: int, batch: int) -> dict:
    from workbench.annotate.store import AnnotationStore

    seq, frame, gt_id = a_reference(root)
    db, start = folder / "writers.sqlite", folder / "go"
    AnnotationStore(db).close()                 # the file exists before the clock starts
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(db), str(root), seq,
                               str(frame), str(gt_id), str(n // 2), str(batch), name,
                               str(start)], cwd=_cli.REPO, stdout=subprocess.PIPE, text=True)
             for name in ("a", "b")]
    time.sleep(3.0)                             # both imported and connected
    t0 = time.time()
    start.touch()
    ends = [float(p.communicate()[0]) for p in procs]
    wall = max(ends) - t0
    with AnnotationStore(db, readonly=True) as store:
        stored = store.count()
    assert stored == n // 2 * 2, stored
    return {"tags": stored, "processes": 2, "per_transaction": batch, "wall_s": wall,
            "tags_per_s": stored / wall}


def bench_list(root: Path, folder: Path, n: int) -> tuple[dict, float]:
    from workbench.annotate.store import Annotation, AnnotationStore

    seq, frame, gt_id = a_reference(root)
    db = folder / "list.sqlite"
    tags = ["occlusion", "truncation", "distance", "lighting", "association", "other"]
    with AnnotationStore(db) as store:
        store.add(Annotation(data_root=str(root.resolve()), seq=seq, frame=frame, target="gt",
                             gt_id=gt_id, tag=tags[i % len(tags)], note=f"note number {i}",
                             source="human" if i % 3 else "auto") for i in range(n))
    out = {}
    for args in (["list"], ["list", "--json"], ["list", "--tag", "occlusion"]):
        best, best_cpu = float("inf"), float("inf")
        for _ in range(3):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "workbench.annotate", "--db", str(db), *args],
                           cwd=_cli.REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           check=True)
            best = min(best, time.perf_counter() - t0)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            best_cpu = min(best_cpu, after.ru_utime - before.ru_utime
                           + after.ru_stime - before.ru_stime)
        out[" ".join(args)] = {"wall_s": best, "cpu_s": best_cpu}
    with AnnotationStore(db, readonly=True) as store:
        t0 = time.perf_counter()
        store.query()
        query_s = time.perf_counter() - t0
    return out, query_s


def measure(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-annotate-") as tmp:
        _cli.progress(f"{args.tags} tags from 2 processes")
        writers = bench_writers(args.data, Path(tmp), args.tags, args.batch)
        _cli.progress(f"list over {args.list_tags} tags")
        listing, query_s = bench_list(args.data, Path(tmp), args.list_tags)
    return {"writers": writers, "list_tags": args.list_tags, "list": listing,
            "query_s": query_s}


def table(f: dict) -> list[str]:
    w = f["writers"]
    lines = [f"{w['tags']} tags from 2 processes, {w['per_transaction']} per transaction: "
             f"{w['wall_s']:.2f} s wall, {w['tags_per_s']:.0f} tags/s (all present)"]
    lines += [f"`annotate {args}` over {f['list_tags']} tags: {r['wall_s']:.2f} s wall, "
              f"{r['cpu_s']:.2f} s CPU (fresh process, imports included, best of 3)"
              for args, r in f["list"].items()]
    lines.append(f"query of all {f['list_tags']} annotations in-process: {f['query_s']:.3f} s")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = _cli.parser(NAME, __doc__)
    p.add_argument("--data", type=Path, default=_cli.KITTI)
    p.add_argument("--tags", type=int, default=10_000)
    p.add_argument("--list-tags", type=int, default=100_000)
    p.add_argument("--batch", type=int, default=1, help="tags per transaction")
    args = p.parse_args(argv)
    return _cli.run(NAME, argv, args, measure, table)


if __name__ == "__main__":
    sys.exit(main())
