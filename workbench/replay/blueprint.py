"""The layout a recording opens with (its default blueprint), and the top-down view's framing.

Left: the perspective 3D view and a top-down one that follows the ego car, the camera view
(image, projected boxes of every layer). Right, top to bottom: the summary (first, visible: the
headline and the first frame of every error kind) beside the legend (colour chips), the error
log and the error table, the time series, the BEV and the match-net inputs.

What a rerun 0.47 blueprint cannot say: the time cursor and the play state (``TimePanel`` lost
0.41's ``play_state``). A recording opened from a file plays from its first frame; the review
server's links land paused at their frame through the catalog's ``#when=frame@N`` URL
(:mod:`workbench.replay.catalog`), and ``--spawn`` moves the native viewer with
``rr.Viewer.set_time`` (:mod:`workbench.replay.viewer`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

#: rerun's default vertical field of view of a 3D view (degrees) and the share of it the
#: framed points may fill (the rest is margin: labels, the panel's aspect ratio).
VIEW_FOV_DEG = 55.0
FILL = 0.8
#: The top-down view's framing when there is nothing to fit (the old fixed eye).
DEFAULT_TARGET_VELO_M = (22.0, 0.0, 0.0)
DEFAULT_HEIGHT_M = 75.0
MIN_HEIGHT_M = 40.0
#: The time series, in their tab's order (name, origin, contents).
SERIES = (("MOTA / MOTP / error rates", "/metrics", ["$origin/mota", "$origin/motp",
                                                     "$origin/rates"]),
          ("errors per frame", "/metrics/count", None),
          ("LP per frame", "/lp/frame", None),
          ("LP objective per frame", "/lp/objective", None))


@dataclass(frozen=True)
class TopDown:
    """Where the top-down view looks from: above ``target_velo_m`` (velodyne frame: x forward,
    y left, z up), ``height_m`` up, forward at the top of the view."""

    target_velo_m: tuple[float, float, float] = DEFAULT_TARGET_VELO_M
    height_m: float = DEFAULT_HEIGHT_M


def fit_top_down(points_velo_m: np.ndarray) -> TopDown:
    """The top-down framing that shows every point of ``points_velo_m`` ((N, 2) or (N, 3), the
    velodyne frame of their frame: the view follows the ego car) and the ego car itself.

    Why per recording and not per frame: a blueprint's eye is one value, not a time series, so
    the view is framed once around every error box of the sequence (far ones included, e.g.
    sample 0000's GT 22 at 67 m), which frames each frame's errors too.
    """
    points = np.asarray(points_velo_m, np.float64)
    xy = points.reshape(len(points), -1)[:, :2] if len(points) else np.zeros((0, 2))
    xy = xy[np.isfinite(xy).all(axis=1)]
    if len(xy) == 0:
        return TopDown()
    xy = np.vstack([xy, [[0.0, 0.0]]])              # the ego car stays in view
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    half_extent = float(np.max(hi - lo)) / 2 + 5.0  # 5 m margin around the boxes' centres
    height = half_extent / (FILL * math.tan(math.radians(VIEW_FOV_DEG) / 2))
    return TopDown((round(float(centre[0]), 2), round(float(centre[1]), 2), 0.0),
                   round(max(height, MIN_HEIGHT_M), 1))


def default_blueprint(multi_window: bool = False, histograms: tuple[str, ...] = (),
                      top_down: TopDown | None = None) -> rrb.Blueprint:
    """The layout the recording opens with (module docstring).

    ``multi_window``: show the LP per window chart (one dot for a whole-sequence solve
    otherwise). ``histograms``: entity names under ``errors/hist`` (and ``errors/rate``) to
    give a bar chart each. ``top_down``: the top-down view's framing (:func:`fit_top_down`).
    """
    top_down = top_down or TopDown()
    cam = "/world/ego/camera"
    log_columns = rrb.archetypes.TextLogColumns(text_log_columns=["loglevel", "body"])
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
    x, y, _ = top_down.target_velo_m
    top = rrb.Spatial3DView(
        name="top-down (follows the ego car, framed on every error)", origin="/world/ego",
        eye_controls=rrb.EyeControls3D(position=(x, y, top_down.height_m),
                                       look_target=(x, y, 0.0), eye_up=(1.0, 0.0, 0.0)),
        overrides=hidden)
    series = [rrb.TimeSeriesView(name=name, origin=origin,
                                 **({"contents": contents} if contents else {}))
              for name, origin, contents in SERIES]
    if multi_window:
        series.append(rrb.TimeSeriesView(name="LP per window", origin="/lp/window"))
    charts = [rrb.BarChartView(name=name.replace("_", " "), origin=f"/errors/hist/{name}")
              for name in histograms]
    rates = [rrb.BarChartView(name=name.replace("_", " ") + " (rate)",
                              origin=f"/errors/rate/{name}") for name in histograms]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(perspective, top, column_shares=[3, 2]),
                rrb.Spatial2DView(name="camera", origin=cam, contents=[
                    "$origin/**", "/world/ego/tracks/**", "/world/ego/gt/**",
                    "/world/ego/detections/**", "/world/ego/errors/**"], overrides=quiet),
                row_shares=[3, 2]),
            rrb.Vertical(
                rrb.Tabs(
                    rrb.TextDocumentView(name="summary", origin="/summary"),
                    # The chips first (a picture: markdown cannot colour), then the hex codes.
                    rrb.Vertical(
                        rrb.Spatial2DView(name="legend", origin="/legend/swatches"),
                        rrb.TextDocumentView(name="legend (hex codes)", origin="/legend"),
                        row_shares=[3, 2], name="legend"),
                    rrb.TextDocumentView(name="about", origin="/README"),
                    active_tab=0),
                rrb.Tabs(
                    rrb.TextLogView(name="errors (click a frame to go there)",
                                    origin="/errors/log", columns=log_columns),
                    # The hardest error on its own: its first row is one click away.
                    rrb.TextLogView(name="ID switches", origin="/errors/log",
                                    columns=log_columns, rows=rrb.archetypes.TextLogRows(
                                        filter_by_log_level=["IDS"])),
                    # One row per event: the table is indexed by its own `event` timeline (a
                    # frame-indexed table shows one row per frame).
                    rrb.DataframeView(name="error table (one row per event)",
                                      origin="/errors/table",
                                      query=rrb.archetypes.DataframeQuery(timeline="event")),
                    # Reviewers' and automatic tags (workbench.replay.tags).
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
        rrb.TimePanel(timeline="frame", state="expanded"),
        rrb.SelectionPanel(state="expanded"),
        rrb.BlueprintPanel(state="collapsed"),
    )
