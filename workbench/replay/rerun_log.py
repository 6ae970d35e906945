"""One ``log_*`` function per thing the replay shows, each a few lines over the Rerun SDK.

Entity paths are a public interface (reviewers build views on them); README.md lists them.
Frames: ``world`` is the first IMU frame of the sequence (x forward, y left, z up);
``world/ego`` is the velodyne frame of the current frame (its transform is the oxts pose);
``world/ego/{gt,detections,tracks,links,errors,lp}`` hold rectified-camera coordinates through a
static velo -> camera transform, so KITTI boxes are logged exactly as they are in the files.
Everything under ``world/ego/camera`` is image_02 pixel space.

Colours (:data:`PALETTE`, named in the recording's legend): one fixed colour per layer, chosen
to read on the viewer's dark and light themes: GT green; detections on a grey-to-blue ramp by
score that no other layer uses; tracks by id (hues that avoid the GT green); errors by kind,
IDS and FRAG far apart (red, violet); LIDAR neutral grey by height. Images (BEV, match-net
inputs, camera) are stored compressed: PNG for the synthetic ones, JPEG for photographs.
"""

from __future__ import annotations

import colorsys
from datetime import timedelta

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tracker.boxes import BoxesCam
from tracker.calib import Calib
from tracker.classes import CLASS_DISPLAY
from tracker.geometry import BOX_EDGES, KITTI_IMAGE_WH, corners_cam, project_to_image
from workbench.analysis.events import ERROR_CODES, ERROR_NAMES
from workbench.replay.chunks import HeavyRows, image_columns, point_columns

APPLICATION_ID = "mot_workbench"
CLASS_IDS = {name: class_id for name, (class_id, _) in CLASS_DISPLAY.items()}
RECT_CAM_ENTITIES = ("gt", "detections", "tracks", "links", "errors", "lp")

# ------------------------------------------------------------------------------------ colours
# Every colour keeps a contrast of at least 3:1 (WCAG, graphics) against both white and the
# dark theme's near-black, so it reads in either viewer theme (tests/workbench/test_rerun_log).
GT_COLOUR = (0, 170, 80)
#: Detections by score: low (<= DETECTION_SCORE_RANGE[0]) grey-blue to high deep blue.
DETECTION_RAMP = ((125, 135, 155), (50, 110, 255))
DETECTION_SCORE_RANGE = (0.0, 10.0)
ERROR_COLOURS = {"FP": (235, 0, 200), "MISS": (235, 110, 0), "DROP": (0, 155, 200),
                 "FN": (165, 130, 0), "IDS": (225, 0, 0), "FRAG": (130, 60, 255)}
#: Links judged against the GT: a chosen link joining two objects (red, as an IDS), and the
#: best rejected link an object needed (violet, as a FRAG).
LINK_ERROR_COLOURS = {"wrong": ERROR_COLOURS["IDS"], "needed": ERROR_COLOURS["FRAG"]}
CANDIDATE_RAMP = ((145, 145, 145), (100, 100, 100))
LIDAR_RAMP = ((100, 100, 100), (145, 145, 145))     # neutral grey, low to high
LP_NEW_COLOUR, LP_END_COLOUR = (0, 150, 150), (160, 95, 30)
PALETTE = {
    "GT box": GT_COLOUR,
    "detection, low score": DETECTION_RAMP[0],
    "detection, high score": DETECTION_RAMP[1],
    **{f"error {code}: {ERROR_NAMES[code]}": ERROR_COLOURS[code] for code in ERROR_CODES},
    "link, wrong (chosen, joins two objects)": LINK_ERROR_COLOURS["wrong"],
    "link, needed (best rejected one of an object)": LINK_ERROR_COLOURS["needed"],
    "candidate link (hidden by default), by score": CANDIDATE_RAMP[1],
    "LIDAR point, by height": LIDAR_RAMP[1],
    "LP starts a trajectory (y_new = 1)": LP_NEW_COLOUR,
    "LP ends a trajectory (y_end = 1)": LP_END_COLOUR,
}
#: Line radii (metres) per layer: errors thickest, drawn around the box they are about.
RADII = {"gt": 0.03, "detections": 0.02, "tracks": 0.04, "errors": 0.07}
ERROR_BOX_MARGIN_M = 0.3


