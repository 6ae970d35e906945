"""Turns one sequence's tracking output, metrics records and sensors into Rerun rows, per frame.

:class:`ReplayLogger` indexes everything by frame once (``__init__``: the detections' LP
decisions, the error explanations of :mod:`workbench.analysis.explain`, the matches), then
:meth:`ReplayLogger.log_frame` reads that frame's LIDAR scan and image, logs them with the
boxes, links, LP values, features and errors of the frame, and forgets them. Only the last few
images are kept (the earlier end of a skip link needs its crop).

The ids tie the layers together: a detection carries ``det_id`` (its row in the run's
detections, as in the error log and the link attributes), the ``track_id`` it went to and the
``gt_id`` it shows; a track box carries its ``gt_id`` in this frame and its ``det_id``; a GT
box its matched ``track_id``; an error box its event id, cause and explanation. Selecting a box
shows the chain. LIDAR is stored at most :data:`DEFAULT_MAX_POINTS` points a scan by default
(a uniform, seeded sample; ``max_points=None`` keeps every point).
"""

from __future__ import annotations

import importlib.metadata
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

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
from tracker.metrics import mota
from workbench.analysis.conditions import box_brightness, describe_conditions
from workbench.analysis.events import frame_slices, running_counts, running_mota
from workbench.analysis.explain import (
    CAUSES,
    ERROR_CODES,
    ERROR_NAMES,
    DetectionDecisions,
    explain_errors,
)
from workbench.analysis.histograms import BY_NAME, condition_histograms
from workbench.analysis.links import LinkTable, focus_link, link_errors, needed_links
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import RunData
from workbench.replay import DEFAULT_MAX_POINTS
from workbench.replay.rerun_log import (
    CANDIDATE_RAMP,
    ERROR_BOX_MARGIN_M,
    ERROR_COLOURS,
    GT_COLOUR,
    LINK_ERROR_COLOURS,
    HeavyRows,
    detection_colour,
    encode_jpeg,
    encode_png,
    legend_image,
    legend_markdown,
    lidar_colours,
    log_bar_chart,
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
    pack_rgba,
    ramp_colour,
    track_colour,
)

#: Bar charts of error counts (and rates) by condition: (entity name, error codes, condition of
#: :data:`workbench.analysis.histograms.CONDITIONS`, the report's bins). ``fn`` counts every
#: missed object (MISS + DROP + FN).
ERROR_HISTOGRAMS = (
    ("fn_by_occlusion", ("MISS", "DROP", "FN"), "occlusion"),
    ("fn_by_truncation", ("MISS", "DROP", "FN"), "truncation"),
    ("fn_by_distance", ("MISS", "DROP", "FN"), "distance_m"),
    ("miss_by_distance", ("MISS",), "distance_m"),
    ("drop_by_distance", ("DROP",), "distance_m"),
    ("drop_by_occlusion", ("DROP",), "occlusion"),
    ("fp_by_distance", ("FP",), "distance_m"),
    ("ids_by_occlusion", ("IDS",), "occlusion"),
    ("ids_by_truncation", ("IDS",), "truncation"),
    ("ids_by_distance", ("IDS",), "distance_m"),
    ("frag_by_occlusion", ("FRAG",), "occlusion"),
    ("frag_by_distance", ("FRAG",), "distance_m"),
)
#: The paper's error histograms: wrongly decided candidate links per bin (rate), by condition.
LINK_HISTOGRAMS = ("occlusion", "truncation", "distance_m", "height_px", "iou_gt")
HISTOGRAM_NAMES = tuple(name for name, _, _ in ERROR_HISTOGRAMS) + tuple(
    f"links_by_{c}" for c in LINK_HISTOGRAMS)
#: Frames per chunk of the error log and table (a few hundred rows).
ROWS_MAX_FRAMES = 50
_MATCHED = ("TP", "TP_IGNORED")


