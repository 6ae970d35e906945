"""Tracking by detection over windows of frames (Frossard & Urtasun, Algorithm 1).

For each window of frames the tracker builds the detection graph (:mod:`tracker.graph`), asks
the cost model for theta (:mod:`tracker.costs`), solves the LP / min-cost flow exactly
(:mod:`tracker.solve`) and reads the tracks off the solution. With ``two_pass`` (the default)
the first pass uses links of up to ``first_pass_max_gap`` frames; a velocity per tracked
detection is estimated from its first-pass track, and the second pass rebuilds the graph with
skip links up to ``graph.max_gap`` gated on the constant-velocity prediction, recomputes the link
costs with that prediction and solves again. The second pass's graph, costs and solution are
the window's result.

Windows (:mod:`tracker.windows`): ``window = 0`` solves the whole sequence at once, up to
``WHOLE_SEQUENCE_MAX_FRAMES`` frames; a longer sequence is solved in windows of
``LONG_SEQUENCE_WINDOW`` frames instead (:func:`tracker.config.effective_window`), so the
tracker's memory is bounded by the window, not by the sequence (at a fixed detection density;
with ``keep_records=False`` nothing per window is kept). Otherwise windows of ``window`` frames
start every ``window - overlap`` frames; window w outputs the frames up to the middle of
its overlap with window w + 1 (the last window outputs the rest), and a track of window w + 1
inherits the id of the window-w track it shares the most overlap detections with (one-to-one,
by linear assignment). Latency is bounded by the window. A window's solve depends on no other
window (:meth:`Tracker.solve_window` over a :class:`WindowPlan`); only the stitching is
sequential (:class:`Assembly`), so windows may be solved anywhere, in any order (the batch
solves the windows of a long sequence in parallel tasks) and give the same tracks.

Output post-processing (:mod:`tracker.postprocess`, settings chosen on the train split by
:mod:`tracker.learn.output_settings`): short or weak tracks are dropped, frames a track skips
over by a skip link are filled with interpolated boxes, and long tracks may be extended
backwards, then boxes may be smoothed.

Calling contract: one :class:`Tracker` per run; :meth:`Tracker.track_sequence` once per
sequence (ids restart at 0 for every sequence, as the devkit evaluates ids per sequence). The
settings are :class:`tracker.config.TrackerConfig`; the command line is
:mod:`tracker.cli.track` (``python -m tracker.track``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tracker.boxes import BoxesCam, BoxesError, check_detection_limits
from tracker.config import TrackerConfig, effective_window
from tracker.costs import CostContext, CostModel, Costs, SequenceSensors
from tracker.errors import DataError
from tracker.features import LinkFeatures, link_features, with_exact_iou
from tracker.graph import DetectionGraph, build_graph, tracks_from_solution, velocity_in_world
from tracker.solve import Solution, solve
from tracker.windows import Assembly, WindowPlan


@dataclass(frozen=True, eq=False)
class WindowRecord:
    """What one window's solve saw and decided (for the workbench replay; nothing recomputed).

    frames:            (first, last + 1) frame range of the window.
    output_frames:     (first, last + 1) frames of this window that went to the output.
    detection_index:   (N,) int64 row of each graph detection in the sequence's class-filtered,
                       frame-sorted detections (:attr:`TrackingOutput.detections`).
    graph, costs, solution, link_features: of the final pass. The graph holds the gated
                       candidate links minus those no optimum can use (worth less than an end
                       plus a new, :meth:`tracker.costs.Costs.dominated_links`). The
                       solution's reduced costs are NaN with the mcf solver when the tracker
                       was made with ``reduced_costs=False``.
    first_pass:        the first-pass solution when ``two_pass`` (else None); it refers to
                       ``first_pass_graph``; with the mcf solver its reduced costs are NaN
                       (not computed).
    first_pass_graph:  the first pass's graph (links up to ``first_pass_max_gap``), or None.
    velocity_mpf:      (N, 3) velocity estimates used by the final pass (NaN = unknown), or None.
    track_id:          (N,) int64 stitched track id of each graph detection, -1 if unselected.
    """

    frames: tuple[int, int]
    output_frames: tuple[int, int]
    detection_index: np.ndarray
    graph: DetectionGraph
    costs: Costs
    solution: Solution
    link_features: LinkFeatures | None
    first_pass: Solution | None
    first_pass_graph: DetectionGraph | None
    velocity_mpf: np.ndarray | None
    track_id: np.ndarray


@dataclass(frozen=True, eq=False)
class TrackingOutput:
    """Tracks of one sequence plus the per-window debug records.

    tracks:      BoxesCam with ``track_id`` and ``score`` set (camera frame of each frame),
                 frame-sorted; interpolated rows have the lower score of their two ends.
    detections:  the class-filtered, frame-sorted input detections the windows index into.
    windows:     one :class:`WindowRecord` per window, in time order.
    """

    tracks: BoxesCam
    detections: BoxesCam
    windows: list[WindowRecord]

    @property
    def solve_time_s(self) -> float:
        return sum(w.solution.solve_time_s + (w.first_pass.solve_time_s if w.first_pass else 0)
                   for w in self.windows)


class Tracker:
    """Tracks detections with a cost model and exact inference (module docstring).

    ``reduced_costs=False`` leaves the final solutions' reduced costs NaN with the mcf solver
    (the workbench shows them; the result files do not need them, and the node potentials
    behind them take about 5 % of the tracking time). The tracks are the same.
    ``keep_records=False`` keeps no :class:`WindowRecord` (``TrackingOutput.windows`` is empty):
    memory then stays at one window's graph whatever the sequence's length.
    """

    def __init__(self, model: CostModel, config: TrackerConfig | None = None,
                 reduced_costs: bool = True, keep_records: bool = True):
        self.model = model
        self.config = TrackerConfig() if config is None else config
        self.reduced_costs = reduced_costs
        self.keep_records = keep_records

    # ----------------------------------------------------------------------------- entry
    def track_sequence(self, seq: Any, progress: Callable[[int], None] | None = None
                       ) -> TrackingOutput:
        """Track one :class:`tracker.sequence.Sequence` (detections, poses, calibration and
        images from it; the cost model reads what it needs through
        :class:`tracker.costs.SequenceSensors`).

        ``progress(n_frames)`` is called as windows complete.
        """
        sensors = SequenceSensors.for_tracking(seq, self.config)
        return self.track_detections(seq.detections, seq.num_frames, sensors.T_world_from_cam,
                                     progress, sensors)

    def track_detections(self, detections: BoxesCam, num_frames: int,
                         T_world_from_cam: np.ndarray | None = None,
                         progress: Callable[[int], None] | None = None,
                         sensors: SequenceSensors | None = None) -> TrackingOutput:
        """Track a sequence's detections (any classes; only ``config.cls`` is kept).

        Args:
            detections: all detections of the sequence (camera frame of each frame).
            num_frames: frames in the sequence (detections must lie in [0, num_frames)).
            T_world_from_cam: optional (num_frames, 4, 4) camera poses for ego-motion.
            sensors: calibration, poses and images for cost models that use them (None: boxes
                only).

        Raises:
            DataError: NaN / infinite scores, or frames outside [0, num_frames).
        """
        plan = self.plan(detections, num_frames)
        assembly = Assembly(plan, self.config)
        records: list[WindowRecord] = []
        for w in range(len(plan.windows)):
            record = self.solve_window(plan, w, T_world_from_cam, sensors)
            record = replace(record, track_id=assembly.add(w, record.track_id))
            if self.keep_records:
                records.append(record)
            if progress is not None:
                first, stop = plan.output_frames[w]
                progress(stop - first)
        return TrackingOutput(tracks=assembly.tracks(), detections=plan.detections,
                              windows=records)

    def plan(self, detections: BoxesCam, num_frames: int) -> WindowPlan:
        """The windows of a sequence: its class-filtered, frame-sorted detections and the frame
        ranges each window solves and outputs (checks the detections: see
        :meth:`track_detections`)."""
        window, overlap = effective_window(self.config, num_frames)
        return WindowPlan.make(self._select(detections, num_frames), num_frames, window,
                               overlap)

    def solve_window(self, plan: WindowPlan, w: int, T_world_from_cam: np.ndarray | None = None,
                     sensors: SequenceSensors | None = None) -> WindowRecord:
        """Solve window ``w`` of ``plan`` on its own (it depends on no other window). The
        record's ``track_id`` holds the window-local track labels (0, 1, ..., -1 =
        unselected) until :meth:`Assembly.add` turns them into the sequence's ids."""
        rows = plan.rows(w)
        return self._solve_window(plan.detections[rows], rows, plan.windows[w],
                                  plan.output_frames[w], T_world_from_cam, sensors)

    # ------------------------------------------------------------------------- pieces
    def _select(self, detections: BoxesCam, num_frames: int) -> BoxesCam:
        bad = ~np.isfinite(detections.score)
        if bad.any():
            raise DataError(f"detection row {int(np.argmax(bad))}: score is NaN or infinite")
        try:
            check_detection_limits(detections)
        except BoxesError as exc:
            raise DataError(f"detection row {exc.row}: field {exc.field}: {exc}") from None
        if len(detections) and (detections.frame.min() < 0 or detections.frame.max() >= num_frames):
            raise DataError(f"detections span frames {int(detections.frame.min())}.."
                            f"{int(detections.frame.max())}, outside [0, {num_frames})")
        rows = self._selected_rows(detections)
        # Copy only when something changes: on a long sequence each copy of the input is
        # a few hundred MB (0.2 kB per detection).
        return detections if rows is None else detections[rows]

    def _selected_rows(self, detections: BoxesCam) -> np.ndarray | None:
        """The rows of ``detections`` the tracker keeps (its class, ``min_score``), in frame
        order (stable); None when that is every row as it is."""
        cfg = self.config
        keep = detections.is_class(cfg.cls)
        if cfg.min_score is not None:
            keep &= detections.score >= cfg.min_score
        rows = None if keep.all() else np.flatnonzero(keep)
        frame = detections.frame if rows is None else detections.frame[rows]
        if np.any(frame[1:] < frame[:-1]):
            order = np.argsort(frame, kind="stable")
            rows = order if rows is None else rows[order]
        return rows

    def first_pass_velocities(self, detections: BoxesCam, num_frames: int,
                              T_world_from_cam: np.ndarray | None = None,
                              sensors: SequenceSensors | None = None) -> np.ndarray:
        """(N, 3) the velocity of each row of ``detections`` that the final pass of
        :meth:`track_detections` gives the cost model (from the first pass's tracks, metres per
        frame), in the world frame of ``T_world_from_cam`` (the camera's when None); NaN where
        there is none (a detection alone, of another class, below ``min_score``, or without
        ``two_pass``). A detection in two windows takes the velocity of the window that
        outputs its frame. Only the first passes are solved."""
        out = np.full((len(detections), 3), np.nan)
        if not self.config.two_pass:
            return out
        plan = self.plan(detections, num_frames)
        rows_in = self._selected_rows(detections)
        if rows_in is None:
            rows_in = np.arange(len(detections))
        for w in range(len(plan.windows)):
            rows = plan.rows(w)
            graph, _, _, _, velocity = self._first_pass(plan.detections[rows],
                                                        T_world_from_cam, sensors)
            if velocity is None:
                continue
            velocity = velocity_in_world(velocity, T_world_from_cam, graph.reference_frame)
            first, stop = plan.output_frames[w]
            frame = plan.detections.frame[rows]
            mine = (frame >= first) & (frame < stop)
            out[rows_in[rows[mine]]] = velocity[mine]
        return out

    def _first_pass(self, dets: BoxesCam, T_world_from_cam: np.ndarray | None,
                    sensors: SequenceSensors | None
                    ) -> tuple[DetectionGraph, Costs, LinkFeatures, Solution, np.ndarray | None]:
        """The first pass of a window of frame-sorted ``dets``: its graph, costs, features and
        solution, and the velocities it gives in the graph's frame (None without ``two_pass``,
        when this pass is the only one, or without detections)."""
        cfg = self.config
        first_config = cfg.graph
        if cfg.two_pass:
            first_config = replace(cfg.graph, max_gap=min(cfg.first_pass_max_gap,
                                                          cfg.graph.max_gap))
        graph, costs, features = self._graph_and_costs(
            build_graph(dets, first_config, T_world_from_cam), None, sensors)
        # The first pass only feeds velocities: its reduced costs are not needed.
        solution = solve(graph, costs, cfg.solver,
                         reduced_costs=self.reduced_costs and not cfg.two_pass)
        velocity = None
        if cfg.two_pass and graph.n_det:
            labels = tracks_from_solution(graph, solution.y)
            velocity = estimate_velocities(graph.boxes_ref, labels, cfg.velocity_span)
        return graph, costs, features, solution, velocity

    def _solve_window(self, dets: BoxesCam, rows: np.ndarray, frames: tuple[int, int],
                      output_frames: tuple[int, int], T_world_from_cam: np.ndarray | None,
                      sensors: SequenceSensors | None = None) -> WindowRecord:
        cfg = self.config
        graph, costs, features, solution, velocity = self._first_pass(dets, T_world_from_cam,
                                                                      sensors)
        first_pass, first_graph = None, None
        if velocity is not None:
            first_pass, first_graph = solution, graph
            graph, costs, features = self._graph_and_costs(
                build_graph(dets, cfg.graph, T_world_from_cam, velocity), velocity, sensors)
            solution = solve(graph, costs, cfg.solver, reduced_costs=self.reduced_costs)
        return WindowRecord(frames=frames, output_frames=output_frames, detection_index=rows,
                            graph=graph, costs=costs, solution=solution, link_features=features,
                            first_pass=first_pass, first_pass_graph=first_graph,
                            velocity_mpf=velocity,
                            track_id=tracks_from_solution(graph, solution.y))

    def _graph_and_costs(self, graph: DetectionGraph, velocity: np.ndarray | None,
                         sensors: SequenceSensors | None = None
                         ) -> tuple[DetectionGraph, Costs, LinkFeatures]:
        """Costs of ``graph``, then the graph without its dominated links (exact: no optimum
        uses a link worth less than an end plus a new; see :meth:`Costs.dominated_links`).
        Links the model can rule out cheaply (:meth:`CostModel.surely_dominated`) go first,
        before their BEV IoU is computed; the other features of the survivors are those of the
        cheap bound, so only the IoU is computed again (the same values to the last bit)."""
        bounds = link_features(graph, velocity, iou_upper_bound=True)
        if graph.n_link:
            keep = ~self.model.surely_dominated(graph, CostContext(
                velocity_mpf=velocity, link_feature_bounds=bounds, sensors=sensors))
            if not keep.all():          # (a model without the hook rules out none: no copy)
                graph, bounds = graph.with_links(keep), bounds.with_links(keep)
        features = with_exact_iou(bounds, graph, velocity)
        costs = self.model.costs(graph, CostContext(velocity_mpf=velocity,
                                                    link_features=features, sensors=sensors))
        keep = ~costs.dominated_links()
        if keep.all():
            return graph, costs, features
        return graph.with_links(keep), costs.with_links(keep), features.with_links(keep)


