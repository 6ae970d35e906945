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


def test_fit_cross_validates_the_whole_fit_on_the_learned_models_folds(call, tmp_path):
    """--cv 2: per fold the fit sees only the other fold; the held-out counts cover every
    labelled sequence once and are stored in the model's notes."""
    import json

    from tracker.learn.data import default_folds, load_sequences

    root = tmp_path / "data"
    dets = write_root(root, {"0000": 20, "0001": 20, "0002": 20}, labels=True)
    out = tmp_path / "m.json"
    result = call("tracker.fit", "--data", root, "--dets", dets, "--out", out, "--quick",
                  "--cv", "2")
    assert result.returncode == 0, result.stderr
    cv = json.loads(out.read_text())["notes"]["cv"]
    folds = default_folds(load_sequences(root, dets), 2)
    assert cv["folds"] == folds and sorted(sum(folds, [])) == ["0000", "0001", "0002"]
    assert "2-fold CV of the whole fit" in result.stdout and -1 <= cv["mota"] <= 1
    assert_user_error(call("tracker.fit", "--data", root, "--dets", dets, "--out",
                           tmp_path / "n.json", "--cv", "1"), "--cv 1: needs at least 2 folds")
