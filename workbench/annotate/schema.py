"""The annotation database file: its layout, how it is opened, and what SQLite's errors mean.

Layout (version :data:`SCHEMA_VERSION`; ``schema_version`` records when it was created)::

    schema_version(version INTEGER PRIMARY KEY, applied_utc TEXT)
    tags(name TEXT PRIMARY KEY, description TEXT, builtin INTEGER)      -- the vocabulary
    annotations(
        id INTEGER PRIMARY KEY AUTOINCREMENT,   -- local to this file (``remove ID``)
        uid TEXT UNIQUE NOT NULL,               -- 32 hex digits, the identity across files
        data_root TEXT, seq TEXT, frame INTEGER,
        frame_stop INTEGER NULL,                -- exclusive end of a frame range, else NULL
        target TEXT,                            -- track | det | link | gt | frames | event
        track_id, det, link_src_frame, link_src, link_dst, gt_id INTEGER NULL, event_id TEXT NULL,
        tag TEXT REFERENCES tags(name), note TEXT,
        source TEXT,                            -- auto | human
        author TEXT, created_utc TEXT, updated_utc TEXT,
        results TEXT NULL, model TEXT NULL, dets TEXT NULL,   -- the run it was made on
        correction TEXT NULL)                   -- JSON label correction (target gt only)

What a target refers to (checked against the data by :mod:`.references` before anything is
written): ``track`` a result track id of the run in ``results``; ``det`` the K-th detection
(0-based, file order) of ``frame`` in the detection file of ``dets``; ``link`` detection
``link_src`` of frame ``link_src_frame`` to detection ``link_dst`` of ``frame``; ``gt`` a
label_02 track id; ``frames`` the frames ``[frame, frame_stop)``; ``event`` an error event by
its shared id ``SEQ:FRAME:KIND:GT_ID:TRACK_ID`` (:func:`workbench.analysis.events.event_ids`).
``track`` and ``gt`` may span ``[frame, frame_stop)`` too. A label correction is one of
``{"op": "modify", "fields": {...}}``, ``{"op": "delete"}`` or ``{"op": "add", "fields": {all
label fields}}`` (:mod:`.corrections`).

Choices, and why:

* **WAL, ``synchronous=FULL``, ``BEGIN IMMEDIATE``, a 30 s busy timeout.** Writers queue
  instead of failing, readers never block writers, and a commit that returned is on disk: a
  process killed at any point loses only the transaction it had not finished.
* **Read-only opening** (:func:`open_readonly`) uses ``mode=ro``: SQLite refuses any write
  through it, and a missing file is not created (an empty in-memory store is read instead). A
  WAL reader needs the ``-shm``/``-wal`` side files; where they cannot be made (a database in
  a folder the reader may not write, e.g. a colleague's, mode 444 in a 555 folder) and no
  write-ahead log exists, the file is opened ``immutable=1``: with no log, the file itself is
  the whole database, and nobody who cannot write the folder can add a log meanwhile.
* **Every SQLite failure is a :class:`~tracker.errors.DataError` naming the file**
  (:func:`database_error`): a full disk, a read-only file, a damaged page or a lock held too
  long is about the user's file, not a bug in the program, and the message says which. A
  failed statement inside a transaction is rolled back only if SQLite has not already done so
  (after ``SQLITE_FULL`` it has: a second ROLLBACK would fail and hide the real reason).
* **No migrations.** Version 2 is the only layout any released program wrote: version 1 and
  its upgrade landed in the same commit (f48303b), so no version-1 file exists outside that
  work in progress. A file of another version is refused, naming both versions; the next
  layout change adds its migration here.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

from tracker.errors import DataError
from workbench.annotate.records import utc_now

SCHEMA_VERSION = 2
BUSY_TIMEOUT_S = 30.0
#: The built-in vocabulary; more tags can be added to the ``tags`` table (``annotate tags --add``).
BUILTIN_TAGS = {
    "occlusion": "the object is largely hidden by other objects",
    "truncation": "the object is cut by the image border",
    "lighting": "dark, glare or hard shadow on the object",
    "distance": "the object is far away: few LIDAR points, a small image box",
    "label-error": "the ground truth is wrong (a label correction says how)",
    "detector-miss": "the detector found no box on the object",
    "detector-false-positive": "the detector found a box where there is no object",
    "association": "the tracker joined the wrong detections, or broke a trajectory",
    "other": "none of the above: the note says why",
}

SCHEMA = """
CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied_utc TEXT NOT NULL);
CREATE TABLE tags (
    name TEXT PRIMARY KEY,
    description TEXT NOT NULL,
    builtin INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE annotations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    uid TEXT NOT NULL UNIQUE CHECK (length(uid) = 32),
    data_root TEXT NOT NULL,
    seq TEXT NOT NULL,
    frame INTEGER NOT NULL CHECK (frame >= 0),
    frame_stop INTEGER CHECK (frame_stop IS NULL OR frame_stop > frame),
    target TEXT NOT NULL CHECK (target IN ('track', 'det', 'link', 'gt', 'frames', 'event')),
    track_id INTEGER, det INTEGER, link_src_frame INTEGER, link_src INTEGER, link_dst INTEGER,
    gt_id INTEGER, event_id TEXT,
    tag TEXT NOT NULL REFERENCES tags(name),
    note TEXT NOT NULL DEFAULT '',
    source TEXT NOT NULL CHECK (source IN ('auto', 'human')),
    author TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    updated_utc TEXT NOT NULL,
    results TEXT,
    model TEXT,
    dets TEXT,
    correction TEXT CHECK (correction IS NULL OR (json_valid(correction) AND target = 'gt'))
);
CREATE INDEX annotations_seq_frame ON annotations(seq, frame);
CREATE INDEX annotations_tag ON annotations(tag, source);
CREATE INDEX annotations_event ON annotations(event_id);
CREATE UNIQUE INDEX annotations_auto_once ON annotations(results, event_id, tag)
    WHERE source = 'auto';