class ReplayLogger:
    """Logs a prepared sequence frame by frame (see the module docstring)."""

    def __init__(self, rec: rr.RecordingStream, data: RunData,
                 max_points: int | None = DEFAULT_MAX_POINTS, colour_points: str = "height",
                 missing_sensors: list[str] | None = None):
        self.rec = rec
        self.data = data
        self.seq = data.sequence
        self.max_points = max_points
        self.colour_points = colour_points
        self.missing = missing_sensors or []
        self.grid = BevGrid()
        n = self.seq.num_frames
        self.gt = data.sequence.gt
        self.gt_objects = np.nonzero(~self.gt.is_dontcare)[0]
        self.gt_start = frame_slices(self.gt.frame[self.gt_objects], n)
        self.track_start = frame_slices(data.tracks.frame, n)
        self.det_start = frame_slices(data.detections.frame, n)
        self.links = LinkTable.from_tracking(data.tracking)
        self.decisions = DetectionDecisions.from_run(data)
        self.track_det = self.decisions.detection_of_track_rows(len(data.tracks))
        ids, index, count = np.unique(data.tracks.track_id, return_inverse=True,
                                      return_counts=True)
        self.track_length = count[index.reshape(-1)]
        self.T_cam_from_velo = self.seq.calib.T_cam_from_velo
        self.T_world_from_cam = self.seq.T_world_from_cam
        self.T_world_from_velo = self.seq.T_world_from_velo
        self._index_evaluation()
        # The earlier end of a skip link needs its frame's image (for the match-net crop).
        max_gap = data.config.graph.max_gap if data.config is not None else 1
        self.images_kept = max_gap + 1
        self.windows_logged: set[int] = set()
        self.multi_window = data.tracking is not None and len(data.tracking.windows) > 1
        self.frames_logged = 0
        self.heavy = HeavyRows(rec)
        self._image_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="image-read")
        self._scan_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scan-read")
        self._images: dict[int, Future] = {}
        self._images_lock = threading.Lock()
        self._scans: dict[int, Future] = {}
        self.candidate_range = self._score_range()

    def _index_evaluation(self) -> None:
        """Per-frame views of the records and the explanations; matches by box row."""
        data, n = self.data, self.seq.num_frames
        self.records = self.explanations = self.running = None
        self.track_gt = np.full(len(data.tracks), -1, np.int64)
        self.track_iou = np.full(len(data.tracks), np.nan)
        self.gt_track = np.full(len(self.gt), -1, np.int64)
        self.gt_iou = np.full(len(self.gt), np.nan)
        if data.evaluation is None:
            return
        records = data.evaluation.records
        matched = records[np.isin(records.kind, _MATCHED)]
        self.track_gt[matched.result_index] = matched.gt_id
        self.track_iou[matched.result_index] = matched.iou
        self.gt_track[matched.gt_index] = matched.track_id
        self.gt_iou[matched.gt_index] = matched.iou
        self.records = records
        self.running = running_counts(records, n)
        ex = explain_errors(data, self.decisions, self.links)
        self.explanations = ex
        # The report's analysis of the same run (workbench.analysis: one source of truth):
        # the histograms' bins, and each error's blame (oracle re-solves) and margin.
        self.analysis = analyse_sequence(data, data.evaluation.config, data.model,
                                         blame=data.model is not None,
                                         margins=data.model is not None, images=False,
                                         decision_margins=False,
                                         detection_decisions=self.decisions)
        table = self.analysis.errors
        self.blame_margin = dict(zip(table.event_id.tolist(),
                                     zip(table.blame.tolist(), table.margin.tolist(),
                                         strict=True), strict=True))
        self.explanation_start = frame_slices(ex.frame, n)
        rows = records[ex.record_index]
        self.error_box_gt = rows.gt_index          # FN / IDS / FRAG: the GT box; FP: -1
        self.error_box_track = rows.result_index   # FP: the track box
        # Per frame and error code, for the counts and the running rates.
        self.code_counts = {code: np.bincount(ex.frame[ex.error == code], minlength=n)[:n]
                            for code in ERROR_CODES}
        self.gt_error = {}                         # GT row -> its error code in its frame
        for r, code in zip(rows.gt_index.tolist(), ex.error.tolist(), strict=True):
            if r >= 0:
                self.gt_error.setdefault(r, code)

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
        ]
        if ev is not None:
            t = ev.total
            lines.append(f"* MOTA **{format_percent(t.mota)}**, MOTP {format_percent(t.motp)}, "
                         f"IDS {t.ids}, FRAG {t.frag}, FP {t.fp}, FN {t.fn}")
        log_static_setup(self.rec, self.seq.calib, "\n".join(lines))
        if self.seq.sensors["velodyne"]:
            log_lidar_radius(self.rec)
        log_markdown(self.rec, "summary", self._summary_markdown())
        log_markdown(self.rec, "legend", legend_markdown())
        log_encoded_image(self.rec, "legend/swatches", legend_image(), lossless=True,
                          static=True)
        self.rec.log("info", rr.AnyValues(
            rerun_sdk_version=np.array([rr.__version__]),
            workbench_version=np.array([tracker.__version__]),
            torch_version=np.array([_version("torch")]),
            sequence=np.array([self.seq.name]),
            missing_sensors=np.array([", ".join(self.missing) or "none"])), static=True)
        if self.explanations is not None:
            self._log_histograms()
        # Several series per entity (one row per frame instead of one per series), with the
        # error colours of the legend.
        self.rec.log("metrics/count", rr.SeriesLines(
            names=[*ERROR_CODES, "tracks"],
            colors=[*(ERROR_COLOURS[c] for c in ERROR_CODES), (110, 110, 110)]), static=True)
        rates = ("MISS", "DROP", "FP", "FRAG")
        self.rec.log("metrics/rates", rr.SeriesLines(
            names=[f"{c} / GT objects so far" for c in rates],
            colors=[ERROR_COLOURS[c] for c in rates]), static=True)
        self.rec.log("lp/frame", rr.SeriesLines(
            names=["candidate links", "chosen links", "new", "end"]), static=True)

    def headline(self, frames: range | None = None) -> str | None:
        """One line for the terminal: the metrics, and where the errors are (None without
        labels).

        ``frames``: the frames replayed (``--frames A:B``); None or the whole sequence gives
        the devkit's totals. A part of the sequence gives the counts of the events in those
        frames (the rows of the recording's error log: an IDS at frame A against frame A - 1
        counts), and MOTA over the labelled objects of those frames. Undefined ratios (no
        labelled object of the class) read ``n/a``, as ``tracker.evaluate`` prints them.
        """
        ev, ex = self.data.evaluation, self.explanations
        if ev is None or ex is None:
            return None
        n = self.seq.num_frames
        if frames is None or (frames.start == 0 and frames.stop >= n):
            t = ev.total
            fn, fp, ids, frag, mota_value = t.fn, t.fp, t.ids, t.frag, t.mota
            label, shown = f"{self.seq.name} {self.data.cls}", np.ones(len(ex), bool)
        else:
            records = self.records
            inside = (records.frame >= frames.start) & (records.frame < frames.stop)
            kinds = records.kind[inside]
            fn, fp, ids, frag, tp = (int((kinds == k).sum())
                                     for k in ("FN", "FP", "IDS", "FRAG", "TP"))
            mota_value = mota(fn, fp, ids, tp + fn)
            label = (f"{self.seq.name} {self.data.cls} frames {frames.start}-{frames.stop - 1}"
                     f" of 0-{n - 1}")
            shown = (ex.frame >= frames.start) & (ex.frame < frames.stop)
        codes = ex.error[shown]
        counts = {code: int((codes == code).sum()) for code in ERROR_CODES}
        kinds = ", ".join(f"{code} {counts[code]}" for code in ERROR_CODES if counts.get(code))
        metrics = (f"{label}: MOTA {format_percent(mota_value)}, IDS {ids}, FRAG {frag}, "
                   f"FP {fp}, FN {fn}")
        if not shown.any():
            return f"{metrics} (no errors)"
        tracker_errors = ex.frame[shown & np.isin(ex.error, ("DROP", "FN", "IDS", "FRAG"))]
        return (f"{metrics} ({kinds}); first error at frame {int(ex.frame[shown].min())}; "
                f"tracker errors (DROP, FN, IDS, FRAG) at frames "
                f"{_frame_summary(tracker_errors)}")

    def _summary_markdown(self) -> str:
        """The headline metrics and what the errors come from (the first panel)."""
        ev, ex = self.data.evaluation, self.explanations
        lines = [f"# {self.seq.name} · {self.data.cls}"]
        if ev is None or ex is None:
            return "\n".join(lines + ["", "No labels of this class: no metrics."])
        t, counts = ev.total, ex.counts("error")
        # The headline first, on one line, so that it shows in a short panel.
        lines = [f"**MOTA {format_percent(t.mota)}** · MOTP {format_percent(t.motp)} · "
                 f"IDS {t.ids} · FRAG {t.frag} · FP {t.fp} · FN {t.fn} (detector missed "
                 f"{counts.get('MISS', 0)}, tracker dropped {counts.get('DROP', 0)}, tracked "
                 f"elsewhere {counts.get('FN', 0)}) · {self.seq.name} {self.data.cls}",
                 "", "| MOTA | MOTP | IDS | FRAG | FP | FN |", "|---|---|---|---|---|---|",
                 f"| **{format_percent(t.mota)}** | {format_percent(t.motp)} | {t.ids} | "
                 f"{t.frag} | {t.fp} | {t.fn} |", "", "## Errors by kind", "",
                 "| kind | count | meaning |", "| --- | --- | --- |"]
        lines += [f"| {code} | {counts.get(code, 0)} | {ERROR_NAMES[code]} |"
                  for code in ERROR_CODES]
        lines += ["", "## Causes", "", "| cause | count | meaning |", "| --- | --- | --- |"]
        lines += [f"| {cause} | {n} | {CAUSES[cause]} |" for cause, n in ex.counts("cause").items()]
        first = int(ex.frame.min()) if len(ex) else None
        tracker_errors = ex.frame[np.isin(ex.error, ("DROP", "FN", "IDS", "FRAG"))]
        lines += ["", "## Navigate",
                  "* the **errors** log lists one line per error with its cause: click a row's "
                  "frame to go there; select a box in a view to see its ids and numbers;",
                  f"* first error at frame {first}; errors the tracker made (DROP, FN, IDS, "
                  f"FRAG) at frames {_frame_summary(tracker_errors)};",
                  "* the time panel lists every entity: its marks show where errors are "
                  "(`errors/log`), a click moves there."]
        return "\n".join(lines)

    def _log_histograms(self) -> None:
        """Errors per bin and their rate (per labelled object, per result box for FP), and the
        link error rate per bin: the report's tables (workbench.analysis.histograms)."""
        from workbench.analysis.histograms import event_conditions

        ex, records, analysis = self.explanations, self.records, self.analysis
        # The explanation's error code of each row of the analysis' error table.
        code_of = dict(zip(ex.event_id.tolist(), ex.error.tolist(), strict=True))
        codes = np.array([code_of.get(e, "") for e in analysis.errors.event_id.tolist()])
        tables = {h.condition.name: h for h in condition_histograms(
            analysis.detections, analysis.link_dst, analysis.link_wrong,
            analysis.errors.conditions, codes, kinds=ERROR_CODES)}
        objects = event_conditions(records[np.isin(records.kind, ["TP", "FN"])])
        boxes = event_conditions(records[np.isin(records.kind, ["TP", "FP"])])
        for name, picked, condition in ERROR_HISTOGRAMS:
            c = BY_NAME[condition]
            counts = sum(tables[condition].errors[code] for code in picked)[:-1]    # no n/a
            base = boxes if picked == ("FP",) else objects
            denominator = np.bincount(c.bin_index(base.values[condition]),
                                      minlength=c.n_bins)[:-1]
            centres, widths = _bins(condition)
            colour = ERROR_COLOURS[picked[0]] if len(picked) == 1 else ERROR_COLOURS["MISS"]
            log_bar_chart(self.rec, f"errors/hist/{name}", counts, centres, widths, colour)
            rate = np.where(denominator > 0, counts / np.maximum(denominator, 1), 0.0)
            log_bar_chart(self.rec, f"errors/rate/{name}", rate, centres, widths, colour)
        for condition in LINK_HISTOGRAMS:
            centres, widths = _bins(condition)
            rate = np.nan_to_num(tables[condition].link_error_rate[:-1])
            log_bar_chart(self.rec, f"errors/hist/links_by_{condition}", rate, centres, widths,
                          LINK_ERROR_COLOURS["wrong"])
            log_bar_chart(self.rec, f"errors/rate/links_by_{condition}", rate, centres, widths,
                          LINK_ERROR_COLOURS["wrong"])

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
        sensors = self._read_sensors(t)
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
        errors = self._errors(t)
        self._log_bev(t, sensors.occupancy, gt, tracks, errors)
        if errors is not None:
            self._log_errors(t, *errors, integral)
        self._log_frame_scalars(t, tracks)

    def _read_sensors(self, t: int) -> FrameSensors:
        """This frame's prepared sensors; the next frame's are prepared meanwhile, one frame
        ahead at most, in two threads: images (PNG decoding, JPEG encoding: both release the
        GIL) and scans (reading, sampling, colouring, BEV occupancy, then the match-net
        inputs, which wait for the images they crop)."""
        for frame in (t, t + 1):
            if frame < self.seq.num_frames:
                self._image(frame)
                if frame not in self._scans:
                    self._scans[frame] = self._scan_pool.submit(self._prepare_scan, frame)
        image = self._image(t).result()
        points, colours, occupancy, features = self._scans.pop(t).result()
        for stale in [f for f in self._scans if f < t]:     # a --frames jump: never used
            self._scans.pop(stale).cancel()
        return FrameSensors(points, image.image, image.jpeg, image.integral, occupancy,
                            colours, features)

    def _image(self, t: int) -> Future:
        """The future of frame t's :class:`FrameImage`; the last few are kept (skip-link
        crops need the earlier end's image). Called from both the main and the scan thread."""
        with self._images_lock:
            future = self._images.get(t)
            if future is None:
                future = self._images[t] = self._image_pool.submit(read_image, self.seq, t)
                for old in [f for f in self._images if f < t - self.images_kept]:
                    del self._images[old]            # memory stays bounded
            return future

    def _prepare_scan(self, t: int):
        """Frame t's scan work (scan thread): the sampled points, their colours, the BEV
        occupancy, and the match-net inputs of the frame's focus link (encoded)."""
        points, occupancy = read_scan(self.seq, t, self.max_points, self.grid)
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
        return points, colours, occupancy, features

    def flush(self) -> None:
        """Send the rows held back for bigger chunks (also after an interrupt)."""
        self.heavy.flush()

    def close(self) -> None:
        self.flush()
        for pool in (self._scan_pool, self._image_pool):
            pool.shutdown(wait=True, cancel_futures=True)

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
            image = self._image(int(box.frame[0])).result().image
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
            ex, boxes = errors
            layers.append((boxes, [ERROR_COLOURS[c] for c in ex.error], 2))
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

    def _errors(self, t: int):
        """This frame's explanations and the box each is shown on, or None (no labels)."""
        if self.explanations is None:
            return None
        lo, hi = self.explanation_start[t], self.explanation_start[t + 1]
        ex = self.explanations[lo:hi]
        gt_index, track_index = self.error_box_gt[lo:hi], self.error_box_track[lo:hi]
        with_gt = gt_index >= 0
        boxes = BoxesCam.concatenate([self.gt[gt_index[with_gt]],
                                      self.data.tracks[track_index[~with_gt]]])
        order = np.concatenate([np.flatnonzero(with_gt), np.flatnonzero(~with_gt)])
        return ex[order], boxes

    def _log_errors(self, t: int, ex, boxes: BoxesCam, integral: np.ndarray | None) -> None:
        records = self.records[ex.record_index]
        brightness = box_brightness(integral, boxes.box2d_px)
        blame, margin = (np.array(v) for v in zip(
            *[self.blame_margin.get(e, ("", np.nan)) for e in ex.event_id.tolist()],
            strict=True)) if len(ex) else (np.zeros(0, str), np.zeros(0))
        lines = [f"{text} | " + describe_conditions(
            int(records.occlusion[i]), float(records.truncation[i]),
            float(records.distance_m[i]), float(brightness[i]), float(records.iou[i]))
            + _blame_text(str(blame[i]), float(margin[i]))
            for i, text in enumerate(ex.text.tolist())]
        colours = np.array([ERROR_COLOURS[c] for c in ex.error], np.uint8).reshape(-1, 3)
        if lines:       # one row per error; a chunk holds many frames' rows
            frames = [t] * len(lines)
            size = sum(map(len, lines))
            self.heavy.add("errors/log", frames, (lines, ex.error.tolist(), pack_rgba(colours)),
                           size, _log_columns, max_frames=ROWS_MAX_FRAMES)
            self.heavy.add("errors/table", frames, ex, size, _table_columns,
                           max_frames=ROWS_MAX_FRAMES)
        labels = [_error_label(ex, i) for i in range(len(ex))]
        log_boxes(self.rec, "errors", boxes, colours, labels, margin_m=ERROR_BOX_MARGIN_M,
                  event_id=ex.event_id, kind=ex.kind, error=ex.error, cause=ex.cause,
                  gt_id=ex.gt_id, track_id=ex.track_id, det_id=ex.det,
                  explanation=ex.text, blame=blame.astype(str),
                  margin=np.round(margin.astype(np.float64), 3),
                  **({} if integral is None else {"brightness": brightness}))

    def _log_frame_scalars(self, t: int, tracks: BoxesCam) -> None:
        if self.records is None:
            self.rec.log("metrics/count", rr.Scalars(np.array(
                [np.nan] * len(ERROR_CODES) + [len(tracks)], np.float64)))
            return
        c = self.running
        objects = c["TP"][t] + c["FN"][t]
        if objects:
            log_scalar(self.rec, "metrics/mota", running_mota(c, t))
            so_far = {code: self.code_counts[code][:t + 1].sum() for code in
                      ("MISS", "DROP", "FP", "FRAG")}
            self.rec.log("metrics/rates", rr.Scalars(np.array(
                [so_far[code] / objects for code in so_far], np.float64)))
        n_matched = c["TP"][t] + c["TP_IGNORED"][t]
        if n_matched:
            log_scalar(self.rec, "metrics/motp", c["iou_sum"][t] / n_matched)
        now = [self.code_counts[code][t] for code in ERROR_CODES]
        self.rec.log("metrics/count", rr.Scalars(np.array([*now, len(tracks)], np.float64)))


