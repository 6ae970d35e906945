"""Export and import (workbench.annotate.exchange and the export/import commands): the writer
rule, atomic replacement, spreadsheet-safe csv with an exact round trip, and every malformed
file refused with exit 2 naming the file and row."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import (
    add_one_of_each,
    annotate,
    file_state,
    one_error_line,
    refused,
    run_cli,
)
from workbench.annotate.records import Annotation
from workbench.annotate.store import AnnotationStore


@pytest.fixture(scope="module")
def made(world_root, sim_results, refs, tmp_path_factory) -> dict[str, Path]:
    """A database holding one annotation of every kind, and its csv and json exports."""
    folder = tmp_path_factory.mktemp("made")
    path = folder / "a.sqlite"
    add_one_of_each(None, path, world_root, sim_results, refs)
    for fmt in ("csv", "json"):
        assert annotate(None, "--db", path, "export", "--format", fmt, "--out",
                        folder / f"x.{fmt}")[0] == 0
    return {"db": path, "csv": folder / "x.csv", "json": folder / "x.json"}


@pytest.fixture
def db(made, tmp_path) -> Path:
    """A copy of the database, this test's own."""
    path = tmp_path / "a.sqlite"
    shutil.copyfile(made["db"], path)
    return path


# ------------------------------------------------------------------------- the writer rule
def test_export_never_replaces_the_database(db):
    before = file_state(db)
    for fmt in ("csv", "json"):
        for extra in ([], ["--overwrite"]):
            line = one_error_line(run_cli("--db", str(db), "export", "--format", fmt, "--out",
                                          str(db), *extra))
            assert line == (f"error: --out {db}: is the annotation database (--db); choose "
                            f"another file name")
    assert file_state(db) == before
    with AnnotationStore(db, readonly=True) as store:      # and it still works
        assert store.count() == 10


@pytest.mark.parametrize("target, fmt", [("a label file", "csv"), ("a text file", "json"),
                                         ("another json file", "json"),
                                         ("the database's -wal file", "csv")])
def test_export_never_replaces_a_file_it_did_not_write(capsys, db, tmp_path, world_root,
                                                       target, fmt):
    out = {"a label file": tmp_path / "0000.txt", "a text file": tmp_path / "notes.txt",
           "another json file": tmp_path / "other.json",
           "the database's -wal file": db.with_name(db.name + "-wal")}[target]
    if target == "a label file":
        shutil.copyfile(world_root / "training" / "label_02" / "0000.txt", out)
    elif target == "a text file":
        out.write_text("my notes\n")
    elif target == "another json file":
        out.write_text('{"format": "something else"}\n')
    else:
        out.write_bytes(b"")
    before = file_state(out)
    for extra in ([], ["--overwrite"]):         # --overwrite replaces only an export
        line = refused(capsys, "--db", db, "export", "--format", fmt, "--out", out, *extra)
        assert f"--out {out}" in line and ("never replaced" in line or "database" in line)
        assert file_state(out) == before


