"""Reading the project's text inputs: one place that turns an unreadable file into a DataError.

Every text reader of the core (labels, results, detections, calibration, oxts, seqmaps) reads
its file through :func:`iter_lines`, so a missing file, a folder where a file was expected, a
permission problem, binary data and text that is not UTF-8 (UTF-16, latin-1) all end in the
same kind of message, naming the file and, where it can, the line::

    data/0000.txt:12: not UTF-8 text (byte 0xe9 at column 31; KITTI files are ASCII)

Lines are decoded one at a time and yielded in chunks, so a reader's memory does not grow with
the file beyond what it keeps (a million-line detection file is never held as one string).

JSON inputs (model files, the header of a learned model) go through :func:`parse_json`, which
refuses text nested deeper than :data:`MAX_JSON_DEPTH`: Python's parser raises RecursionError
near depth 1000 (an internal error, exit 1, unless caught), and a depth just below that would
break the writers that copy a model's notes into a manifest later.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tracker.errors import DataError

#: Lines per chunk of :func:`iter_line_chunks` (a few MB of text).
CHUNK_LINES = 1 << 16
UTF8_BOM = b"\xef\xbb\xbf"
UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
#: Deepest nesting of arrays and objects :func:`parse_json` accepts (the project's own files
#: nest 4 levels; notes written by hand may add a few).
MAX_JSON_DEPTH = 64


def open_checked(path: str | Path, what: str = "file"):
    """``open(path, "rb")``, or a DataError naming the file when it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: {what} not found")
    if path.is_dir():
        raise DataError(f"{path}: is a folder, expected a {what}")
    try:
        return path.open("rb")
    except OSError as exc:
        raise DataError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def iter_line_chunks(path: str | Path, what: str = "file",
                     chunk_lines: int = CHUNK_LINES) -> Iterator[list[tuple[int, str]]]:
    """Chunks of ``(line number, text)`` (1-based, newline stripped) of a UTF-8 text file.

    Blank lines are yielded too (readers decide what they mean). A UTF-8 byte-order mark is
    skipped. Raises :class:`DataError` naming the file (and line) for a missing or unreadable
    file, binary data (a NUL byte) or bytes that are not UTF-8.
    """
    path = Path(path)
    chunk: list[tuple[int, str]] = []
    with open_checked(path, what) as handle:
        try:
            for line_no, raw in enumerate(handle, start=1):
                if line_no == 1:
                    if raw.startswith(UTF16_BOMS):
                        raise DataError(f"{path}: UTF-16 text (byte-order mark); save it as "
                                        f"UTF-8 / ASCII")
                    if raw.startswith(UTF8_BOM):
                        raw = raw[len(UTF8_BOM):]
                chunk.append((line_no, _decode(path, line_no, raw)))
                if len(chunk) >= chunk_lines:
                    yield chunk
                    chunk = []
        except OSError as exc:
            raise DataError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if chunk:
        yield chunk


def iter_lines(path: str | Path, what: str = "file",
               chunk_lines: int = CHUNK_LINES) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of every line (see :func:`iter_line_chunks`); lines are read
    ``chunk_lines`` at a time (a reader that stops early: a small chunk)."""
    for chunk in iter_line_chunks(path, what, chunk_lines):
        yield from chunk


def _decode(path: Path, line_no: int, raw: bytes) -> str:
    if b"\0" in raw:
        raise DataError(f"{path}:{line_no}: binary data (a NUL byte at column "
                        f"{raw.index(0) + 1}), expected text")
    try:
        return raw.decode("utf-8").rstrip("\r\n")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}:{line_no}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                        f"column {exc.start + 1}; KITTI files are ASCII)") from None


def json_depth(value: Any) -> int:
    """How deep arrays and objects nest in a parsed JSON value (a scalar: 0). Iterative, so
    any depth the parser returned is measured without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else \
            item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in children)
    return deepest


def parse_json(text: str, source: str | Path, what: str = "JSON",
               max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads(text)``, or a DataError naming ``source``: text that is not JSON, or that
    nests arrays and objects deeper than ``max_depth`` (module docstring; the parser's own
    RecursionError, beyond depth ~1000, is one of these too)."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise DataError(f"{source}: {what} nested too deep (at most {max_depth} levels)"
                        ) from None
    except ValueError as exc:
        raise DataError(f"{source}: not {what} ({exc})") from None
    depth = json_depth(value)
    if depth > max_depth:
        raise DataError(f"{source}: {what} nested {depth} levels deep (at most {max_depth})")
    return value