def _log_columns(rows: list[tuple[list[str], list[str], np.ndarray]]):
    return rr.TextLog.columns(text=[t for r in rows for t in r[0]],
                              level=[lv for r in rows for lv in r[1]],
                              color=np.concatenate([r[2] for r in rows]))


def _table_columns(rows: list):
    """AnyValues columns of the error table, one row per error (explanation rows)."""
    def joined(name: str) -> np.ndarray:
        return np.concatenate([getattr(ex, name) for ex in rows])
    return rr.AnyValues.columns(
        event_id=joined("event_id").astype(str), error=joined("error").astype(str),
        cause=joined("cause").astype(str), gt_id=joined("gt_id"),
        track_id=joined("track_id"), det_id=joined("det"),
        explanation=joined("text").astype(str))


def _blame_text(blame: str, margin: float) -> str:
    """`` | blame matching, margin 0.42`` (what the report says of the error), or nothing."""
    parts = ([f"blame {blame}"] if blame else []) + \
        ([f"margin {margin:.2f}"] if np.isfinite(margin) else [])
    return f" | {', '.join(parts)}" if parts else ""


def _brightness(integral: np.ndarray | None, boxes: BoxesCam) -> dict[str, np.ndarray]:
    """The boxes' mean grey level as an attribute, or nothing without an image (not a column
    of NaN)."""
    return {} if integral is None else {"brightness": box_brightness(integral, boxes.box2d_px)}


