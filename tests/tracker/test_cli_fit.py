"""python -m tracker.fit refuses sequences without supervision, naming the label file."""

from __future__ import annotations

from tests.commands import assert_user_error
from tests.synthetic import write_root


def test_fit_refuses_sequences_without_labels(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 20, "0002": 20}, labels=True)
    (root / "training" / "label_02" / "0002.txt").unlink()
    args = ["--data", root, "--dets", dets, "--out", tmp_path / "m.json", "--quick"]
    assert_user_error(call("tracker.fit", *args, "--seqs", "0002"),
                      "label_02/0002.txt: label file not found", "no ground truth")
    (root / "training" / "label_02" / "0002.txt").write_text("")
    assert_user_error(call("tracker.fit", *args, "--seqs", "0000,0002"),
                      "label_02/0002.txt: no labels")
    ped = call("tracker.fit", *args, "--seqs", "0000", "--cls", "pedestrian")
    assert_user_error(ped, "no Pedestrian labels in sequence(s) 0000")
    assert not (tmp_path / "m.json").exists()
