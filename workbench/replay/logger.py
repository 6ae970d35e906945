"""Turns one sequence's tracking output, metrics records and sensors into Rerun rows, per frame.

:class:`ReplayLogger` is handed the run's analysis (:func:`workbench.analysis.pipeline.
analyse_sequence`: the error table, the tracker's decisions per detection, the candidate links)
and indexes it by frame once (``__init__``); :meth:`ReplayLogger.log_frame` logs the frame's
sensors (read ahead by :class:`workbench.replay.sensors.SensorPrefetcher`), boxes, links, LP
values, features and errors (:class:`workbench.replay.error_layer.ErrorLayer`), and forgets
them.

The ids tie the layers together: a detection carries ``det_id`` (its row in the run's
detections, as in the error log and the link attributes), the ``track_id`` it went to and the
``gt_id`` it shows; a track box carries its ``gt_id`` in this frame and its ``det_id``; a GT
box its matched ``track_id``; an error box its event id, cause and explanation. Selecting a box
shows the chain. LIDAR is stored at most :data:`DEFAULT_MAX_POINTS` points a scan by default
(a uniform, seeded sample; ``max_points=None`` keeps every point).
"""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

import tracker
from tracker.boxes import BoxesCam
from tracker.features import (
    BevGrid,
    appearance_crops,
    frontal_view,
    pair_bev_occupancy,
)
from tracker.geometry import bev_corners, iou_2d, points_in_boxes, transform_points
from workbench.analysis.conditions import box_brightness
from workbench.analysis.events import (
    ERROR_CODES,
    MATCHED,
    frame_slices,
    running_counts,
    running_mota,
)
from workbench.analysis.links import focus_link, link_errors, needed_links
from workbench.analysis.pipeline import SequenceAnalysis, analyse_sequence
from workbench.analysis.run import RunData
from workbench.palette import (
    CANDIDATE_RAMP,
    ERROR_COLOURS,
    GT_COLOUR,
    LINK_ERROR_COLOURS,
    NEUTRAL_COLOUR,
    detection_colour,
    ramp_colour,
    track_colour,
)
from workbench.replay import DEFAULT_MAX_POINTS
from workbench.replay.chunks import HeavyRows
from workbench.replay.error_layer import HISTOGRAM_NAMES, ErrorLayer, format_percent
from workbench.replay.info import model_lines, model_values, package_version, summary_markdown
from workbench.replay.rerun_log import (
    encode_jpeg,
    encode_png,
    legend_image,
    legend_markdown,
    lidar_colours,
    log_boxes,
    log_ego_pose,
    log_encoded_image,
    log_image,
    log_lidar,
    log_lidar_radius,
    log_lines,
    log_lp_markers,
    log_markdown,
    log_scalar,
    log_static_setup,
    log_wireframes,
)
from workbench.replay.sensors import LinkFeatureImages, SensorPrefetcher, pair_image

__all__ = ["HISTOGRAM_NAMES", "ReplayLogger", "replay_analysis"]


def replay_analysis(data: RunData) -> SequenceAnalysis:
    """The analysis the replay shows: the report's (workbench.analysis, one source of truth),
    without images (the replay reads them itself) and with the margins of the errors'
    decisions only."""
    config = data.evaluation.config if data.evaluation is not None else None
    return analyse_sequence(data, config, data.model, blame=data.model is not None,
                            margins=data.model is not None, images=False,
                            decision_margins=False)


