"""Durability with real processes and a real SQLite file: concurrent writers, kill -9 in a burst
of writes, read-only commands that never write."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import REPO, run_cli
from workbench.annotate.store import AnnotationStore

pytestmark = pytest.mark.slow          # real processes, kill -9, concurrent writers

#: A writer process: checks and adds N tags one transaction each (as N `annotate add` or N
#: review-page saves would), printing each uid once its commit returned.
WRITER = r"""
import sys, time
from pathlib import Path
from workbench.annotate.references import DataIndex, check_annotation
from workbench.annotate.records import Annotation
from workbench.annotate.store import AnnotationStore
db, root, gt_id, count, name, start = sys.argv[1:7]
index = DataIndex(root)
while not Path(start).exists():
    time.sleep(0.005)
with AnnotationStore(db) as store:
    for i in range(int(count)):
        a = Annotation(data_root=str(index.root), seq="0000", frame=5, target="gt",
                       gt_id=int(gt_id), tag="other", note=f"{name} {i}")
        check_annotation(index, a)
        store.add([a])
        print(a.uid, flush=True)
"""


def writer(db: Path, root: Path, gt_id: int, count: int, name: str, start: Path):
    return subprocess.Popen([sys.executable, "-c", WRITER, str(db), str(root), str(gt_id),
                             str(count), name, str(start)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_two_processes_writing_at_once_lose_nothing(tmp_path, world_root, refs):
    db, start = tmp_path / "shared.sqlite", tmp_path / "go"      # a fresh file: both create
    procs = [writer(db, world_root, refs["gt"], 300, name, start) for name in ("a", "b")]
    start.touch()
    outputs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err
    acked = [out.split() for out, _ in outputs]
    assert [len(a) for a in acked] == [300, 300]
    with AnnotationStore(db, readonly=True) as store:
        stored = store.query()
    assert sorted(a.uid for a in stored) == sorted(acked[0] + acked[1])
    for name in ("a", "b"):       # each writer's notes all there, in its own commit order
        notes = [a.note for a in stored if a.note.startswith(f"{name} ")]
        assert notes == [f"{name} {i}" for i in range(300)]


def test_kill_9_during_a_burst_keeps_every_acknowledged_tag(tmp_path, world_root, refs):
    db, start = tmp_path / "killed.sqlite", tmp_path / "go"
    start.touch()
    proc = writer(db, world_root, refs["gt"], 100_000, "k", start)
    acked = []
    deadline = time.monotonic() + 120
    while len(acked) < 250 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        acked.append(line.strip())
    os.kill(proc.pid, signal.SIGKILL)          # mid-burst: it was writing as fast as it could
    proc.wait(timeout=30)
    # Printed before the kill: committed too. Read through the same buffered reader as above
    # (communicate() would read the pipe beside it and miss the lines already buffered).
    acked += proc.stdout.read().split()
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL and len(acked) >= 250
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    with AnnotationStore(db) as store:         # opens for writing and keeps working
        stored = {a.uid for a in store.query()}
        assert set(acked) <= stored
        assert len(stored) - len(acked) <= 1    # at most the commit whose ack was not printed


def test_read_only_commands_never_write_the_database(tmp_path, world_root, refs):
    db = tmp_path / "ro.sqlite"
    for args in (["add", "--seq", "0000", "--frame", "5", "--gt", str(refs["gt"]), "--tag",
                  "occlusion"],
                 ["correct", "--seq", "0000", "--frame", "5", "--gt", str(refs["gt"]), "--set",
                  "h=1.8"]):
        assert run_cli("--db", str(db), "--data", str(world_root), *args).returncode == 0
    time.sleep(0.05)          # an mtime written now would differ from the one recorded
    state = (db.read_bytes(), db.stat().st_mtime_ns)
    def commands(out: Path) -> list[list[str]]:
        return [["list"], ["list", "--json", "--seq", "0000"], ["export", "--format", "csv"],
                ["export", "--format", "json", "--out", str(out / "x.json")],
                ["export", "--format", "label_02", "--out", str(out / "labels")],
                ["tags"], ["info"]]

    for command in commands(tmp_path):
        result = run_cli("--db", str(db), "--data", str(world_root), *command)
        assert result.returncode == 0, (command, result.stderr)
        assert (db.read_bytes(), db.stat().st_mtime_ns) == state, command
        wal = db.with_name(db.name + "-wal")
        assert not wal.exists() or wal.stat().st_size == 0, command
    missing = tmp_path / "missing.sqlite"
    for command in commands(tmp_path / "from-missing"):
        assert run_cli("--db", str(missing), "--data", str(world_root), *command
                       ).returncode == 0, command
    assert not missing.exists()


@pytest.mark.parametrize("content", [b"", b"not a database at all" * 100])
def test_a_file_that_is_not_an_annotation_database_is_refused(tmp_path, content):
    path = tmp_path / "other.sqlite"
    if content:
        path.write_bytes(content)
    else:
        con = sqlite3.connect(path)
        con.execute("CREATE TABLE unrelated (x)")
        con.close()
    before = path.read_bytes()
    result = run_cli("--db", str(path), "list")
    assert result.returncode == 2 and str(path) in result.stderr
    assert path.read_bytes() == before
