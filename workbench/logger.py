"""Turns one sequence's tracking output, metrics records and sensors into Rerun rows, per frame.

:class:`ReplayLogger` indexes everything by frame once (``__init__``), then
:meth:`ReplayLogger.log_frame` reads that frame's LIDAR scan and image, logs them with the
boxes, links, LP values, features and errors of the frame, and forgets them. Only the last few
images are kept (the earlier end of a skip link needs its crop).
"""

from __future__ import annotations

import importlib.metadata
from collections import OrderedDict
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
from tracker.geometry import bev_corners, iou_2d, transform_points
from workbench.replay import DISTANCE_BINS_M, TRUNCATION_BINS, ReplayData
from workbench.rerun_log import (
    ERROR_COLOURS,
    ERROR_HISTOGRAMS,
    log_bar_chart,
    log_boxes,
    log_ego_pose,
    log_image,
    log_lidar,
    log_link_errors,
    log_links,
    log_lp_markers,
    log_scalar,
    log_static_setup,
    log_wireframes,
    score_colour,
    track_colour,
)

ERROR_KINDS = ("FP", "FN", "IDS", "FRAG")


@dataclass(frozen=True, eq=False)
class LinkTable:
    """All candidate links of the windows' final solves, as global parallel arrays (L rows).

    src, dst: rows in ``ReplayData.detections``; frame: the later end's frame; score: theta;
    lp_value: y; reduced_cost: of the link variable. A frame's links come from the window that
    output that frame, so overlapping windows do not show a link twice.
    """

    src: np.ndarray
    dst: np.ndarray
    frame: np.ndarray
    score: np.ndarray
    lp_value: np.ndarray
    reduced_cost: np.ndarray

    @classmethod
    def from_tracking(cls, tracking) -> LinkTable:
        parts = []
        for w in (tracking.windows if tracking is not None else []):
            g, s = w.graph, w.solution
            index = w.detection_index
            frame = g.detections.frame[g.link_dst]
            keep = (frame >= w.output_frames[0]) & (frame < w.output_frames[1])
            parts.append((index[g.link_src][keep], index[g.link_dst][keep], frame[keep],
                          np.asarray(w.costs.theta_link)[keep], s.y[g.link_slice][keep],
                          s.reduced_cost[g.link_slice][keep]))
        if not parts:
            z = np.zeros(0)
            return cls(z.astype(np.int64), z.astype(np.int64), z.astype(np.int64), z, z, z)
        columns = [np.concatenate(c) for c in zip(*parts, strict=True)]
        order = np.argsort(columns[2], kind="stable")
        return cls(*(c[order] for c in columns))

    def in_frame(self, frame: int) -> np.ndarray:
        lo, hi = np.searchsorted(self.frame, [frame, frame + 1])
        return np.arange(lo, hi)


def frame_slices(frames: np.ndarray, num_frames: int) -> np.ndarray:
    """(num_frames + 1,) start offsets of each frame in a frame-sorted array."""
    return np.searchsorted(frames, np.arange(num_frames + 1))


def box_brightness(integral: np.ndarray | None, box2d_px: np.ndarray) -> np.ndarray:
    """(N,) mean grey level inside each image box, from the (H + 1, W + 1) integral image of
    the grey image (``cv2.integral``); NaN without an image."""
    if integral is None:
        return np.full(len(box2d_px), np.nan)
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    x1 = np.clip(np.floor(box2d_px[:, 0]), 0, w).astype(int)
    y1 = np.clip(np.floor(box2d_px[:, 1]), 0, h).astype(int)
    x2 = np.clip(np.ceil(box2d_px[:, 2]), 0, w).astype(int)
    y2 = np.clip(np.ceil(box2d_px[:, 3]), 0, h).astype(int)
    total = integral[y2, x2] - integral[y1, x2] - integral[y2, x1] + integral[y1, x1]
    area = (x2 - x1) * (y2 - y1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, total / area, np.nan)


