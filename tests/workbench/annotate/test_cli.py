"""The annotate command on a real SQLite file: references checked, round trips, auto vs human."""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import pytest

from tests.workbench.annotate.conftest import add_one_of_each, annotate, file_state
from tests.workbench.report_fixture import report_events
from workbench.annotate.store import AnnotationStore, default_db_path


def test_every_target_round_trips_through_csv_and_json(capsys, tmp_path, world_root,
                                                       sim_results, refs):
    db = tmp_path / "a.sqlite"
    add_one_of_each(capsys, db, world_root, sim_results, refs)
    assert annotate(capsys, "--db", db, "auto", "--results", sim_results)[0] == 0
    with AnnotationStore(db, readonly=True) as store:
        original = store.query()
    assert {a.target for a in original} == {"track", "det", "link", "gt", "frames", "event"}
    assert {a.source for a in original} == {"human", "auto"}
    for fmt in ("csv", "json"):
        exported = tmp_path / f"a.{fmt}"
        assert annotate(capsys, "--db", db, "export", "--format", fmt, "--out", exported)[0] == 0
        fresh = tmp_path / f"fresh-{fmt}.sqlite"
        code, out, _ = annotate(capsys, "--db", fresh, "import", exported)
        assert code == 0 and f"imported {len(original)} " in out
        again = tmp_path / f"again.{fmt}"
        assert annotate(capsys, "--db", fresh, "export", "--format", fmt, "--out", again)[0] == 0
        assert again.read_bytes() == exported.read_bytes()
        with AnnotationStore(fresh, readonly=True) as store:
            copied = store.query()
        strip = [{k: v for k, v in a.as_dict().items() if k != "id"} for a in original]
        assert [{k: v for k, v in a.as_dict().items() if k != "id"} for a in copied] == strip
        # Importing the same file again adds nothing (uids are the identity).
        code, out, _ = annotate(capsys, "--db", fresh, "import", exported)
        assert code == 0 and "imported 0 " in out
        with AnnotationStore(fresh, readonly=True) as store:
            assert store.count() == len(original)


@pytest.mark.parametrize("args, field", [
    (["--seq", "0000", "--frame", 5, "--gt", 999, "--tag", "occlusion"], "gt_id (--gt)"),
    (["--seq", "0000", "--frame", 5, "--gt", "GOOD_GT", "--tag", "not-a-tag"], "unknown tag"),
    (["--seq", "0042", "--frame", 5, "--gt", "GOOD_GT", "--tag", "occlusion"], "seq (--seq)"),
    (["--seq", "0000", "--frame", 30, "--gt", "GOOD_GT", "--tag", "occlusion"],
     "frame (--frame)"),
    (["--seq", "0000", "--frame", 5, "--track", 1, "--tag", "association"], "--results DIR"),
    (["--seq", "0000", "--frame", 5, "--det", 500, "--tag", "detector-miss"], "det (--det)"),
    (["--seq", "0000", "--frame", 5, "--link", "5/0:1", "--tag", "association"],
     "link_src_frame"),
    (["--event", "0000:5:FN:999:-1", "--tag", "occlusion"], "gt_id"),
    (["--event", "0000:5:FN:3:4", "--tag", "occlusion"], "no track id"),
])
def test_bad_references_and_tags_are_refused_without_writing(capsys, tmp_path, world_root,
                                                             refs, args, field):
    args = [refs["gt"] if a == "GOOD_GT" else a for a in args]
    fresh = tmp_path / "fresh.sqlite"
    code, _, err = annotate(capsys, "--db", fresh, "--data", world_root, "add", *args)
    assert code == 2 and field in err and "nothing written" in err, err
    assert not fresh.exists()                    # a refused first tag creates no database
    used = tmp_path / "used.sqlite"
    assert annotate(capsys, "--db", used, "--data", world_root, "add", "--seq", "0000",
                    "--frame", 5, "--gt", refs["gt"], "--tag", "other")[0] == 0
    before = file_state(used)
    code, _, err = annotate(capsys, "--db", used, "--data", world_root, "add", *args)
    assert code == 2 and field in err
    assert file_state(used) == before