def test_export_replaces_its_own_previous_export_only_with_overwrite(db, tmp_path):
    out = tmp_path / "shared" / "tags.csv"
    first = run_cli("--db", str(db), "export", "--format", "csv", "--out", str(out),
                    "--seq", "0000", "--tag", "occlusion")
    assert first.returncode == 0, first.stderr
    assert "wrote 1 annotations" in first.stdout
    before = file_state(out)
    line = one_error_line(run_cli("--db", str(db), "export", "--format", "csv", "--out",
                                  str(out)))
    assert "pass --overwrite" in line and file_state(out) == before
    kept = tmp_path / "kept-link.csv"
    os.link(out, kept)                          # a second name of the first export's inode
    replaced = run_cli("--db", str(db), "export", "--format", "json", "--out", str(out),
                       "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    # Written beside and renamed into place: the old inode keeps the old content whole, the
    # name now holds the whole new export, and no temporary is left in the folder.
    assert kept.read_bytes() == before[0]
    assert os.stat(out).st_ino != os.stat(kept).st_ino
    assert len(json.loads(out.read_text())["annotations"]) == 10
    assert sorted(p.name for p in out.parent.iterdir()) == ["tags.csv"]


# ------------------------------------------------------------------------ spreadsheet safety
HOSTILE = ["=HYPERLINK(\"http://evil.example\",\"click\")", "+1+2", "-3", "@SUM(A1:A9)",
           "\tTAB", "\rCR", "'already quoted", "''two", "plain text", "a=b", ""]


def test_csv_cells_that_start_a_formula_are_neutralised_and_import_restores_them(
        capsys, tmp_path, world_root, refs):
    db = tmp_path / "h.sqlite"
    rows = [Annotation(data_root=str(world_root.resolve()), seq="0000", frame=5, target="gt",
                       gt_id=refs["gt"], tag="other", note=text, author=author)
            for text, author in zip(HOSTILE, ["=cmd|' /C calc'!A0", *HOSTILE[1:-1], "ana"],
                                    strict=True)]
    with AnnotationStore(db) as store:
        store.add(rows)
    out = tmp_path / "h.csv"
    assert annotate(capsys, "--db", db, "export", "--format", "csv", "--out", out)[0] == 0
    cells = list(csv.DictReader(out.open(newline="")))
    text_cells = [c for row in cells for k, c in row.items() if k not in (
        "frame", "frame_stop", "track_id", "det", "link_src_frame", "link_src", "link_dst",
        "gt_id")]
    # No text cell begins with a formula character: each such cell has an apostrophe first.
    assert text_cells and not any(c.startswith(("=", "+", "-", "@", "\t", "\r"))
                                  for c in text_cells)
    assert cells[0]["note"] == "'=HYPERLINK(\"http://evil.example\",\"click\")"
    assert cells[0]["author"] == "'=cmd|' /C calc'!A0"
    assert [c["note"] for c in cells[6:8]] == ["''already quoted", "'''two"]
    # Integer columns stay numbers (a GT id, a frame), never prefixed.
    assert cells[0]["frame"] == "5" and cells[0]["gt_id"] == str(refs["gt"])
    fresh = tmp_path / "fresh.sqlite"
    code, printed, err = annotate(capsys, "--db", fresh, "import", out)
    assert code == 0 and f"imported {len(HOSTILE)} " in printed, err
    with AnnotationStore(db, readonly=True) as a, AnnotationStore(fresh, readonly=True) as b:
        original = [{k: v for k, v in r.as_dict().items() if k != "id"} for r in a.query()]
        copied = [{k: v for k, v in r.as_dict().items() if k != "id"} for r in b.query()]
    assert copied == original
    assert sorted(r["note"] for r in copied) == sorted(HOSTILE)


# ------------------------------------------------------------------------------ reading
#: The cases whose exit code is checked on a real process (the others in this process:
#: ``main`` returns the code the process exits with).
IN_A_PROCESS = {"utf-16", "binary", "json-list", "csv-string"}


def refused_import(capsys, case: str, path: Path, target: Path) -> str:
    if case in IN_A_PROCESS:
        return one_error_line(run_cli("--db", str(target), "import", str(path)))
    return refused(capsys, "--db", target, "import", path)


def test_a_csv_with_a_byte_order_mark_is_read(capsys, made, tmp_path):
    bom = tmp_path / "excel.csv"                  # what "CSV UTF-8" in a spreadsheet saves
    bom.write_bytes(b"\xef\xbb\xbf" + made["csv"].read_bytes())
    code, printed, err = annotate(capsys, "--db", tmp_path / "fresh.sqlite", "import", bom)
    assert code == 0 and "imported 10 " in printed, err


@pytest.mark.parametrize("kind", ["utf-16", "binary", "latin-1", "bad csv quoting"])
def test_an_unreadable_file_is_refused_naming_it(capsys, made, tmp_path, kind):
    exported = made["csv"]
    path = tmp_path / f"broken-{kind}.csv"
    if kind == "utf-16":
        path.write_bytes(exported.read_text(encoding="utf-8").encode("utf-16"))
    elif kind == "binary":
        path.write_bytes(bytes(range(256)) * 8)
    elif kind == "latin-1":
        path.write_bytes(exported.read_bytes().replace("ünïcode".encode(),
                                                       "ünïcode".encode("latin-1")))
    else:
        path.write_text(exported.read_text().replace("\n", '\n"unterminated', 1) + "\n",
                        encoding="utf-8")
    target = tmp_path / "target.sqlite"
    assert str(path) in refused_import(capsys, kind, path, target)
    assert not target.exists()


@pytest.mark.parametrize("case, value", [
    ("json-list", [1, 2]), ("json-string", "fix it"), ("json-number", 7), ("csv-list", "[1, 2]"),
    ("csv-string", '"fix it"'), ("json-fields-list", {"op": "modify", "fields": [1]}),
    ("json-op-list", {"op": ["modify"]}),
    ("json-extra-key", {"op": "modify", "fields": {"h": 2}, "extra": 1})])
def test_a_correction_that_is_not_an_object_is_refused_naming_the_row(capsys, made, tmp_path,
                                                                      case, value):
    fmt = case.split("-")[0]
    path = tmp_path / f"bad.{fmt}"
    if fmt == "json":
        payload = json.loads(made["json"].read_text())
        row = next(i for i, r in enumerate(payload["annotations"]) if r["correction"])
        payload["annotations"][row]["correction"] = value
        path.write_text(json.dumps(payload))
    else:
        rows = list(csv.DictReader(made["csv"].open(newline="")))
        row = next(i for i, r in enumerate(rows) if r["correction"])
        rows[row]["correction"] = value
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
    target = tmp_path / "target.sqlite"
    line = refused_import(capsys, case, path, target)
    assert f"{path} row {row + 1}" in line and "field correction" in line
    assert "nothing imported" in line and not target.exists()


@pytest.mark.parametrize("column, value", [("frame", 10**30), ("gt_id", 2**63), ("frame", 2.5),
                                           ("note", ["a", "list"]), ("seq", 20)])
def test_json_values_of_the_wrong_type_or_beyond_64_bits_are_refused(capsys, made, tmp_path,
                                                                     column, value):
    payload = json.loads(made["json"].read_text())
    payload["annotations"][0][column] = value
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(payload))
    line = refused(capsys, "--db", tmp_path / "t.sqlite", "import", path)
    assert f"{path} row 1" in line and f"field {column}" in line