def points_in_boxes(points_cam: np.ndarray, boxes: BoxesCam) -> np.ndarray:
    """(N,) index of the box each camera-frame point falls in (-1 outside all)."""
    out = np.full(len(points_cam), -1, dtype=np.int64)
    for i in range(len(boxes)):
        d = points_cam - boxes.xyz_cam_m[i]
        c, s = np.cos(boxes.rotation_y_rad[i]), np.sin(boxes.rotation_y_rad[i])
        h, w, l = boxes.hwl_m[i]
        along = d[:, 0] * c - d[:, 2] * s
        across = d[:, 0] * s + d[:, 2] * c
        inside = (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (d[:, 1] <= 0) \
            & (d[:, 1] >= -h)
        out[inside] = i
    return out


def histogram(values: np.ndarray, condition: str) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bar positions for one condition (occlusion levels, truncation, distance)."""
    if condition == "occlusion":
        levels = np.arange(4)
        return np.array([(values == k).sum() for k in levels]), levels.astype(np.float64)
    edges = TRUNCATION_BINS if condition == "truncation" else DISTANCE_BINS_M
    counts, _ = np.histogram(values, bins=edges)
    centres = (edges[:-1] + np.minimum(edges[1:], edges[-2] + 20)) / 2
    return counts, centres


class ReplayLogger:
    """Logs a prepared sequence frame by frame (see the module docstring)."""

    def __init__(self, rec: rr.RecordingStream, data: ReplayData, max_points: int | None = None,
                 colour_points: str = "height", missing_sensors: list[str] | None = None):
        self.rec = rec
        self.data = data
        self.seq = data.sequence
        self.max_points = max_points
        self.colour_points = colour_points
        self.missing = missing_sensors or []
        self.rng = np.random.default_rng(0)
        self.grid = BevGrid()
        n = self.seq.num_frames
        self.gt = data.sequence.gt
        self.gt_objects = np.nonzero(~self.gt.is_dontcare)[0]
        self.gt_start = frame_slices(self.gt.frame[self.gt_objects], n)
        self.track_start = frame_slices(data.tracks.frame, n)
        self.det_start = frame_slices(data.detections.frame, n)
        self.links = LinkTable.from_tracking(data.tracking)
        self.new_end = self._new_end_flags()
        calib = self.seq.calib
        self.T_cam_from_velo = calib.T_cam_from_velo
        self.T_world_from_cam = None
        self.T_world_from_velo = None
        if self.seq.poses is not None:
            self.T_world_from_cam = self.seq.poses @ calib.T_imu_from_cam
            self.T_world_from_velo = self.seq.poses @ np.linalg.inv(calib.T_velo_from_imu)
        records = data.evaluation.records if data.evaluation is not None else None
        if records is not None:
            records = records[np.argsort(records.frame, kind="stable")]
        self.records = records
        self.record_start = frame_slices(records.frame, n) if records is not None else None
        self.running = self._running_counts() if records is not None else None
        self.images: OrderedDict[int, np.ndarray] = OrderedDict()
        self.windows_logged: set[int] = set()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sensor-read")
        self._prefetch: tuple[int, Future] | None = None
        self.score_range = self._score_range()

    # --------------------------------------------------------------------------- setup
    def _new_end_flags(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.data.detections)
        new, end = np.zeros(n, bool), np.zeros(n, bool)
        tracking = self.data.tracking
        for w in (tracking.windows if tracking is not None else []):
            g, y = w.graph, w.solution.y
            frames = g.detections.frame
            keep = (frames >= w.output_frames[0]) & (frames < w.output_frames[1])
            new[w.detection_index[keep]] = y[g.new_slice][keep] > 0
            end[w.detection_index[keep]] = y[g.end_slice][keep] > 0
        return new, end

    def _score_range(self) -> tuple[float, float]:
        if len(self.links.score) == 0:
            return (-1.0, 1.0)
        lo, hi = np.percentile(self.links.score, [5, 95])
        return float(lo), float(max(hi, lo + 1e-6))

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
            lines.append(f"* MOTA **{100 * t.mota:.2f} %**, MOTP {100 * t.motp:.2f} %, "
                         f"IDS {t.ids}, FRAG {t.frag}, FP {t.fp}, FN {t.fn}")
        log_static_setup(self.rec, self.seq.calib, "\n".join(lines))
        self.rec.log("info", rr.AnyValues(
            rerun_sdk_version=np.array([rr.__version__]),
            workbench_version=np.array([tracker.__version__]),
            torch_version=np.array([_version("torch")]),
            sequence=np.array([self.seq.name]),
            missing_sensors=np.array([", ".join(self.missing) or "none"])), static=True)
        if self.missing:
            self.rec.log("errors/log", rr.TextLog(
                f"sequence {self.seq.name} has no {', '.join(self.missing)}: those layers are "
                f"not logged", level=rr.TextLogLevel.WARN), static=True)
        if self.records is not None:
            self._log_histograms()
        # Several series per entity (one row per frame instead of one per series).
        self.rec.log("metrics/count", rr.SeriesLines(names=[*ERROR_KINDS, "tracks"]),
                     static=True)
        self.rec.log("lp/frame", rr.SeriesLines(
            names=["candidate links", "chosen links", "new", "end"]), static=True)

    def _log_histograms(self) -> None:
        for name, kind, condition in ERROR_HISTOGRAMS:
            rows = self.records.of_kind(kind)
            values = {"occlusion": rows.occlusion, "truncation": rows.truncation,
                      "distance": rows.distance_m}[condition]
            counts, centres = histogram(values, condition)
            log_bar_chart(self.rec, f"errors/hist/{name}", counts, centres)

    # --------------------------------------------------------------------------- frames
    def log_frame(self, t: int) -> None:
        rec = self.rec
        rec.set_time("frame", sequence=t)
        points, image = self._read_sensors(t)
        if self.T_world_from_velo is not None:
            log_ego_pose(rec, self.T_world_from_velo[t])
        integral = None
        if image is not None:
            self._remember_image(t, image)
            integral = cv2.integral(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
            log_image(rec, image)

        gt = self.gt[self.gt_objects[self.gt_start[t]:self.gt_start[t + 1]]]
        dets = self.data.detections[self.det_start[t]:self.det_start[t + 1]]
        tracks = self.data.tracks[self.track_start[t]:self.track_start[t + 1]]
        track_rows = np.arange(self.track_start[t], self.track_start[t + 1])
        records = self._records(t)

        if points is not None:
            self._log_lidar(points, tracks)
        self._log_boxes(t, gt, dets, tracks, track_rows, records, integral)
        self._log_links(t)
        self._log_bev(points, gt, tracks)
        if records is not None:
            self._log_errors(t, records, integral)
        self._log_frame_scalars(t, tracks)

    def _read_sensors(self, t: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """This frame's scan and image; the next frame's are read meanwhile in a thread
        (PNG decoding and file reads release the GIL), one frame ahead at most."""
        pending = self._prefetch
        if pending is None or pending[0] != t:
            pending = (t, self._pool.submit(_load_sensors, self.seq, t))
        result = pending[1].result()
        self._prefetch = None
        if t + 1 < self.seq.num_frames:
            self._prefetch = (t + 1, self._pool.submit(_load_sensors, self.seq, t + 1))
        return result

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def _remember_image(self, t: int, image: np.ndarray) -> None:
        self.images[t] = image
        while len(self.images) > 8:      # enough for skip links; memory stays bounded
            self.images.popitem(last=False)

    def _records(self, t: int):
        if self.records is None:
            return None
        return self.records[self.record_start[t]:self.record_start[t + 1]]

    def _log_lidar(self, points: np.ndarray, tracks: BoxesCam) -> None:
        if self.max_points is not None and len(points) > self.max_points:
            keep = np.sort(self.rng.choice(len(points), self.max_points, replace=False))
            points = points[keep]
        box_ids = None
        if self.colour_points == "box" and len(tracks):
            inside = points_in_boxes(transform_points(self.T_cam_from_velo, points[:, :3]), tracks)
            box_ids = np.where(inside >= 0, tracks.track_id[np.maximum(inside, 0)], -1)
        log_lidar(self.rec, points, "reflectance" if self.colour_points == "reflectance"
                  else "height", box_ids)

    def _log_boxes(self, t: int, gt: BoxesCam, dets: BoxesCam, tracks: BoxesCam,
                   track_rows: np.ndarray, records, integral: np.ndarray | None) -> None:
        P2 = self.seq.calib.P2
        iou_to_gt = np.full(len(tracks), np.nan)
        if records is not None:
            matched = records[np.isin(records.kind, ["TP", "TP_IGNORED"])]
            lookup = dict(zip(matched.result_index.tolist(), matched.iou.tolist(), strict=True))
            iou_to_gt = np.array([lookup.get(int(r), 0.0) for r in track_rows])
        gt_white = np.full((len(gt), 3), 235, dtype=np.uint8)
        log_boxes(self.rec, "gt", gt, gt_white, [f"gt {i}" for i in gt.track_id],
                  brightness=box_brightness(integral, gt.box2d_px))
        # A detection's best 2D IoU with any GT box of the frame (0 with none).
        det_iou = iou_2d(dets.box2d_px, gt.box2d_px).max(axis=1, initial=0.0)
        log_boxes(self.rec, "detections", dets, score_colour(dets.score, 0.0, 10.0),
                  [f"{s:.1f}" for s in dets.score],
                  brightness=box_brightness(integral, dets.box2d_px), iou_gt=det_iou,
                  gt_id=self.data.detection_gt_id[self.det_start[t]:self.det_start[t + 1]])
        colours = track_colour(tracks.track_id)
        log_boxes(self.rec, "tracks", tracks, colours, [f"id {i}" for i in tracks.track_id],
                  brightness=box_brightness(integral, tracks.box2d_px), iou_gt=iou_to_gt)
        log_wireframes(self.rec, "tracks_wireframe", tracks, P2, colours)
        log_wireframes(self.rec, "gt_wireframe", gt, P2, gt_white)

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
        if self.data.tracking is None:
            return
        rows = self.links.in_frame(t)
        start, end = self._link_endpoints(rows)
        log_links(self.rec, start, end, self.links.score[rows], self.links.lp_value[rows],
                  self.links.reduced_cost[rows], self.score_range)
        _, wrong, missed = self.link_errors(rows)
        bad = wrong | missed
        log_link_errors(self.rec, start[bad], end[bad], wrong[bad], self.links.score[rows][bad])
        in_frame = np.arange(self.det_start[t], self.det_start[t + 1])
        centres = self.data.detections.centre_cam_m[in_frame]
        new, end_flag = self.new_end
        log_lp_markers(self.rec, centres[new[in_frame]], centres[end_flag[in_frame]])
        chosen = self.links.lp_value[rows] > 0.5
        self.rec.log("lp/frame", rr.Scalars(np.array([
            len(rows), chosen.sum(), new[in_frame].sum(), end_flag[in_frame].sum()], np.float64)))
        for index, w in enumerate(self.data.tracking.windows):
            # A window's stats go out at the first logged frame it output.
            if w.output_frames[0] <= t < w.output_frames[1] and index not in self.windows_logged:
                self.windows_logged.add(index)
                log_scalar(self.rec, "lp/window/objective", w.solution.objective)
                log_scalar(self.rec, "lp/window/num_variables", w.solution.n_variables)
                log_scalar(self.rec, "lp/window/solve_ms", 1000 * w.solution.solve_time_s)
        self._log_link_features(rows)

    def link_errors(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Masks over links ``rows``: chosen; wrong (chosen, joining two different GT objects);
        missed (rejected, within one GT object, and its later end got no chosen link)."""
        gt_id = self.data.detection_gt_id
        src, dst = gt_id[self.links.src[rows]], gt_id[self.links.dst[rows]]
        chosen = self.links.lp_value[rows] > 0.5
        wrong = chosen & (src >= 0) & (dst >= 0) & (src != dst)
        missed = ~chosen & (src >= 0) & (src == dst) \
            & ~np.isin(self.links.dst[rows], self.links.dst[rows[chosen]])
        return chosen, wrong, missed

    def focus_link(self, rows: np.ndarray) -> tuple[int, str] | None:
        """The link of a frame most worth a look, and why: a chosen link joining two different
        GT objects, else a rejected link between detections of one GT object, else the
        weakest chosen link."""
        if len(rows) == 0:
            return None
        chosen, wrong, missed = self.link_errors(rows)
        if wrong.any():
            return int(rows[np.argmax(wrong)]), "chosen link joins two GT objects"
        if missed.any():
            return int(rows[np.argmax(missed)]), "rejected link within one GT object"
        if chosen.any():
            candidates = rows[chosen]
            return int(candidates[np.argmin(self.links.score[candidates])]), "weakest chosen link"
        return None

    def _log_link_features(self, rows: np.ndarray) -> None:
        focus = self.focus_link(rows)
        if focus is None:
            return
        k, why = focus
        dets = self.data.detections
        a, b = dets[int(self.links.src[k])], dets[int(self.links.dst[k])]
        T = None
        if self.T_world_from_cam is not None:
            T = np.linalg.inv(self.T_world_from_cam[b.frame[0]]) @ self.T_world_from_cam[a.frame[0]]
        bev = pair_bev_occupancy(a, b, T, self.grid)[0]
        P2 = self.seq.calib.P2
        fv = np.stack([frontal_view(a, P2)[0], frontal_view(b, P2)[0]])
        self.rec.log("features/bev_pair", rr.Image(pair_image(bev)))
        self.rec.log("features/frontal_pair", rr.Image(pair_image(fv)))
        for name, box in (("crop_src", a), ("crop_dst", b)):
            image = self.images.get(int(box.frame[0]))
            if image is not None:
                self.rec.log(f"features/{name}", rr.Image(appearance_crops(image, box, P2)[0]))
        gt_id = self.data.detection_gt_id
        self.rec.log("features/link", rr.TextDocument(
            f"**{why}**: detection {self.links.src[k]} (frame {a.frame[0]}, gt "
            f"{gt_id[self.links.src[k]]}) -> {self.links.dst[k]} (frame {b.frame[0]}, gt "
            f"{gt_id[self.links.dst[k]]}); score {self.links.score[k]:.3f}, LP value "
            f"{self.links.lp_value[k]:.0f}, reduced cost {self.links.reduced_cost[k]:.3f}",
            media_type=rr.MediaType.MARKDOWN))

    def _log_bev(self, points: np.ndarray | None, gt: BoxesCam, tracks: BoxesCam) -> None:
        grid = self.grid
        image = np.zeros((grid.rows, grid.cols, 3), dtype=np.uint8)
        if points is not None:
            cam = transform_points(self.T_cam_from_velo, points[:, :3])
            cell = np.floor(grid.to_pixels(cam[:, [0, 2]])).astype(np.int64)
            ok = (cell[:, 0] >= 0) & (cell[:, 0] < grid.cols) & (cell[:, 1] >= 0) \
                & (cell[:, 1] < grid.rows) & (cam[:, 1] < 1.4)       # above the road surface
            flat = cell[ok, 1] * grid.cols + cell[ok, 0]
            counts = np.bincount(flat, minlength=grid.rows * grid.cols).reshape(image.shape[:2])
            image[:] = np.clip(40 * np.log1p(counts), 0, 160).astype(np.uint8)[..., None]
        # Footprints drawn as polygons (a picture for people; the exact cell rasterisation the
        # networks get is tracker.features.bev_occupancy).
        shift = 4                                   # cv2 fixed point: 4 fractional bits
        scale = 1 << shift
        for boxes, filled in ((tracks, True), (gt, False)):
            if not len(boxes):
                continue
            polygons = np.round(grid.to_pixels(bev_corners(boxes)) * scale).astype(np.int32)
            if filled:
                for polygon, colour in zip(polygons, track_colour(boxes.track_id), strict=True):
                    cv2.fillConvexPoly(image, polygon, colour.tolist(), cv2.LINE_AA, shift)
            else:
                cv2.polylines(image, list(polygons), True, (255, 255, 255), 1, cv2.LINE_AA, shift)
        self.rec.log("bev/scene", rr.Image(image))

    def _log_errors(self, t: int, records, integral: np.ndarray | None) -> None:
        events = records[np.isin(records.kind, ERROR_KINDS)]
        # Events with a GT box (FN, IDS, FRAG) show it; false positives show the track's box.
        events = events[np.argsort(events.gt_index < 0, kind="stable")]
        with_gt = events.gt_index >= 0
        boxes = BoxesCam.concatenate([self.gt[events.gt_index[with_gt]],
                                      self.data.tracks[events.result_index[~with_gt]]])
        brightness = box_brightness(integral, boxes.box2d_px)
        labels, lines = [], []
        for i in range(len(events)):
            text = describe_event(str(events.kind[i]), int(events.gt_id[i]),
                                  int(events.track_id[i]), int(events.previous_track_id[i]))
            labels.append(text)
            lines.append(text + " | " + describe_conditions(
                int(events.occlusion[i]), float(events.truncation[i]),
                float(events.distance_m[i]), float(brightness[i]), float(events.iou[i])))
        if lines:       # all of the frame's lines in one call
            self.rec.send_columns(
                "errors/log", indexes=[rr.TimeColumn("frame", sequence=np.full(len(lines), t))],
                columns=rr.TextLog.columns(text=lines, level=["WARN"] * len(lines)))
        colours = np.array([ERROR_COLOURS[str(k)] for k in events.kind], dtype=np.uint8)
        log_boxes(self.rec, "errors", boxes, colours.reshape(-1, 3), labels,
                  kind=events.kind.astype(str), brightness=brightness)

    def _running_counts(self) -> dict[str, np.ndarray]:
        """Per frame, the counts of each record kind up to and including that frame."""
        n = self.seq.num_frames
        records = self.records
        counts = {}
        for kind in (*ERROR_KINDS, "TP", "TP_IGNORED"):
            rows = records.kind == kind
            counts[kind] = np.cumsum(np.bincount(records.frame[rows], minlength=n)[:n])
        matched = np.isin(records.kind, ["TP", "TP_IGNORED"])
        counts["iou_sum"] = np.cumsum(np.bincount(records.frame[matched],
                                                  weights=records.iou[matched], minlength=n)[:n])
        return counts

    def _log_frame_scalars(self, t: int, tracks: BoxesCam) -> None:
        if self.records is None:
            self.rec.log("metrics/count", rr.Scalars(np.array(
                [np.nan] * len(ERROR_KINDS) + [len(tracks)], np.float64)))
            return
        c = self.running
        n_gt = c["TP"][t] + c["FN"][t]
        if n_gt:
            log_scalar(self.rec, "metrics/mota", 1.0 - (c["FN"][t] + c["FP"][t] + c["IDS"][t])
                       / n_gt)
        n_matched = c["TP"][t] + c["TP_IGNORED"][t]
        if n_matched:
            log_scalar(self.rec, "metrics/motp", c["iou_sum"][t] / n_matched)
        now = [c[kind][t] - (c[kind][t - 1] if t > 0 else 0) for kind in ERROR_KINDS]
        self.rec.log("metrics/count", rr.Scalars(np.array([*now, len(tracks)], np.float64)))


def _load_sensors(seq, t: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    frame = seq.frame(t)
    return frame.points_velo(), frame.image()


def describe_event(kind: str, gt_id: int, track_id: int, previous_track_id: int) -> str:
    if kind == "IDS":
        return f"IDS gt {gt_id}: track {previous_track_id} -> {track_id}"
    if kind == "FRAG":
        return f"FRAG gt {gt_id}: track {track_id} resumes"
    if kind == "FN":
        return f"FN gt {gt_id}"
    return f"FP track {track_id}"


def describe_conditions(occlusion: int, truncation: float, distance_m: float,
                        brightness: float, iou: float) -> str:
    """The conditions of an error event, e.g. ``occlusion 2, truncation 0.00, distance 34.2 m,
    brightness 41, best IoU 0.31``; GT-only fields read ``n/a`` for false positives."""
    return (f"occlusion {occlusion if occlusion >= 0 else 'n/a'}, truncation "
            f"{f'{truncation:.2f}' if truncation >= 0 else 'n/a'}, distance {distance_m:.1f} m, "
            f"brightness {'n/a' if np.isnan(brightness) else f'{brightness:.0f}'}, "
            f"best IoU {iou:.2f}")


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