@pytest.mark.parametrize("args, message", [
    (["--gt", "GOOD_GT", "--set", "h=-1"], "field h: a size must be positive"),
    (["--gt", "GOOD_GT", "--set", "colour=red"], "field colour: not a label field"),
    (["--gt", "GOOD_GT", "--set", "track_id=OTHER_GT"], "already exists in frame 5"),
    (["--add", "type=Car,track_id=GOOD_GT,h=1.5,w=1.6,l=4,x=2,y=1.7,z=20,rotation_y=0"],
     "already has GT object"),
    (["--add", "type=Car,track_id=901,h=1.5,w=1.6,l=4,x=2,y=1.7,z=-20,rotation_y=0"],
     "not in front of the camera"),
    (["--add", "type=Car,track_id=901,h=1.5"], "an added box needs"),
])
def test_bad_corrections_are_refused_without_writing(capsys, tmp_path, world_root, refs, args,
                                                     message):
    args = [a.replace("OTHER_GT", str(refs["gt_ids"][1])).replace("GOOD_GT", str(refs["gt"]))
            if isinstance(a, str) else a for a in args]
    db = tmp_path / "c.sqlite"
    code, _, err = annotate(capsys, "--db", db, "--data", world_root, "correct", "--seq",
                            "0000", "--frame", 5, *args)
    assert code == 2 and message in err, err
    assert not db.exists()


def test_import_names_the_file_and_row_and_imports_nothing(capsys, tmp_path, world_root,
                                                           sim_results, refs):
    db = tmp_path / "a.sqlite"
    add_one_of_each(capsys, db, world_root, sim_results, refs)
    exported = tmp_path / "a.csv"
    assert annotate(capsys, "--db", db, "export", "--format", "csv", "--out", exported)[0] == 0
    rows = list(csv.DictReader(exported.open(newline="")))
    for column, value, expected in (("tag", "no-such-tag", "field tag: unknown tag"),
                                    ("gt_id", "999", "field gt_id: no GT object 999"),
                                    ("frame", "x", "field frame: expected an integer")):
        broken = [dict(r) for r in rows]
        row = next(i for i, r in enumerate(broken) if r["target"] == "gt")
        broken[row][column] = value
        path = tmp_path / f"broken-{column}.csv"
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
            writer.writeheader()
            writer.writerows(broken)
        target = tmp_path / f"target-{column}.sqlite"
        code, _, err = annotate(capsys, "--db", target, "import", path)
        assert code == 2 and f"{path} row {row + 1}" in err and expected in err, err
        assert not target.exists()


def test_auto_tags_every_error_event_and_never_touches_human_tags(capsys, tmp_path,
                                                                  world_root, sim_results):
    db = tmp_path / "a.sqlite"
    events = report_events(world_root, sim_results)
    far = next(e for e in events if e["kind"] == "FN")["event_id"]
    # A human tag with the very tag auto will give, and another on the same event.
    for tag, note in (("distance", "far and small"), ("label-error", "box too loose")):
        assert annotate(capsys, "--db", db, "--data", world_root, "add", "--event", far,
                        "--tag", tag, "--note", note)[0] == 0
    with AnnotationStore(db, readonly=True) as store:
        human_before = store.query(source="human")
    code, out, _ = annotate(capsys, "--db", db, "auto", "--results", sim_results,
                            "--distance-min", 0)
    assert code == 0 and f"{len(events)} error events" in out
    with AnnotationStore(db, readonly=True) as store:
        auto = store.query(source="auto")
        assert {a.event_id for a in auto} == {e["event_id"] for e in events}
        assert {a.event_id for a in auto if a.tag == "distance"} == {e["event_id"]
                                                                     for e in events}
        assert store.query(source="human") == human_before
    # New thresholds: the distance rule no longer fires; its auto tags go, the human one stays.
    code, out, _ = annotate(capsys, "--db", db, "auto", "--results", sim_results,
                            "--distance-min", 10000)
    assert code == 0 and f"{len(events)} removed" in out      # every distance tag
    with AnnotationStore(db, readonly=True) as store:
        assert not [a for a in store.query(source="auto") if a.tag == "distance"]
        assert store.query(source="human") == human_before
        assert {a.event_id for a in store.query(source="auto")} == {e["event_id"]
                                                                    for e in events}
    # The database itself refuses to make a human row automatic.
    con = sqlite3.connect(db)
    with pytest.raises(sqlite3.IntegrityError, match="human annotation cannot become"):
        con.execute("UPDATE annotations SET source = 'auto' WHERE source = 'human'")
    con.close()


