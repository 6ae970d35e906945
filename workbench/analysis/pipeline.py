"""One sequence's error analysis in one call: errors with conditions, blame and margins.

:func:`analyse_sequence` puts the analysis modules together for a prepared run
(:func:`workbench.analysis.run.prepare_run`): the evaluation in the requested mode, the error
table (:mod:`.errors`) with every event's conditions (:mod:`.histograms`), the rebuilt windows
(:mod:`.blame`), the oracle runs and each error's blame, and the decision margins
(:mod:`.margins`). Runs of saved results (no window records) get conditions only. Pure data:
the report draws it, the replay can log it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs import CostModel
from tracker.metrics import EvalConfig, Evaluation, evaluate
from workbench.analysis.blame import (
    ORACLE_RUNS,
    CandidateGraph,
    SequenceBlame,
    assign_blame,
    blame_sequence,
    candidate_graphs,
)
from workbench.analysis.decisions import DetectionDecisions, detection_of_track_rows
from workbench.analysis.errors import (
    ErrorTable,
    error_events,
    event_boxes,
    event_detection_rows,
    persisting_in,
)
from workbench.analysis.events import event_ids
from workbench.analysis.explain import explain_events
from workbench.analysis.histograms import (
    ConditionValues,
    box_lighting,
    detection_conditions,
    event_conditions,
)
from workbench.analysis.links import LinkTable, link_truth
from workbench.analysis.margins import (
    DecisionTable,
    LinkMargins,
    decision_table,
    error_margins,
)
from workbench.analysis.run import RunData


def association_3d(detections: BoxesCam, gt: BoxesCam, cls: str, iou_min: float
                   ) -> np.ndarray:
    """(N,) GT track id each frame-sorted detection shows by 3D IoU >= ``iou_min``, -1 for
    none: :func:`tracker.association.match_to_ground_truth` with the 3D evaluation's criterion,
    so that blame and the link truth of ``--mode 3d`` judge detections as that evaluation
    does."""
    from tracker.association import match_to_ground_truth

    return match_to_ground_truth(detections, gt, cls, iou_min, mode="3d")[0]


@dataclass(frozen=True, eq=False)
class SequenceAnalysis:
    """Everything the report and the replay show about one sequence.

    run: the run analysed (for a 3D evaluation, its ``detection_gt_id`` is the 3D association).
    evaluation: in the requested mode (None without labels of the class). errors: the error
    table, one row per event (:class:`ErrorTable`). detections: conditions of the run's
    detections. detection_decisions: the tracker's decision on each detection (all absent for
    saved results); links: the candidate links of the final solves (empty for saved
    results); track_rows: (T,) the detection behind each track box (-1 for a box
    post-processing made). link_dst, link_wrong: (L,) the later end of every candidate link
    and whether its decision is wrong (for the link error rate). blame: the oracle runs (or
    None). decisions: every detection and link decision with its margin (or None).
    timings_s: wall time per step (``conditions``, ``candidates``, ``blame``, ``margins``,
    ``explanations``). The rebuilt windows the blame and the margins were computed on are not
    kept (they are the largest part of an analysis, and a report holds every sequence's).
    """

    run: RunData
    evaluation: Evaluation | None
    errors: ErrorTable
    detections: ConditionValues
    detection_decisions: DetectionDecisions
    links: LinkTable
    track_rows: np.ndarray
    link_dst: np.ndarray
    link_wrong: np.ndarray
    blame: SequenceBlame | None
    decisions: DecisionTable | None
    timings_s: dict[str, float] = field(default_factory=dict)


def analyse_sequence(run: RunData, config: EvalConfig | None, model: CostModel | None = None,
                     blame: bool = True, margins: bool = True, images: bool = True,
                     decision_margins: bool = True) -> SequenceAnalysis:
    """Analyse one prepared run.

    Args:
        run: the run (its own evaluation is not reused unless its config equals ``config``).
        config: the evaluation (class, mode, IoU); None: no labels of the class, no errors.
        model: the cost model the run tracked with (needed for blame and margins).
        blame, margins: compute them (they need the window records and ``model``).
        decision_margins: with ``margins``, also the margin of every decision (the report's
            ranking), not only of the errors' decisions (the replay needs those alone).
        images: read the sequence's images for the lighting conditions (when it has them).
    """
    seq = run.sequence
    timings: dict[str, float] = {}
    start = time.perf_counter()
    if config is not None and config.mode == "3d" and seq.sensors["labels"]:
        # Which detection shows which object, in the evaluation's own terms (3D IoU).
        run = replace(run, detection_gt_id=association_3d(run.detections, seq.gt, run.cls,
                                                          config.threshold))
    evaluation = None
    if config is not None and seq.sensors["labels"]:
        evaluation = run.evaluation if run.evaluation is not None and \
            run.evaluation.config == config else \
            evaluate({seq.name: seq.gt}, {seq.name: run.tracks}, {seq.name: seq.num_frames},
                     config)
    from tracker.metrics import ErrorRecords

    events = error_events(evaluation.records) if evaluation is not None else ErrorRecords.empty()
    boxes = event_boxes(events, seq.gt, run.tracks)
    det_lighting = event_lighting = None
    if images:
        # One pass over the images for the detections' and the events' boxes.
        lighting = box_lighting(seq, BoxesCam.concatenate([run.detections, boxes]))
        if lighting is not None:
            n = len(run.detections)
            det_lighting = (lighting[0][:n], lighting[1][:n])
            event_lighting = (lighting[0][n:], lighting[1][n:])
    det_conditions = detection_conditions(run.detections, seq.gt, run.detection_gt_id,
                                          run.cls, det_lighting)
    conditions = event_conditions(events, event_lighting)
    decided = DetectionDecisions.from_run(run)
    links = LinkTable.from_tracking(run.tracking)
    track_rows = detection_of_track_rows(run, decided)
    detection = event_detection_rows(events, track_rows, run.tracks, run.detection_gt_id,
                                     run.detections.frame)
    table = ErrorTable.build(events, event_ids(events), boxes.box2d_px, conditions,
                             detection=detection)
    timings["conditions"] = time.perf_counter() - start

    candidates: list[CandidateGraph] = []
    if run.tracking is not None and model is not None and (blame or margins):
        start = time.perf_counter()
        candidates = candidate_graphs(run, model)
        timings["candidates"] = time.perf_counter() - start

    sequence_blame = None
    if blame and candidates and evaluation is not None:
        start = time.perf_counter()
        sequence_blame = blame_sequence(run, model, config, candidates)
        removed_by = {}
        for name in ORACLE_RUNS:
            other = error_events(sequence_blame.evaluations[name].records)
            removed_by[name] = ~persisting_in(
                table, other, event_boxes(other, seq.gt, sequence_blame.tracks[name]))
        modes = assign_blame(events.kind, removed_by, detection < 0)
        table = replace(table.with_columns(blame=modes), removed_by=removed_by)
        timings["blame"] = time.perf_counter() - start

    decisions = None
    if margins and candidates:
        start = time.perf_counter()
        decisions = decision_table(seq.name, candidates, run.detections.frame,
                                   with_margins=decision_margins)
        margin, reduced, decision = error_margins(candidates, events.kind, detection)
        table = table.with_columns(margin=margin, reduced_cost=reduced, decision=decision)
        timings["margins"] = time.perf_counter() - start

    if evaluation is not None:
        start = time.perf_counter()
        columns = explain_events(run, evaluation.records, events, detection, decided, links,
                                 track_rows, table.margin,
                                 LinkMargins(candidates) if decisions is not None else None)
        table = table.with_columns(**columns)
        timings["explanations"] = time.perf_counter() - start

    if decisions is not None:
        link_rows = decisions.kind == "link"
        link_dst, link_wrong = decisions.dst[link_rows], ~decisions.correct[link_rows]
    else:
        truth = link_truth(links.src, links.dst, run.detection_gt_id, run.detections.frame)
        link_dst, link_wrong = links.dst, (links.lp_value > 0.5) != truth
    return SequenceAnalysis(run, evaluation, table, det_conditions, decided, links, track_rows,
                            link_dst, link_wrong, sequence_blame, decisions, timings)