def _error_label(ex, i: int) -> str:
    """A short label for an error box: its kind and ids (the explanation is an attribute)."""
    code, g, track = str(ex.error[i]), int(ex.gt_id[i]), int(ex.track_id[i])
    if code == "FP":
        return f"FP track {track}"
    if code in ("IDS", "FRAG"):
        previous = int(ex.previous_track_id[i])
        return f"{code} gt {g}: " + (f"{track} resumes" if previous == track
                                     else f"{previous}->{track}")
    return f"{code} gt {g}"


def format_percent(value: float) -> str:
    """``67.48 %``, or ``n/a`` for an undefined ratio (MOTA -inf or MOTP NaN without labelled
    objects of the class), as ``tracker.evaluate`` prints it."""
    return f"{100 * value:.2f} %" if np.isfinite(value) else "n/a"


def _frame_summary(frames: np.ndarray, limit: int = 12) -> str:
    frames = np.unique(frames)
    if len(frames) == 0:
        return "none"
    shown = ", ".join(map(str, frames[:limit].tolist()))
    return shown + (f" and {len(frames) - limit} more" if len(frames) > limit else "")


def _bins(condition: str) -> tuple[np.ndarray, np.ndarray]:
    """Bar centres and widths of a condition's bins (the n/a bin left out): bars fill their
    bins with a small gap; levels (occlusion, truncation) are bars at 0, 1, 2 ...; an open last
    bin is drawn as wide as the one before it."""
    c = BY_NAME[condition]
    if condition in ("occlusion", "truncation"):
        n = len(c.bin_labels)
        return np.arange(n, dtype=np.float64), np.full(n, 0.8)
    edges = np.asarray(c.edges, np.float64)
    last = edges[-2] + (edges[-2] - edges[-3])
    edges = np.append(edges[:-1], last)
    return (edges[:-1] + edges[1:]) / 2, np.diff(edges) * 0.95


