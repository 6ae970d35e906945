"""The failure gallery: a picture of each chosen error, grouped by failure mode.

Groups (:data:`GROUPS`, an error goes to the first that fits): ``occlusion`` (its GT is
occluded, level >= 1), ``truncation`` (truncated), ``lighting`` (dark or flat: brightness < 60
or contrast < 15, images only), ``distance`` (>= 40 m), ``other``. Up to ``per_group`` items
a group, spread over its sequences and frames.

Pictures (PNG under ``gallery/``, drawn with OpenCV): with an image, a crop around the error box
with the frame's GT boxes (white), the tracks (a colour per id, id written) and the error box
(thick, in its error code's colour); without one (KITTI detections-only data), a bird's-eye
sketch of 40 m x 40 m around it (camera frame: x right, z forward, up): GT footprints (white
outlines),
detections (grey), track footprints (a colour per id) with their trails over the 10 frames
before (ego-motion compensated where the sequence has poses), the error box (thick). Track and
error colours are :mod:`workbench.palette`'s, the replay's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tracker.boxes import BoxesCam
from tracker.geometry import bev_corners
from workbench.analysis.errors import ErrorTable
from workbench.analysis.pipeline import SequenceAnalysis
from workbench.palette import ERROR_COLOURS, bgr, track_colour

GROUPS = ("occlusion", "truncation", "lighting", "distance", "other")
SKETCH_PX = 240
SKETCH_M = 40.0
TRAIL_FRAMES = 10
CROP_HEIGHT_PX = 200


def group_of(table: ErrorTable) -> np.ndarray:
    """(K,) gallery group of each error (module docstring)."""
    v = table.conditions.values
    with np.errstate(invalid="ignore"):
        tests = [v["occlusion"] >= 1, v["truncation"] > 0,
                 (v["brightness"] < 60) | (v["contrast"] < 15), v["distance_m"] >= 40]
    out = np.full(len(table), "other", dtype="<U10")
    decided = np.zeros(len(table), bool)
    for name, test in zip(GROUPS, tests, strict=False):
        hit = ~decided & test
        out[hit] = name
        decided |= hit
    return out


def choose(table: ErrorTable, per_group: int) -> dict[str, np.ndarray]:
    """group -> rows of ``table`` to show.

    A group's rows are split by (blame, kind) and the pictures taken in turn from each part,
    evenly spread over its sequences and frames, so that a rare failure is shown beside the
    most common one.
    """
    groups = group_of(table)
    keys = np.char.add(np.char.add(table.blame.astype(str), "|"),
                       table.records.kind.astype(str))
    out = {}
    for name in GROUPS:
        rows = np.flatnonzero(groups == name)
        if len(rows) == 0 or per_group == 0:
            continue
        parts = [rows[keys[rows] == k] for k in np.unique(keys[rows])]
        quota = np.zeros(len(parts), int)
        while quota.sum() < min(per_group, len(rows)):       # round robin over the parts
            for i, part in enumerate(parts):
                if quota[i] < len(part) and quota.sum() < per_group:
                    quota[i] += 1
        picked = [part[np.linspace(0, len(part) - 1, q).round().astype(int)]
                  for part, q in zip(parts, quota, strict=True) if q]
        out[name] = np.sort(np.concatenate(picked))
    return out


@dataclass(frozen=True)
class GalleryItem:
    """One picture: the row of the error table, its group and the PNG's name under the
    report folder."""

    row: int
    group: str
    image: str
    kind_of_picture: str          # "crop" or "bev"


def _colour(track_id: int) -> tuple[int, int, int]:
    """A track's colour (BGR), the replay's (:func:`workbench.palette.track_colour`)."""
    return bgr(track_colour([track_id])[0])


def _error_colour(code: str) -> tuple[int, int, int]:
    """An error code's colour (BGR), the replay's (:data:`workbench.palette.ERROR_COLOURS`)."""
    return bgr(ERROR_COLOURS[code])


def render(items: dict[str, np.ndarray], table: ErrorTable,
           analyses: dict[str, SequenceAnalysis], out: Path, images: bool = True,
           progress=None) -> list[GalleryItem]:
    """Draw the chosen errors into ``out/gallery``; ``progress()`` after each picture."""
    folder = out / "gallery"
    folder.mkdir(parents=True, exist_ok=True)
    result = []
    for group, rows in items.items():
        for row in rows.tolist():
            r = table.records
            analysis = analyses[str(r.sequence[row])]
            seq = analysis.run.sequence
            frame = int(r.frame[row])
            name = f"{seq.name}_{frame:06d}_{r.kind[row]}_{row}.png"
            image = seq.frame(frame).image() if images and seq.sensors["image_02"] else None
            if image is not None:
                picture, kind = _crop(image, analysis, frame, table.box2d_px[row],
                                      str(table.error[row])), "crop"
            else:
                picture, kind = _sketch(analysis, row, table), "bev"
            cv2.imwrite(str(folder / name), picture)
            result.append(GalleryItem(row, group, f"gallery/{name}", kind))
            if progress is not None:
                progress()
    return result


def _frame_boxes(analysis: SequenceAnalysis, frame: int) -> tuple[BoxesCam, BoxesCam, BoxesCam]:
    run = analysis.run
    from tracker.classes import tracked_class

    names = (tracked_class(run.cls).name, *tracked_class(run.cls).neutral)
    gt = run.sequence.gt
    gt = gt[(gt.frame == frame) & np.isin(gt.cls, names)]
    return gt, run.tracks[run.tracks.frame == frame], \
        run.detections[run.detections.frame == frame]


def _crop(image_rgb: np.ndarray, analysis: SequenceAnalysis, frame: int, box: np.ndarray,
          code: str) -> np.ndarray:
    """A crop around ``box`` scaled to :data:`CROP_HEIGHT_PX`, boxes drawn after scaling (so
    lines stay thin however small the object)."""
    gt, tracks, _ = _frame_boxes(analysis, frame)
    h, w = image_rgb.shape[:2]
    bw, bh = box[2] - box[0], box[3] - box[1]
    pad_x, pad_y = max(0.8 * bw, 60), max(0.8 * bh, 40)
    x1, x2 = int(max(0, box[0] - pad_x)), int(min(w, box[2] + pad_x))
    y1, y2 = int(max(0, box[1] - pad_y)), int(min(h, box[3] + pad_y))
    if x2 - x1 < 8 or y2 - y1 < 8:                        # box outside the image
        x1, y1, x2, y2 = 0, 0, w, h
    scale = CROP_HEIGHT_PX / (y2 - y1)
    crop = np.ascontiguousarray(image_rgb[y1:y2, x1:x2, ::-1])       # OpenCV draws BGR
    picture = cv2.resize(crop, (max(1, int(round((x2 - x1) * scale))), CROP_HEIGHT_PX),
                         interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)

    def place(b: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
        return (_pt(((b[0] - x1) * scale, (b[1] - y1) * scale)),
                _pt(((b[2] - x1) * scale, (b[3] - y1) * scale)))

    for b in gt.box2d_px:
        cv2.rectangle(picture, *place(b), (235, 235, 235), 1, cv2.LINE_AA)
    for b, tid in zip(tracks.box2d_px, tracks.track_id.tolist(), strict=True):
        p1, p2 = place(b)
        cv2.rectangle(picture, p1, p2, _colour(tid), 1, cv2.LINE_AA)
        cv2.putText(picture, str(tid), (p1[0] + 2, p1[1] + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    _colour(tid), 1, cv2.LINE_AA)
    cv2.rectangle(picture, *place(box), _error_colour(code), 2, cv2.LINE_AA)
    return picture


def _pt(xy) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def _sketch(analysis: SequenceAnalysis, row: int, table: ErrorTable) -> np.ndarray:
    run = analysis.run
    r = table.records
    frame = int(r.frame[row])
    gt, tracks, dets = _frame_boxes(analysis, frame)
    seq = run.sequence
    box = seq.gt[int(r.gt_index[row])] if r.gt_index[row] >= 0 else \
        run.tracks[int(r.result_index[row])]
    centre = box.xyz_cam_m[0, [0, 2]]
    scale = SKETCH_PX / SKETCH_M
    picture = np.full((SKETCH_PX, SKETCH_PX, 3), 30, np.uint8)

    def to_px(xz: np.ndarray) -> np.ndarray:
        px = (xz[..., 0] - centre[0]) * scale + SKETCH_PX / 2
        py = SKETCH_PX / 2 - (xz[..., 1] - centre[1]) * scale
        return np.round(np.stack([px, py], axis=-1) * 16).astype(np.int32)   # 4 bits shift

    # A 10 m grid, for scale.
    for k in range(-2, 3):
        offset = int(SKETCH_PX / 2 + k * 10 * scale)
        cv2.line(picture, (offset, 0), (offset, SKETCH_PX), (55, 55, 55), 1)
        cv2.line(picture, (0, offset), (SKETCH_PX, offset), (55, 55, 55), 1)
    poses = seq.T_world_from_cam
    trail = run.tracks[(run.tracks.frame <= frame) & (run.tracks.frame > frame - TRAIL_FRAMES)
                       & np.isin(run.tracks.track_id, tracks.track_id)]
    centres = trail.xyz_cam_m
    if poses is not None and len(trail):
        T = np.linalg.inv(poses[frame])[None] @ poses[trail.frame]
        centres = np.einsum("nij,nj->ni", T[:, :3, :3], centres) + T[:, :3, 3]
    for tid in np.unique(trail.track_id).tolist():
        rows = np.flatnonzero(trail.track_id == tid)
        rows = rows[np.argsort(trail.frame[rows])]
        cv2.polylines(picture, [to_px(centres[rows][:, [0, 2]])], False, _colour(tid), 1,
                      cv2.LINE_AA, 4)
    for boxes, colour in ((dets, (120, 120, 120)), (gt, (235, 235, 235))):
        if len(boxes):
            cv2.polylines(picture, list(to_px(bev_corners(boxes))), True, colour, 1,
                          cv2.LINE_AA, 4)
    for corners, tid in zip(to_px(bev_corners(tracks)), tracks.track_id.tolist(), strict=True):
        cv2.fillConvexPoly(picture, corners, _colour(tid), cv2.LINE_AA, 4)
    cv2.polylines(picture, list(to_px(bev_corners(box))), True,
                  _error_colour(str(table.error[row])), 2, cv2.LINE_AA, 4)
    cv2.putText(picture, "BEV 40 m", (4, SKETCH_PX - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                (200, 200, 200), 1, cv2.LINE_AA)
    return picture
