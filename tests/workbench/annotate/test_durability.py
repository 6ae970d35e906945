"""Durability with real processes and a real SQLite file: concurrent writers, kill -9 in a burst
of writes, a migration from the previous schema, read-only commands that never write."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import REPO, run_cli
from workbench.annotate.store import SCHEMA_VERSION, UID, AnnotationStore

pytestmark = pytest.mark.slow          # real processes, kill -9, concurrent writers

#: A writer process: checks and adds N tags one transaction each (as N `annotate add` or N
#: review-page saves would), printing each uid once its commit returned.
WRITER = r"""
import sys, time
from pathlib import Path
from workbench.annotate.references import DataIndex, check_annotation
from workbench.annotate.store import Annotation, AnnotationStore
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


#: Version 1 of the schema, frozen as it shipped (the migration must bring such files along).
V1_DDL = """
CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied_utc TEXT NOT NULL);
CREATE TABLE tags (name TEXT PRIMARY KEY, description TEXT NOT NULL,
                   builtin INTEGER NOT NULL DEFAULT 0);
CREATE TABLE annotations (
    id INTEGER PRIMARY KEY AUTOINCREMENT, data_root TEXT NOT NULL, seq TEXT NOT NULL,
    frame INTEGER NOT NULL CHECK (frame >= 0),
    frame_stop INTEGER CHECK (frame_stop IS NULL OR frame_stop > frame),
    target TEXT NOT NULL CHECK (target IN ('track', 'det', 'link', 'gt', 'frames', 'event')),
    track_id INTEGER, det INTEGER, link_src_frame INTEGER, link_src INTEGER, link_dst INTEGER,
    gt_id INTEGER, event_id TEXT, tag TEXT NOT NULL REFERENCES tags(name),
    note TEXT NOT NULL DEFAULT '', source TEXT NOT NULL CHECK (source IN ('auto', 'human')),
    author TEXT NOT NULL, created_utc TEXT NOT NULL, updated_utc TEXT NOT NULL,
    results TEXT, model TEXT);
CREATE INDEX annotations_seq_frame ON annotations(seq, frame);
"""


def make_v1(path: Path, root: Path, gt_id: int) -> None:
    con = sqlite3.connect(path)
    con.execute("PRAGMA journal_mode = WAL")
    con.executescript(V1_DDL)
    con.execute("INSERT INTO schema_version VALUES (1, '2026-01-02T03:04:05.000Z')")
    con.executemany("INSERT INTO tags VALUES (?, ?, 1)",
                    [("occlusion", "hidden"), ("distance", "far"), ("other", "other")])
    rows = [(str(root), "0000", 5, None, "gt", gt_id, "occlusion", "first", "human", "ana"),
            (str(root), "0000", 3, 9, "frames", None, "distance", "", "human", "ben"),
            (str(root), "0001", 2, None, "event", None, "other", "auto note", "auto", "ana")]
    for root_, seq, frame, stop, target, gt, tag, note, source, author in rows:
        con.execute("INSERT INTO annotations (data_root, seq, frame, frame_stop, target, gt_id, "
                    "event_id, tag, note, source, author, created_utc, updated_utc) VALUES "
                    "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, '2026-01-02T03:04:05.000Z', "
                    "'2026-01-02T03:04:05.000Z')",
                    (root_, seq, frame, stop, target, gt,
                     "0001:2:FN:1:-1" if target == "event" else None, tag, note, source, author))
    con.commit()
    con.close()


def test_migration_from_the_previous_schema_version(tmp_path, world_root, refs):
    db = tmp_path / "v1.sqlite"
    make_v1(db, world_root, refs["gt"])
    before = (db.read_bytes(), db.stat().st_mtime_ns)
    # Reading an old file works through an in-memory upgrade and leaves the file as it was.
    result = run_cli("--db", str(db), "list", "--json")
    assert result.returncode == 0, result.stderr
    assert "first" in [row["note"] for row in json.loads(result.stdout)]
    assert (db.read_bytes(), db.stat().st_mtime_ns) == before
    with AnnotationStore(db) as store:               # the first write opening migrates
        assert store.file_version == SCHEMA_VERSION
        assert [v for v, _ in store.schema_history()] == [1, 2]
        assert store.schema_history()[0][1] == "2026-01-02T03:04:05.000Z"
        rows = store.query()
        assert [(a.seq, a.frame, a.frame_stop, a.target, a.tag, a.note, a.author, a.source)
                for a in rows] == [
            ("0000", 3, 9, "frames", "distance", "", "ben", "human"),
            ("0000", 5, None, "gt", "occlusion", "first", "ana", "human"),
            ("0001", 2, None, "event", "other", "auto note", "ana", "auto")]
        assert all(UID.match(a.uid) for a in rows) and len({a.uid for a in rows}) == 3
        assert all(a.correction is None and a.dets is None for a in rows)
        # The v1 vocabulary rows stay; the built-in tags of v1 are all there.
        assert {"occlusion", "distance", "other"} <= store.tag_names()
    # The migrated file takes what version 2 added: a label correction.
    result = run_cli("--db", str(db), "--data", str(world_root), "correct", "--seq", "0000",
                     "--frame", "5", "--gt", str(refs["gt"]), "--set", "h=1.8",
                     "--tag", "other")
    assert result.returncode == 0, result.stderr
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert con.execute("PRAGMA foreign_key_check").fetchall() == []
    con.close()


def test_read_only_commands_never_write_the_database(tmp_path, world_root, refs):
    db = tmp_path / "ro.sqlite"
    for args in (["add", "--seq", "0000", "--frame", "5", "--gt", str(refs["gt"]), "--tag",
                  "occlusion"],
                 ["correct", "--seq", "0000", "--frame", "5", "--gt", str(refs["gt"]), "--set",
                  "h=1.8"]):
        assert run_cli("--db", str(db), "--data", str(world_root), *args).returncode == 0
    time.sleep(0.05)          # an mtime written now would differ from the one recorded
    state = (db.read_bytes(), db.stat().st_mtime_ns)
    commands = [["list"], ["list", "--json", "--seq", "0000"], ["export", "--format", "csv"],
                ["export", "--format", "json", "--out", str(tmp_path / "x.json")],
                ["export", "--format", "label_02", "--out", str(tmp_path / "labels")],
                ["tags"], ["info"]]
    for command in commands:
        result = run_cli("--db", str(db), "--data", str(world_root), *command)
        assert result.returncode == 0, (command, result.stderr)
        assert (db.read_bytes(), db.stat().st_mtime_ns) == state, command
        wal = db.with_name(db.name + "-wal")
        assert not wal.exists() or wal.stat().st_size == 0, command
    missing = tmp_path / "missing.sqlite"
    for command in commands:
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
