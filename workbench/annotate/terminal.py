"""Text from the database, made safe to show on a terminal.

Notes, tags, authors and descriptions are anybody's text (a shared file, the review page): an
ESC or CSI in a note could move the cursor, rewrite what ``annotate list`` printed above it,
change the window title or, on some terminals, answer back as typed input. Every line the
annotate commands print goes through :func:`printable`, which spells such characters as
Python escapes (``\\x1b``, ``\\n``, ``\\u202e``), so the table stays one row per line and the
terminal shows what the text holds instead of obeying it.

Escaped: the C0 controls and DEL, the C1 controls (U+0080-U+009F, among them the 8-bit CSI),
and the invisible direction overrides and line separators (U+200E/F, U+202A-E, U+2066-9,
U+2028/9) that can make a line read in another order than it is stored.
"""

from __future__ import annotations

import re

_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069\u2028\u2029]")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(match: re.Match) -> str:
    char = match.group()
    code = ord(char)
    return _NAMED.get(char) or (f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")


def printable(text: str) -> str:
    """``text`` with every character of the module docstring escaped (others unchanged)."""
    text = str(text)
    # str.isprintable is false for every escaped character (and a few harmless ones, which
    # the expression then leaves alone): the common case costs one C loop, no regex.
    return text if text.isprintable() else _UNSAFE.sub(_escape, text)


#: What JSON may carry raw inside a string and a terminal would obey (JSON escapes C0 itself).
_JSON_UNSAFE = re.compile("[\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069\u2028\u2029]")


def json_printable(text: str) -> str:
    """JSON text (any layout) with the characters JSON may carry raw but a terminal would obey
    (DEL, C1 controls, direction overrides, line separators) written as ``\\uXXXX`` escapes:
    the same JSON value, as such characters occur only inside strings, where ``\\uXXXX``
    means the same. ASCII text without DEL (the common case) is returned as it is at once."""
    if text.isascii() and "\x7f" not in text:
        return text
    return _JSON_UNSAFE.sub(lambda m: f"\\u{ord(m.group()):04x}", text)