def track_colour(track_id: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 stable colours per track id (same id = same colour; a table of
    :data:`TRACK_PALETTE_SIZE` golden-ratio hues outside the GT green band)."""
    return _TRACK_PALETTE[np.asarray(track_id, dtype=np.int64).reshape(-1) % TRACK_PALETTE_SIZE]


def _legible(rgb: np.ndarray, lo: float = 0.125, hi: float = 0.29) -> np.ndarray:
    """Mix a colour with white (too dark) or scale it down (too light) until its relative
    luminance is in [lo, hi]: at least 3:1 contrast against white and near-black."""
    def luminance(c: np.ndarray) -> float:
        c = np.where(c <= 0.03928, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
        return float(c @ np.array([0.2126, 0.7152, 0.0722]))
    c = rgb / 255.0
    for _ in range(40):
        lum = luminance(c)
        if lum < lo:
            c = c + 0.05 * (1.0 - c)
        elif lum > hi:
            c = c * 0.95
        else:
            break
    return np.round(255 * c).astype(np.uint8)


TRACK_PALETTE_SIZE = 64
_TRACK_PALETTE = np.array([
    _legible(np.array(colorsys.hsv_to_rgb((0.5 + 0.72 * ((i * 0.618033988749895) % 1.0)) % 1.0,
                                          0.8, 1.0)) * 255.0)
    for i in range(TRACK_PALETTE_SIZE)], dtype=np.uint8)


def ramp_colour(value: np.ndarray, lo: float, hi: float,
                ramp: tuple[tuple[int, int, int], tuple[int, int, int]]) -> np.ndarray:
    """(N, 3) uint8 colours interpolated linearly from ``ramp[0]`` (at lo) to ``ramp[1]``."""
    t = np.clip((np.asarray(value, dtype=np.float64) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    a, b = np.array(ramp[0], np.float64), np.array(ramp[1], np.float64)
    return np.round(a + t[:, None] * (b - a)).astype(np.uint8).reshape(-1, 3)


def detection_colour(score: np.ndarray) -> np.ndarray:
    return ramp_colour(score, *DETECTION_SCORE_RANGE, DETECTION_RAMP)


def pack_rgba(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 -> (N,) uint32 0xRRGGBBFF, Rerun's colour layout (its own conversion of
    large u8 arrays costs about 4 ms per 120k-point scan)."""
    rgb = rgb.astype(np.uint32)
    return (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | np.uint32(255)


def hex_colour(rgb: tuple[int, int, int]) -> str:
    return "#{:02X}{:02X}{:02X}".format(*rgb)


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
    """Every colour of the recording, named (the ``legend`` entity)."""
    rows = "\n".join(f"| {name} | `{hex_colour(rgb)}` |" for name, rgb in PALETTE.items())
    return ("# Colours\n\n| layer | colour |\n| --- | --- |\n" + rows + "\n\n"
            "Tracks: one colour per track id (any hue but the GT green). Line width: errors "
            "thickest (drawn around their box), then tracks, GT, detections. The swatches are "
            "in the `legend/swatches` image.\n")


def legend_image() -> np.ndarray:
    """(H, W, 3) uint8 swatch image of :data:`PALETTE` (each colour beside its name), and a row
    of track colours (one per id)."""
    row_px, width = 22, 560
    entries = [*PALETTE.items(), ("tracks: one colour per id (ids 0-7 shown)", None)]
    image = np.full((row_px * len(entries) + 8, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, (name, rgb) in enumerate(entries):
        y = 4 + i * row_px
        if rgb is None:
            for k, colour in enumerate(track_colour(np.arange(8))):
                x = 6 + 5 * k
                cv2.rectangle(image, (x, y + 3), (x + 4, y + row_px - 3),
                              tuple(int(c) for c in colour), -1)
        else:
            cv2.rectangle(image, (6, y + 3), (46, y + row_px - 3), tuple(int(c) for c in rgb), -1)
        cv2.putText(image, name, (56, y + row_px - 7), font, 0.42, (20, 20, 20), 1, cv2.LINE_AA)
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
    """Log boxes (or clear the entity when there are none, so stale boxes do not linger)."""
    path = f"world/ego/{entity}"
    if len(boxes) == 0:
        rec.log(path, rr.Boxes3D.cleared())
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
        rec.log(path, rr.LineStrips3D.cleared())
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


# --------------------------------------------------------------------------------- blueprint
def default_blueprint(multi_window: bool = False, histograms: tuple[str, ...] = ()
                      ) -> rrb.Blueprint:
    """The layout the recording opens with.

    Left: the perspective 3D view and a top-down one that follows the ego car, the camera view
    (image, projected boxes of every layer). Right, top to bottom: the headline metrics
    (first, visible), the error log (click a row's frame to go there) and table, the time
    series, BEV and match-net inputs. Time panel expanded, paused (the 0.41 blueprint cannot
    place the time cursor: it opens at the first frame). ``multi_window``: show the LP per
    window chart (one dot for a whole-sequence solve otherwise). ``histograms``: entity names
    under ``errors/hist`` (and ``errors/rate``) to give a bar chart each.
    """
    cam = "/world/ego/camera"
    hidden = {"world/ego/links/candidates": rrb.EntityBehavior(visible=False)}
    # Track ids pile up in the oblique views: labelled in the top-down view only (errors keep
    # their labels everywhere; GT and detection labels are off, their ids are attributes).
    quiet = {"world/ego/tracks": rr.Boxes3D.from_fields(show_labels=False)}
    perspective = rrb.Spatial3DView(
        name="3D", origin="/world/ego",
        eye_controls=rrb.EyeControls3D(position=(-14.0, 0.0, 8.0), look_target=(16.0, 0.0, 0.0),
                                       eye_up=(0.0, 0.0, 1.0)),
        overrides={**hidden, **quiet,
                   "world/ego/camera": rr.Pinhole.from_fields(image_plane_distance=2.0)})
    top_down = rrb.Spatial3DView(
        name="top-down (follows the ego car)", origin="/world/ego",
        eye_controls=rrb.EyeControls3D(position=(22.0, 0.0, 75.0),
                                       look_target=(22.0, 0.0, 0.0), eye_up=(1.0, 0.0, 0.0)),
        overrides=hidden)
    series = [
        # Rates (0-1) and counts apart, so neither squashes the other's axis.
        rrb.TimeSeriesView(name="MOTA / MOTP / error rates", origin="/metrics",
                           contents=["$origin/mota", "$origin/motp", "$origin/rates"]),
        rrb.TimeSeriesView(name="errors per frame", origin="/metrics/count"),
        rrb.TimeSeriesView(name="LP per frame", origin="/lp/frame"),
        rrb.TimeSeriesView(name="LP objective per frame", origin="/lp/objective"),
    ]
    if multi_window:
        series.append(rrb.TimeSeriesView(name="LP per window", origin="/lp/window"))
    charts = [rrb.BarChartView(name=name.replace("_", " "), origin=f"/errors/hist/{name}")
              for name in histograms]
    rates = [rrb.BarChartView(name=name.replace("_", " ") + " (rate)",
                              origin=f"/errors/rate/{name}") for name in histograms]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(perspective, top_down, column_shares=[3, 2]),
                rrb.Spatial2DView(name="camera", origin=cam, contents=[
                    "$origin/**", "/world/ego/tracks/**", "/world/ego/gt/**",
                    "/world/ego/detections/**", "/world/ego/errors/**"], overrides=quiet),
                row_shares=[3, 2]),
            rrb.Vertical(
                rrb.Tabs(
                    rrb.TextDocumentView(name="summary", origin="/summary"),
                    rrb.TextDocumentView(name="legend", origin="/legend"),
                    rrb.Spatial2DView(name="legend swatches", origin="/legend/swatches"),
                    rrb.TextDocumentView(name="about", origin="/README"),
                    active_tab=0),
                rrb.Tabs(
                    rrb.TextLogView(name="errors (click a frame to go there)",
                                    origin="/errors/log", columns=rrb.archetypes.TextLogColumns(
                                        text_log_columns=["loglevel", "body"])),
                    rrb.DataframeView(name="error table", origin="/errors/table",
                                      query=rrb.archetypes.DataframeQuery(timeline="frame")),
                    # Reviewers' and automatic tags (workbench.annotate.rerun_tags).
                    rrb.TextLogView(name="annotations", origin="/annotations/log"),
                    rrb.Grid(*charts, grid_columns=3, name="error histograms"),
                    rrb.Grid(*rates, grid_columns=3, name="error rates"),
                    active_tab=0),
                rrb.Tabs(*series, active_tab=0),
                rrb.Tabs(
                    rrb.Spatial2DView(name="BEV", origin="/bev"),
                    rrb.Grid(  # each input in its own view: they would overlap in one
                        rrb.Spatial2DView(name="BEV pair (red earlier, green later)",
                                          origin="/features/bev_pair"),
                        rrb.Spatial2DView(name="frontal-view pair",
                                          origin="/features/frontal_pair"),
                        rrb.Spatial2DView(name="crop, earlier", origin="/features/crop_src"),
                        rrb.Spatial2DView(name="crop, later", origin="/features/crop_dst"),
                        rrb.TextDocumentView(name="link", origin="/features/link"),
                        grid_columns=2, name="match-net inputs"),
                    active_tab=0),
                row_shares=[2, 3, 2, 2]),
            column_shares=[3, 2]),
        rrb.TimePanel(timeline="frame", state="expanded", play_state="paused"),
        rrb.SelectionPanel(state="expanded"),
        rrb.BlueprintPanel(state="collapsed"),
    )
