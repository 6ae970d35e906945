"""The store on real SQLite files that went wrong (workbench.annotate.store and .schema): damaged
pages, a full disk, a database the user may not write. Each is exit 2 with one line naming the
file, and nothing saved before is lost."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import (
    REPO,
    make_read_only,
    one_error_line,
    refused,
    request,
    run_cli,
    start_server,
    stop_server,
)
from tracker.errors import DataError
from workbench.annotate.records import Annotation
from workbench.annotate.store import AnnotationStore


def many(root: Path, gt_id: int, n: int, note: str = "") -> list[Annotation]:
    return [Annotation(data_root=str(root.resolve()), seq="0000", frame=5, target="gt",
                       gt_id=gt_id, tag="other", note=f"{note}{i}") for i in range(n)]


# --------------------------------------------------------------------------- damaged pages
@pytest.fixture(scope="module")
def garbled(world_root, refs, tmp_path_factory) -> Path:
    """A database whose first page (the schema) is intact and whose table pages are not: it
    opens, and the damage shows only when a query reads the annotations."""
    path = tmp_path_factory.mktemp("garbled") / "garbled.sqlite"
    with AnnotationStore(path) as store:
        store.add(many(world_root, refs["gt"], 2000, "x" * 100))
    con = sqlite3.connect(path)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    pages = con.execute("PRAGMA page_count").fetchone()[0]
    con.close()
    with path.open("r+b") as f:              # every page but the first three: garbage
        f.seek(3 * 4096)
        f.write(bytes(range(256)) * 16 * (pages - 3))
    return path


@pytest.mark.parametrize("command", [["list"], ["list", "--json"], ["export", "--format", "csv"],
                                     ["info"], ["tags", "--add", "new", "--description", "x"]])
def test_a_database_with_garbled_pages_is_exit_2_naming_the_file(capsys, garbled, command):
    # `list` in a real process; the others in this one (main returns the process's code).
    line = one_error_line(run_cli("--db", str(garbled), *command)) if command == ["list"] \
        else refused(capsys, "--db", garbled, *command)
    assert str(garbled) in line and "malformed" in line


def test_the_store_raises_data_error_for_garbled_pages_to_every_reader(garbled, world_root):
    """The report (tags_by_event) and the replay (log_annotations_from_db) read through the
    store: they get the DataError (exit 2 from their commands) instead of sqlite3's error."""
    from workbench.annotate.summary import tags_by_event

    with pytest.raises(DataError, match=f"{garbled}: not a usable annotation database"):
        tags_by_event(garbled, ["0000:5:FN:3:-1"], data_root=world_root)


