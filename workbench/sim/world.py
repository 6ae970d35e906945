"""Scenarios of the simulated world: roads, buildings, the ego trajectory and moving actors.

World frame: the first IMU frame of the sequence (x forward, y left, z up, metres), exactly the
frame :func:`tracker.oxts.oxts_to_poses` returns poses in. The ground is the plane
``z = ground_z_m`` (the IMU rides 0.93 m above it, the velodyne 1.73 m). Ego and actors move on
the ground plane: per frame a position (x, y) and a heading yaw (about +z, 0 = along +x).

Each scenario is laid out in seconds of a sequence of ``D = num_frames / 10`` s and places its key
events at fixed fractions of ``D``, so a short test world (20-30 frames) still shows occlusion,
truncation, distance and lighting effects. All randomness comes from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FRAME_RATE_HZ = 10.0
#: IMU height above the ground (velodyne 1.73 m high, 0.80 m above the IMU in KITTI's calib).
IMU_HEIGHT_M = 0.93

#: Actor kind -> (KITTI label class, mean h, w, l in metres, relative size jitter).
ACTOR_KINDS = {
    "car": ("Car", (1.52, 1.68, 4.2), 0.06),
    "van": ("Van", (2.05, 1.92, 5.0), 0.05),
    "truck": ("Truck", (3.3, 2.5, 8.6), 0.04),
    "pedestrian": ("Pedestrian", (1.74, 0.64, 0.80), 0.06),
    "cyclist": ("Cyclist", (1.74, 0.62, 1.76), 0.04),
}


@dataclass(frozen=True, eq=False)
class Appearance:
    """Colours (linear RGB in [0, 1]) and texture of one actor, so that appearance tells
    actors apart: ``pattern`` 0 plain, 1 side stripe, 2 two-tone, 3 checker."""

    primary_rgb: np.ndarray
    secondary_rgb: np.ndarray
    pattern: int
    reflectance: float


@dataclass(frozen=True, eq=False)
class Actor:
    """One moving or parked object. ``xy_m`` (F, 2) and ``yaw_rad`` (F,) per frame, world frame;
    ``hwl_m`` (3,) KITTI box size; ``lights`` = drives with head/tail lights at night."""

    track_id: int
    kind: str
    hwl_m: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    appearance: Appearance
    lights: bool = True
    role: str = ""

    @property
    def label_class(self) -> str:
        return ACTOR_KINDS[self.kind][0]


@dataclass(frozen=True, eq=False)
class StaticBox:
    """A building, wall or pole: an upright box on the ground. ``centre_xy_m`` (2,), ``size_m``
    (length along yaw, width, height), ``rgb`` linear colour, ``material`` name."""

    centre_xy_m: np.ndarray
    yaw_rad: float
    size_m: np.ndarray
    rgb: np.ndarray
    material: str


@dataclass(frozen=True, eq=False)
class Road:
    """A straight road: centre line through ``origin_xy_m`` along ``yaw_rad``; ``half_width_m``
    of asphalt, lane lines ``(lateral offset, dashed)`` (offset > 0 = left of the direction),
    sidewalk of ``sidewalk_m`` beyond the kerb, crosswalks at ``crosswalks_m`` along the road."""

    origin_xy_m: np.ndarray
    yaw_rad: float
    half_width_m: float
    lane_lines_m: tuple[tuple[float, bool], ...]
    sidewalk_m: float = 3.5
    crosswalks_m: tuple[float, ...] = ()


@dataclass(frozen=True, eq=False)
class Lighting:
    """Per-frame illumination. ``brightness`` (F,) scene radiance scale (1 = sunny day),
    ``exposure`` (F,) camera gain (1 = correctly exposed; a jump models auto-exposure),
    ``noise_sigma`` sensor noise in 8-bit units, ``night`` = headlights and street lamps on."""

    condition: str
    brightness: np.ndarray
    exposure: np.ndarray
    noise_sigma: float
    night: bool
    sun_dir: np.ndarray = field(default_factory=lambda: np.array([0.4, -0.3, 0.87]))


@dataclass(frozen=True, eq=False)
class EventSpec:
    """A failure mode shown on purpose: ``kind`` (occlusion, truncation, distance, lighting,
    exposure_jump, crossing, turn), the tracks involved and, for conditions measured from the
    labels, ``condition`` (occluded, truncated, far, present); fixed ``frames`` otherwise."""

    kind: str
    description: str
    track_ids: tuple[int, ...] = ()
    condition: str = ""
    frames: tuple[int, int] | None = None


@dataclass(frozen=True, eq=False)
class SequenceWorld:
    """Everything that happens in one sequence. ``ego_xy_m`` (F, 2), ``ego_yaw_rad`` (F,)."""

    name: str
    title: str
    num_frames: int
    ego_xy_m: np.ndarray
    ego_yaw_rad: np.ndarray
    actors: list[Actor]
    statics: list[StaticBox]
    roads: list[Road]
    lighting: Lighting
    events: list[EventSpec]
    ground_z_m: float = -IMU_HEIGHT_M

    def T_world_from_imu(self) -> np.ndarray:
        """(F, 4, 4) ego IMU poses; the first is the identity (the world is the first IMU)."""
        F = self.num_frames
        T = np.tile(np.eye(4), (F, 1, 1))
        c, s = np.cos(self.ego_yaw_rad), np.sin(self.ego_yaw_rad)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, :2, 3] = self.ego_xy_m
        return T


# ------------------------------------------------------------------------------- motion
def integrate_speed(times_s: np.ndarray, knots_t_s: list[float], knots_v_mps: list[float],
                    t_ref_s: float = 0.0) -> np.ndarray:
    """Distance travelled (m) at ``times_s`` (F,) relative to ``t_ref_s`` for a speed given as a
    piecewise-linear function through the knots (trapezoid rule on a 0.01 s grid)."""
    t_lo = min(float(times_s.min()), t_ref_s)
    t_hi = max(float(times_s.max()), t_ref_s)
    grid = np.linspace(t_lo, t_hi, max(2, int(round((t_hi - t_lo) / 0.01)) + 1))
    v = np.interp(grid, knots_t_s, knots_v_mps)
    s = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(grid))])
    return np.interp(times_s, grid, s) - np.interp(t_ref_s, grid, s)


@dataclass(frozen=True, eq=False)
class Path:
    """A ground path as a dense polyline (K, 2) with arc length; ``pose_at`` interpolates and
    extrapolates linearly beyond both ends."""

    points_xy_m: np.ndarray

    @property
    def arc_m(self) -> np.ndarray:
        steps = np.linalg.norm(np.diff(self.points_xy_m, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def pose_at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((N, 2) positions, (N,) headings) at arc lengths ``s_m``."""
        arc, pts = self.arc_m, self.points_xy_m
        s_m = np.asarray(s_m, dtype=np.float64)
        seg = np.clip(np.searchsorted(arc, s_m, side="right") - 1, 0, len(arc) - 2)
        d = pts[seg + 1] - pts[seg]
        length = np.linalg.norm(d, axis=1)
        u = (s_m - arc[seg]) / length
        xy = pts[seg] + u[:, None] * d
        return xy, np.arctan2(d[:, 1], d[:, 0])


