"""Devkit-exact CLEAR MOT (:mod:`.clear`), per-event records (:mod:`.records`) and result-folder
evaluation (:mod:`.io`)."""

from tracker.metrics.clear import (
    DEFAULT_CONFIG,
    MODES,
    ClearMot,
    EvalConfig,
    Evaluation,
    MotCounts,
    clear_mot,
    evaluate,
    finite_or_none,
    finite_values,
    mota,
)
from tracker.metrics.io import evaluate_dirs, load_result_dirs
from tracker.metrics.records import KINDS, ErrorRecords

__all__ = ["DEFAULT_CONFIG", "KINDS", "MODES", "ClearMot", "ErrorRecords", "EvalConfig",
           "Evaluation", "MotCounts", "clear_mot", "evaluate", "evaluate_dirs", "finite_or_none",
           "finite_values", "load_result_dirs", "mota"]