@pytest.mark.slow
@pytest.mark.parametrize("module", ["workbench.report", "workbench.replay"])
def test_the_report_and_the_replay_exit_2_on_a_garbled_database(garbled, world_root, tmp_path,
                                                               module):
    out = tmp_path / "out"
    args = (["--out", str(out)] if module == "workbench.report"
            else ["--seq", "0000", "--save", str(tmp_path / "r.rrd")])
    result = subprocess.run([sys.executable, "-m", module, "--data", str(world_root), "--db",
                             str(garbled), *args], cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 2, result.stderr[-2000:]
    assert f"error: {garbled}: not a usable annotation database" in result.stderr
    assert "Traceback" not in result.stderr


# ------------------------------------------------------------------------------ disk full
def test_sqlite_full_rolls_back_names_the_disk_and_keeps_what_was_saved(tmp_path, world_root,
                                                                         refs):
    """SQLITE_FULL for real: the connection's page limit is the disk (PRAGMA max_page_count),
    reached in the middle of a transaction of 3,000 rows."""
    db = tmp_path / "full.sqlite"
    with AnnotationStore(db) as store:
        saved = store.add(many(world_root, refs["gt"], 20, "saved "))
        pages = store.con.execute("PRAGMA page_count").fetchone()[0]
        store.con.execute(f"PRAGMA max_page_count = {pages + 3}")
        with pytest.raises(DataError) as caught:
            store.add(many(world_root, refs["gt"], 3000, "y" * 200))
        message = str(caught.value)
        assert message.startswith(f"{db}: the disk is full") and "rolled back" in message
        assert "cannot rollback" not in message
        assert not store.con.in_transaction
        assert [a.uid for a in store.query()] == [a.uid for a in saved]
        store.add(many(world_root, refs["gt"], 1, "after "))       # and it still writes
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()


#: Runs in a new user and mount namespace: a 320 KiB tmpfs, the database copied onto it, then
#: `annotate import` of a file far larger than the space left (a real ENOSPC).
TMPFS_SCRIPT = textwrap.dedent("""
    import json, shutil, subprocess, sys
    db, big, mount = sys.argv[1:4]
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=320k", "tmpfs", mount], check=True)
    shutil.copyfile(db, mount + "/a.sqlite")
    run = lambda *a: subprocess.run([sys.executable, "-m", "workbench.annotate", "--db",
                                     mount + "/a.sqlite", *a], capture_output=True, text=True)
    imported = run("import", big)
    listed = run("list", "--json")
    print(json.dumps({"rc": imported.returncode, "err": imported.stderr,
                      "listed": listed.stdout, "list_rc": listed.returncode}))
""")


def test_disk_full_during_import_says_so_and_loses_nothing(tmp_path, world_root, refs):
    if shutil.which("unshare") is None or subprocess.run(
            ["unshare", "-rm", "true"], capture_output=True).returncode != 0:
        pytest.skip("no user namespaces here (unshare -rm): no private tmpfs to fill")
    db = tmp_path / "a.sqlite"
    with AnnotationStore(db) as store:
        saved = {a.uid for a in store.add(many(world_root, refs["gt"], 5, "saved "))}
    rows = [{**a.as_dict(), "id": None, "uid": uuid.uuid4().hex, "created_utc":
             "2026-01-02T03:04:05.000Z"} for a in many(world_root, refs["gt"], 4000, "z" * 300)]
    for row in rows:
        row.pop("id")
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"annotations": rows}))
    mount = tmp_path / "small-disk"
    mount.mkdir()
    result = subprocess.run(["unshare", "-rm", sys.executable, "-c", TMPFS_SCRIPT, str(db),
                             str(big), str(mount)], cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    outcome = json.loads(result.stdout)
    lines = outcome["err"].strip().splitlines()
    assert outcome["rc"] == 2 and len(lines) == 1, outcome["err"]
    assert lines[0].startswith(f"error: {mount}/a.sqlite: the disk is full"), lines[0]
    assert "cannot rollback" not in lines[0]
    assert outcome["list_rc"] == 0
    assert {row["uid"] for row in json.loads(outcome["listed"])} == saved


# -------------------------------------------------------------------- a read-only database
@pytest.fixture
def read_only_db(tmp_path, world_root, refs) -> Path:
    """A database of 3 tags in a folder the test's reader may not write (mode 444 in 555),
    closed cleanly (no -wal/-shm beside it): a colleague's, shared read-only."""
    db = tmp_path / "shared" / "theirs.sqlite"
    with AnnotationStore(db) as store:
        store.add(many(world_root, refs["gt"], 3, "theirs "))
    assert sorted(p.name for p in db.parent.iterdir()) == ["theirs.sqlite"]
    make_read_only(db)
    return db


def test_a_read_only_database_can_be_listed_exported_and_counted(read_only_db, tmp_path,
                                                                  world_root):
    before = read_only_db.read_bytes()
    listed = run_cli("--db", str(read_only_db), "list", "--json", reader=True)
    assert listed.returncode == 0, listed.stderr
    assert [a["note"] for a in json.loads(listed.stdout)] == ["theirs 0", "theirs 1", "theirs 2"]
    table = run_cli("--db", str(read_only_db), "list", reader=True)
    assert table.returncode == 0 and "3 annotations" in table.stderr, table.stderr
    out = tmp_path / "mine.csv"
    exported = run_cli("--db", str(read_only_db), "export", "--format", "csv", "--out", str(out),
                       reader=True)
    assert exported.returncode == 0, exported.stderr
    assert out.read_text().count("theirs ") == 3
    for command in (["info"], ["tags"]):
        result = run_cli("--db", str(read_only_db), *command, reader=True)
        assert result.returncode == 0, (command, result.stderr)
    # Writing says why it cannot, in one line, and changes nothing.
    line = one_error_line(run_cli("--db", str(read_only_db), "--data", str(world_root), "tags",
                                  "--add", "mine", "--description", "x", reader=True))
    assert "read-only" in line and str(read_only_db) in line
    assert read_only_db.read_bytes() == before
    assert sorted(p.name for p in read_only_db.parent.iterdir()) == ["theirs.sqlite"]


def test_the_review_page_shows_a_read_only_database(read_only_db, report):
    proc, url = start_server(report, read_only_db, reader=True)
    try:
        status, state = request(url, "GET", "/_review/api/state")
        assert status == 200 and state["database"] == str(read_only_db)
        assert "occlusion" in {t["name"] for t in state["vocabulary"]}
        status, _ = request(url, "GET", "/")
        assert status == 200
        event = next(iter(state["events"]))
        status, payload = request(url, "POST", "/_review/api/tags",
                                  {"event_id": event, "tag": "other"})
        assert status == 400 and "read-only" in payload["error"]
    finally:
        _, err = stop_server(proc)
    assert "Traceback" not in err and "internal error" not in err


# ---------------------------------------------------------------------------- identifiers
def test_an_id_beyond_64_bits_is_no_annotation(tmp_path, world_root, refs):
    db = tmp_path / "ids.sqlite"
    with AnnotationStore(db) as store:
        store.add(many(world_root, refs["gt"], 1))
        assert store.get(10**40) is None and store.get(-2**70) is None
        with pytest.raises(DataError, match="no annotation with id 1" + "0" * 39):
            store.remove([10**40])
    line = one_error_line(run_cli("--db", str(db), "remove", "1" + "0" * 39))
    assert "no annotation with id" in line