class ReplayLogger:
    """Logs a prepared sequence frame by frame (see the module docstring)."""

    def __init__(self, rec: rr.RecordingStream, data: RunData,
                 max_points: int | None = DEFAULT_MAX_POINTS, colour_points: str = "height",
                 missing_sensors: list[str] | None = None,
                 analysis: SequenceAnalysis | None = None):
        """``analysis``: the run's :func:`replay_analysis` (computed here when None)."""
        self.rec = rec
        self.data = data
        self.seq = data.sequence
        self.max_points = max_points
        self.colour_points = colour_points
        self.missing = missing_sensors or []
        self.grid = BevGrid()
        self.analysis = analysis if analysis is not None else replay_analysis(data)
        n = self.seq.num_frames
        self.gt = data.sequence.gt
        self.gt_objects = np.nonzero(~self.gt.is_dontcare)[0]
        self.gt_start = frame_slices(self.gt.frame[self.gt_objects], n)
        self.track_start = frame_slices(data.tracks.frame, n)
        self.det_start = frame_slices(data.detections.frame, n)
        self.links = self.analysis.links
        self.decisions = self.analysis.detection_decisions
        self.track_det = self.analysis.track_rows
        ids, index, count = np.unique(data.tracks.track_id, return_inverse=True,
                                      return_counts=True)
        self.track_length = count[index.reshape(-1)]
        self.T_cam_from_velo = self.seq.calib.T_cam_from_velo
        self.T_world_from_cam = self.seq.T_world_from_cam
        self.T_world_from_velo = self.seq.T_world_from_velo
        self.heavy = HeavyRows(rec)
        self._index_matches()
        self.windows_logged: set[int] = set()
        self.multi_window = data.tracking is not None and len(data.tracking.windows) > 1
        self.frames_logged = 0
        # The earlier end of a skip link needs its frame's image (for the match-net crop).
        max_gap = data.config.graph.max_gap if data.config is not None else 1
        self.sensors = SensorPrefetcher(self.seq, max_points, self.grid, max_gap + 1,
                                        self._scan_work)
        self.candidate_range = self._score_range()

    def _index_matches(self) -> None:
        """The evaluation's matches by box row, the running counts and the error layer."""
        data, n = self.data, self.seq.num_frames
        self.records = self.running = self.errors = None
        self.gt_error: dict[int, str] = {}
        self.track_gt = np.full(len(data.tracks), -1, np.int64)
        self.track_iou = np.full(len(data.tracks), np.nan)
        self.gt_track = np.full(len(self.gt), -1, np.int64)
        self.gt_iou = np.full(len(self.gt), np.nan)
        evaluation = self.analysis.evaluation
        if evaluation is None:
            return
        records = evaluation.records
        matched = records[np.isin(records.kind, MATCHED)]
        self.track_gt[matched.result_index] = matched.gt_id
        self.track_iou[matched.result_index] = matched.iou
        self.gt_track[matched.gt_index] = matched.track_id
        self.gt_iou[matched.gt_index] = matched.iou
        self.records = records
        self.running = running_counts(records, n)
        self.errors = ErrorLayer(self.rec, self.heavy, self.analysis)
        self.gt_error = self.errors.gt_error

    def _score_range(self) -> tuple[float, float]:
        if len(self.links.score) == 0:
            return (-1.0, 1.0)
        lo, hi = np.percentile(self.links.score, [5, 95])
        return float(lo), float(max(hi, lo + 1e-6))

    # --------------------------------------------------------------------------- setup
    def log_static(self) -> None:
        ev = self.data.evaluation
        lines = [
            f"# Sequence {self.seq.name}: {self.data.cls}",
            f"* data: `{self.seq.root}`",
            f"* frames: {self.seq.num_frames}; detections: {len(self.data.detections)}; "
            f"tracks: {len(np.unique(self.data.tracks.track_id))}",
            f"* missing sensors: {', '.join(self.missing) if self.missing else 'none'}",
            f"* mot-workbench {tracker.__version__}, rerun-sdk {rr.__version__}",
            *model_lines(self.data),
        ]
        if ev is not None:
            t = ev.total
            lines.append(f"* MOTA **{format_percent(t.mota)}**, MOTP {format_percent(t.motp)}, "
                         f"IDS {t.ids}, FRAG {t.frag}, FP {t.fp}, FN {t.fn}")
        log_static_setup(self.rec, self.seq.calib, "\n".join(lines))
        if self.seq.sensors["velodyne"]:
            log_lidar_radius(self.rec)
        log_markdown(self.rec, "summary", summary_markdown(self.data, self.errors))
        log_markdown(self.rec, "legend", legend_markdown())
        log_encoded_image(self.rec, "legend/swatches", legend_image(), lossless=True,
                          static=True)
        self.rec.log("info", rr.AnyValues(
            rerun_sdk_version=np.array([rr.__version__]),
            workbench_version=np.array([tracker.__version__]),
            torch_version=np.array([package_version("torch")]),
            sequence=np.array([self.seq.name]),
            missing_sensors=np.array([", ".join(self.missing) or "none"]),
            **{k: np.array([v]) for k, v in model_values(self.data).items()}), static=True)
        if self.errors is not None:
            self.errors.log_histograms()
        # Several series per entity (one row per frame instead of one per series), with the
        # error colours of the legend.
        self.rec.log("metrics/count", rr.SeriesLines(
            names=[*ERROR_CODES, "tracks"],
            colors=[*(ERROR_COLOURS[c] for c in ERROR_CODES), NEUTRAL_COLOUR]), static=True)
        rates = ("MISS", "DROP", "FP", "FRAG")
        self.rec.log("metrics/rates", rr.SeriesLines(
            names=[f"{c} / GT objects so far" for c in rates],
            colors=[ERROR_COLOURS[c] for c in rates]), static=True)
        self.rec.log("lp/frame", rr.SeriesLines(
            names=["candidate links", "chosen links", "new", "end"]), static=True)

    def headline(self, frames: range | None = None) -> str | None:
        """One line for the terminal: the metrics of the frames replayed, and where the errors
        are (None without labels; :meth:`ErrorLayer.headline`)."""
        return self.errors.headline(frames) if self.errors is not None else None

    def error_positions_velo(self, frames: range | None = None) -> np.ndarray:
        """(K, 3) the error boxes' centres of ``frames`` in the velodyne frame of their frame
        (the top-down view is framed on them; empty without labels)."""
        if self.errors is None:
            return np.zeros((0, 3))
        return self.errors.positions_velo(np.linalg.inv(self.T_cam_from_velo), frames)

    def first_error_frame(self, frames: range | None = None) -> int | None:
        """The first frame with an error among ``frames`` (None: no error, or no labels):
        where ``--spawn`` moves the viewer."""
        if self.errors is None:
            return None
        return min(self.errors.first_frames(frames).values(), default=None)

    # --------------------------------------------------------------------------- frames
    def log_frame(self, t: int) -> None:
        rec = self.rec
        rec.set_time("frame", sequence=t)
        if self.frames_logged == 0 and self.missing:
            # Temporal, not static: a static row on errors/log would shadow every error row
            # of the entity in the viewer (static data wins over temporal data).
            rec.log("errors/log", rr.TextLog(
                f"sequence {self.seq.name} has no {', '.join(self.missing)}: those layers are "
                f"not logged", level=rr.TextLogLevel.INFO))
        self.frames_logged += 1
        sensors = self.sensors.get(t)
        integral = sensors.integral
        if self.T_world_from_velo is not None:
            log_ego_pose(rec, self.T_world_from_velo[t])
        if sensors.jpeg is not None:
            log_image(self.heavy, t, sensors.jpeg)
        if sensors.points is not None:
            log_lidar(self.heavy, t, sensors.points, sensors.colours)

        gt_rows = self.gt_objects[self.gt_start[t]:self.gt_start[t + 1]]
        gt = self.gt[gt_rows]
        det_rows = np.arange(self.det_start[t], self.det_start[t + 1])
        track_rows = np.arange(self.track_start[t], self.track_start[t + 1])
        tracks = self.data.tracks[track_rows]

        self._log_boxes(gt, gt_rows, det_rows, tracks, track_rows, integral)
        self._log_links(t)
        self._log_link_features(sensors.features)
        errors = self.errors.at(t) if self.errors is not None else None
        self._log_bev(t, sensors.occupancy, gt, tracks, errors)
        if self.errors is not None:
            self.errors.log_frame(t, integral)
        self._log_frame_scalars(t, tracks)

    def _scan_work(self, t: int, points: np.ndarray | None):
        """Frame t's work on its scan (scan thread): the points' colours, and the match-net
        inputs of the frame's focus link (encoded)."""
        colours = None
        if points is not None:
            box_ids = None
            tracks = self.data.tracks[self.track_start[t]:self.track_start[t + 1]]
            if self.colour_points == "box" and len(tracks):
                inside = points_in_boxes(transform_points(self.T_cam_from_velo, points[:, :3]),
                                         tracks)
                box_ids = np.where(inside >= 0, tracks.track_id[np.maximum(inside, 0)], -1)
            colours = lidar_colours(points, "reflectance" if self.colour_points ==
                                    "reflectance" else "height", box_ids)
        features = None
        if self.data.tracking is not None:
            features = self._link_features(self.links.in_frame(t))
        return colours, features

    def flush(self) -> None:
        """Send the rows held back for bigger chunks (also after an interrupt)."""
        self.heavy.flush()

    def close(self) -> None:
        self.flush()
        self.sensors.close()

    def _log_boxes(self, gt: BoxesCam, gt_rows: np.ndarray, det_rows: np.ndarray,
                   tracks: BoxesCam, track_rows: np.ndarray, integral: np.ndarray | None) -> None:
        P2 = self.seq.calib.P2
        data, dec = self.data, self.decisions
        gt_colours = np.tile(np.array(GT_COLOUR, np.uint8), (len(gt), 1))
        log_boxes(self.rec, "gt", gt, gt_colours, [f"gt {i}" for i in gt.track_id],
                  show_labels=False, gt_id=gt.track_id, track_id=self.gt_track[gt_rows],
                  iou=self.gt_iou[gt_rows], error=[self.gt_error.get(int(r), "")
                                                   for r in gt_rows],
                  occlusion=gt.occlusion, truncation=gt.truncation, distance_m=gt.distance_m,
                  **_brightness(integral, gt))
        dets = data.detections[det_rows]
        # A detection's best 2D IoU with any GT box of the frame (0 with none).
        det_iou = iou_2d(dets.box2d_px, gt.box2d_px).max(axis=1, initial=0.0)
        # No labels (not even the class name the annotation context would lend them).
        log_boxes(self.rec, "detections", dets, detection_colour(dets.score), None,
                  show_labels=False, det_id=det_rows,
                  track_id=dec.track_id[det_rows], gt_id=data.detection_gt_id[det_rows],
                  score=dets.score, iou_gt=det_iou, theta_det=dec.theta[det_rows],
                  lp_value=dec.lp_value[det_rows], reduced_cost=dec.reduced_cost[det_rows],
                  distance_m=dets.distance_m, **_brightness(integral, dets))
        colours = track_colour(tracks.track_id)
        log_boxes(self.rec, "tracks", tracks, colours, [f"id {i}" for i in tracks.track_id],
                  track_id=tracks.track_id, gt_id=self.track_gt[track_rows],
                  iou_gt=self.track_iou[track_rows], det_id=self.track_det[track_rows],
                  score=tracks.score, track_length=self.track_length[track_rows],
                  distance_m=tracks.distance_m,
                  **_brightness(integral, tracks))
        log_wireframes(self.rec, "tracks_wireframe", tracks, P2, colours)
        log_wireframes(self.rec, "gt_wireframe", gt, P2, gt_colours)

    def _link_endpoints(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Link ends in the camera frame of the later end (earlier end ego-compensated)."""
        dets = self.data.detections
        src, dst = self.links.src[rows], self.links.dst[rows]
        start = dets.centre_cam_m[src]
        end = dets.centre_cam_m[dst]
        if self.T_world_from_cam is not None and len(rows):
            T = np.linalg.inv(self.T_world_from_cam[dets.frame[dst]]) \
                @ self.T_world_from_cam[dets.frame[src]]
            start = np.einsum("nij,nj->ni", T[:, :3, :3], start) + T[:, :3, 3]
        return start, end

    def _log_links(self, t: int) -> None:
        """Chosen links (track colours), the wrong and needed ones on top, and the full
        candidate set apart (``links/candidates``, hidden by default in the layout)."""
        if self.data.tracking is None:
            return
        links, gt_id, dec = self.links, self.data.detection_gt_id, self.decisions
        rows = self.links.in_frame(t)
        start, end = self._link_endpoints(rows)
        score, lp, reduced = links.score[rows], links.lp_value[rows], links.reduced_cost[rows]
        src, dst = links.src[rows], links.dst[rows]
        # The learned model's additive branch contributions to the score (part_<branch>).
        ids = dict(src_det=src, dst_det=dst, link_score=score, lp_value=lp,
                   reduced_cost=reduced,
                   **{f"part_{k}": np.asarray(v[rows], np.float64)
                      for k, v in links.parts.items()})
        log_lines(self.rec, "links/candidates", start, end,
                  ramp_colour(score, *self.candidate_range, CANDIDATE_RAMP), 0.02, **ids)
        chosen, wrong, _ = link_errors(links, gt_id, rows)
        track = dec.track_id[dst[chosen]]
        log_lines(self.rec, "links", start[chosen], end[chosen], track_colour(track), 0.08,
                  track_id=track, **{k: v[chosen] for k, v in ids.items()})
        needed = needed_links(links, gt_id, rows)
        bad = wrong | needed
        kind = np.where(wrong[bad], "wrong", "needed")
        log_lines(self.rec, "links/errors", start[bad], end[bad],
                  np.array([LINK_ERROR_COLOURS[k] for k in kind], np.uint8).reshape(-1, 3),
                  0.16, labels=[f"{k} {s:.2f}" for k, s in zip(kind, score[bad], strict=True)],
                  kind=kind, src_gt_id=gt_id[src[bad]], dst_gt_id=gt_id[dst[bad]],
                  **{k: v[bad] for k, v in ids.items()})
        centres = self.data.detections.centre_cam_m[self.det_start[t]:self.det_start[t + 1]]
        in_frame = slice(self.det_start[t], self.det_start[t + 1])
        log_lp_markers(self.rec, centres[dec.new[in_frame]], centres[dec.end[in_frame]])
        self.rec.log("lp/frame", rr.Scalars(np.array([
            len(rows), chosen.sum(), dec.new[in_frame].sum(), dec.end[in_frame].sum()],
            np.float64)))
        self._log_lp_objective(t, rows, chosen, in_frame)

    def _log_lp_objective(self, t: int, rows: np.ndarray, chosen: np.ndarray,
                          in_frame: slice) -> None:
        """Per window (with several windows) or per frame: the LP's objective theta . y, the
        frame's share being its detections' det / new / end terms and its incoming links."""
        tracking = self.data.tracking
        if self.multi_window:
            for index, w in enumerate(tracking.windows):
                # A window's stats go out at the first logged frame it output.
                first = w.output_frames[0] <= t < w.output_frames[1]
                if first and index not in self.windows_logged:
                    self.windows_logged.add(index)
                    log_scalar(self.rec, "lp/window/objective", w.solution.objective)
                    log_scalar(self.rec, "lp/window/num_variables", w.solution.n_variables)
                    log_scalar(self.rec, "lp/window/solve_ms", 1000 * w.solution.solve_time_s)
        dec, costs = self.decisions, tracking.windows[0].costs    # theta_new / end: constants
        share = np.nansum(dec.theta[in_frame] * dec.lp_value[in_frame]) \
            + float(costs.theta_new) * dec.new[in_frame].sum() \
            + float(costs.theta_end) * dec.end[in_frame].sum() \
            + float(self.links.score[rows][chosen].sum())
        log_scalar(self.rec, "lp/objective", share)

    def _link_features(self, rows: np.ndarray) -> LinkFeatureImages | None:
        """The match net's inputs for the link of ``rows`` most worth a look, encoded (reader
        thread: the crops need the images)."""
        focus = focus_link(self.links, self.data.detection_gt_id, rows)
        if focus is None:
            return None
        k, why = focus
        dets = self.data.detections
        a, b = dets[int(self.links.src[k])], dets[int(self.links.dst[k])]
        T = None
        if self.T_world_from_cam is not None:
            T = np.linalg.inv(self.T_world_from_cam[b.frame[0]]) @ self.T_world_from_cam[a.frame[0]]
        bev = pair_bev_occupancy(a, b, T, self.grid)[0]
        P2 = self.seq.calib.P2
        fv = np.stack([frontal_view(a, P2)[0], frontal_view(b, P2)[0]])
        images = [("features/bev_pair", encode_png(pair_image(bev)), rr.MediaType.PNG),
                  ("features/frontal_pair", encode_png(pair_image(fv)), rr.MediaType.PNG)]
        for name, box in (("crop_src", a), ("crop_dst", b)):
            image = self.sensors.image(int(box.frame[0])).result().image
            if image is not None:
                images.append((f"features/{name}",
                               encode_jpeg(appearance_crops(image, box, P2)[0]),
                               rr.MediaType.JPEG))
        gt_id, track_id = self.data.detection_gt_id, self.decisions.track_id
        src, dst = int(self.links.src[k]), int(self.links.dst[k])
        text = (f"**{why}**: det {src} (frame {a.frame[0]}, gt {gt_id[src]}, track "
                f"{track_id[src]}) -> det {dst} (frame {b.frame[0]}, gt {gt_id[dst]}, track "
                f"{track_id[dst]}); score {self.links.score[k]:.2f}, LP value "
                f"{self.links.lp_value[k]:.0f}, reduced cost {self.links.reduced_cost[k]:.2f}")
        return LinkFeatureImages(images, text)

    def _log_link_features(self, features: LinkFeatureImages | None) -> None:
        if features is None:
            return
        for entity, blob, media in features.images:
            self.rec.log(entity, rr.EncodedImage(contents=blob, media_type=media))
        self.rec.log("features/link", rr.TextDocument(features.text,
                                                      media_type=rr.MediaType.MARKDOWN))

    def _log_bev(self, t: int, occupancy: np.ndarray | None, gt: BoxesCam, tracks: BoxesCam,
                 errors) -> None:
        grid = self.grid
        image = np.zeros((grid.rows, grid.cols, 3), dtype=np.uint8)
        if occupancy is not None:
            image[:] = occupancy[..., None]
        # Footprints drawn as polygons (a picture for people; the exact cell rasterisation the
        # networks get is tracker.features.bev_occupancy): tracks filled, GT outlined, errors
        # outlined thick in their kind's colour.
        shift = 4                                   # cv2 fixed point: 4 fractional bits
        scale = 1 << shift
        layers = [(tracks, None, 0), (gt, [GT_COLOUR] * len(gt), 1)]
        if errors is not None:
            events, boxes = errors
            layers.append((boxes, [ERROR_COLOURS[c] for c in events.error], 2))
        for boxes, outline, thickness in layers:
            if not len(boxes):
                continue
            polygons = np.round(grid.to_pixels(bev_corners(boxes)) * scale).astype(np.int32)
            if outline is None:
                for polygon, colour in zip(polygons, track_colour(boxes.track_id), strict=True):
                    cv2.fillConvexPoly(image, polygon, colour.tolist(), cv2.LINE_AA, shift)
            else:
                for polygon, colour in zip(polygons, outline, strict=True):
                    cv2.polylines(image, [polygon], True, tuple(int(c) for c in colour),
                                  thickness, cv2.LINE_AA, shift)
        log_encoded_image(self.rec, "bev/scene", image, lossless=True)

    def _log_frame_scalars(self, t: int, tracks: BoxesCam) -> None:
        if self.records is None:
            self.rec.log("metrics/count", rr.Scalars(np.array(
                [np.nan] * len(ERROR_CODES) + [len(tracks)], np.float64)))
            return
        c = self.running
        objects = c["TP"][t] + c["FN"][t]
        if objects:
            log_scalar(self.rec, "metrics/mota", running_mota(c, t))
            so_far = {code: self.errors.code_counts[code][:t + 1].sum() for code in
                      ("MISS", "DROP", "FP", "FRAG")}
            self.rec.log("metrics/rates", rr.Scalars(np.array(
                [so_far[code] / objects for code in so_far], np.float64)))
        n_matched = c["TP"][t] + c["TP_IGNORED"][t]
        if n_matched:
            log_scalar(self.rec, "metrics/motp", c["iou_sum"][t] / n_matched)
        now = [self.errors.code_counts[code][t] for code in ERROR_CODES]
        self.rec.log("metrics/count", rr.Scalars(np.array([*now, len(tracks)], np.float64)))


def _brightness(integral: np.ndarray | None, boxes: BoxesCam) -> dict[str, np.ndarray]:
    """The boxes' mean grey level as an attribute, or nothing without an image (not a column
    of NaN)."""
    return {} if integral is None else {"brightness": box_brightness(integral, boxes.box2d_px)}
