"""``annotate auto``'s thresholds (workbench.annotate.auto): each finite and in its range, or
the command exits 2 naming the option before it evaluates anything."""

from __future__ import annotations

import pytest

from tests.workbench.annotate.conftest import one_error_line, refused, run_cli
from tracker.errors import ConfigError
from workbench.annotate.auto import THRESHOLD_OPTIONS, THRESHOLD_RANGES, AutoTagConfig


@pytest.mark.parametrize("option, value, rule", [
    ("--distance-min", "nan", "[0, 1e+06]"), ("--distance-min", "inf", "[0, 1e+06]"),
    ("--det-iou", "-1", "[0, 1]"), ("--fp-iou-max", "1.5", "[0, 1]"),
    ("--dark-max", "300", "[0, 255]"), ("--occlusion-min", "7", "[0, 3]"),
    ("--truncation-min", "-0.1", "[0, 2]")])
def test_a_threshold_out_of_range_is_exit_2_naming_the_option(capsys, tmp_path, sim_results,
                                                              option, value, rule):
    db = tmp_path / "a.sqlite"
    args = ("--db", db, "auto", "--results", sim_results, option, value)
    # The two cases of the issue in a real process; the others in this one (same exit code).
    line = one_error_line(run_cli(*map(str, args))) if value in ("nan", "-1") \
        else refused(capsys, *args)
    assert line.startswith(f"error: {option} ") and value in line and rule in line
    assert not db.exists()


def test_every_threshold_has_an_option_and_a_range_the_defaults_meet():
    assert set(THRESHOLD_OPTIONS) == set(THRESHOLD_RANGES) == set(
        AutoTagConfig.__dataclass_fields__)
    AutoTagConfig()
    with pytest.raises(ConfigError, match="field detection_iou"):
        AutoTagConfig(detection_iou=float("nan"))
