"""Tracking by detection over windows of frames (Frossard & Urtasun, Algorithm 1), and its CLI.

For each window of frames the tracker builds the detection graph (:mod:`tracker.graph`), asks
the cost model for theta (:mod:`tracker.costs`), solves the LP / min-cost flow exactly
(:mod:`tracker.solve`) and reads the tracks off the solution. With ``two_pass`` (the default)
the first pass uses links of up to ``first_pass_max_gap`` frames; a velocity per tracked
detection is estimated from its first-pass track, and the second pass rebuilds the graph with
skip links up to ``graph.max_gap`` gated on the constant-velocity prediction, recomputes the link
costs with that prediction and solves again. The second pass's graph, costs and solution are
the window's result.

Windows: ``window = 0`` solves the whole sequence at once. Otherwise windows of ``window``
frames start every ``window - overlap`` frames; window w outputs the frames up to the middle of
its overlap with window w + 1 (the last window outputs the rest), and a track of window w + 1
inherits the id of the window-w track it shares the most overlap detections with (one-to-one,
by linear assignment). Latency is bounded by the window.

Output post-processing (chosen on the train split, see :mod:`tracker.fit`): tracks with fewer
than ``min_track_length`` detections are dropped, and frames a track skips over by a skip link
(gap <= ``interpolate_max_gap``) are filled with linearly interpolated boxes.

Calling contract: one :class:`Tracker` per run; :meth:`Tracker.track_sequence` once per
sequence (ids restart at 0 for every sequence, as the devkit evaluates ids per sequence).

CLI::

    python -m tracker.track --data ROOT --dets DIR --out DIR [--seqs 0000,0002] [--cls Car]
        [--solver lp|mcf] [--window N --overlap K] [--model PATH]

``--model`` defaults to the shipped fitted model of the class (``tracker/models/
spatial_car.json`` for Car, written by ``python -m tracker.fit``); it holds the cost model and
the tracker settings chosen on the train split. ``--solver``, ``--window`` and ``--overlap``
override the model file's settings. Results go to ``DIR/00NN.txt`` plus ``DIR/config.json``
(the effective settings).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from tracker.boxes import BoxesCam
from tracker.costs import (
    CostContext,
    CostModel,
    Costs,
    LinkFeatures,
    SpatialCostModel,
    link_features,
    with_exact_iou,
)
from tracker.errors import DataError
from tracker.graph import DetectionGraph, GraphConfig, build_graph, tracks_from_solution
from tracker.solve import Solution, solve

MODELS_DIR = Path(__file__).parent / "models"
#: Fitted default models per class (``--cls``), shipped with the package.
DEFAULT_MODELS = {"car": MODELS_DIR / "spatial_car.json",
                  "pedestrian": MODELS_DIR / "spatial_pedestrian.json",
                  "cyclist": MODELS_DIR / "spatial_cyclist.json"}


@dataclass(frozen=True)
class TrackerConfig:
    """Everything besides the cost model that decides the output.

    cls:                 class to track (KITTI name, case-insensitive); other rows are dropped.
    solver:              ``"lp"`` or ``"mcf"``.
    window:              frames per window; 0 = the whole sequence in one solve.
    overlap:             frames shared by consecutive windows (< window).
    graph:               candidate-link gating (max_gap > 1 enables skip links).
    two_pass:            re-solve with constant-velocity link costs from the first pass's tracks.
    first_pass_max_gap:  longest link of the first pass (its graph only feeds velocities; the
                         second pass has ``graph.max_gap`` links, gated on the prediction).
    velocity_span:       frames on each side of a detection used for its velocity estimate.
    use_ego_motion:      compensate ego-motion with the sequence's oxts poses when present.
    min_score:           detections scoring below this are dropped before building the graph.
    min_track_length:    output tracks need at least this many detections.
    interpolate_max_gap: fill the frames skipped by links of gap <= this (0 = never).
    min_track_score:     output tracks need a mean detector score of at least this.
    extend_start_frames: extrapolate long tracks this many frames before their first box.
    """

    cls: str = "Car"
    solver: str = "mcf"
    window: int = 0
    overlap: int = 10
    graph: GraphConfig = field(default_factory=GraphConfig)
    two_pass: bool = True
    first_pass_max_gap: int = 2
    velocity_span: int = 2
    use_ego_motion: bool = True
    min_score: float = -1e9
    min_track_length: int = 1
    interpolate_max_gap: int = 0
    min_track_score: float = -1e9
    extend_start_frames: int = 0

    def __post_init__(self) -> None:
        if self.window < 0 or (self.window and not 0 <= self.overlap < self.window):
            raise ValueError(f"need window >= 0 and 0 <= overlap < window, got window "
                             f"{self.window}, overlap {self.overlap}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrackerConfig:
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        if isinstance(values.get("graph"), dict):
            values["graph"] = GraphConfig(**values["graph"])
        return cls(**values)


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
    """

    def __init__(self, model: CostModel, config: TrackerConfig = TrackerConfig(),
                 reduced_costs: bool = True):
        self.model = model
        self.config = config
        self.reduced_costs = reduced_costs
        self._next_id = 0

    # ----------------------------------------------------------------------------- entry
    def track_sequence(self, seq: Any, progress: Callable[[int], None] | None = None
                       ) -> TrackingOutput:
        """Track one :class:`tracker.kitti.Sequence` (detections, poses and calib from it).

        ``progress(n_frames)`` is called as windows complete.
        """
        poses = None
        if self.config.use_ego_motion and seq.poses is not None:
            poses = seq.poses @ seq.calib.T_imu_from_cam
        return self.track_detections(seq.detections, seq.num_frames, poses, seq, progress)

    def track_detections(self, detections: BoxesCam, num_frames: int,
                         T_world_from_cam: np.ndarray | None = None, sequence: Any = None,
                         progress: Callable[[int], None] | None = None) -> TrackingOutput:
        """Track a sequence's detections (any classes; only ``config.cls`` is kept).

        Args:
            detections: all detections of the sequence (camera frame of each frame).
            num_frames: frames in the sequence (detections must lie in [0, num_frames)).
            T_world_from_cam: optional (num_frames, 4, 4) camera poses for ego-motion.
            sequence: passed to the cost model's context (images, LIDAR), may be None.

        Raises:
            DataError: NaN / infinite scores, or frames outside [0, num_frames).
        """
        cfg = self.config
        self._next_id = 0
        dets = self._select(detections, num_frames)
        windows = _window_ranges(num_frames, cfg.window, cfg.overlap)
        frame_start = np.searchsorted(dets.frame, np.arange(num_frames + 1))
        records: list[WindowRecord] = []
        prev_ids: dict[int, int] = {}           # detection row -> id in the previous window
        out_rows, out_ids = [], []
        for w, (first, stop) in enumerate(windows):
            out_first = 0 if w == 0 else records[-1].output_frames[1]
            out_stop = stop if w == len(windows) - 1 else \
                max(out_first, windows[w + 1][0] + cfg.overlap // 2)
            rows = np.arange(frame_start[first], frame_start[stop])
            record = self._solve_window(dets[rows], rows, (first, stop), (out_first, out_stop),
                                        T_world_from_cam, sequence, prev_ids)
            records.append(record)
            selected = record.track_id >= 0
            prev_ids = dict(zip(rows[selected].tolist(), record.track_id[selected].tolist(),
                                strict=True))
            frames = record.graph.detections.frame
            keep = selected & (frames >= out_first) & (frames < out_stop)
            out_rows.append(rows[keep])
            out_ids.append(record.track_id[keep])
            if progress is not None:
                progress(out_stop - out_first)
        rows = np.concatenate(out_rows) if out_rows else np.zeros(0, np.int64)
        ids = np.concatenate(out_ids) if out_ids else np.zeros(0, np.int64)
        tracks = postprocess_tracks(dets[rows].replace(track_id=ids), cfg.min_track_length,
                                    cfg.interpolate_max_gap, cfg.min_track_score,
                                    cfg.extend_start_frames, num_frames)
        return TrackingOutput(tracks=tracks, detections=dets, windows=records)

    # ------------------------------------------------------------------------- pieces
    def _select(self, detections: BoxesCam, num_frames: int) -> BoxesCam:
        cfg = self.config
        bad = ~np.isfinite(detections.score)
        if bad.any():
            raise DataError(f"detection row {int(np.argmax(bad))}: score is NaN or infinite")
        if len(detections) and (detections.frame.min() < 0 or detections.frame.max() >= num_frames):
            raise DataError(f"detections span frames {int(detections.frame.min())}.."
                            f"{int(detections.frame.max())}, outside [0, {num_frames})")
        # Compare the few distinct names, not every row (np.char.lower is slow per row).
        names, name_index = np.unique(detections.cls, return_inverse=True)
        wanted = np.array([name.lower() == cfg.cls.lower() for name in names.tolist()], bool)
        keep = wanted[name_index].reshape(-1) & (detections.score >= cfg.min_score)
        dets = detections[keep]
        return dets[np.argsort(dets.frame, kind="stable")]

    def _solve_window(self, dets: BoxesCam, rows: np.ndarray, frames: tuple[int, int],
                      output_frames: tuple[int, int], T_world_from_cam: np.ndarray | None,
                      sequence: Any, prev_ids: dict[int, int]) -> WindowRecord:
        cfg = self.config
        first_config = cfg.graph
        if cfg.two_pass:
            first_config = replace(cfg.graph, max_gap=min(cfg.first_pass_max_gap,
                                                          cfg.graph.max_gap))
        graph, costs, features = self._graph_and_costs(
            build_graph(dets, first_config, T_world_from_cam), None, sequence)
        # The first pass only feeds velocities: its reduced costs are not needed.
        solution = solve(graph, costs, cfg.solver,
                         reduced_costs=self.reduced_costs and not cfg.two_pass)
        first_pass, first_graph, velocity = None, None, None
        if cfg.two_pass and graph.n_det:
            first_pass, first_graph = solution, graph
            labels = tracks_from_solution(graph, first_pass.y)
            velocity = estimate_velocities(graph.boxes_ref, labels, cfg.velocity_span)
            graph, costs, features = self._graph_and_costs(
                build_graph(dets, cfg.graph, T_world_from_cam, velocity), velocity, sequence)
            solution = solve(graph, costs, cfg.solver, reduced_costs=self.reduced_costs)
        labels = tracks_from_solution(graph, solution.y)
        track_id = self._stitch(labels, rows, prev_ids)
        return WindowRecord(frames=frames, output_frames=output_frames, detection_index=rows,
                            graph=graph, costs=costs, solution=solution, link_features=features,
                            first_pass=first_pass, first_pass_graph=first_graph,
                            velocity_mpf=velocity, track_id=track_id)

    def _graph_and_costs(self, graph: DetectionGraph, velocity: np.ndarray | None,
                         sequence: Any) -> tuple[DetectionGraph, Costs, LinkFeatures]:
        """Costs of ``graph``, then the graph without its dominated links (exact: no optimum
        uses a link worth less than an end plus a new; see :meth:`Costs.dominated_links`).
        Links the model can rule out cheaply go first, before their BEV IoU is computed (the
        other features of the survivors are those of the cheap bound, not computed again)."""
        surely_dominated = getattr(self.model, "surely_dominated", None)
        if surely_dominated is not None and graph.n_link:
            bounds = link_features(graph, velocity, iou_upper_bound=True)
            keep = ~surely_dominated(graph, CostContext(velocity_mpf=velocity,
                                                        link_feature_bounds=bounds))
            graph = graph.with_links(keep)
            features = with_exact_iou(bounds.with_links(keep), graph, velocity)
        else:
            features = link_features(graph, velocity)
        costs = self.model.costs(graph, CostContext(velocity_mpf=velocity, sequence=sequence,
                                                    link_features=features))
        keep = ~costs.dominated_links()
        if keep.all():
            return graph, costs, features
        return graph.with_links(keep), costs.with_links(keep), features.with_links(keep)

    def _stitch(self, labels: np.ndarray, rows: np.ndarray, prev_ids: dict[int, int]
                ) -> np.ndarray:
        """Stitched ids (N,) for window-local track labels (N,), -1 = unselected.

        A local track takes the previous window's id it shares the most detections with
        (one-to-one, maximum total overlap); the others get fresh ids from this tracker.
        """
        n_tracks = int(labels.max(initial=-1)) + 1
        if n_tracks == 0:
            return np.full(len(labels), -1, np.int64)
        mapping = np.full(n_tracks, -1, np.int64)
        if prev_ids and n_tracks:
            prev = np.array([prev_ids.get(r, -1) for r in rows.tolist()], np.int64)
            both = (labels >= 0) & (prev >= 0)
            if both.any():
                old_ids, old_index = np.unique(prev[both], return_inverse=True)
                votes = np.zeros((n_tracks, len(old_ids)))
                np.add.at(votes, (labels[both], old_index), 1.0)
                r, c = linear_sum_assignment(votes, maximize=True)
                good = votes[r, c] > 0
                mapping[r[good]] = old_ids[c[good]]
        fresh = mapping < 0
        mapping[fresh] = self._next_id + np.arange(int(fresh.sum()))
        self._next_id += int(fresh.sum())
        return np.where(labels >= 0, mapping[np.maximum(labels, 0)], -1)


def _window_ranges(num_frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[(first, stop)] frame ranges of the windows (one range for window = 0)."""
    if num_frames <= 0:
        return [(0, 0)]
    if window == 0 or window >= num_frames:
        return [(0, num_frames)]
    step = window - overlap
    starts = list(range(0, num_frames - overlap, step)) or [0]
    return [(s, min(s + window, num_frames)) for s in starts]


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


def postprocess_tracks(tracks: BoxesCam, min_track_length: int = 1,
                       interpolate_max_gap: int = 0, min_track_score: float = -np.inf,
                       extend_start_frames: int = 0, num_frames: int | None = None
                       ) -> BoxesCam:
    """Drop short or weak tracks, fill short gaps, optionally extend track starts backwards.

    Args:
        tracks: boxes with ``track_id`` (at most one row per frame and id).
        min_track_length: tracks with fewer rows are dropped.
        min_track_score: tracks whose mean detector score is below this are dropped.
        interpolate_max_gap: a gap of g frames between consecutive rows of a track (g - 1
            missing frames) is filled when g <= this. Location, size, 2D box and alpha are
            linear in the frame; the heading interpolates the short way round; the score is
            the lower of the two ends.
        extend_start_frames: tracks of at least :data:`EXTEND_MIN_LENGTH` rows get this many
            boxes before their first one, extrapolated back at the velocity (3D and 2D box)
            between their first and third rows, within frames [0, num_frames). The detector
            tends to pick a car up (or score it high enough) a frame after it appears; on the
            train split one frame back was worth +0.25 MOTA, while extending track ends hurt.
        num_frames: frames in the sequence (needed for ``extend_start_frames``).

    Returns:
        Frame-sorted boxes.
    """
    if len(tracks) == 0:
        return tracks
    ids, index, counts = np.unique(tracks.track_id, return_inverse=True, return_counts=True)
    mean_score = np.bincount(index, weights=tracks.score) / counts
    good = (counts >= min_track_length) & (mean_score >= min_track_score)
    tracks = tracks[good[index]]
    parts = [tracks]
    if interpolate_max_gap >= 2 and len(tracks):
        parts.append(_interpolate_gaps(tracks, interpolate_max_gap))
    if extend_start_frames > 0 and len(tracks):
        if num_frames is None:
            raise ValueError("extend_start_frames needs num_frames")
        parts.append(_extend_starts(tracks, extend_start_frames, num_frames))
    tracks = BoxesCam.concatenate(parts)
    return tracks[np.lexsort((tracks.track_id, tracks.frame))]


#: Tracks need this many rows before their start is extended (the velocity uses rows 1 and 3).
EXTEND_MIN_LENGTH = 5


def _extend_starts(tracks: BoxesCam, n_back: int, num_frames: int) -> BoxesCam:
    order = np.lexsort((tracks.frame, tracks.track_id))
    t = tracks[order]
    first = np.flatnonzero(np.r_[True, t.track_id[1:] != t.track_id[:-1]])
    length = np.diff(np.r_[first, len(t)])
    a = first[length >= EXTEND_MIN_LENGTH]
    b = a + 2
    k = np.repeat(np.arange(1, n_back + 1)[None], len(a), axis=0).ravel()
    a, b = np.repeat(a, n_back), np.repeat(b, n_back)
    frame = t.frame[a] - k
    keep = (frame >= 0) & (frame < num_frames)
    a, b, k, frame = a[keep], b[keep], k[keep].astype(np.float64), frame[keep]
    per_frame = 1.0 / (t.frame[b] - t.frame[a])

    def back(x: np.ndarray) -> np.ndarray:
        f = (k * per_frame).reshape((-1,) + (1,) * (x.ndim - 1))
        return x[a] - f * (x[b] - x[a])

    return BoxesCam(
        frame=frame, track_id=t.track_id[a], cls=t.cls[a],
        truncation=np.full(len(a), -1.0), occlusion=np.full(len(a), -1, np.int64),
        alpha_rad=t.alpha_rad[a], box2d_px=back(t.box2d_px), hwl_m=t.hwl_m[a],
        xyz_cam_m=back(t.xyz_cam_m), rotation_y_rad=t.rotation_y_rad[a], score=t.score[a],
    )


def _interpolate_gaps(tracks: BoxesCam, max_gap: int) -> BoxesCam:
    order = np.lexsort((tracks.frame, tracks.track_id))
    t = tracks[order]
    same = t.track_id[1:] == t.track_id[:-1]
    gap = t.frame[1:] - t.frame[:-1]
    which = np.flatnonzero(same & (gap >= 2) & (gap <= max_gap))
    if len(which) == 0:
        return BoxesCam.empty()
    steps = gap[which] - 1
    a = np.repeat(which, steps)
    b = a + 1
    k = np.concatenate([np.arange(1, s + 1) for s in steps]).astype(np.float64)
    frac = k / np.repeat(gap[which], steps)

    def lerp(x: np.ndarray) -> np.ndarray:
        f = frac.reshape((-1,) + (1,) * (x.ndim - 1))
        return x[a] + f * (x[b] - x[a])

    dyaw = np.mod(t.rotation_y_rad[b] - t.rotation_y_rad[a] + np.pi, 2 * np.pi) - np.pi
    return BoxesCam(
        frame=t.frame[a] + k.astype(np.int64), track_id=t.track_id[a], cls=t.cls[a],
        truncation=np.full(len(a), -1.0), occlusion=np.full(len(a), -1, np.int64),
        alpha_rad=lerp(t.alpha_rad), box2d_px=lerp(t.box2d_px), hwl_m=lerp(t.hwl_m),
        xyz_cam_m=lerp(t.xyz_cam_m), rotation_y_rad=t.rotation_y_rad[a] + frac * dyaw,
        score=np.minimum(t.score[a], t.score[b]),
    )


# ---------------------------------------------------------------------------------- loading
def load_model(path: str | Path) -> tuple[SpatialCostModel, TrackerConfig | None]:
    """A model file: ``{"cost_model": {...}, "tracker": {...}}`` (the tracker part optional)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: model file not found")
    try:
        data = json.loads(path.read_text())
        model = SpatialCostModel.from_dict(data.get("cost_model", data))
        config = TrackerConfig.from_dict(data["tracker"]) if "tracker" in data else None
    except (ValueError, TypeError, KeyError) as exc:
        raise DataError(f"{path}: not a valid model file ({exc})") from None
    return model, config


def save_model(path: str | Path, model: SpatialCostModel, config: TrackerConfig,
               notes: dict[str, Any] | None = None) -> None:
    data = {"cost_model": model.to_dict(), "tracker": config.to_dict()}
    if notes:
        data["notes"] = notes
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


# -------------------------------------------------------------------------------------- CLI
def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m tracker.track", description=__doc__.split(
        "\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="KITTI root holding training/")
    parser.add_argument("--dets", required=True, help="folder of detections, one 00NN.txt each")
    parser.add_argument("--out", required=True, help="folder for the 00NN.txt result files")
    parser.add_argument("--seqs", default=None,
                        help="comma-separated sequences (default: every file in --dets)")
    parser.add_argument("--cls", default="Car", help="class to track")
    parser.add_argument("--split", default="training")
    parser.add_argument("--solver", choices=("lp", "mcf"), default=None)
    parser.add_argument("--window", type=int, default=None, help="frames per window (0: all)")
    parser.add_argument("--overlap", type=int, default=None, help="frames shared by windows")
    parser.add_argument("--model", default=None,
                        help="model JSON (default: the fitted model of --cls when shipped)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status (2 on bad input data)."""
    args = _parse_args(argv)
    try:
        return _run(args)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tracker.kitti import Sequence, write_results

    model_path = Path(args.model) if args.model else DEFAULT_MODELS.get(args.cls.lower())
    if model_path is not None and (args.model or model_path.is_file()):
        model, config = load_model(model_path)
    else:
        model, config, model_path = SpatialCostModel(), None, None
        print(f"note: no fitted model for class {args.cls}; using untuned defaults",
              file=sys.stderr)
    config = config or TrackerConfig()
    overrides: dict[str, Any] = {"cls": args.cls}
    for name in ("solver", "window", "overlap"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    try:
        config = replace(config, **overrides)
    except ValueError as exc:
        raise DataError(str(exc)) from None
    dets_dir = Path(args.dets)
    if not dets_dir.is_dir():
        raise DataError(f"{dets_dir}: detection folder not found")
    names = args.seqs.split(",") if args.seqs else sorted(p.stem for p in dets_dir.glob("*.txt"))
    if not names:
        raise DataError(f"{dets_dir}: no 00NN.txt detection files")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tracker = Tracker(model, config, reduced_costs=False)     # the result files need no duals
    sequences = [Sequence(args.data, name, dets_dir, split=args.split) for name in names]
    total = sum(s.num_frames for s in sequences)
    n_tracks = 0
    with tqdm(total=total, unit="frame", desc="tracking") as bar:
        for seq in sequences:
            bar.set_postfix_str(seq.name)
            result = tracker.track_sequence(seq, progress=bar.update)
            write_results(out / f"{seq.name}.txt", result.tracks)
            n_tracks += len(np.unique(result.tracks.track_id))
    effective = {"tracker": config.to_dict(), "cost_model": model.to_dict(),
                 "model_path": str(model_path) if model_path else None,
                 "data": str(args.data), "dets": str(dets_dir), "sequences": names}
    (out / "config.json").write_text(json.dumps(effective, indent=2) + "\n")
    print(f"wrote {len(names)} result files ({n_tracks} tracks) and config.json to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
