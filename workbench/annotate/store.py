"""The annotation store: queries and writes over one SQLite file of failure tags and label
corrections (the file's layout and how it is opened: :mod:`.schema`; one record:
:mod:`.records`).

* **Automatic tags never touch human ones**: every statement of :meth:`AnnotationStore.sync_auto`
  says ``source = 'auto'``, a unique index allows one automatic row per (run, event, tag), and
  a trigger refuses to turn a human row into an automatic one.
* **``uid``**: a random id made when the annotation is made (by the CLI, or by the review page
  so that a retried POST is not saved twice); import skips uids it already has, so sharing
  files back and forth never duplicates.
* **Every method raises :class:`~tracker.errors.DataError` naming the file** for a failure
  SQLite reports (:func:`.schema.database_error`): the report and the replay read tags through
  here too, and a damaged page found in the middle of a query is the user's file, not a bug.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from tracker.errors import DataError
from workbench.annotate.records import (
    COLUMNS,
    EXPORT_COLUMNS,
    INT64,
    TAG_NAME,
    Annotation,
    check_record,
    utc_now,
)
from workbench.annotate.schema import (
    SCHEMA_VERSION,
    database_error,
    open_for_writing,
    open_readonly,
    transaction,
)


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


def _translated(method):
    """SQLite's failures as a DataError naming the store's file (module docstring); misuse of
    the sqlite3 API (ProgrammingError, InterfaceError) is a bug and stays as it is."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except (sqlite3.ProgrammingError, sqlite3.InterfaceError):
            raise
        except sqlite3.Error as exc:
            raise database_error(self.path, exc) from None
    return wrapper


class AnnotationStore:
    """A connection to the annotation database (module docstring). Use as a context manager.

    ``AnnotationStore(path)`` opens for writing (creating the file as needed);
    ``AnnotationStore(path, readonly=True)`` opens it read-only (never writing it, also when
    the reader may not write its folder), and reads an empty in-memory store when the file
    does not exist.
    """

    def __init__(self, path: str | Path, readonly: bool = False):
        self.path = Path(path).expanduser()
        self.readonly = readonly
        #: The schema version of the file as found (0: no file yet); after opening for
        #: writing the file is at SCHEMA_VERSION.
        self.file_version = 0
        if readonly:
            self.con, self.file_version = open_readonly(self.path)
        else:
            self.con = open_for_writing(self.path)
            self.file_version = SCHEMA_VERSION
        self.con.row_factory = sqlite3.Row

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
        with transaction(self.con):
            yield self.con

    # ------------------------------------------------------------------------- vocabulary
    @_translated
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

    @_translated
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
        return [a for a, _ in self._insert(annotations)]

    def insert_new(self, annotations: Iterable[Annotation]) -> int:
        """:meth:`add`, returning how many were inserted (the others' uids were stored
        already, perhaps by another process a moment before)."""
        return sum(inserted for _, inserted in self._insert(annotations))

    @_translated
    def _insert(self, annotations: Iterable[Annotation]) -> list[tuple[Annotation, bool]]:
        stored = []
        insert = (f"INSERT INTO annotations ({', '.join(EXPORT_COLUMNS)}) VALUES "
                  f"({', '.join('?' * len(EXPORT_COLUMNS))}) ON CONFLICT(uid) DO NOTHING")
        created, updated = EXPORT_COLUMNS.index("created_utc"), EXPORT_COLUMNS.index(
            "updated_utc")
        with self._write() as con:
            now = utc_now()
            for a in annotations:
                check_record(a)
                values = [a.__dict__[c] for c in EXPORT_COLUMNS]
                values[created] = values[created] or now
                values[updated] = values[updated] or values[created]
                try:
                    cursor = con.execute(insert, values)
                except sqlite3.IntegrityError as exc:
                    raise DataError(_integrity_message(exc, a, con)) from None
                if cursor.rowcount:
                    stored.append((Annotation.from_row([*values, cursor.lastrowid]), True))
                else:
                    stored.append((self._by_uid(a.uid), False))
        return stored

    @_translated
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

    @_translated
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
                    check_record(a)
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
    @_translated
    def get(self, annotation_id: int) -> Annotation | None:
        """The annotation of that id, or None (any int: an id beyond 64 bits is none)."""
        if not INT64[0] <= annotation_id <= INT64[1]:
            return None
        row = self.con.execute("SELECT * FROM annotations WHERE id = ?",
                               (annotation_id,)).fetchone()
        return _from_row(row) if row is not None else None

    @_translated
    def _by_uid(self, uid: str) -> Annotation:
        return _from_row(self.con.execute("SELECT * FROM annotations WHERE uid = ?",
                                          (uid,)).fetchone())

    @_translated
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

    @_translated
    def query_columns(self, columns: Sequence[str], **filters) -> list[tuple]:
        """Rows of ``columns`` (plain tuples) matching :meth:`query`'s filters, in its order:
        what ``list`` prints without building 100,000 objects."""
        unknown = set(columns) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown column(s) {sorted(unknown)}")
        return self._select(columns, **filters).fetchall()

    @_translated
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

    @_translated
    def count(self) -> int:
        return self.con.execute("SELECT count(*) FROM annotations").fetchone()[0]

    @_translated
    def counts_by_tag(self) -> list[tuple[str, str, int]]:
        """(tag, source, count) rows."""
        return [tuple(r) for r in self.con.execute(
            "SELECT tag, source, count(*) FROM annotations GROUP BY tag, source ORDER BY tag, "
            "source")]

    @_translated
    def schema_history(self) -> list[tuple[int, str]]:
        return [tuple(r) for r in self.con.execute(
            "SELECT version, applied_utc FROM schema_version ORDER BY version")]


# ----------------------------------------------------------------------------------- helpers
def _from_row(row: sqlite3.Row) -> Annotation:
    return Annotation(**{c: row[c] for c in COLUMNS})


def _integrity_message(exc: sqlite3.IntegrityError, a: Annotation,
                       con: sqlite3.Connection) -> str:
    if "FOREIGN KEY" in str(exc):
        known = ", ".join(r[0] for r in con.execute("SELECT name FROM tags ORDER BY name"))
        return f"field tag: unknown tag {a.tag!r} (known: {known})"
    return f"annotation refused by the database: {exc}"