def straight_path(start_xy: tuple[float, float], yaw_rad: float) -> Path:
    """A straight line (two points 1 km apart; extrapolated both ways)."""
    start = np.asarray(start_xy, dtype=np.float64)
    direction = np.array([np.cos(yaw_rad), np.sin(yaw_rad)])
    return Path(np.stack([start, start + 1000.0 * direction]))


def turn_path(start_xy: tuple[float, float], turn_at_m: float, radius_m: float,
              angle_rad: float) -> Path:
    """Along +x from ``start_xy``, then an arc (left for angle > 0) after ``turn_at_m``."""
    x0, y0 = start_xy
    before = np.array([[x0 - 1.0, y0], [x0 + turn_at_m, y0]])
    phi = np.linspace(0.0, angle_rad, 60)
    sign = np.sign(angle_rad)
    centre = np.array([x0 + turn_at_m, y0 + sign * radius_m])
    arc = centre + radius_m * np.stack([np.sin(np.abs(phi)), -sign * np.cos(phi)], axis=1)
    end_dir = np.array([np.cos(angle_rad), np.sin(angle_rad)])
    after = arc[-1] + 1000.0 * end_dir
    return Path(np.concatenate([before, arc[1:], after[None]]))


# ------------------------------------------------------------------------------- builders
class _Builder:
    """Accumulates actors with sequential track ids; sizes and colours drawn from ``rng``."""

    def __init__(self, rng: np.random.Generator, times_s: np.ndarray):
        self.rng = rng
        self.times_s = times_s
        self.actors: list[Actor] = []

    def appearance(self, kind: str) -> Appearance:
        rng = self.rng
        if kind in ("pedestrian", "cyclist"):
            primary = rng.uniform(0.05, 0.9, 3)
            secondary = rng.uniform(0.05, 0.5, 3)
            return Appearance(primary, secondary, int(rng.integers(0, 2)), 0.35)
        palette = np.array([[0.8, 0.8, 0.82], [0.05, 0.05, 0.06], [0.6, 0.05, 0.04],
                            [0.05, 0.15, 0.55], [0.45, 0.47, 0.5], [0.85, 0.7, 0.1],
                            [0.1, 0.4, 0.15], [0.9, 0.35, 0.05], [0.35, 0.2, 0.45],
                            [0.7, 0.75, 0.85]])
        primary = np.clip(palette[rng.integers(len(palette))] + rng.normal(0, 0.04, 3), 0, 1)
        secondary = np.clip(palette[rng.integers(len(palette))] * 0.8 + 0.1, 0, 1)
        pattern = int(rng.choice(4, p=[0.4, 0.25, 0.2, 0.15]))
        reflectance = float(0.15 + 0.5 * primary.mean())
        return Appearance(primary, secondary, pattern, reflectance)

    def size(self, kind: str) -> np.ndarray:
        _, mean, jitter = ACTOR_KINDS[kind]
        return np.asarray(mean) * (1 + self.rng.normal(0, jitter, 3).clip(-2 * jitter,
                                                                          2 * jitter))

    def add(self, kind: str, path: Path, s_ref_m: float, knots_t: list[float],
            knots_v: list[float], t_ref_s: float = 0.0, role: str = "",
            lights: bool = True) -> int:
        """An actor at arc length ``s_ref_m`` of ``path`` at time ``t_ref_s``, moving with the
        piecewise-linear speed (m/s) through the knots; returns its track id."""
        s = s_ref_m + integrate_speed(self.times_s, knots_t, knots_v, t_ref_s)
        xy, yaw = path.pose_at(s)
        track_id = len(self.actors)
        self.actors.append(Actor(track_id, kind, self.size(kind), xy, yaw,
                                 self.appearance(kind), lights and kind in ("car", "van",
                                                                            "truck"), role))
        return track_id

    def parked(self, kind: str, xy: tuple[float, float], yaw_rad: float, role: str = "") -> int:
        return self.add(kind, straight_path(xy, yaw_rad), 0.0, [0.0], [0.0], role=role,
                        lights=False)

    def parked_row(self, x_from: float, x_to: float, y: float, yaw_rad: float,
                   spacing_m: float = 6.8, gap_prob: float = 0.2) -> list[int]:
        ids = []
        x = x_from
        while x < x_to:
            if self.rng.random() > gap_prob:
                kind = "van" if self.rng.random() < 0.15 else "car"
                ids.append(self.parked(kind, (x, y + self.rng.normal(0, 0.1)),
                                       yaw_rad + self.rng.normal(0, 0.03), role="parked"))
            x += spacing_m + self.rng.uniform(-0.6, 1.2)
        return ids


