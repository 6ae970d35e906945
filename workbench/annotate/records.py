"""One annotation as a value: the :class:`Annotation` record, its columns, and how a row of an
exported file becomes one.

The fields are the columns of the ``annotations`` table (:mod:`.schema` has the layout and what
each target refers to). Every writer of the store checks a record with :func:`check_record`
first, so what the database holds can always be listed, exported and imported again: integers
within SQLite's 64 bits (frames within :data:`tracker.kitti.MAX_FRAME`), text without NUL
characters (a NUL would make the exported csv a binary file), a uid of 32 hex digits.
"""

from __future__ import annotations

import functools
import getpass
import json
import re
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from datetime import datetime, timezone

from tracker.errors import DataError

TARGETS = ("track", "det", "link", "gt", "frames", "event")
SOURCES = ("auto", "human")
TAG_NAME = re.compile(r"^[a-z][a-z0-9-]{0,39}$")
UID = re.compile(r"^[0-9a-f]{32}$")
#: SQLite's INTEGER is 64 bits: a larger Python int cannot be stored (OverflowError).
INT64 = (-2**63, 2**63 - 1)


def utc_now() -> str:
    """ISO 8601 UTC with milliseconds, e.g. ``2026-05-09T07:35:25.123Z`` (sorts as text)."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def login_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):      # no passwd entry and no LOGNAME (some containers)
        return "unknown"


@dataclass(frozen=True)
class Annotation:
    """One annotation (a row of ``annotations``); see :mod:`.schema` for the fields.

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
#: Integer columns (their ranges: :func:`int_range`).
INT_COLUMNS = frozenset({"frame", "frame_stop", "track_id", "det", "link_src_frame", "link_src",
                         "link_dst", "gt_id", "id"})
TEXT_COLUMNS = tuple(c for c in COLUMNS if c not in INT_COLUMNS)


@functools.cache
def int_range(name: str) -> tuple[int, int]:
    """The inclusive range of an integer column: frames those of :data:`tracker.kitti.MAX_FRAME`
    (imported here, not at module load: ``list`` needs neither it nor numpy), ids 64 bits."""
    from tracker.kitti import MAX_FRAME

    return {"frame": (0, MAX_FRAME), "frame_stop": (1, MAX_FRAME + 1)}.get(name, INT64)


def canonical_correction(correction: dict | None) -> str | None:
    return None if correction is None else json.dumps(correction, sort_keys=True,
                                                      separators=(",", ":"))


def check_record(a: Annotation) -> None:
    """DataError "field NAME: ..." unless ``a`` can be stored and read back (module docstring);
    references to the data are :mod:`.references`' job."""
    if a.target not in TARGETS:
        raise DataError(f"field target: {a.target!r} is not one of {', '.join(TARGETS)}")
    if a.source not in SOURCES:
        raise DataError(f"field source: {a.source!r} is not auto or human")
    if not isinstance(a.uid, str) or not UID.match(a.uid):
        raise DataError(f"field uid: {a.uid!r} is not 32 lower-case hex digits")
    for name in INT_COLUMNS:
        lo, hi = int_range(name)
        value = getattr(a, name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or not lo <= value <= hi):
            raise DataError(f"field {name}: {value!r} is not an integer in [{lo}, {hi}]")
    for name in TEXT_COLUMNS:
        value = getattr(a, name)
        if value is not None and (not isinstance(value, str) or "\0" in value):
            raise DataError(f"field {name}: expected text without NUL characters, got "
                            f"{value!r}")
    if a.correction is not None and a.target != "gt":
        raise DataError("field correction: only a gt annotation carries a label correction")


def parse_int(value, name: str) -> int | None:
    """An int column from text or JSON (``''`` / None -> None), within its range."""
    if value is None or value == "":
        return None
    lo, hi = int_range(name)
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise DataError(f"field {name}: expected an integer, got {value!r}")
    try:
        number = value if isinstance(value, int) else int(value.strip())
    except ValueError:
        raise DataError(f"field {name}: expected an integer, got {value!r}") from None
    if not lo <= number <= hi:
        raise DataError(f"field {name}: {number} is outside [{lo}, {hi}]")
    return number


def annotation_from_mapping(values: dict) -> Annotation:
    """An :class:`Annotation` from an export row (csv: text cells, json: typed values).

    Raises :class:`DataError` naming the field on a missing or mistyped value: integers for
    the integer columns, text for the others (a JSON list or number where text belongs is
    refused, not turned into its Python spelling), a JSON object for ``correction`` (or its
    JSON text, as csv carries it).
    """
    unknown = set(values) - set(COLUMNS)
    if unknown:
        raise DataError(f"unknown field(s) {', '.join(sorted(map(repr, unknown)))} (expected "
                        f"{', '.join(EXPORT_COLUMNS)})")
    out = {}
    for column in EXPORT_COLUMNS:
        value = values.get(column)
        if column in INT_COLUMNS:
            out[column] = parse_int(value, column)
        elif value is None or value == "":
            out[column] = None
        elif column == "correction" and isinstance(value, dict):
            out[column] = canonical_correction(value)
        elif isinstance(value, str):
            out[column] = value
        else:
            raise DataError(f"field {column}: expected text, got {type(value).__name__} "
                            f"{value!r}")
    for required in ("data_root", "seq", "frame", "target", "tag", "source", "author", "uid",
                     "created_utc"):
        if out[required] is None:
            raise DataError(f"field {required}: missing")
    out["note"] = out["note"] or ""
    out["updated_utc"] = out["updated_utc"] or out["created_utc"]
    if out["correction"] is not None:
        try:
            correction = json.loads(out["correction"])
        except json.JSONDecodeError as exc:
            raise DataError(f"field correction: not JSON ({exc})") from None
        except RecursionError:
            raise DataError("field correction: JSON nested too deeply") from None
        if not isinstance(correction, dict):
            raise DataError(f"field correction: expected an object {{\"op\": ...}}, got "
                            f"{type(correction).__name__} {correction!r}")
        out["correction"] = canonical_correction(correction)
    return Annotation(**out)
