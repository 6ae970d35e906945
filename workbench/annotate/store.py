"""The annotation store: one SQLite file of failure tags and label corrections.

Schema (version :data:`SCHEMA_VERSION`; ``schema_version`` lists every migration applied)::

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
``track`` and ``gt`` may span ``[frame, frame_stop)`` too. Frame ranges are half-open, as the
replay's ``--frames A:B``.

A label correction (``correction``, on a ``gt`` target) is one of ``{"op": "modify", "fields":
{...}}``, ``{"op": "delete"}`` or ``{"op": "add", "fields": {all label fields}}``; fields are
label_02 column names (:mod:`.corrections` applies them).

Choices, and why:

* **WAL, ``synchronous=FULL``, ``BEGIN IMMEDIATE``, a 30 s busy timeout.** Writers queue
  instead of failing, readers never block writers, and a commit that returned is on disk: a
  process killed at any point loses only the transaction it had not finished.
* **Read-only commands open the file with ``mode=ro``** (SQLite refuses any write through such
  a connection), so ``list``/``export`` cannot change the database, and a missing database is
  not created: they read an empty in-memory store instead. In WAL mode SQLite itself may leave
  the empty ``-wal``/``-shm`` side files a reader needs; the database file is never written.
  A file of an older schema is read through an in-memory migrated copy.
* **Automatic tags never touch human ones**: every statement of :meth:`AnnotationStore.sync_auto`
  says ``source = 'auto'``, a unique index allows one automatic row per (run, event, tag), and
  a trigger refuses to turn a human row into an automatic one.
* **``uid``**: a random id made when the annotation is made (by the CLI, or by the review page
  so that a retried POST is not saved twice); import skips uids it already has, so sharing
  files back and forth never duplicates.

Migrations: version 1 was the first layout (tags and annotations, no uid, no corrections);
version 2 rebuilds the table with ``uid``, ``dets`` and ``correction`` (the SQLite-documented
twelve-step rebuild: new table, copy, drop, rename), backfilling a random uid per row.
"""

from __future__ import annotations

import contextlib
import getpass
import hashlib
import json
import os
import re
import sqlite3
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone
from pathlib import Path

from tracker.errors import DataError

SCHEMA_VERSION = 2
TARGETS = ("track", "det", "link", "gt", "frames", "event")
SOURCES = ("auto", "human")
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
TAG_NAME = re.compile(r"^[a-z][a-z0-9-]{0,39}$")
UID = re.compile(r"^[0-9a-f]{32}$")
BUSY_TIMEOUT_S = 30.0

_V1 = """
CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied_utc TEXT NOT NULL);
CREATE TABLE tags (
    name TEXT PRIMARY KEY,
    description TEXT NOT NULL,
    builtin INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE annotations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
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
    model TEXT
);
CREATE INDEX annotations_seq_frame ON annotations(seq, frame);
"""

_V2 = """
CREATE TABLE annotations_v2 (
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
INSERT INTO annotations_v2 (id, uid, data_root, seq, frame, frame_stop, target, track_id, det,
        link_src_frame, link_src, link_dst, gt_id, event_id, tag, note, source, author,
        created_utc, updated_utc, results, model)
    SELECT id, lower(hex(randomblob(16))), data_root, seq, frame, frame_stop, target, track_id,
        det, link_src_frame, link_src, link_dst, gt_id, event_id, tag, note, source, author,
        created_utc, updated_utc, results, model FROM annotations;
DROP TABLE annotations;
ALTER TABLE annotations_v2 RENAME TO annotations;
CREATE INDEX annotations_seq_frame ON annotations(seq, frame);
CREATE INDEX annotations_tag ON annotations(tag, source);
CREATE INDEX annotations_event ON annotations(event_id);
CREATE UNIQUE INDEX annotations_auto_once ON annotations(results, event_id, tag)
    WHERE source = 'auto';
CREATE TRIGGER annotations_human_stays_human BEFORE UPDATE OF source ON annotations
    WHEN OLD.source = 'human' AND NEW.source <> 'human'
    BEGIN SELECT RAISE(ABORT, 'a human annotation cannot become an automatic one'); END;
"""

#: version -> the SQL that brings the previous version to it (run inside one transaction).
MIGRATIONS = {1: _V1, 2: _V2}


