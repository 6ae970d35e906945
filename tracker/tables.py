"""Strict parsing of text tables into typed columns, every error naming the file, line and field.

One parser serves every table the KITTI formats hold (:mod:`tracker.kitti`: labels, results,
detections in three layouts): a file is read in chunks (:func:`tracker.textfile.
iter_line_chunks`), the field count of every non-blank line checked, and each field typed as a
whole column (numpy), falling back to row-by-row parsing only to name the offending line.
Integers are strict (``7`` or an integral decimal such as ``7.0``; ``2.7``, ``1e308`` and values
beyond int64 are errors, never truncated), floats finite.

A file of plain numeric rows (one field count, no blank line, no integral decimal in an integer
field) is first read whole by numpy's C reader (``np.loadtxt``), about 2.4 times faster; where
that reader refuses anything, or its result breaks a rule above, the strict parser reads the file
from the start, so what is accepted and every message are the same either way.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.errors import DataError
from tracker.textfile import UTF8_BOM, UTF16_BOMS, iter_line_chunks, open_checked

#: Files up to this size may be read whole by the fast reader (larger: in chunks, bounded memory).
FAST_MAX_BYTES = 16 << 20
#: Longest text field the fast reader keeps (a longer one sends the file to the strict parser).
_FAST_TEXT_CHARS = 32

#: A parser of a text column: (path, (N,) line numbers, N texts) -> (N,) array.
TextParser = Callable[[Path, np.ndarray, list[str]], np.ndarray]


@dataclass(frozen=True, eq=False)
class Table:
    """The parsed rows of a file: (N,) line numbers, (N,) field counts, one array per field."""

    path: Path
    line: np.ndarray
    n_fields: np.ndarray
    columns: dict[str, np.ndarray]

    def where(self, row: int) -> str:
        """``PATH:LINE`` of row ``row``, for messages."""
        return f"{self.path}:{int(self.line[row])}"


def read_table(path: Path, names: tuple[str, ...], counts: tuple[int, ...], sep: str | None,
               what: str, int_ranges: dict[str, tuple[int, int]],
               text_parsers: dict[str, TextParser], bounds: dict[str, tuple[int, str]],
               missing: str) -> Table:
    """Parse the non-blank lines of a file: field counts checked, every field typed.

    ``names``: the fields in order; ``counts``: the field counts a line may have (a line with
    fewer than ``max(counts)`` gets ``missing`` for its trailing fields); ``sep``: the
    separator (None: whitespace); ``what``: the kind of file, for messages. Fields named in
    ``int_ranges`` are strict integers within their inclusive (lo, hi), ``bounds`` gives some of
    them a tighter upper bound and the words that explain it; fields in ``text_parsers`` are
    parsed by theirs; every other field is a finite float. Memory: the output arrays plus one
    chunk of text.
    """
    fast = _read_fast(path, names, counts, sep, what, int_ranges, text_parsers, bounds,
                      missing)
    if fast is not None:
        return fast
    width = max(counts)
    lines, n_fields, parts = [], [], {name: [] for name in names[:width]}
    for chunk in iter_line_chunks(path, what):
        rows, chunk_lines = [], []
        for line_no, text in chunk:
            if not text.strip():
                continue
            # Fields around a separator keep their spaces: the number parsers accept them
            # (as float() does), text fields are stripped below.
            fields = text.split(sep)
            if len(fields) not in counts:
                want = " or ".join(str(c) for c in counts)
                raise DataError(f"{path}:{line_no}: expected {want} fields "
                                f"({' '.join(names[:width])}), got {len(fields)}")
            rows.append(fields)
            chunk_lines.append(line_no)
        if not rows:
            continue
        line = np.asarray(chunk_lines, np.int64)
        sizes = np.fromiter((len(r) for r in rows), np.int64, len(rows))
        if (sizes < width).any():
            rows = [r + [missing] * (width - len(r)) for r in rows]
        for i, name in enumerate(names[:width]):
            texts = [r[i] for r in rows]
            if name in text_parsers:
                if sep:
                    texts = [text.strip() for text in texts]
                parts[name].append(text_parsers[name](path, line, texts))
            elif name in int_ranges:
                parts[name].append(parse_ints(path, line, texts, name, int_ranges[name],
                                              bounds.get(name)))
            else:
                parts[name].append(parse_floats(path, line, texts, name))
        lines.append(line)
        n_fields.append(sizes)
    if not lines:
        empty = {name: np.zeros(0, "<U16") if name in text_parsers else
                 np.zeros(0, np.int64 if name in int_ranges else np.float64)
                 for name in names[:width]}
        return Table(path, np.zeros(0, np.int64), np.zeros(0, np.int64), empty)
    return Table(path, np.concatenate(lines), np.concatenate(n_fields),
                 {name: np.concatenate(p) for name, p in parts.items()})


def _read_fast(path: Path, names: tuple[str, ...], counts: tuple[int, ...], sep: str | None,
               what: str, int_ranges: dict[str, tuple[int, int]],
               text_parsers: dict[str, TextParser], bounds: dict[str, tuple[int, str]],
               missing: str) -> Table | None:
    """The table of :func:`read_table` read whole by ``np.loadtxt``, or None where the strict
    parser must read the file: too large, not plain UTF-8 text, blank lines (their line numbers),
    rows of another field count than the first, or any value the rules refuse (the strict
    parser then names it)."""
    with open_checked(path, what) as handle:
        if os.fstat(handle.fileno()).st_size > FAST_MAX_BYTES:
            return None
        data = handle.read()
    if not data or b"\0" in data or data.startswith((UTF8_BOM, *UTF16_BOMS)):
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    lines = text.split("\n")
    if not lines[-1]:
        lines.pop()
    if not lines or any(not line.strip() for line in lines):
        return None
    width = len(lines[0].split(sep))
    if width not in counts:
        return None
    dtype = [(name, f"U{_FAST_TEXT_CHARS}" if name in text_parsers else
              np.int64 if name in int_ranges else np.float64) for name in names[:width]]
    try:
        rows = np.loadtxt(lines, dtype=dtype, delimiter=sep, comments=None, ndmin=1,
                          encoding=None)
    except (ValueError, OverflowError):
        return None
    if len(rows) != len(lines):
        return None
    line = np.arange(1, len(lines) + 1, dtype=np.int64)
    columns: dict[str, np.ndarray] = {}
    for name in names[:width]:
        values = rows[name]
        if name in text_parsers:
            if (np.char.str_len(values) >= _FAST_TEXT_CHARS).any():
                return None
            try:
                values = text_parsers[name](path, line, values.tolist())
            except DataError:
                return None
        elif name in int_ranges:
            lo, hi, _ = _int_limits(int_ranges[name], bounds.get(name))
            if ((values < lo) | (values > hi)).any():
                return None
        elif not np.isfinite(values).all():
            return None
        columns[name] = np.ascontiguousarray(values)
    for name in names[width:max(counts)]:      # trailing fields a shorter file leaves out
        if name in text_parsers or name in int_ranges:
            return None
        columns[name] = np.full(len(lines), float(missing))
    return Table(path, line, np.full(len(lines), width, np.int64), columns)


def parse_floats(path: Path, line: np.ndarray, texts: list[str], name: str) -> np.ndarray:
    """(N,) float64 of finite numbers; DataError naming the line otherwise."""
    try:
        values = np.array(texts, dtype=np.float64)
    except ValueError:
        values = np.empty(len(texts))
        for r, text in enumerate(texts):     # row by row only to name the offending line
            try:
                values[r] = float(text)
            except ValueError:
                raise DataError(f"{path}:{line[r]}: field {name}: not a number ({text!r})"
                                ) from None
    bad = ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad))
        raise DataError(f"{path}:{line[r]}: field {name}: NaN or infinite ({texts[r]!r})")
    return values


def _int_limits(limits: tuple[int, int], bound: tuple[int, str] | None
                ) -> tuple[int, int, str]:
    """(lo, hi, the words of the rule a value outside breaks) of an integer field: its inclusive
    ``limits``, ``bound`` a tighter upper bound with its own words."""
    lo, hi = limits
    if bound is not None and bound[0] < hi:
        return lo, bound[0], bound[1]
    return lo, hi, f"is out of range [{lo}, {hi}]"


def parse_ints(path: Path, line: np.ndarray, texts: list[str], name: str,
               limits: tuple[int, int], bound: tuple[int, str] | None = None) -> np.ndarray:
    """(N,) int64 of strict integers (or integral decimals like ``3.0``) within the inclusive
    ``limits`` (``bound``: a tighter upper bound and the words that explain it)."""
    lo, hi, rule = _int_limits(limits, bound)
    try:
        values = np.array(texts, dtype=np.int64)
    except (ValueError, OverflowError):
        values = np.empty(len(texts), np.int64)
        for r, text in enumerate(texts):
            values[r] = parse_int(path, int(line[r]), text, name, lo, 2**63 - 1)
    bad = (values < lo) | (values > hi)
    if bad.any():
        r = int(np.argmax(bad))
        raise DataError(f"{path}:{line[r]}: field {name}: {texts[r]} {rule}")
    return values


def parse_int(path: Path, line_no: int, text: str, name: str, lo: int, hi: int) -> int:
    """One strict integer in [lo, hi]; DataError naming the file, line and field otherwise."""
    try:
        value = int(text)
    except ValueError:
        try:
            number = float(text)
        except ValueError:
            raise DataError(f"{path}:{line_no}: field {name}: not an integer ({text!r})"
                            ) from None
        if not (np.isfinite(number) and number == int(number) and abs(number) < 2**53):
            raise DataError(f"{path}:{line_no}: field {name}: not an integer ({text!r})"
                            ) from None
        value = int(number)
    if not lo <= value <= hi:
        raise DataError(f"{path}:{line_no}: field {name}: {text} is out of range [{lo}, {hi}]")
    return value