def estimate_velocities(boxes: BoxesCam, labels: np.ndarray, span: int = 2) -> np.ndarray:
    """(N, 3) velocity per detection from its track, metres per frame; NaN when alone.

    The velocity of the k-th detection of a track is the displacement between detections
    k - span and k + span (clipped to the track) divided by their frame difference.
    Positions are ``boxes.xyz_cam_m`` (the graph's reference frame).
    """
    n = len(boxes)
    velocity = np.full((n, 3), np.nan)
    tracked = np.flatnonzero(labels >= 0)
    if len(tracked) == 0:
        return velocity
    order = tracked[np.lexsort((boxes.frame[tracked], labels[tracked]))]
    lab = labels[order]
    first = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    length = np.diff(np.r_[first, len(order)])
    track_start = np.repeat(first, length)
    track_end = np.repeat(first + length - 1, length)
    pos = np.arange(len(order))
    lo = np.maximum(pos - span, track_start)
    hi = np.minimum(pos + span, track_end)
    dframe = boxes.frame[order[hi]] - boxes.frame[order[lo]]
    ok = dframe > 0
    xyz = boxes.xyz_cam_m
    velocity[order[ok]] = (xyz[order[hi[ok]]] - xyz[order[lo[ok]]]) / dframe[ok, None]
    return velocity