def test_a_uid_repeated_in_the_file_is_refused_naming_both_rows(capsys, made, tmp_path):
    rows = [r for r in csv.DictReader(made["csv"].open(newline="")) if "\n" not in r["note"]]
    # Three one-line rows: two annotations, the third repeating the first's uid (another tag).
    path = tmp_path / "dup.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows([rows[0], rows[1], {**rows[0], "tag": "other"}])
    target = tmp_path / "target.sqlite"
    line = refused(capsys, "--db", target, "import", path)
    assert f"{path} row 3 (line 4): uid {rows[0]['uid']} repeats {path} row 1 (line 2)" in line
    assert "nothing imported" in line and not target.exists()


def test_rows_already_present_are_counted_and_a_changed_one_is_reported(capsys, made, db,
                                                                        tmp_path):
    payload = json.loads(made["json"].read_text())
    payload["annotations"][0]["note"] = "edited elsewhere"
    path = tmp_path / "again.json"
    path.write_text(json.dumps(payload))
    before = file_state(db)
    code, printed, err = annotate(capsys, "--db", db, "import", path)
    assert code == 0, err
    uid = payload["annotations"][0]["uid"]
    assert "imported 0 annotations" in printed and "skipped 10 already there" in printed
    assert f"1 of them with other content than the stored copy, which is kept (uid {uid})" \
        in printed
    with AnnotationStore(db, readonly=True) as store:
        assert store.count() == 10 and "edited elsewhere" not in {a.note for a in store.query()}
    assert file_state(db) == before               # not even opened for writing
