"""One ``log_*`` function per thing the replay shows, each a few lines over the Rerun SDK.

Entity paths are a public interface (reviewers build views on them); README.md lists them.
Frames: ``world`` is the first IMU frame of the sequence (x forward, y left, z up);
``world/ego`` is the velodyne frame of the current frame (its transform is the oxts pose);
``world/ego/{gt,detections,tracks,links,errors,lp}`` hold rectified-camera coordinates through a
static velo -> camera transform, so KITTI boxes are logged exactly as they are in the files.
Everything under ``world/ego/camera`` is image_02 pixel space.

Colours are :mod:`workbench.palette`'s (one palette for the replay and the report; named in
the recording's legend, as chips and hex codes). Images (BEV, match-net inputs, camera) are
stored compressed: PNG for the synthetic ones, JPEG for photographs.
"""

from __future__ import annotations

from datetime import timedelta

import cv2
import numpy as np
import rerun as rr

from tracker.boxes import BoxesCam
from tracker.calib import Calib
from tracker.classes import CLASS_DISPLAY
from tracker.geometry import BOX_EDGES, KITTI_IMAGE_WH, corners_cam, project_to_image
from workbench.palette import (
    LIDAR_RAMP,
    LP_END_COLOUR,
    LP_NEW_COLOUR,
    hex_colour,
    legend,
    ramp_colour,
    track_colour,
)
from workbench.replay.chunks import HeavyRows, image_columns, point_columns

APPLICATION_ID = "mot_workbench"
CLASS_IDS = {name: class_id for name, (class_id, _) in CLASS_DISPLAY.items()}
RECT_CAM_ENTITIES = ("gt", "detections", "tracks", "links", "errors", "lp")

# ------------------------------------------------------------------------------------ colours
# The colours themselves are workbench.palette's (the report draws with the same ones).
#: Line radii (metres) per layer: errors thickest, drawn around the box they are about.
RADII = {"gt": 0.03, "detections": 0.02, "tracks": 0.04, "errors": 0.07}
ERROR_BOX_MARGIN_M = 0.3


def pack_rgba(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 -> (N,) uint32 0xRRGGBBFF, Rerun's colour layout (its own conversion of
    large u8 arrays costs about 4 ms per 120k-point scan)."""
    rgb = np.asarray(rgb).astype(np.uint32)
    return (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | np.uint32(255)


_LIDAR_RGBA = pack_rgba(ramp_colour(np.linspace(0.0, 1.0, 256), 0.0, 1.0, LIDAR_RAMP))


# ------------------------------------------------------------------------- recording settings
def chunk_batcher_config() -> rr.ChunkBatcherConfig:
    """How the SDK batches rows into chunks (the file's chunk layout).

    The default flushes whenever 2 MiB are pending across all entities: with a LIDAR scan per
    frame that cut every thin entity (boxes, links, scalars, text) into chunks of one or two
    rows, hundreds of tiny chunks that ``rerun rrd stats`` flags as unoptimized. Here the heavy
    rows (scans, images) bypass the batcher as chunks of their own
    (:class:`workbench.replay.chunks.HeavyRows`), and the thin rows pile up until the
    replay's explicit flush (cli.FLUSH_EVERY_FRAMES): one chunk per thin entity per flush, and
    only tens of kB a frame held meanwhile.
    """
    return rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=30), flush_num_bytes=48 << 20,
                                 flush_num_rows=1 << 20)


# ------------------------------------------------------------------------------ static setup
def log_static_setup(rec: rr.RecordingStream, calib: Calib, info_markdown: str) -> None:
    """Axis convention, class annotation context, camera and rect-camera transforms, notes."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("/", rr.AnnotationContext([
        rr.AnnotationInfo(id=class_id, label=name, color=colour)
        for name, (class_id, colour) in CLASS_DISPLAY.items() if name != "Person_sitting"
    ]), static=True)
    T = calib.T_cam_from_velo
    R_rect, t_rect = T[:3, :3], T[:3, 3]
    child_from_parent = rr.TransformRelation.ChildFromParent
    for name in RECT_CAM_ENTITIES:
        rec.log(f"world/ego/{name}", rr.Transform3D(translation=t_rect, mat3x3=R_rect,
                                                    relation=child_from_parent), static=True)
    K = calib.P2[:, :3]
    b = np.linalg.solve(K, calib.P2[:, 3])            # P2 = K [I | b]: camera 2's offset
    W, H = KITTI_IMAGE_WH
    rec.log("world/ego/camera", rr.Transform3D(translation=t_rect + b, mat3x3=R_rect,
                                               relation=child_from_parent),
            rr.Pinhole(image_from_camera=K, width=W, height=H), static=True)
    rec.log("README", rr.TextDocument(info_markdown, media_type=rr.MediaType.MARKDOWN),
            static=True)