@dataclass(frozen=True, eq=False)
class FrameSensors:
    """One frame's sensors, prepared for logging (None where the sequence has no such sensor).

    points:    (P, 4) velodyne scan, at most ``max_points`` rows (:func:`read_scan`).
    image:     (375, 1242, 3) uint8 RGB image_02; ``jpeg`` its encoding; ``integral`` the
               (H + 1, W + 1) integral image of its grey levels (box brightness).
    occupancy: (rows, cols) uint8 grey BEV occupancy of the full scan, points above the road.
    colours:   (P,) uint32 RGBA of the points; features: the frame's match-net inputs.
    """

    points: np.ndarray | None
    image: np.ndarray | None
    jpeg: bytes | None
    integral: np.ndarray | None
    occupancy: np.ndarray | None
    colours: np.ndarray | None = None
    features: LinkFeatureImages | None = None


@dataclass(frozen=True, eq=False)
class LinkFeatureImages:
    """The match-net inputs of one link, encoded: (entity, bytes, media type) per image, and
    the markdown line that names the link."""

    images: list[tuple[str, bytes, str]]
    text: str


@dataclass(frozen=True, eq=False)
class FrameImage:
    """One frame's camera image, decoded and encoded (None fields without images)."""

    image: np.ndarray | None
    jpeg: bytes | None
    integral: np.ndarray | None