def utc_now() -> str:
    """ISO 8601 UTC with milliseconds, e.g. ``2026-05-09T07:35:25.123Z`` (sorts as text)."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def login_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):      # no passwd entry and no LOGNAME (some containers)
        return "unknown"


def default_db_path(data_root: str | Path) -> Path:
    """Where the annotations of a data root live when no ``--db`` is given.

    ``${XDG_DATA_HOME:-~/.local/share}/mot-workbench/annotations/NAME-HASH.sqlite``: NAME is
    the data root's folder name (for people), HASH the first 12 hex digits of the SHA-256 of
    its resolved path (one database per data root, wherever the command runs from). Outside
    the repository, so a checkout can be deleted or re-cloned without losing tags.
    """
    root = Path(data_root).expanduser().resolve()
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    digest = hashlib.sha256(str(root).encode()).hexdigest()[:12]
    return Path(base) / "mot-workbench" / "annotations" / f"{root.name or 'root'}-{digest}.sqlite"


# ---------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class Annotation:
    """One annotation (a row of ``annotations``); see the module docstring for the fields.

    ``correction`` is the canonical JSON text (sorted keys) or None; :attr:`correction_dict`
    parses it. ``id`` is None until stored.
    """

    data_root: str
    seq: str
    frame: int
    target: str
    tag: str
    source: str = "human"
    note: str = ""
    author: str = field(default_factory=login_name)
    frame_stop: int | None = None
    track_id: int | None = None
    det: int | None = None
    link_src_frame: int | None = None
    link_src: int | None = None
    link_dst: int | None = None
    gt_id: int | None = None
    event_id: str | None = None
    results: str | None = None
    model: str | None = None
    dets: str | None = None
    correction: str | None = None
    uid: str = field(default_factory=lambda: uuid.uuid4().hex)
    created_utc: str = ""
    updated_utc: str = ""
    id: int | None = None

    @property
    def correction_dict(self) -> dict | None:
        return None if self.correction is None else json.loads(self.correction)

    @property
    def frames(self) -> range:
        """The frames the annotation covers."""
        return range(self.frame, self.frame_stop if self.frame_stop is not None else self.frame + 1)

    def describe_target(self) -> str:
        """``track 5``, ``det 3``, ``link 119/3 -> 7``, ``gt 12 @ 100:130``, ``frames 100:130``,
        ``event 0001:120:IDS:7:15`` (:func:`describe_target`)."""
        return describe_target(*(getattr(self, c) for c in TARGET_COLUMNS))

    def as_dict(self) -> dict:
        return dict(self.__dict__)      # flat fields: no deep copy needed (asdict is 10x slower)

    @classmethod
    def from_row(cls, row: Sequence) -> Annotation:
        """From a row in :data:`COLUMNS` order, bypassing the frozen ``__setattr__`` per field
        (``list`` builds 100,000 of these: this is 5x faster than ``Annotation(*row)``)."""
        annotation = object.__new__(cls)
        annotation.__dict__.update(zip(COLUMNS, row, strict=True))
        return annotation


#: What :func:`describe_target` reads, in its argument order.
TARGET_COLUMNS = ("target", "frame", "frame_stop", "track_id", "det", "link_src_frame",
                  "link_src", "link_dst", "gt_id", "event_id")


def describe_target(target, frame, frame_stop, track_id, det, link_src_frame, link_src,
                    link_dst, gt_id, event_id) -> str:
    """What an annotation is on, in words (from the columns, so ``list`` needs no objects)."""
    if target == "track":
        text = f"track {track_id}"
    elif target == "det":
        text = f"det {det}"
    elif target == "link":
        text = f"link {link_src_frame}/{link_src} -> {link_dst}"
    elif target == "gt":
        text = f"gt {gt_id}"
    elif target == "frames":
        return f"frames {frame}:{frame_stop}"
    else:
        return f"event {event_id}"
    return text if frame_stop is None else f"{text} @ {frame}:{frame_stop}"


#: Column order of the table, of csv/json exports and of :meth:`Annotation.as_dict`.
COLUMNS = tuple(f.name for f in fields(Annotation))
#: Columns an export carries (``id`` is local to one file; ``uid`` is the identity).
EXPORT_COLUMNS = tuple(c for c in COLUMNS if c != "id")
_INT_COLUMNS = {"frame", "frame_stop", "track_id", "det", "link_src_frame", "link_src",
                "link_dst", "gt_id", "id"}


def canonical_correction(correction: dict | None) -> str | None:
    return None if correction is None else json.dumps(correction, sort_keys=True,
                                                      separators=(",", ":"))


@dataclass(frozen=True)
class Tag:
    name: str
    description: str
    builtin: bool


@dataclass(frozen=True)
class AutoSync:
    """What :meth:`AnnotationStore.sync_auto` did."""

    added: int
    updated: int
    unchanged: int
    removed: int


# ------------------------------------------------------------------------------------ store
class AnnotationStore:
    """A connection to the annotation database (module docstring). Use as a context manager.

    ``AnnotationStore(path)`` opens for writing (creating the file and migrating its schema as
    needed); ``AnnotationStore(path, readonly=True)`` opens it read-only, and reads an empty
    in-memory store when the file does not exist.
    """

    def __init__(self, path: str | Path, readonly: bool = False):
        self.path = Path(path).expanduser()
        self.readonly = readonly
        #: The schema version of the file as found (0: no file yet); after opening for
        #: writing the file is at SCHEMA_VERSION.
        self.file_version = 0
        self.con = self._open_readonly() if readonly else self._open_for_writing()
        self.con.row_factory = sqlite3.Row

    # ------------------------------------------------------------------------- opening
    def _open_for_writing(self) -> sqlite3.Connection:
        if self.path.is_dir():
            raise DataError(f"{self.path}: is a folder, not a database file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        try:
            con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            _set_wal(con, self.path)
            con.execute("PRAGMA synchronous = FULL")
            con.execute("PRAGMA foreign_keys = ON")
            if _schema_version(con, self.path) != SCHEMA_VERSION:
                with _transaction(con):
                    _migrate(con, self.path)
            self.file_version = SCHEMA_VERSION
        except sqlite3.DatabaseError as exc:
            con.close()
            raise DataError(f"{self.path}: not a usable annotation database ({exc})") from None
        except BaseException:
            con.close()
            raise
        return con

    def _open_readonly(self) -> sqlite3.Connection:
        if self.path.exists() and not self.path.is_file():
            raise DataError(f"{self.path}: is a folder, not a database file")
        if not self.path.is_file():
            con = sqlite3.connect(":memory:", isolation_level=None)
            with _transaction(con):
                _migrate(con, self.path)
            return con
        con = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                              timeout=BUSY_TIMEOUT_S, isolation_level=None)
        try:
            con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            version = self.file_version = _schema_version(con, self.path)
            if version < SCHEMA_VERSION:
                # An older file is read through a migrated copy in memory: reading never
                # upgrades (writes) it; the next write command does.
                memory = sqlite3.connect(":memory:", isolation_level=None)
                con.backup(memory)
                con.close()
                con = memory
                with _transaction(con):
                    _migrate(con, self.path)
        except sqlite3.DatabaseError as exc:
            con.close()
            raise DataError(f"{self.path}: not a usable annotation database ({exc})") from None
        con.execute("PRAGMA foreign_keys = ON")
        return con

    def close(self) -> None:
        self.con.close()

    def __enter__(self) -> AnnotationStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        if self.readonly:
            raise RuntimeError("this store was opened read-only")
        with _transaction(self.con):
            yield self.con

    # ------------------------------------------------------------------------- vocabulary
    def tags(self) -> list[Tag]:
        rows = self.con.execute("SELECT name, description, builtin FROM tags ORDER BY "
                                "builtin DESC, name").fetchall()
        return [Tag(r["name"], r["description"], bool(r["builtin"])) for r in rows]

    def tag_names(self) -> set[str]:
        return {t.name for t in self.tags()}

    def check_tag(self, tag: str) -> None:
        """Raise :class:`DataError` unless ``tag`` is in the vocabulary."""
        if tag not in self.tag_names():
            raise DataError(f"unknown tag {tag!r} (known: {', '.join(sorted(self.tag_names()))}; "
                            f"add one with: python -m workbench.annotate tags --add NAME "
                            f"--description TEXT)")

    def add_tag(self, name: str, description: str) -> Tag:
        if not TAG_NAME.match(name):
            raise DataError(f"tag name {name!r}: lower-case letters, digits and '-', starting "
                            f"with a letter, at most 40 characters")
        if not description.strip():
            raise DataError(f"tag {name!r}: give a --description")
        with self._write() as con:
            if con.execute("SELECT 1 FROM tags WHERE name = ?", (name,)).fetchone():
                raise DataError(f"tag {name!r} already exists")
            con.execute("INSERT INTO tags (name, description, builtin) VALUES (?, ?, 0)",
                        (name, description.strip()))
        return Tag(name, description.strip(), False)

    # ------------------------------------------------------------------------- writing
    def add(self, annotations: Iterable[Annotation]) -> list[Annotation]:
        """Insert annotations in one transaction; returns them as stored (ids, timestamps).

        An annotation whose ``uid`` is already stored is not inserted again: the stored one is
        returned (so a retried request or a re-imported file changes nothing).
        """
        stored = []
        insert = (f"INSERT INTO annotations ({', '.join(EXPORT_COLUMNS)}) VALUES "
                  f"({', '.join('?' * len(EXPORT_COLUMNS))}) ON CONFLICT(uid) DO NOTHING")
        created, updated = EXPORT_COLUMNS.index("created_utc"), EXPORT_COLUMNS.index(
            "updated_utc")
        with self._write() as con:
            now = utc_now()
            for a in annotations:
                _check_row(a)
                values = [a.__dict__[c] for c in EXPORT_COLUMNS]
                values[created] = values[created] or now
                values[updated] = values[updated] or values[created]
                try:
                    cursor = con.execute(insert, values)
                except sqlite3.IntegrityError as exc:
                    raise DataError(_integrity_message(exc, a, con)) from None
                if cursor.rowcount:
                    stored.append(Annotation.from_row([*values, cursor.lastrowid]))
                else:
                    stored.append(self._by_uid(a.uid))
        return stored

    def remove(self, ids: Sequence[int]) -> list[Annotation]:
        """Delete annotations by id (one transaction); unknown ids raise and delete nothing."""
        with self._write() as con:
            found = [self.get(i) for i in ids]
            missing = [i for i, a in zip(ids, found, strict=True) if a is None]
            if missing:
                raise DataError(f"no annotation with id {', '.join(map(str, missing))} in "
                                f"{self.path}")
            con.executemany("DELETE FROM annotations WHERE id = ?", [(i,) for i in ids])
        return found

    def sync_auto(self, results: str, annotations: Sequence[Annotation],
                  scope_seqs: Sequence[str]) -> AutoSync:
        """Make the automatic tags of run ``results`` in sequences ``scope_seqs`` exactly
        ``annotations`` (all ``source='auto'``, ``target='event'``), in one transaction.

        Rows of the same (run, event, tag) are kept (their note updated when it changed), new
        ones inserted, automatic rows of this run and these sequences no longer produced
        deleted. Human rows are never read, changed or deleted here.
        """
        for a in annotations:
            if a.source != "auto" or a.target != "event" or a.results != results:
                raise ValueError("sync_auto takes automatic event tags of this run only")
        added = updated = unchanged = 0
        wanted = {(a.event_id, a.tag): a for a in annotations}
        with self._write() as con:
            rows = con.execute(
                "SELECT id, event_id, tag, note FROM annotations WHERE source = 'auto' AND "
                "results = ? AND seq IN (SELECT value FROM json_each(?))",
                (results, json.dumps(list(scope_seqs)))).fetchall()
            existing = {(r["event_id"], r["tag"]): r for r in rows}
            stale = [r["id"] for key, r in existing.items() if key not in wanted]
            con.executemany("DELETE FROM annotations WHERE id = ? AND source = 'auto'",
                            [(i,) for i in stale])
            now = utc_now()
            for key, a in wanted.items():
                row = existing.get(key)
                if row is None:
                    _check_row(a)
                    a = replace(a, created_utc=a.created_utc or now, updated_utc=now)
                    con.execute(f"INSERT INTO annotations ({', '.join(EXPORT_COLUMNS)}) VALUES "
                                f"({', '.join('?' * len(EXPORT_COLUMNS))})",
                                [getattr(a, c) for c in EXPORT_COLUMNS])
                    added += 1
                elif row["note"] != a.note:
                    con.execute("UPDATE annotations SET note = ?, updated_utc = ?, model = ? "
                                "WHERE id = ? AND source = 'auto'",
                                (a.note, now, a.model, row["id"]))
                    updated += 1
                else:
                    unchanged += 1
        return AutoSync(added, updated, unchanged, len(stale))

    # ------------------------------------------------------------------------- reading
    def get(self, annotation_id: int) -> Annotation | None:
        row = self.con.execute("SELECT * FROM annotations WHERE id = ?",
                               (annotation_id,)).fetchone()
        return _from_row(row) if row is not None else None

    def _by_uid(self, uid: str) -> Annotation:
        return _from_row(self.con.execute("SELECT * FROM annotations WHERE uid = ?",
                                          (uid,)).fetchone())

    def query(self, *, seq: str | None = None, tag: str | None = None,
              source: str | None = None, data_root: str | None = None,
              frame: int | None = None, target: str | None = None,
              event_ids: Iterable[str] | None = None,
              corrections_only: bool = False) -> list[Annotation]:
        """Annotations matching every given filter, by sequence, frame, then id.

        ``frame`` matches annotations covering that frame (ranges included); ``event_ids``
        the ``event`` annotations of those events.
        """
        cursor = self._select(COLUMNS, seq=seq, tag=tag, source=source, data_root=data_root,
                              frame=frame, target=target, event_ids=event_ids,
                              corrections_only=corrections_only)
        return [Annotation.from_row(row) for row in cursor]

    def query_columns(self, columns: Sequence[str], **filters) -> list[tuple]:
        """Rows of ``columns`` (plain tuples) matching :meth:`query`'s filters, in its order:
        what ``list`` prints without building 100,000 objects."""
        unknown = set(columns) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown column(s) {sorted(unknown)}")
        return self._select(columns, **filters).fetchall()

    def query_json(self, **filters) -> list[str]:
        """Every column of the rows matching :meth:`query`'s filters, in its order, as one JSON
        object each, encoded by SQLite (``list --json`` over 100,000 rows: no Python objects)."""
        pairs = ", ".join(f"'{c}', {c}" for c in COLUMNS)
        return [row[0] for row in self._select([f"json_object({pairs})"], **filters)]

    def _select(self, columns: Sequence[str], *, seq=None, tag=None, source=None,
                data_root=None, frame=None, target=None, event_ids=None,
                corrections_only=False) -> sqlite3.Cursor:
        clauses, params = [], []
        for column, value in (("seq", seq), ("tag", tag), ("source", source),
                              ("data_root", data_root), ("target", target)):
            if value is not None:
                clauses.append(f"{column} = ?")
                params.append(value)
        if frame is not None:
            clauses.append("frame <= ? AND coalesce(frame_stop, frame + 1) > ?")
            params += [frame, frame]
        if event_ids is not None:
            clauses.append("event_id IN (SELECT value FROM json_each(?))")
            params.append(json.dumps(list(event_ids)))
        if corrections_only:
            clauses.append("correction IS NOT NULL")
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        cursor = self.con.cursor()
        cursor.row_factory = None               # plain tuples, in the order asked
        return cursor.execute(f"SELECT {', '.join(columns)} FROM annotations {where} "
                              f"ORDER BY seq, frame, id", params)

    def count(self) -> int:
        return self.con.execute("SELECT count(*) FROM annotations").fetchone()[0]

    def counts_by_tag(self) -> list[tuple[str, str, int]]:
        """(tag, source, count) rows."""
        return [tuple(r) for r in self.con.execute(
            "SELECT tag, source, count(*) FROM annotations GROUP BY tag, source ORDER BY tag, "
            "source")]

    def schema_history(self) -> list[tuple[int, str]]:
        return [tuple(r) for r in self.con.execute(
            "SELECT version, applied_utc FROM schema_version ORDER BY version")]


# ----------------------------------------------------------------------------------- helpers
def _from_row(row: sqlite3.Row) -> Annotation:
    return Annotation(**{c: row[c] for c in COLUMNS})


def _check_row(a: Annotation) -> None:
    """Shape checks the schema would otherwise report less clearly."""
    if a.target not in TARGETS:
        raise DataError(f"field target: {a.target!r} is not one of {', '.join(TARGETS)}")
    if a.source not in SOURCES:
        raise DataError(f"field source: {a.source!r} is not auto or human")
    if not UID.match(a.uid):
        raise DataError(f"field uid: {a.uid!r} is not 32 lower-case hex digits")
    if a.correction is not None and a.target != "gt":
        raise DataError("field correction: only a gt annotation carries a label correction")


def _integrity_message(exc: sqlite3.IntegrityError, a: Annotation,
                       con: sqlite3.Connection) -> str:
    if "FOREIGN KEY" in str(exc):
        known = ", ".join(r[0] for r in con.execute("SELECT name FROM tags ORDER BY name"))
        return f"field tag: unknown tag {a.tag!r} (known: {known})"
    return f"annotation refused by the database: {exc}"


@contextlib.contextmanager
def _transaction(con: sqlite3.Connection) -> Iterator[None]:
    """``BEGIN IMMEDIATE`` .. ``COMMIT`` (rolled back on any exception): the write lock is
    taken up front, so two writers queue on the busy timeout instead of deadlocking."""
    con.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")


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


def _schema_version(con: sqlite3.Connection, path: Path) -> int:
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
    return version


def _migrate(con: sqlite3.Connection, path: Path) -> None:
    """Apply the migrations the file lacks (inside the caller's write transaction: the version
    is read under the lock, as another process may have migrated meanwhile)."""
    for target in range(_schema_version(con, path) + 1, SCHEMA_VERSION + 1):
        for statement in _statements(MIGRATIONS[target]):
            con.execute(statement)
        if target == 1:
            con.executemany("INSERT INTO tags (name, description, builtin) VALUES (?, ?, 1)",
                            BUILTIN_TAGS.items())
        con.execute("INSERT INTO schema_version (version, applied_utc) VALUES (?, ?)",
                    (target, utc_now()))


def _statements(script: str) -> list[str]:
    """Split a migration script into statements (``executescript`` would COMMIT first)."""
    out, current = [], []
    for line in script.strip().splitlines():
        current.append(line)
        if sqlite3.complete_statement("\n".join(current)):
            out.append("\n".join(current))
            current = []
    if current:
        raise ValueError(f"incomplete SQL statement: {' '.join(current)}")
    return out


def parse_int(value, name: str) -> int | None:
    """An int column from text or JSON (``''`` / None -> None)."""
    if value is None or value == "":
        return None
    if isinstance(value, bool):
        raise DataError(f"field {name}: expected an integer, got {value!r}")
    if isinstance(value, int):
        return value
    try:
        return int(str(value).strip())
    except ValueError:
        raise DataError(f"field {name}: expected an integer, got {value!r}") from None


def annotation_from_mapping(values: dict) -> Annotation:
    """An :class:`Annotation` from an export row (csv: text cells, json: typed values).

    Raises :class:`DataError` naming the field on a missing or mistyped value.
    """
    unknown = set(values) - set(COLUMNS)
    if unknown:
        raise DataError(f"unknown field(s) {', '.join(sorted(unknown))} (expected "
                        f"{', '.join(EXPORT_COLUMNS)})")
    out = {}
    for column in EXPORT_COLUMNS:
        value = values.get(column)
        if column in _INT_COLUMNS:
            out[column] = parse_int(value, column)
        elif value is None or value == "":
            out[column] = None
        elif column == "correction" and isinstance(value, dict):
            out[column] = canonical_correction(value)
        else:
            out[column] = str(value)
    for required in ("data_root", "seq", "frame", "target", "tag", "source", "author", "uid",
                     "created_utc"):
        if out[required] is None:
            raise DataError(f"field {required}: missing")
    out["note"] = out["note"] or ""
    out["updated_utc"] = out["updated_utc"] or out["created_utc"]
    if out["correction"] is not None:
        try:
            out["correction"] = canonical_correction(json.loads(out["correction"]))
        except json.JSONDecodeError as exc:
            raise DataError(f"field correction: not JSON ({exc})") from None
    return Annotation(**out)