def log_markdown(rec: rr.RecordingStream, entity: str, markdown: str) -> None:
    rec.log(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def legend_markdown() -> str:
    """Every colour of the recording, named, with its hex code (the ``legend`` entity; the
    chips themselves are the ``legend/swatches`` image, the legend tab's first view)."""
    rows = "\n".join(f"| {name} | `{hex_colour(rgb)}` |" for name, rgb in legend().items())
    return ("# Colours\n\n| layer | colour |\n| --- | --- |\n" + rows + "\n\n"
            "Tracks: one colour per track id, never an error's hue nor the GT green "
            "(workbench/palette.py). Line width: errors thickest (drawn around their box), then "
            "tracks, GT, detections. The same colours are the report's.\n")


def legend_image() -> np.ndarray:
    """(H, W, 3) uint8 legend: a chip of every colour of :func:`workbench.palette.legend`
    beside its name and hex code, and a row of track colours (one per id)."""
    row_px, width = 22, 640
    entries = [*legend().items(), ("tracks: one colour per id (ids 0-13 shown)", None)]
    image = np.full((row_px * len(entries) + 8, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, (name, rgb) in enumerate(entries):
        y = 4 + i * row_px
        if rgb is None:
            for k, colour in enumerate(track_colour(np.arange(14))):
                x = 6 + 3 * k
                cv2.rectangle(image, (x, y + 3), (x + 2, y + row_px - 3),
                              tuple(int(c) for c in colour), -1)
            text = name
        else:
            cv2.rectangle(image, (6, y + 3), (46, y + row_px - 3), tuple(int(c) for c in rgb), -1)
            text = f"{name}  {hex_colour(rgb)}"
        cv2.putText(image, text, (56, y + row_px - 7), font, 0.42, (20, 20, 20), 1, cv2.LINE_AA)
    return image


def log_ego_pose(rec: rr.RecordingStream, T_world_from_velo: np.ndarray) -> None:
    rec.log("world/ego", rr.Transform3D(translation=T_world_from_velo[:3, 3],
                                        mat3x3=T_world_from_velo[:3, :3]))


# ----------------------------------------------------------------------------------- sensors
def lidar_colours(points_velo: np.ndarray, colour_by: str = "height",
                  point_box_ids: np.ndarray | None = None) -> np.ndarray:
    """(N,) uint32 RGBA per point of an (N, 4) x, y, z, reflectance scan: neutral grey by
    height (default) or reflectance.

    ``point_box_ids``: optional (N,) track id of the box each point falls in (-1 outside);
    points inside boxes then take the track colour.
    """
    values, lo, hi = (points_velo[:, 3], 0.0, 1.0) if colour_by == "reflectance" \
        else (points_velo[:, 2], -2.0, 2.0)
    # A 256-entry colour ramp looked up per point (a scan is 120k points: no per-point maths).
    rgba = _LIDAR_RGBA[np.clip((values - lo) * (255 / (hi - lo)), 0, 255).astype(np.uint8)]
    if point_box_ids is not None and (point_box_ids >= 0).any():
        inside = point_box_ids >= 0
        ids, which = np.unique(point_box_ids[inside], return_inverse=True)
        rgba[inside] = pack_rgba(track_colour(ids))[which]
    return rgba


def log_lidar_radius(rec: rr.RecordingStream, radius_m: float = 0.03) -> None:
    """One radius for every LIDAR point, static (the scans themselves are temporal)."""
    rec.log("world/ego/lidar", rr.Points3D.from_fields(radii=radius_m), static=True)


def log_lidar(heavy: HeavyRows, t: int, points_velo: np.ndarray, rgba: np.ndarray) -> None:
    """A scan (velodyne frame) with its colours (:func:`lidar_colours`) at frame t; the point
    radius is static (:func:`log_lidar_radius`)."""
    xyz = np.ascontiguousarray(points_velo[:, :3], np.float32)
    heavy.add("world/ego/lidar", [t], (xyz, rgba), xyz.nbytes + rgba.nbytes, point_columns)


def encode_jpeg(image_rgb: np.ndarray, quality: int = 85) -> bytes:
    """JPEG bytes of an RGB image (OpenCV encodes several times faster than Image.compress)."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return data.tobytes()


def encode_png(image_rgb: np.ndarray) -> bytes:
    """Lossless PNG bytes of a synthetic RGB image (BEV, occupancy pairs: mostly flat colour,
    a few kB instead of the raw 100 kB; compression level 1 is the fast end)."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def log_encoded_image(rec: rr.RecordingStream, entity: str, image_rgb: np.ndarray,
                      lossless: bool, static: bool = False) -> None:
    """An RGB image stored as PNG (``lossless``) or JPEG, at the current frame or static."""
    if lossless:
        blob, media = encode_png(image_rgb), rr.MediaType.PNG
    else:
        blob, media = encode_jpeg(image_rgb), rr.MediaType.JPEG
    rec.log(entity, rr.EncodedImage(contents=blob, media_type=media), static=static)


def log_image(heavy: HeavyRows, t: int, jpeg: bytes) -> None:
    """The camera image (JPEG bytes) at frame t."""
    heavy.add("world/ego/camera/image", [t], (jpeg, rr.MediaType.JPEG), len(jpeg),
              image_columns)


# ------------------------------------------------------------------------------------- boxes
def boxes_archetype(boxes: BoxesCam, colours: np.ndarray | None = None,
                    labels: list[str] | None = None, fill: bool = False,
                    radius_m: float | None = None, show_labels: bool | None = None,
                    margin_m: float = 0.0) -> rr.Boxes3D:
    """KITTI boxes (bottom-centre location, rotation about +y) as a Rerun Boxes3D.

    ``margin_m`` grows every side (error boxes drawn around the box they are about).
    """
    centres = boxes.centre_cam_m
    h, w, l = (boxes.hwl_m + 2 * margin_m).T
    # rotation_y about +y as xyzw quaternions: one array (50x faster than RotationAxisAngle
    # objects, which dominated the replay's time per frame).
    half = boxes.rotation_y_rad / 2
    zeros = np.zeros(len(boxes))
    return rr.Boxes3D(
        centers=centres, half_sizes=np.stack([l / 2, h / 2, w / 2], axis=1),
        quaternions=np.stack([zeros, np.sin(half), zeros, np.cos(half)], axis=1),
        colors=colours, labels=labels, show_labels=show_labels,
        radii=None if radius_m is None else np.float32(radius_m),
        class_ids=np.array([CLASS_IDS.get(c, 8) for c in boxes.cls], dtype=np.uint16),
        fill_mode="solid" if fill else "majorwireframe",
    )


def attributes(**values: np.ndarray) -> rr.AnyValues:
    """Per-box attributes shown when a box is selected: explicit dtypes (a column is typed by
    its first use, see the notes), floats rounded for display (3 decimals)."""
    out = {}
    for name, value in values.items():
        value = np.asarray(value)
        if value.dtype.kind == "f":
            value = np.round(value.astype(np.float64), 3)
        elif value.dtype.kind in "iub":
            value = value.astype(np.int64)
        else:
            value = value.astype(str)
        out[name] = value
    return rr.AnyValues(**out)


def log_boxes(rec: rr.RecordingStream, entity: str, boxes: BoxesCam, colours: np.ndarray,
              labels: list[str] | None, show_labels: bool | None = None,
              margin_m: float = 0.0, **values: np.ndarray) -> None:
    """Log boxes (or clear the entity when there are none, so stale boxes do not linger).

    The clear is ``rr.Clear(recursive=False)``, not ``Boxes3D.cleared()``: the latter empties
    the box components only, and the boxes' attributes (``AnyValues``) of the last frame with
    boxes would still be the entity's latest values (read back with rerun's latest-at query).
    """
    path = f"world/ego/{entity}"
    if len(boxes) == 0:
        rec.log(path, rr.Clear(recursive=False))
        return
    rec.log(path, boxes_archetype(boxes, colours, labels, radius_m=RADII.get(entity),
                                  show_labels=show_labels, margin_m=margin_m),
            attributes(**values))


def log_wireframes(rec: rr.RecordingStream, entity: str, boxes: BoxesCam, P2: np.ndarray,
                   colours: np.ndarray) -> np.ndarray:
    """Our own projection of the 8-corner wireframes into image_02, as 2D line strips.

    Drawn independently of Rerun's pinhole projection, so a calibration error shows as two
    wireframes that disagree. Edges behind the camera are dropped. Returns the (N, 12, 2, 2)
    projected edge endpoints (NaN where dropped).
    """
    corners = corners_cam(boxes)
    uv, depth = project_to_image(P2, corners)                       # (N, 8, 2), (N, 8)
    edges = uv[:, BOX_EDGES]                                        # (N, 12, 2, 2)
    in_front = (depth[:, BOX_EDGES] > 0.1).all(axis=2)
    path = f"world/ego/camera/{entity}"
    if in_front.any():
        # One (K, 2, 2) array: rerun converts it in one go (a list of strips is 300x slower).
        box_of_edge = np.nonzero(in_front)[0]
        rec.log(path, rr.LineStrips2D(edges[in_front], colors=colours[box_of_edge], radii=1.0))
    else:
        rec.log(path, rr.LineStrips2D.cleared())
    return np.where(in_front[..., None, None], edges, np.nan)


# ------------------------------------------------------------------------------------- links
def log_lines(rec: rr.RecordingStream, entity: str, start_cam: np.ndarray, end_cam: np.ndarray,
              colours: np.ndarray, radius_m: float | np.ndarray, labels: list[str] | None = None,
              **values: np.ndarray) -> None:
    """Links as 3D lines in the camera frame (cleared when there are none)."""
    path = f"world/ego/{entity}"
    if len(start_cam) == 0:
        rec.log(path, rr.Clear(recursive=False))        # the attributes too (log_boxes)
        return
    rec.log(path, rr.LineStrips3D(np.stack([start_cam, end_cam], axis=1), colors=colours,
                                  radii=np.asarray(radius_m, np.float32), labels=labels),
            attributes(**values))


def log_lp_markers(rec: rr.RecordingStream, new_cam: np.ndarray, end_cam: np.ndarray) -> None:
    """Where the LP starts (y_new = 1) and ends (y_end = 1) trajectories in this frame."""
    rec.log("world/ego/lp/new", rr.Points3D(new_cam, colors=[LP_NEW_COLOUR], radii=0.35))
    rec.log("world/ego/lp/end", rr.Points3D(end_cam, colors=[LP_END_COLOUR], radii=0.35))


def log_scalar(rec: rr.RecordingStream, entity: str, value: float) -> None:
    rec.log(entity, rr.Scalars(float(value)))


def log_bar_chart(rec: rr.RecordingStream, entity: str, values: np.ndarray,
                  abscissa: np.ndarray, widths: np.ndarray, colour: tuple[int, int, int]
                  ) -> None:
    """A static bar chart, bars centred on ``abscissa`` and as wide as their bins."""
    rec.log(entity, rr.BarChart(np.asarray(values, dtype=np.float64),
                                abscissa=np.asarray(abscissa, dtype=np.float64),
                                widths=np.asarray(widths, dtype=np.float32), color=colour),
            static=True)
