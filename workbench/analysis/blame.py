"""Error blame: re-solve each window with oracle costs and see which oracle removes an error.

An *oracle* replaces what one part of the model says by the ground truth, at a confidence that
no other cost can outweigh (``big = 10 + 4 max |theta|`` of the window, enough to force a
variable in or out of every optimum):

- ``detector`` (the detector scoring): theta_det = +big for a true detection (one the
  association matches to a GT box of the class or its neutral class: ``run.detection_gt_id``,
  by 2D IoU, :func:`tracker.association.match_to_ground_truth`, or by 3D IoU for a 3D
  evaluation, :func:`workbench.analysis.pipeline.association_3d`), -big for a false one;
- ``matching``: theta_link = +big for a link of a GT object's chain (its detections joined in
  frame order by the candidate links, :func:`ground_truth_assignment`), -big for every other;
- ``entry_exit`` (the entry/exit trade-off): for a true detection, theta_new = +big where the
  object's chain starts (no chain link into it), else -big; theta_end likewise where it ends.
  False detections keep the model's new / end costs.

Together these are the ground-truth assignment y* of the window's graph
(:func:`ground_truth_assignment`), which is then the only optimum.

Each oracle runs alone and all three together (``all``). What is re-solved is every window's
final pass (its graph rebuilt with all gated candidate links, including the dominated ones the
tracker pruned, the velocity estimates and exact model costs as recorded); the first pass, which
only feeds velocities, is not redone. Tracks are read off, stitched and post-processed exactly
as the tracker does (:class:`tracker.track.Tracker`), and evaluated with the run's settings.
A ``none`` run of the same machinery with the model's own costs must give back the run's
tracks: :attr:`SequenceBlame.baseline_reproduced` checks it.

An error *persists* under an oracle when the oracle's evaluation has the same event
(:func:`workbench.analysis.errors.same_events`: same sequence, frame and kind, same GT id, or
for a false positive a box overlapping it by IoU >= 0.5). Blame of an error, first rule that
applies:

1. ``detector miss``: an FN whose GT box has no detection at all in that frame;
2. the one part whose oracle alone removes it (``detector scoring``, ``matching``,
   ``entry/exit``); when several do, the one owning the error's own decision: the detection's
   score for FP and FN (then entry/exit, then matching), the link for IDS and FRAG and for a
   false positive on a box the post-processing made along a link (then entry/exit, then the
   detector);
3. ``interaction``: only all oracles together remove it;
4. ``not removed``: it persists even then (post-processing, localisation or the evaluation's
   matching).

The MOTA of an oracle run is what the tracker scores with that part perfect and the rest as it
is, post-processing included: an estimate of what improving the part can give, not a bound. A
combination can score below one of its parts alone (the sample world: all three 67.51 %, the
detector alone 68.36 %), because the ground-truth assignment is the truth for the LP, not the
best input for the post-processing and the evaluator: it bridges every detector miss it can with
a skip link, and where the interpolated box misses the object (a turn, a long gap) the evaluator
counts an FP beside the FN that was there anyway; and it keeps a true detection that the
candidate graph cannot link into its object's trajectory as a trajectory of its own, a
duplicate of the bridged one (and its extended start a second). :attr:`SequenceBlame.sources`
counts where each run's errors come from, and :func:`combination_notes` says, with those counts,
when and why a combination scores below a single oracle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs import CostContext, CostModel, Costs, SequenceSensors
from tracker.features import link_features
from tracker.graph import DetectionGraph, build_graph, tracks_from_solution
from tracker.metrics import EvalConfig, Evaluation, MotCounts, clear_mot, evaluate
from tracker.solve import Solution, solve_theta
from tracker.tracking import Tracker, TrackingOutput, WindowRecord
from workbench.analysis.run import RunData

ORACLES = ("detector", "matching", "entry_exit")
#: Oracle runs: one per part, and all together.
ORACLE_RUNS = {"detector": ("detector",), "matching": ("matching",),
               "entry_exit": ("entry_exit",), "all": ORACLES}
PART_NAMES = {"detector": "detector scoring", "matching": "matching",
              "entry_exit": "entry/exit"}
FAILURE_MODES = ("detector scoring", "matching", "entry/exit", "interaction", "detector miss",
                 "not removed")
#: Which part owns an error's own decision, and the order the rest are tried in: the detection
#: for FP and FN, the link for IDS, FRAG and an FP without a detection (an interpolated box).
DETECTION_FIRST = ("detector", "entry_exit", "matching")
LINK_FIRST = ("matching", "entry_exit", "detector")


@dataclass(frozen=True, eq=False)
class CandidateGraph:
    """One window's final pass with every gated candidate link and the model's exact costs.

    window: index of the window; frames, output_frames: as in :class:`WindowRecord`.
    detection_index: (N,) rows of the run's detections. graph: the rebuilt graph (N detections,
    L links, all gated candidates); theta: (3N + L,) the model's costs; costs: the same as
    :class:`Costs`; velocity_mpf: the recorded velocity estimates. baseline: the solution of
    this graph with the model's costs (the run's decisions, with every variable's reduced cost).
    target: (3N + L,) int8, the ground-truth assignment y* (:func:`ground_truth_assignment`).
    """

    window: int
    frames: tuple[int, int]
    output_frames: tuple[int, int]
    detection_index: np.ndarray
    graph: DetectionGraph
    theta: np.ndarray
    costs: Costs
    velocity_mpf: np.ndarray | None
    baseline: Solution
    target: np.ndarray


def candidate_graphs(run: RunData, model: CostModel) -> list[CandidateGraph]:
    """The rebuilt final-pass graph of every window of a tracked run (module docstring)."""
    if run.tracking is None or run.config is None:
        raise ValueError("blame needs the tracker's window records (not saved --results)")
    cfg = run.config
    # The inputs the tracker gave the model (images, calibration, poses), as track_sequence.
    sensors = SequenceSensors.for_tracking(run.sequence, cfg)
    poses = sensors.T_world_from_cam
    out = []
    for index, w in enumerate(run.tracking.windows):
        dets = w.graph.detections
        graph = build_graph(dets, cfg.graph, poses, w.velocity_mpf)
        costs = model.costs(graph, CostContext(
            velocity_mpf=w.velocity_mpf, link_features=link_features(graph, w.velocity_mpf),
            sensors=sensors))
        theta = costs.vector()
        baseline = solve_theta(graph, theta, cfg.solver, reduced_costs=True)
        target = ground_truth_assignment(graph, run.detection_gt_id[w.detection_index],
                                         cfg.solver)
        out.append(CandidateGraph(index, w.frames, w.output_frames, w.detection_index, graph,
                                  theta, costs, w.velocity_mpf, baseline, target))
    return out


def ground_truth_assignment(graph: DetectionGraph, gt_id: np.ndarray, solver: str = "mcf"
                            ) -> np.ndarray:
    """(3N + L,) int8 y*, the assignment of the graph closest to the ground truth.

    y* selects exactly the true detections and joins each object's detections by as many
    candidate links between them as a trajectory can use, the shortest skips first; a
    trajectory starts (new) and ends (end) where that chain does. It is the optimum of the
    graph with theta_det = +big / -big for true / false detections, theta_link = big - gap for
    links within one object and -3 big for the others, theta_new = theta_end = -big / 4: a
    lone true detection is still worth its trajectory (+big / 2), and every link saves a new
    and an end. Where a gating gap leaves no candidate link, the trajectory
    breaks there, as any tracker's on this graph would.
    """
    n = graph.n_det
    if n == 0:
        return np.zeros(0, np.int8)
    big = 10.0 * (1.0 + float(graph.link_gap.max(initial=1)))
    true_det = gt_id >= 0
    same = true_det[graph.link_src] & (gt_id[graph.link_src] == gt_id[graph.link_dst])
    theta = np.concatenate([np.where(true_det, big, -big),
                            np.where(same, big - graph.link_gap, -3.0 * big),
                            np.full(2 * n, -big / 4)])
    return solve_theta(graph, theta, solver, reduced_costs=False).y


def oracle_theta(graph: DetectionGraph, theta: np.ndarray, gt_id: np.ndarray,
                 target: np.ndarray, oracles: tuple[str, ...]) -> np.ndarray:
    """(3N + L,) theta with the given oracles applied (module docstring): each oracle sets its
    part's variables to +big where the ground-truth assignment ``target`` (y*,
    :func:`ground_truth_assignment`) is 1 and -big where it is 0; the entry/exit oracle only
    for true detections. With all three, y* is the unique optimum.

    ``gt_id``: (N,) GT track id of each graph detection, -1 for a false detection.
    """
    unknown = set(oracles) - set(ORACLES)
    if unknown:
        raise ValueError(f"unknown oracle(s) {sorted(unknown)} (known: {ORACLES})")
    out = np.array(theta, np.float64)
    if not oracles or graph.n_det == 0:
        return out
    big = 10.0 + 4.0 * float(np.abs(theta).max())
    target = np.where(np.asarray(target) > 0, big, -big)
    if "detector" in oracles:
        out[graph.det_slice] = target[graph.det_slice]
    if "matching" in oracles:
        out[graph.link_slice] = target[graph.link_slice]
    if "entry_exit" in oracles:
        true_det = np.flatnonzero(gt_id >= 0)
        for part in (graph.new_slice, graph.end_slice):
            out[part.start + true_det] = target[part.start + true_det]
    return out


class _ReplayedTracker(Tracker):
    """The tracker's window loop, stitching and post-processing over given window solves.

    Only :meth:`Tracker._solve_window` is replaced: instead of building and solving the two
    passes it solves the next candidate graph with the given theta. Everything else (windows,
    output frames, id stitching by :class:`tracker.windows.Assembly`, post-processing) is the
    tracker's own code.
    """

    def __init__(self, model: CostModel, run: RunData, plans: list[tuple[CandidateGraph,
                                                                         np.ndarray]]):
        super().__init__(model, run.config, reduced_costs=False)
        self._plans = plans
        self._next_plan = 0

    def _solve_window(self, dets, rows, frames, output_frames, T_world_from_cam,
                      sensors=None) -> WindowRecord:
        candidate, theta = self._plans[self._next_plan]
        self._next_plan += 1
        if tuple(frames) != tuple(candidate.frames) or len(rows) != candidate.graph.n_det:
            raise RuntimeError(f"window {candidate.window}: the replayed windows do not match "
                               f"the recorded ones")
        solution = solve_theta(candidate.graph, theta, self.config.solver, reduced_costs=False)
        labels = tracks_from_solution(candidate.graph, solution.y)
        return WindowRecord(frames=frames, output_frames=output_frames, detection_index=rows,
                            graph=candidate.graph, costs=candidate.costs, solution=solution,
                            link_features=None, first_pass=None, first_pass_graph=None,
                            velocity_mpf=candidate.velocity_mpf, track_id=labels)


def replay_tracks(run: RunData, model: CostModel, candidates: list[CandidateGraph],
                  oracles: tuple[str, ...]) -> TrackingOutput:
    """The run's tracks with every window re-solved under ``oracles`` (() = the model's own
    costs: the run again)."""
    plans = [(c, oracle_theta(c.graph, c.theta, run.detection_gt_id[c.detection_index],
                              c.target, oracles)) for c in candidates]
    tracker = _ReplayedTracker(model, run, plans)
    return tracker.track_detections(run.detections, run.sequence.num_frames)


@dataclass(frozen=True, eq=False)
class SequenceBlame:
    """The oracle runs of one sequence.

    evaluations: oracle run name (:data:`ORACLE_RUNS` and ``none``) -> its evaluation; tracks:
    name -> its tracks; sources: name -> its errors by source (:func:`error_sources`).
    baseline_reproduced: the ``none`` run gave exactly the run's tracks. time_s: wall time of
    all of it (graphs, costs, solves, evaluations).
    """

    sequence: str
    evaluations: dict[str, Evaluation]
    tracks: dict[str, BoxesCam]
    baseline_reproduced: bool
    time_s: float
    sources: dict[str, dict[str, int]] = field(default_factory=dict)


def blame_sequence(run: RunData, model: CostModel, config: EvalConfig,
                   candidates: list[CandidateGraph] | None = None) -> SequenceBlame:
    """Run every oracle on the rebuilt windows of one tracked sequence (``candidates``, built
    here when None; their time counts then)."""
    start = time.perf_counter()
    seq = run.sequence
    if candidates is None:
        candidates = candidate_graphs(run, model)
    evaluations, tracks, sources = {}, {}, {}
    for name, oracles in {"none": (), **ORACLE_RUNS}.items():
        out = replay_tracks(run, model, candidates, oracles)
        tracks[name] = out.tracks
        evaluations[name] = evaluate({seq.name: seq.gt}, {seq.name: out.tracks},
                                     {seq.name: seq.num_frames}, config)
        sources[name] = error_sources(run, out, evaluations[name])
    reproduced = _same_boxes(tracks["none"], run.tracks)
    return SequenceBlame(seq.name, evaluations, tracks, reproduced,
                         time.perf_counter() - start, sources)


#: The sources of :func:`error_sources`, in display order, with words for them.
SOURCES = {"fp_made_box": "FP on boxes post-processing made (interpolated or extrapolated)",
           "fp_duplicate": "FP on a detection of an object another track is matched to",
           "fp_other": "other FP", "fn": "FN", "ids": "IDS"}


def error_sources(run: RunData, output: TrackingOutput, evaluation: Evaluation
                  ) -> dict[str, int]:
    """Where one run's errors come from (:data:`SOURCES`): its FP split by the box they are on
    (made by post-processing; on a detection that the association gives an object the
    evaluator matched to another track: a duplicate; the rest), and its FN and IDS.

    ``output``: the run's tracker output (its window records tell which detection is behind
    each box); ``evaluation``: of its tracks.
    """
    from workbench.analysis.decisions import DetectionDecisions
    from workbench.analysis.events import MATCHED

    decided = DetectionDecisions.from_run(replace(run, tracks=output.tracks, tracking=output))
    behind = decided.detection_of_track_rows(len(output.tracks))
    r = evaluation.records
    fp = r[r.kind == "FP"]
    det = behind[fp.result_index]
    gt = np.where(det >= 0, run.detection_gt_id[np.maximum(det, 0)], -1)
    matched = r[np.isin(r.kind, MATCHED)]
    span = int(max(gt.max(initial=0), matched.gt_id.max(initial=0))) + 1
    duplicate = (gt >= 0) & np.isin(fp.frame * span + gt, matched.frame * span + matched.gt_id)
    t = next(iter(evaluation.counts.values()))
    made = det < 0
    return {"fp_made_box": int(made.sum()), "fp_duplicate": int(duplicate.sum()),
            "fp_other": int((~made & ~duplicate).sum()), "fn": int(t.fn), "ids": int(t.ids)}


def combination_notes(blames: list[SequenceBlame]) -> list[str]:
    """One sentence per oracle combination that scores below one of its single oracles over
    these sequences: the two MOTAs and the error sources that grew (module docstring)."""
    mota = oracle_mota(blames)
    totals = {name: {k: sum(b.sources.get(name, {}).get(k, 0) for b in blames)
                     for k in SOURCES} for name in mota}
    return notes_of_combinations(mota, totals)


def notes_of_combinations(mota: dict[str, float], totals: dict[str, dict[str, int]]
                          ) -> list[str]:
    """:func:`combination_notes` from the oracle runs' MOTAs (:func:`oracle_mota`) and their
    error sources summed over the sequences (oracle run -> :data:`SOURCES` -> count)."""
    notes = []
    for name, parts in ORACLE_RUNS.items():
        if len(parts) < 2:
            continue
        best = max(parts, key=lambda p: mota[p])
        if not mota[name] < mota[best]:
            continue
        grew = [f"{SOURCES[k]} {totals[name][k]} against {totals[best][k]}" for k in SOURCES
                if totals[name][k] > totals[best][k]]
        why = []
        if totals[name]["fp_made_box"] > totals[best]["fp_made_box"]:
            why.append("the ground-truth links bridge detector misses with skip links, and "
                       "where the interpolated box misses its object the evaluator counts an FP "
                       "beside the FN that was there anyway")
        if totals[name]["fp_duplicate"] > totals[best]["fp_duplicate"]:
            why.append("the ground-truth assignment keeps true detections the candidate graph "
                       "cannot link into their object's trajectory as trajectories of their own, "
                       "duplicates of the bridged one")
        notes.append(f"{name} ({', '.join(PART_NAMES[p] for p in parts)}) scores "
                     f"{100 * mota[name]:.2f} % MOTA, below the {PART_NAMES[best]} oracle alone "
                     f"({100 * mota[best]:.2f} %): "
                     + ("; ".join(grew) if grew else "the same error counts by source")
                     + (": " + "; ".join(why) if why else "")
                     + ". Oracle MOTAs are scores after post-processing, not bounds.")
    return notes


def _same_boxes(a: BoxesCam, b: BoxesCam) -> bool:
    if len(a) != len(b):
        return False
    return bool(np.array_equal(a.frame, b.frame) and np.array_equal(a.track_id, b.track_id)
                and np.allclose(a.xyz_cam_m, b.xyz_cam_m) and np.allclose(a.box2d_px, b.box2d_px))


def oracle_mota(blames: list[SequenceBlame]) -> dict[str, float]:
    """MOTA of each oracle run (and ``none``) over all sequences (counts combined)."""
    names = ["none", *ORACLE_RUNS]
    out = {}
    for name in names:
        counts = MotCounts.combine(next(iter(b.evaluations[name].counts.values()))
                                   for b in blames)
        out[name] = clear_mot(counts).mota
    return out


def assign_blame(kind: np.ndarray, removed_by: dict[str, np.ndarray],
                 no_detection: np.ndarray) -> np.ndarray:
    """(K,) failure mode of each event from what removes it (rules of the module docstring).

    kind: (K,) event kind; removed_by: oracle run -> (K,) bool; no_detection: (K,) bool, the
    event has no detection of its own (an FN whose GT box no detection shows, an FP on an
    interpolated box).
    """
    k = len(kind)
    mode = np.full(k, "not removed", dtype="<U16")
    decided = np.zeros(k, bool)
    miss = no_detection & (kind == "FN")
    mode[miss] = "detector miss"
    decided |= miss
    detection_first = np.isin(kind, ["FP", "FN"]) & ~no_detection
    for rank in range(len(ORACLES)):
        for first, order in ((detection_first, DETECTION_FIRST), (~detection_first, LINK_FIRST)):
            part = order[rank]
            hit = ~decided & first & removed_by[part]
            mode[hit] = PART_NAMES[part]
            decided |= hit
    mode[~decided & removed_by["all"]] = "interaction"
    return mode
