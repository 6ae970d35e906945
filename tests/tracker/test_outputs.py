"""tracker.outputs: the one rule every writer follows (refuse what it did not write, replace its
own only with --overwrite and only when it holds nothing else) and whole-or-absent folders."""

from __future__ import annotations

import json

import pytest

from tracker.errors import DataError
from tracker.outputs import (
    STAMP,
    atomic_folder,
    check_output_file,
    check_output_folder,
    read_stamp,
    write_stamp,
)

WRITER = "python -m tool.one"


def _written(folder, writer=WRITER):
    with atomic_folder(folder, overwrite=False, writer=writer) as tmp:
        (tmp / "a.txt").write_text("a\n")
        (tmp / "sub").mkdir()
    return folder


def test_a_written_folder_carries_its_stamp(tmp_path):
    out = _written(tmp_path / "out")
    assert read_stamp(out) == {"written_by": WRITER, "entries": ["a.txt", "sub"]}
    assert sorted(p.name for p in out.iterdir()) == sorted([STAMP, "a.txt", "sub"])


def test_a_missing_or_empty_target_is_written(tmp_path):
    assert check_output_folder(tmp_path / "new", False, WRITER) == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    assert check_output_folder(tmp_path / "empty", False, WRITER) == tmp_path / "empty"


def test_its_own_output_needs_overwrite_and_is_then_replaced_whole(tmp_path):
    out = _written(tmp_path / "out")
    with pytest.raises(DataError, match="earlier output of python -m tool.one; pass "
                                        "--overwrite"):
        check_output_folder(out, False, WRITER)
    with atomic_folder(out, overwrite=True, writer=WRITER) as tmp:
        (tmp / "b.txt").write_text("b\n")
    assert sorted(p.name for p in out.iterdir()) == sorted([STAMP, "b.txt"])


def test_a_folder_another_command_wrote_is_never_replaced(tmp_path):
    out = _written(tmp_path / "out", writer="python -m tool.two")
    with pytest.raises(DataError, match="written by python -m tool.two, so python -m tool.one "
                                        "never replaces it"):
        check_output_folder(out, True, WRITER)


def test_a_folder_without_a_stamp_is_never_replaced(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    with pytest.raises(DataError, match="not an output of this project's commands"):
        check_output_folder(tmp_path / "mine", True, WRITER)
    (tmp_path / "mine" / STAMP).write_text("not json")       # a broken stamp is none
    with pytest.raises(DataError, match="not an output"):
        check_output_folder(tmp_path / "mine", True, WRITER)


def test_something_added_to_an_output_keeps_it_from_being_replaced(tmp_path):
    """The nested-report case: report/ holds report/kitti, which the first report did not
    write; even --overwrite leaves it."""
    out = _written(tmp_path / "report")
    (out / "kitti").mkdir()
    (out / "kitti" / "index.html").write_text("<html>")
    with pytest.raises(DataError, match="holds kitti, which python -m tool.one did not write"):
        with atomic_folder(out, overwrite=True, writer=WRITER) as tmp:
            (tmp / "a.txt").write_text("new\n")
    assert (out / "kitti" / "index.html").read_text() == "<html>"
    assert (out / "a.txt").read_text() == "a\n"


def test_a_stale_temporary_is_not_something_added(tmp_path):
    out = _written(tmp_path / "out")
    (out / ".results.tmp-999999").mkdir()
    assert check_output_folder(out, True, WRITER) == out


def test_step_by_step_writers_stamp_what_they_will_write(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")
    write_stamp(out, WRITER, extra=("model.npz",))
    assert json.loads((out / STAMP).read_text())["entries"] == ["config.json", "model.npz"]
    (out / "model.npz").write_bytes(b"x")
    with pytest.raises(DataError, match="pass --overwrite"):
        check_output_folder(out, False, WRITER)


def test_a_file_target_is_replaced_only_when_it_is_the_commands_own(tmp_path):
    def is_own(path):
        return path.read_text().startswith("OWN")

    mine, other = tmp_path / "mine.out", tmp_path / "db.sqlite"
    mine.write_text("OWN 1")
    other.write_text("SQLite format 3")
    with pytest.raises(DataError, match="exists and is not an export, so it is never replaced"):
        check_output_file(other, overwrite=True, is_own=is_own, what="an export")
    with pytest.raises(DataError, match="pass --overwrite"):
        check_output_file(mine, overwrite=False, is_own=is_own, what="an export")
    assert check_output_file(mine, overwrite=True, is_own=is_own) == mine
    with pytest.raises(DataError, match="never replaced"):       # no predicate: none is own
        check_output_file(mine, overwrite=True)
    with pytest.raises(DataError, match="is a folder"):
        check_output_file(tmp_path, overwrite=True, is_own=is_own)


# ------------------------------------------------------- the run's manifest decides
def _results(tmp_path, cls="Pedestrian", seqs=("0000", "0002")):
    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"tracker": {"cls": cls},
                                                    "sequences": list(seqs)}))
    return folder


def test_the_manifest_gives_class_and_sequences_when_the_options_do_not(tmp_path):
    from tracker.metrics.io import results_settings

    folder = _results(tmp_path)
    assert results_settings(folder, None, None) == ("Pedestrian", ["0000", "0002"])
    assert results_settings(folder / "0000.txt", None, None)[0] == "Pedestrian"   # one file
    assert results_settings(folder, "pedestrian", ["0002"]) == ("Pedestrian", ["0002"])
    assert results_settings(None, None, None) == ("Car", None)
    assert results_settings(None, "cyclist", None) == ("Cyclist", None)


def test_a_class_or_sequence_that_contradicts_the_manifest_is_refused(tmp_path):
    from tracker.metrics.io import results_settings

    folder = _results(tmp_path)
    with pytest.raises(DataError, match=r"--cls Car contradicts .*config.json: the run tracked "
                                        r"Pedestrian"):
        results_settings(folder, "car", None)
    with pytest.raises(DataError, match="--seqs: 0003 not in the run"):
        results_settings(folder, None, ["0000", "0003"])
    with pytest.raises(DataError, match="not a KITTI class"):
        results_settings(folder, "Truk", None)
    bare = tmp_path / "bare"
    bare.mkdir()                                    # no manifest: the options decide
    assert results_settings(bare, "car", ["0003"]) == ("Car", ["0003"])
