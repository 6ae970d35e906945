"""Terminal safety (workbench.annotate.terminal and every command that prints stored text): a
note, author or tag description cannot send escape sequences to the user's terminal."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import run_cli
from workbench.annotate.records import Annotation
from workbench.annotate.store import AnnotationStore
from workbench.annotate.terminal import printable

#: Clear the screen, retitle the window, a C1 CSI (8-bit), a right-to-left override, BEL, a
#: newline that would start a fake row.
HOSTILE_NOTE = ("\x1b[2J\x1b]0;pwned\x07 \x9b31m red\u202eevil\n"
                "     9  0000  5   fake row")
HOSTILE_AUTHOR = "\x1b[31mmallory"
#: What a terminal would obey: C0 (but none here is printed raw), DEL, C1, bidi overrides.
RAW = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


@pytest.fixture
def hostile_db(tmp_path, world_root, refs) -> Path:
    db = tmp_path / "h.sqlite"
    with AnnotationStore(db) as store:
        store.add([Annotation(data_root=str(world_root.resolve()), seq="0000", frame=5,
                              target="gt", gt_id=refs["gt"], tag="other", note=HOSTILE_NOTE,
                              author=HOSTILE_AUTHOR)])
        store.add_tag("glare", "sun \x1b[5mblinking\x1b[0m in the lens")
    return db


def test_printable_spells_out_what_a_terminal_would_obey():
    assert printable("a\x1b[2Jb\n\t\x9b\u202e\u2028ok é") == \
        "a\\x1b[2Jb\\n\\t\\x9b\\u202e\\u2028ok é"


def test_list_escapes_control_characters_and_keeps_one_row_per_annotation(hostile_db):
    result = run_cli("--db", str(hostile_db), "list")
    assert result.returncode == 0, result.stderr
    assert not RAW.search(result.stdout + result.stderr)
    rows = result.stdout.splitlines()
    assert len(rows) == 2                                   # the header and one annotation
    assert "\\x1b[2J\\x1b]0;pwned\\x07 \\x9b31m red\\u202eevil\\n" in rows[1]
    assert "\\x1b[31mm" in rows[1]                           # the author, cut to 10 columns


def test_list_json_escapes_them_and_stays_the_same_json(hostile_db):
    result = run_cli("--db", str(hostile_db), "list", "--json")
    assert result.returncode == 0, result.stderr
    assert not RAW.search(result.stdout)
    (row,) = json.loads(result.stdout)
    assert row["note"] == HOSTILE_NOTE and row["author"] == HOSTILE_AUTHOR


def test_remove_and_tags_print_stored_text_escaped(hostile_db):
    tags = run_cli("--db", str(hostile_db), "tags")
    assert tags.returncode == 0 and "sun \\x1b[5mblinking\\x1b[0m in the lens" in tags.stdout
    removed = run_cli("--db", str(hostile_db), "remove", "1")
    assert removed.returncode == 0 and "(human, \\x1b[31mmallory)" in removed.stdout
    assert not RAW.search(tags.stdout + removed.stdout)