def read_image(seq, t: int) -> FrameImage:
    """Frame t's image_02, its JPEG and the integral image of its grey levels (image thread)."""
    image = seq.frame(t).image()
    if image is None:
        return FrameImage(None, None, None)
    return FrameImage(image, encode_jpeg(image),
                      cv2.integral(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)))


def read_scan(seq, t: int, max_points: int | None, grid: BevGrid
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Frame t's scan, sampled to ``max_points`` (seeded by the frame: reproducible), and its
    BEV occupancy image (scan thread)."""
    points = seq.frame(t).points_velo()
    if points is None:
        return None, None
    full = len(points)
    if max_points is not None and full > max_points:
        rng = np.random.default_rng(t)
        points = points[np.sort(rng.choice(full, max_points, replace=False))]
    # From the sample, counts scaled back to the full scan: the same picture, 3x cheaper.
    occupancy = bev_occupancy_image(points, seq.calib.T_cam_from_velo, grid,
                                    full / max(len(points), 1))
    return points, occupancy


def bev_occupancy_image(points_velo: np.ndarray, T_cam_from_velo: np.ndarray,
                        grid: BevGrid, weight: float = 1.0) -> np.ndarray:
    """(rows, cols) uint8 grey level per BEV cell: log of the points above the road in it
    (each point counting ``weight``: a sample standing for a full scan)."""
    cam = transform_points(T_cam_from_velo, points_velo[:, :3])
    cell = np.floor(grid.to_pixels(cam[:, [0, 2]])).astype(np.int64)
    ok = (cell[:, 0] >= 0) & (cell[:, 0] < grid.cols) & (cell[:, 1] >= 0) \
        & (cell[:, 1] < grid.rows) & (cam[:, 1] < 1.4)       # above the road surface
    flat = cell[ok, 1] * grid.cols + cell[ok, 0]
    counts = np.bincount(flat, minlength=grid.rows * grid.cols).reshape(grid.rows, grid.cols)
    return np.clip(40 * np.log1p(weight * counts), 0, 160).astype(np.uint8)


def pair_image(grids: np.ndarray) -> np.ndarray:
    """(2, H, W) 0/1 grids -> (H, W, 3) uint8: first red, second green, both yellow."""
    image = np.zeros((*grids.shape[1:], 3), dtype=np.uint8)
    image[..., 0] = grids[0] * 255
    image[..., 1] = grids[1] * 255
    return image


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"