CREATE TRIGGER annotations_human_stays_human BEFORE UPDATE OF source ON annotations
    WHEN OLD.source = 'human' AND NEW.source <> 'human'
    BEGIN SELECT RAISE(ABORT, 'a human annotation cannot become an automatic one'); END;
"""


# ------------------------------------------------------------------------------- opening
def open_for_writing(path: Path) -> sqlite3.Connection:
    """A connection that may write ``path`` (created, with the schema, when missing)."""
    if path.is_dir():
        raise DataError(f"{path}: is a folder, not a database file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{path}: cannot create its folder ({exc.strerror})") from None
    try:
        con = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    except sqlite3.Error as exc:
        raise database_error(path, exc) from None
    try:
        con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        _set_wal(con, path)
        con.execute("PRAGMA synchronous = FULL")
        con.execute("PRAGMA foreign_keys = ON")
        if schema_version(con, path) == 0:
            with transaction(con):
                if schema_version(con, path) == 0:   # (another process may have made it)
                    create(con)
    except sqlite3.Error as exc:
        con.close()
        raise database_error(path, exc) from None
    except BaseException:
        con.close()
        raise
    return con


def open_readonly(path: Path) -> tuple[sqlite3.Connection, int]:
    """A connection that cannot write, and the file's schema version (0: no file; then the
    connection is to an empty in-memory store). See the module docstring for ``immutable``."""
    if path.exists() and not path.is_file():
        raise DataError(f"{path}: is a folder, not a database file")
    if not path.is_file():
        return _empty_store(), 0
    uri = path.resolve().as_uri()
    con = None
    try:
        try:
            con = _connect_uri(f"{uri}?mode=ro")
            version = schema_version(con, path)
        except sqlite3.OperationalError as exc:
            if con is not None:
                con.close()
            if not _side_files_impossible(path, exc):
                raise
            con = _connect_uri(f"{uri}?mode=ro&immutable=1")
            version = schema_version(con, path)
        con.execute("PRAGMA foreign_keys = ON")
    except sqlite3.Error as exc:
        if con is not None:
            con.close()
        raise database_error(path, exc) from None
    except BaseException:
        if con is not None:
            con.close()
        raise
    if version == 0:            # an empty file (another process is creating it): no tags yet
        con.close()
        return _empty_store(), 0
    return con, version


def _empty_store() -> sqlite3.Connection:
    """An in-memory store with the schema and the built-in tags: what a missing or empty
    database reads as."""
    con = sqlite3.connect(":memory:", isolation_level=None)
    with transaction(con):
        create(con)
    con.execute("PRAGMA foreign_keys = ON")
    return con


def _connect_uri(uri: str) -> sqlite3.Connection:
    con = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
    return con


def _side_files_impossible(path: Path, exc: sqlite3.OperationalError) -> bool:
    """True when a WAL reader failed only because it may not create ``-shm``/``-wal`` beside
    ``path``, and no write-ahead log exists (so the file alone is the database)."""
    name = getattr(exc, "sqlite_errorname", "")
    if not (name.startswith("SQLITE_READONLY") or name.startswith("SQLITE_CANTOPEN")):
        return False
    wal = path.with_name(path.name + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise DataError(f"{path}: cannot be read from here: its write-ahead log {wal.name} "
                        f"holds changes and the folder {path.parent} is not writable (SQLite "
                        f"needs to make {path.name}-shm); ask its owner to run any annotate "
                        f"command on it once, or copy the database and its -wal file "
                        f"somewhere writable") from None
    return True


def create(con: sqlite3.Connection) -> None:
    """The current layout, the built-in tags and its version row (inside the caller's
    transaction)."""
    for statement in _statements(SCHEMA):
        con.execute(statement)
    con.executemany("INSERT INTO tags (name, description, builtin) VALUES (?, ?, 1)",
                    BUILTIN_TAGS.items())
    con.execute("INSERT INTO schema_version (version, applied_utc) VALUES (?, ?)",
                (SCHEMA_VERSION, utc_now()))


def schema_version(con: sqlite3.Connection, path: Path) -> int:
    """The version of the file (0: an empty file); DataError for a file that is not an
    annotation database or of a version this program does not read."""
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if "schema_version" not in tables:
        if tables - {"sqlite_sequence"}:
            raise DataError(f"{path}: an SQLite file, but not an annotation database (tables: "
                            f"{', '.join(sorted(tables))})")
        return 0
    version = con.execute("SELECT max(version) FROM schema_version").fetchone()[0] or 0
    if version > SCHEMA_VERSION:
        raise DataError(f"{path}: schema version {version} is newer than this program's "
                        f"{SCHEMA_VERSION}; update mot-workbench to use it")
    if version != SCHEMA_VERSION:
        raise DataError(f"{path}: schema version {version}, which no released mot-workbench "
                        f"wrote (this program reads version {SCHEMA_VERSION})")
    return version


def _set_wal(con: sqlite3.Connection, path: Path) -> None:
    # Changing the journal mode of a fresh file takes an exclusive lock; a second process
    # creating the same file at the same moment can get "locked" before the busy handler helps.
    deadline = time.monotonic() + BUSY_TIMEOUT_S
    while True:
        try:
            mode = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            break
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.01)
    if mode.lower() != "wal":
        raise DataError(f"{path}: SQLite could not switch to WAL mode (got {mode!r}); is the "
                        f"file on a network file system?")


def _statements(script: str) -> list[str]:
    """Split a script into statements (``executescript`` would COMMIT first)."""
    out, current = [], []
    for line in script.strip().splitlines():
        current.append(line)
        if sqlite3.complete_statement("\n".join(current)):
            out.append("\n".join(current))
            current = []
    if current:
        raise ValueError(f"incomplete SQL statement: {' '.join(current)}")
    return out


# ------------------------------------------------------------------------------ writing
@contextlib.contextmanager
def transaction(con: sqlite3.Connection) -> Iterator[None]:
    """``BEGIN IMMEDIATE`` .. ``COMMIT``, rolled back on any exception: the write lock is taken
    up front, so two writers queue on the busy timeout instead of deadlocking. A failed COMMIT
    is rolled back too; a transaction SQLite already rolled back (``SQLITE_FULL``, an I/O
    error) is not rolled back again, so the original error is the one raised."""
    con.execute("BEGIN IMMEDIATE")
    try:
        yield
        con.execute("COMMIT")
    except BaseException:
        if con.in_transaction:
            with contextlib.suppress(sqlite3.Error):
                con.execute("ROLLBACK")
        raise


# ------------------------------------------------------------------------------- errors
def database_error(path: Path, exc: sqlite3.Error) -> DataError:
    """One line naming ``path`` and what went wrong, for a failure SQLite reported."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    if name.startswith("SQLITE_FULL"):
        return DataError(f"{path}: the disk is full (SQLite: {exc}); the change was rolled "
                         f"back and everything saved before is intact; free some space and "
                         f"run the command again")
    if name.startswith("SQLITE_READONLY"):
        where = path if not os.access(path, os.W_OK) and path.exists() else path.parent
        return DataError(f"{path}: the database is read-only here ({where} is not writable); "
                         f"reading it (list, export, tags, info, the review page) works, "
                         f"writing needs write permission on the file and its folder")
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")):
        return DataError(f"{path}: another process held the database for more than "
                         f"{BUSY_TIMEOUT_S:g} s ({exc}); run the command again")
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")):
        return DataError(f"{path}: not a usable annotation database ({exc}); restore it from "
                         f"a backup or an export (annotate import FILE into a new --db)")
    if name.startswith("SQLITE_CONSTRAINT"):
        return DataError(f"{path}: annotation refused by the database: {exc}")
    if name.startswith(("SQLITE_IOERR", "SQLITE_CANTOPEN")):
        return DataError(f"{path}: cannot read or write the database ({exc})")
    return DataError(f"{path}: not a usable annotation database ({exc})")