def test_auto_rules_follow_the_conditions_of_each_event(capsys, tmp_path, world_root,
                                                       sim_results):
    """Each tag's rule checked against the evaluation's own records (not the tagger's)."""
    from tracker.metrics import EvalConfig, evaluate_dirs
    from workbench.analysis.events import ERROR_KINDS, event_ids

    db = tmp_path / "a.sqlite"
    assert annotate(capsys, "--db", db, "auto", "--results", sim_results)[0] == 0
    records = evaluate_dirs(world_root, sim_results, None, EvalConfig("car")).records \
        .of_kind(*ERROR_KINDS)
    by_id = dict(zip(event_ids(records).tolist(), range(len(records)), strict=True))
    with AnnotationStore(db, readonly=True) as store:
        tags: dict[str, set[str]] = {}
        for a in store.query(source="auto"):
            tags.setdefault(a.event_id, set()).add(a.tag)
    for event_id, i in by_id.items():
        got = tags[event_id]
        assert ("occlusion" in got) == (records.occlusion[i] >= 2), event_id
        assert ("distance" in got) == (records.distance_m[i] >= 40), event_id
        assert ("truncation" in got) == (records.truncation[i] >= 0.3), event_id
        assert ("association" in got) == (records.kind[i] in ("IDS", "FRAG")), event_id
        assert ("detector-false-positive" in got) <= (records.kind[i] == "FP"), event_id
        assert ("detector-miss" in got) <= (records.kind[i] == "FN"), event_id
        assert ("other" in got) == (got == {"other"})
    assert sum("detector-miss" in t for t in tags.values()) > 0


def test_default_database_is_one_per_data_root_outside_the_repository(capsys, tmp_path,
                                                                      world_root, refs,
                                                                      data_home):
    import shutil

    code, out, _ = annotate(capsys, "--data", world_root, "add", "--seq", "0000", "--frame",
                            5, "--gt", refs["gt"], "--tag", "occlusion")
    expected = default_db_path(world_root)
    assert code == 0 and str(expected) in out and expected.is_file()
    assert data_home in expected.parents and Path(__file__).parents[3] not in expected.parents
    other_root = tmp_path / "copy"
    shutil.copytree(world_root / "training" / "calib", other_root / "training" / "calib")
    shutil.copytree(world_root / "training" / "label_02", other_root / "training" / "label_02")
    assert annotate(capsys, "--data", other_root, "add", "--seq", "0000", "--frame", 5, "--gt",
                    refs["gt"], "--tag", "lighting")[0] == 0
    assert default_db_path(other_root) != expected and default_db_path(other_root).is_file()
    code, out, _ = annotate(capsys, "--data", world_root, "list", "--json")
    assert [a["tag"] for a in json.loads(out)] == ["occlusion"]
    code, out, _ = annotate(capsys, "--data", world_root, "info")
    assert str(expected) in out and "annotations: 1" in out


def test_list_filters_and_remove(capsys, tmp_path, world_root, sim_results, refs):
    db = tmp_path / "a.sqlite"
    add_one_of_each(capsys, db, world_root, sim_results, refs)
    code, out, _ = annotate(capsys, "--db", db, "list", "--json", "--frame", 15)
    assert sorted(a["target"] for a in json.loads(out)) == ["frames"]
    code, out, _ = annotate(capsys, "--db", db, "list", "--json", "--frame", 5, "--tag",
                            "association")
    listed = json.loads(out)
    assert sorted(a["target"] for a in listed) == ["link", "track"]
    code, out, _ = annotate(capsys, "--db", db, "list", "--corrections")
    assert code == 0 and out.count("label-error") == 3 and "[delete]" in out
    code, out, _ = annotate(capsys, "--db", db, "remove", listed[0]["id"])
    assert code == 0 and f"removed {listed[0]['id']}" in out
    code, _, err = annotate(capsys, "--db", db, "remove", listed[0]["id"], listed[1]["id"])
    assert code == 2 and f"no annotation with id {listed[0]['id']}" in err
    with AnnotationStore(db, readonly=True) as store:        # the valid id was kept too
        assert store.get(listed[1]["id"]) is not None and store.get(listed[0]["id"]) is None


def test_added_tag_extends_the_vocabulary(capsys, tmp_path, world_root, refs):
    db = tmp_path / "a.sqlite"
    code, _, err = annotate(capsys, "--db", db, "tags", "--add", "Bad Name", "--description",
                            "x")
    assert code == 2 and "lower-case" in err
    assert annotate(capsys, "--db", db, "tags", "--add", "sensor-glitch", "--description",
                    "LIDAR dropout")[0] == 0
    code, out, _ = annotate(capsys, "--db", db, "tags")
    assert "sensor-glitch" in out and "(added) LIDAR dropout" in out and "occlusion" in out
    assert annotate(capsys, "--db", db, "--data", world_root, "add", "--seq", "0000",
                    "--frame", 5, "--gt", refs["gt"], "--tag", "sensor-glitch")[0] == 0
