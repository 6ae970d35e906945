"""Devkit-exact CLEAR MOT (:mod:`.clear`), per-event records (:mod:`.records`), result-folder
evaluation (:mod:`.io`), HOTA (:mod:`.hota`), the identity metrics IDF1 / IDP / IDR
(:mod:`.identity`) and the evaluation as a text table (:mod:`.table`)."""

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
from tracker.metrics.identity import Identity, IdentityEvaluation, evaluate_identity
from tracker.metrics.io import evaluate_dirs, load_result_dirs
from tracker.metrics.records import KINDS, ErrorRecords

__all__ = ["DEFAULT_CONFIG", "KINDS", "MODES", "ClearMot", "ErrorRecords", "EvalConfig",
           "Evaluation", "Identity", "IdentityEvaluation", "MotCounts", "clear_mot", "evaluate",
           "evaluate_dirs", "evaluate_identity", "finite_or_none", "finite_values",
           "load_result_dirs", "mota"]
