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
    return _UNSAFE.sub(_escape, str(text))


def json_printable(text: str) -> str:
    """JSON text with the characters JSON may carry raw but a terminal would obey (C1
    controls, direction overrides) written as ``\\uXXXX`` escapes: the same JSON value.

    Only inside strings can such characters occur in JSON, where ``\\uXXXX`` means the same.
    """
    return _UNSAFE.sub(lambda m: f"\\u{ord(m.group()):04x}", text)
