"""Annotations in files: the csv and json exports, and importing them (also into another
database, to share tags).

Formats (columns :data:`~workbench.annotate.records.EXPORT_COLUMNS`, ``uid`` the identity):

* **json**: ``{"format": "mot-workbench-annotations", "schema_version": 2, "annotations":
  [{...}, ...]}``, one object per line, typed values, ``correction`` an object.
* **csv**: RFC 4180 (CRLF line ends), a header of the column names, one row per annotation,
  empty cells for missing values, ``correction`` as JSON text. A spreadsheet runs a cell that
  begins with ``=``, ``+``, ``-`` or ``@`` (and, in some, a tab or carriage return) as a
  formula: such a text cell is written with a leading apostrophe (``'=HYPERLINK(...)``), the
  convention spreadsheets show as text. A text cell that begins with an apostrophe gets one
  more, so reading back removes exactly one leading apostrophe from every text cell that has
  one and the round trip is exact. Integer columns are numbers and are never changed.

Reading (:func:`read_annotations`) takes UTF-8 with or without a byte-order mark; UTF-16,
binary data, bad UTF-8 and a malformed csv or json are a DataError naming the file and line.
Writing an export to a file follows :mod:`tracker.outputs`' rule: :func:`is_export` is how an
earlier export is recognised (its first bytes), the only file ``--overwrite`` may replace.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TextIO

from tracker.errors import DataError
from tracker.textfile import iter_line_chunks
from workbench.annotate.records import (
    EXPORT_COLUMNS,
    INT_COLUMNS,
    Annotation,
    annotation_from_mapping,
)
from workbench.annotate.schema import SCHEMA_VERSION

JSON_FORMAT = "mot-workbench-annotations"
CSV_HEADER = ",".join(EXPORT_COLUMNS)
#: First characters that make a spreadsheet evaluate a cell, and the apostrophe that escapes.
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
ESCAPE = "'"


# ---------------------------------------------------------------------------------- writing
def neutralise(text: str) -> str:
    """A csv text cell a spreadsheet shows as text (module docstring)."""
    return ESCAPE + text if text.startswith((*FORMULA_START, ESCAPE)) else text


def restore(text: str) -> str:
    """The inverse of :func:`neutralise`."""
    return text[1:] if text.startswith(ESCAPE) else text


def write_csv(rows: Iterable[Annotation], out: TextIO) -> None:
    """RFC 4180 csv: CRLF line ends, which also makes the csv module quote a cell holding a
    lone carriage return (with ``\n`` line ends it would not, and the row would split)."""
    writer = csv.writer(out, lineterminator="\r\n")
    writer.writerow(EXPORT_COLUMNS)
    for a in rows:
        cells = []
        for c in EXPORT_COLUMNS:
            value = getattr(a, c)
            cells.append("" if value is None else value if c in INT_COLUMNS
                         else neutralise(value))
        writer.writerow(cells)


def write_json(rows: Iterable[Annotation], out: TextIO) -> None:
    header = json.dumps({"format": JSON_FORMAT, "schema_version": SCHEMA_VERSION})[:-1]
    body = ",\n".join(json.dumps({c: getattr(a, c) for c in EXPORT_COLUMNS}) for a in rows)
    out.write(f"{header}, \"annotations\": [\n{body}\n]}}\n")


def is_export(path: Path) -> bool:
    """True when ``path`` begins as a csv or json file :func:`write_csv` / :func:`write_json`
    wrote (its header line; a database, a label file or anything else is not)."""
    with open(path, "rb") as f:
        start = f.read(len(CSV_HEADER) + 64).removeprefix(b"\xef\xbb\xbf")
    text = start.decode("utf-8", errors="replace")
    return text.split("\n", 1)[0].rstrip("\r") == CSV_HEADER \
        or text.startswith(json.dumps({"format": JSON_FORMAT})[:-1])


# ---------------------------------------------------------------------------------- reading
def read_text(path: Path) -> str:
    """The text of an annotation file: UTF-8 (a byte-order mark dropped), checked line by line
    by :func:`tracker.textfile.iter_line_chunks` (UTF-16, NUL bytes, bad UTF-8: DataError
    naming the line)."""
    for _ in iter_line_chunks(path, "annotation file"):
        pass
    return path.read_bytes().decode("utf-8-sig")


def read_annotations(path: Path) -> list[tuple[str, dict]]:
    """(where, row) pairs of an exported csv or json file; ``where`` names file and row."""
    text = read_text(path)
    is_json = path.suffix.lower() == ".json" or text.lstrip()[:1] in ("{", "[")
    if is_json:
        return _json_rows(path, text)
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        header = reader.fieldnames
        if not header or "uid" not in header:
            raise DataError(f"{path}:1: not an annotation csv (the header has no uid column)")
        out = []
        for n, row in enumerate(reader, start=1):
            where = f"{path} row {n} (line {reader.line_num})"
            if None in row:
                raise DataError(f"{where}: more cells than the header has columns")
            out.append((where, {k: v if k in INT_COLUMNS or v is None else restore(v)
                                for k, v in row.items()}))
    except csv.Error as exc:
        raise DataError(f"{path}:{reader.line_num}: not a readable csv ({exc})") from None
    return out


def _json_rows(path: Path, text: str) -> list[tuple[str, dict]]:
    try:
        payload = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}:{exc.lineno}: not JSON ({exc.msg})") from None
    except RecursionError:
        raise DataError(f"{path}: JSON nested too deeply to be an annotation file") from None
    rows = payload.get("annotations") if isinstance(payload, dict) else payload
    if not isinstance(rows, list):
        raise DataError(f"{path}: expected a list of annotations (or an object with "
                        f"\"annotations\")")
    out = []
    for n, row in enumerate(rows, start=1):
        if not isinstance(row, dict):
            raise DataError(f"{path} row {n}: not an object")
        out.append((f"{path} row {n}", row))
    return out


# ---------------------------------------------------------------------------------- import
@dataclass(frozen=True)
class ImportResult:
    """What :func:`import_annotations` did: ``imported`` rows stored; ``present`` skipped, their
    uid already in the database (``differing`` of them, e.g. ``examples``, with other content
    than the stored copy, which is kept)."""

    imported: int
    present: int
    differing: int
    examples: tuple[str, ...]


def parse_rows(path: Path, rebase: Path | None = None) -> list[tuple[str, Annotation]]:
    """The annotations of an exported file, each with where it was read; ``rebase`` replaces
    every row's data root. DataError naming the row on a bad row or a uid repeated in the
    file (two rows claiming one identity: which one is meant cannot be known)."""
    annotations, first_seen = [], {}
    for where, values in read_annotations(path):
        try:
            a = annotation_from_mapping(values)
        except DataError as exc:
            raise DataError(f"{where}: {exc}; nothing imported") from None
        if rebase is not None:
            a = replace(a, data_root=str(Path(rebase).expanduser().resolve()))
        if a.uid in first_seen:
            raise DataError(f"{where}: uid {a.uid} repeats {first_seen[a.uid]} (a uid is one "
                            f"annotation; remove one of the rows); nothing imported")
        first_seen[a.uid] = where
        annotations.append((where, a))
    return annotations


def import_annotations(annotations: list[tuple[str, Annotation]], db: Path) -> ImportResult:
    """Check every row whose uid ``db`` lacks (tag, references to the data), then store them in
    one transaction; a bad row is a DataError naming it, and nothing is stored."""
    from workbench.annotate.references import DataIndex, check_annotation
    from workbench.annotate.store import AnnotationStore

    with AnnotationStore(db, readonly=True) as store:
        known_tags = store.tag_names()
        stored = {a.uid: a for a in store.query()}
    indexes: dict[str, DataIndex] = {}
    fresh, differing = [], []
    for where, a in annotations:
        if a.uid in stored:
            if _content(stored[a.uid]) != _content(a):
                differing.append(a.uid)
            continue
        try:
            if a.tag not in known_tags:
                raise DataError(f"field tag: unknown tag {a.tag!r} (known: "
                                f"{', '.join(sorted(known_tags))})")
            if a.data_root not in indexes:
                if not (Path(a.data_root) / "training").is_dir():
                    raise DataError(f"field data_root: {a.data_root} is not a data root here "
                                    f"(import --data ROOT rebases every row)")
                indexes[a.data_root] = DataIndex(a.data_root)
            check_annotation(indexes[a.data_root], a, require_results=False)
        except DataError as exc:
            raise DataError(f"{where}: {exc}; nothing imported") from None
        fresh.append(a)
    imported = 0
    if fresh:                           # (nothing new: the database is not even opened to write)
        with AnnotationStore(db) as store:
            imported = store.insert_new(fresh)
    present = len(annotations) - imported
    return ImportResult(imported, present, len(differing), tuple(differing[:3]))


def _content(a: Annotation) -> tuple:
    return tuple(getattr(a, c) for c in EXPORT_COLUMNS)