def _buildings_along(rng: np.random.Generator, x_from: float, x_to: float, y_edge: float,
                     side: int, depth_m: float = 10.0) -> list[StaticBox]:
    """A row of buildings with front faces at ``y_edge`` on the left (side=+1) or right (-1)."""
    out = []
    x = x_from
    while x < x_to:
        length = rng.uniform(12, 26)
        height = rng.uniform(7, 20)
        colour = np.clip(rng.uniform(0.3, 0.75) * np.array([1.0, 0.93, 0.82])
                         + rng.normal(0, 0.05, 3), 0, 1)
        centre = np.array([x + length / 2, y_edge + side * depth_m / 2])
        out.append(StaticBox(centre, 0.0, np.array([length - 0.6, depth_m, height]), colour,
                             "building"))
        x += length
    return out


def _poles_along(x_from: float, x_to: float, y: float, spacing_m: float = 22.0
                 ) -> list[StaticBox]:
    xs = np.arange(x_from, x_to, spacing_m)
    return [StaticBox(np.array([x, y]), 0.0, np.array([0.22, 0.22, 6.5]),
                      np.array([0.3, 0.3, 0.32]), "pole") for x in xs]


def _ego(times_s: np.ndarray, knots_t: list[float], knots_v: list[float],
         path: Path | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = integrate_speed(times_s, knots_t, knots_v)
    xy, yaw = (path or straight_path((0.0, 0.0), 0.0)).pose_at(s)
    return xy - xy[0], yaw - yaw[0], s


def _day_lighting(F: int, brightness: float = 1.0, condition: str = "day") -> Lighting:
    return Lighting(condition, np.full(F, brightness), np.ones(F), 2.0, False)


# ------------------------------------------------------------------------------- scenarios
def scenario_urban_day(name: str, F: int, rng: np.random.Generator) -> SequenceWorld:
    """0000: four-lane urban street by day; parked rows, a lead car, an oncoming truck with a
    car hidden behind it, an overtaking car entering at the right border, far cars."""
    D = F / FRAME_RATE_HZ
    t = np.arange(F) / FRAME_RATE_HZ
    ego_t = [0, 0.25 * D, 0.45 * D, 0.6 * D, 0.85 * D, D]
    ego_v = [8.0, 8.0, 4.5, 4.5, 9.0, 9.0]
    ego_xy, ego_yaw, ego_s = _ego(t, ego_t, ego_v)
    travel = float(ego_s[-1])
    b = _Builder(rng, t)
    ev: list[EventSpec] = []
    b.add("car", straight_path((0, 0), 0), 14.0, ego_t,
                 [8.3, 8.3, 4.6, 4.8, 9.5, 9.0], role="lead")
    truck_x0 = 20.0 + 15.0 * 0.65 * D
    b.add("truck", straight_path((truck_x0, 3.5), np.pi), 0.0, [0, D], [7.0, 7.0],
          role="oncoming truck")
    hidden = b.add("car", straight_path((truck_x0 + 10.5, 3.5), np.pi), 0.0, [0, D], [7.0, 7.0],
                   role="hidden behind truck")
    ev.append(EventSpec("occlusion", "a car follows the oncoming truck and is hidden behind it",
                        (hidden,), "occluded"))
    overtake = b.add("car", straight_path((-6.0 - 4.0 * 0.25 * D, -3.5), 0.0), 0.0,
                     [0, D], [12.5, 12.0], role="overtaking")
    ev.append(EventSpec("truncation", "an overtaking car enters at the right image border",
                        (overtake,), "truncated"))
    far1 = b.add("car", straight_path((56.0, -3.5), 0.0), 0.0, ego_t,
                 [8.5, 8.5, 6.0, 6.0, 9.5, 9.5], role="far ahead")
    far2 = b.add("car", straight_path((68.0 + 15.0 * 0.5 * D, 7.0), np.pi), 0.0, [0, D],
                 [8.0, 8.0], role="far oncoming")
    ev.append(EventSpec("distance", "cars beyond 50 m with few LIDAR points", (far1, far2),
                        "far"))
    parked_r = b.parked_row(6.0, travel + 45.0, -6.6, 0.0)
    b.parked_row(12.0, travel + 40.0, 10.2, np.pi, spacing_m=7.5, gap_prob=0.35)
    ev.append(EventSpec("occlusion", "parked cars hide each other along the right kerb",
                        tuple(parked_r), "occluded"))
    ev.append(EventSpec("truncation", "parked cars leave at the right image border as the ego "
                        "passes them", tuple(parked_r), "truncated"))
    b.add("cyclist", straight_path((18.0, -5.1), 0.0), 0.0, [0, D], [4.5, 4.5])
    b.add("pedestrian", straight_path((9.0, -9.2), 0.0), 0.0, [0, D], [1.4, 1.4])
    b.add("pedestrian", straight_path((24.0, -10.0), 0.0), 0.0, [0, D], [1.2, 1.2])
    b.add("pedestrian", straight_path((40.0, 12.5), np.pi), 0.0, [0, D], [1.3, 1.3])
    b.parked("pedestrian", (30.0 + 0.5 * travel, -9.6), np.pi / 2)
    ev.append(EventSpec("braking", "the ego brakes and accelerates again",
                        frames=(int(0.25 * F), int(0.85 * F) - 1)))
    x_end = travel + 140.0
    statics = (_buildings_along(rng, -30, x_end, -12.5, -1) + _buildings_along(rng, -30, x_end,
                                                                               15.5, 1)
               + _poles_along(4.0, x_end, -8.9) + _poles_along(15.0, x_end, 12.4))
    road = Road(np.array([0.0, 1.75]), 0.0, 10.05,
                ((0.0, False), (-3.5, True), (3.5, True), (-7.0, False), (7.0, False)), 3.5)
    return SequenceWorld(name, "daytime urban: occlusion, truncation, distance", F, ego_xy,
                         ego_yaw, b.actors, statics, [road], _day_lighting(F), ev)


def scenario_night(name: str, F: int, rng: np.random.Generator) -> SequenceWorld:
    """0001: dusk turning to night; head- and tail-lights, street lamps, a sudden exposure
    jump (auto-exposure overshoot) at 55 % of the sequence."""
    D = F / FRAME_RATE_HZ
    t = np.arange(F) / FRAME_RATE_HZ
    ego_t = [0, 0.4 * D, 0.6 * D, D]
    ego_v = [10.0, 10.0, 7.0, 9.0]
    ego_xy, ego_yaw, ego_s = _ego(t, ego_t, ego_v)
    travel = float(ego_s[-1])
    b = _Builder(rng, t)
    ev: list[EventSpec] = []
    b.add("car", straight_path((0, 0), 0), 18.0, ego_t, [10.0, 10.5, 7.0, 9.0], role="lead")
    oncoming = [b.add(rng.choice(["car", "car", "van"]),
                      straight_path((25.0 + 32.0 * k + 17.0 * 0.3 * D, 3.5), np.pi), 0.0, [0, D],
                      [8.0, 8.0], role="oncoming with headlights") for k in range(4)]
    ev.append(EventSpec("lighting", "oncoming cars with bright headlights at night",
                        tuple(oncoming), "present"))
    far = b.add("car", straight_path((60.0, 0.0), 0.0), 0.0, ego_t, [10.5, 10.5, 8.0, 9.5],
                role="far ahead")
    ev.append(EventSpec("distance", "a far car ahead in the dark", (far,), "far"))
    parked = b.parked_row(10.0, travel + 40.0, -3.2, 0.0, spacing_m=7.2, gap_prob=0.3)
    ev.append(EventSpec("occlusion", "dark parked cars hide each other", tuple(parked),
                        "occluded"))
    b.add("pedestrian", straight_path((22.0, -6.2), 0.0), 0.0, [0, D], [1.3, 1.3])
    b.add("pedestrian", straight_path((45.0, 9.0), np.pi), 0.0, [0, D], [1.1, 1.1])
    b.add("cyclist", straight_path((30.0, -1.7), 0.0), 0.0, [0, D], [5.0, 5.0])
    # Dusk to night, then auto-exposure overshoots by 3x and adapts back (time constant 0.6 s).
    brightness = np.linspace(0.32, 0.12, F)
    exposure = np.ones(F)
    jump = int(0.55 * F)
    exposure[jump:] += 2.0 * np.exp(-(np.arange(F - jump)) / (0.6 * FRAME_RATE_HZ))
    settle = jump + int(np.ceil(np.log(2.0 / 0.1) * 0.6 * FRAME_RATE_HZ))
    ev.append(EventSpec("exposure_jump", "the camera's exposure jumps to 3x and adapts back",
                        frames=(jump, min(settle, F - 1))))
    ev.append(EventSpec("lighting", "dusk to night: dark, low contrast, noisy",
                        frames=(0, F - 1)))
    x_end = travel + 140.0
    statics = (_buildings_along(rng, -30, x_end, -8.5, -1) + _buildings_along(rng, -30, x_end,
                                                                              11.5, 1)
               + _poles_along(6.0, x_end, -5.2, 25.0))
    road = Road(np.array([0.0, 1.75]), 0.0, 6.0, ((0.0, True),), 3.2)
    lighting = Lighting("night", brightness, exposure, 7.0, True)
    return SequenceWorld(name, "dusk/night with headlights and an exposure jump", F, ego_xy,
                         ego_yaw, b.actors, statics, [road], lighting, ev)


def scenario_turn(name: str, F: int, rng: np.random.Generator) -> SequenceWorld:
    """0002: the ego slows down and turns left at a crossing; crossing traffic, pedestrians on a
    crosswalk, cyclists; overcast daylight."""
    D = F / FRAME_RATE_HZ
    t = np.arange(F) / FRAME_RATE_HZ
    ego_t = [0, 0.3 * D, 0.45 * D, 0.65 * D, 0.8 * D, D]
    ego_v = [9.0, 6.0, 4.0, 4.5, 5.0, 1.5]          # slows down again for the crosswalk
    # The junction is at least 15 m ahead, so a short sequence never puts traffic onto the ego.
    turn_start = max(15.0, float(integrate_speed(np.array([0.4 * D]), ego_t, ego_v)[0]))
    radius = 11.0
    path = turn_path((0.0, 0.0), turn_start, radius, np.pi / 2)
    ego_xy, ego_yaw, _ = _ego(t, ego_t, ego_v, path)
    x_cross = turn_start + radius - 1.75            # centre line of the crossing road
    b = _Builder(rng, t)
    ev: list[EventSpec] = []
    crossing = [
        b.add("car", straight_path((x_cross - 1.75, 0.0), -np.pi / 2), 0.0, [0, D], [8.0, 8.0],
              t_ref_s=0.22 * D, role="crossing"),
        b.add("car", straight_path((x_cross + 1.75, 0.0), np.pi / 2), 0.0, [0, D], [7.0, 7.0],
              t_ref_s=0.12 * D, role="crossing, then lead after the turn"),
        b.add("van", straight_path((x_cross - 1.75, 0.0), -np.pi / 2), 0.0, [0, D], [7.5, 7.5],
              t_ref_s=0.36 * D, role="crossing"),
    ]
    ev.append(EventSpec("crossing", "crossing traffic in front of the ego at the junction",
                        tuple(crossing), "present"))
    ev.append(EventSpec("turn", "the ego turns left at the junction",
                        frames=(int(0.4 * F), min(F - 1, int(0.4 * F + 1.6 * radius * 1.57
                                                              / 4.0 * FRAME_RATE_HZ)))))
    b.add("car", straight_path((x_cross + 25.0 + 12.0 * D, 3.5), np.pi), 0.0, [0, D], [8.0, 8.0],
          role="oncoming on the main road")
    # Pedestrians on the crosswalk of the crossing road, just past the end of the ego's turn.
    peds = [b.add("pedestrian", straight_path((x_cross - 6.5 - 1.6 * k, 22.0 + 0.7 * k), 0.0),
                  0.0, [0, 0.42 * D, 0.44 * D, D], [0.0, 0.0, 1.3, 1.3]) for k in range(3)]
    ev.append(EventSpec("crossing", "pedestrians cross the road the ego turns into",
                        tuple(peds), "present"))
    cyclists = [
        b.add("cyclist", straight_path((12.0, -2.6), 0.0), 0.0, [0, D], [4.0, 4.0]),
        b.add("cyclist", straight_path((x_cross + 4.4, -10.0), np.pi / 2), 0.0, [0, D],
              [4.5, 4.5], t_ref_s=0.25 * D),
    ]
    ev.append(EventSpec("crossing", "cyclists on both roads", tuple(cyclists), "present"))
    b.parked_row(x_cross + 12.0, x_cross + 60.0, -3.4, 0.0)
    b.add("pedestrian", straight_path((x_cross - 16.0, -5.0), 0.0), 0.0, [0, D], [1.2, 1.2])
    statics = []
    for sx in (-1, 1):          # building rows in the four corners of the junction
        x_lo, x_hi = (x_cross - 130.0, x_cross - 9.5) if sx < 0 else (x_cross + 9.5, x_cross + 90)
        statics += _buildings_along(rng, x_lo, x_hi, -7.5, -1)
        statics += _buildings_along(rng, x_lo, x_hi, 11.0, 1)
    for sy in (-1, 1):
        y_lo, y_hi = (-90.0, -7.5 - 10.0) if sy < 0 else (11.0 + 10.0, 100.0)
        for sx in (-1, 1):
            statics += [StaticBox(np.array([x_cross + sx * (9.5 + 5.0), box.centre_xy_m[0]]), 0.0,
                                  np.array([10.0, box.size_m[0], box.size_m[2]]), box.rgb,
                                  "building")
                        for box in _buildings_along(rng, y_lo, y_hi, 0.0, 1)]
    statics.append(StaticBox(np.array([x_cross - 20.0, -7.0]), 0.0, np.array([14.0, 0.3, 1.4]),
                             np.array([0.55, 0.5, 0.45]), "wall"))
    statics += _poles_along(x_cross - 60.0, x_cross - 8.0, -6.2, 18.0)
    roads = [Road(np.array([0.0, 1.75]), 0.0, 5.25, ((0.0, False),), 3.0),
             Road(np.array([x_cross, 0.0]), np.pi / 2, 5.25, ((0.0, False),), 3.0, (22.7,))]
    return SequenceWorld(name, "left turn with crossing traffic, pedestrians and cyclists", F,
                         ego_xy, ego_yaw, b.actors, statics, roads,
                         _day_lighting(F, 0.8, "overcast"), ev)


SCENARIOS = (scenario_urban_day, scenario_night, scenario_turn)


def build_world(index: int, num_frames: int, rng: np.random.Generator) -> SequenceWorld:
    """Sequence ``index`` (0-based; beyond the three designed scenarios they repeat with new
    random draws)."""
    scenario = SCENARIOS[index % len(SCENARIOS)]
    return scenario(f"{index:04d}", num_frames, rng)
