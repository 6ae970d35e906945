"""The one check that a run holds rows of its class (tracker.sequence.class_presence), for
detections and results, as tracker.track, the replay, the report and the batch make it."""

from __future__ import annotations

import pytest

from tracker.errors import DataError
from tracker.sequence import class_presence


def test_rows_of_the_class_pass_with_a_headline_and_a_note_per_sequence_without(tmp_path):
    counts = {"0000": {"Car": 1200, "Pedestrian": 3}, "0001": {"Pedestrian": 7}, "0002": {}}
    presence = class_presence(counts, "Car", tmp_path)
    assert presence.per_sequence == {"0000": 1200, "0001": 0, "0002": 0}
    assert presence.headline() == "1,200 Car detections; ignored: 10 Pedestrian"
    assert presence.notes() == ["sequence 0001: no Car detections (its file holds 7 Pedestrian)",
                                "sequence 0002: no Car detections (empty file)"]
    many = {f"{k:04d}": {} for k in range(7)} | {"0009": {"Car": 1}}
    assert class_presence(many, "Car", tmp_path).notes() == [
        "no Car detections in 7 of 8 sequences: 0000, 0001, 0002, 0003, 0004, 0005, 0006"]


def test_files_of_another_class_are_refused_naming_the_file_and_the_fix(tmp_path):
    with pytest.raises(DataError) as one:
        class_presence({"0000": {"Pedestrian": 5, "Van": 1}}, "Car", tmp_path)
    assert str(one.value) == (f"--dets {tmp_path / '0000.txt'}: no Car detection (the file "
                              f"holds Pedestrian 5, Van 1); pass --cls Pedestrian, or --dets "
                              f"with Car detections")
    with pytest.raises(DataError, match=r"\(2 sequences\): no Car detection \(the files hold "
                                        r"Cyclist 4\)"):
        class_presence({"0000": {"Cyclist": 4}, "0001": {}}, "Car", tmp_path)


def test_results_count_the_neutral_class_and_may_be_empty(tmp_path):
    results = tmp_path / "r"
    vans = class_presence({"0000": {"Van": 3}}, "Car", results, "result", "--results",
                          counted=("car", "van"), empty_ok=True)
    assert vans.per_sequence == {"0000": 3}
    assert class_presence({"0000": {}}, "Car", results, "result", "--results",
                          empty_ok=True).per_sequence == {"0000": 0}
    with pytest.raises(DataError, match="no results at all, so nothing of class Car"):
        class_presence({"0000": {}}, "Car", results, "result", "--results")
    with pytest.raises(DataError, match="no Car result .*pass --cls Pedestrian, or --results "
                                        "with Car results"):
        class_presence({"0000": {"Pedestrian": 2}}, "Car", results, "result", "--results",
                       empty_ok=True)
