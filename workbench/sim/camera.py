"""image_02 frames: ray-cast geometry shaded in numpy, lights, exposure and noise with OpenCV.

Each pixel's first hit (Open3D ray casting, the same meshes the LIDAR sees) gives its surface;
the surface gets an albedo (road with lane marks and crosswalks, sidewalk, verge, buildings with
windows, actors with per-object colours and textures), lit by sun and sky by day, or by dusk
light, the ego's headlights and street lamps at night. Head- and tail-lights are emissive blobs
(drawn with OpenCV and blurred into glare). The scene radiance is scaled by the frame's
brightness and exposure, tone-mapped (gamma 2.2, clipped: overexposure washes out), vignetted and
made noisy (Gaussian, stronger at night). Ray casting rather than painter's-order polygon fills
gives exact visibility, so the labels' occlusion and the image agree pixel for pixel.

Cost: shading runs at half resolution (one ray per 2 x 2 pixel block, :class:`CameraRig`) and the
tone-mapped 8-bit image is upsampled to 1242 x 375 before full-resolution noise is added; the
actor mask is upsampled by repetition. That halves the generator's time at a slight softening of
edges, which the sensor noise and KITTI's own blur make hard to see.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from workbench.sim.scene import (
    FIRST_ACTOR_ID,
    GROUND_ID,
    PART_CARGO,
    PART_DARK,
    PART_GLASS,
    PART_SKIN,
    PART_TOP,
    STATIC_ID,
    CameraRig,
    FrameScene,
    rays_to_world,
)
from workbench.sim.world import SequenceWorld

SKIN_RGB = np.array([0.75, 0.55, 0.42], np.float32)
_GAMMA_LUT = (np.arange(4096, dtype=np.float32) / 4095.0) ** np.float32(1 / 2.2)


@functools.lru_cache(maxsize=4)
def _vignette(W: int, H: int) -> np.ndarray:
    """(H, W) float32 radial fall-off of the lens, 1 at the centre (any resolution)."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32) + 0.5
    out = 1.0 - 0.25 * (((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (W / 2)) ** 2)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """``image_rgb`` (H, W, 3) uint8; ``actor_map`` (H, W) int32 index into ``world.actors`` of
    the actor seen at each pixel (-1 none); ``actor_map_render`` (h, w) the same at the rig's
    render resolution; ``depth_m`` (h, w) float32 depth at render resolution (inf = sky);
    ``actor_luminance`` (A,) mean tone-mapped luminance in [0, 1] of each actor's pixels;
    ``actor_exposure`` (A,) the same for a mid-grey (albedo 0.45) surface under the same light
    and exposure: how well lit and exposed the actor is, whatever its paint (NaN when unseen).
    """

    image_rgb: np.ndarray
    actor_map: np.ndarray
    actor_map_render: np.ndarray
    depth_m: np.ndarray
    actor_luminance: np.ndarray
    actor_exposure: np.ndarray


def _hash01(ix: np.ndarray, iy: np.ndarray, salt: int = 0) -> np.ndarray:
    """Deterministic value noise in [0, 1) from integer cell coordinates."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


def ground_classes(world: SequenceWorld, p: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R,) bool masks ``on_road``, ``on_sidewalk``, ``on_marking`` of ground points p (R, 3)."""
    n = len(p)
    on_road = np.zeros(n, bool)
    on_walk = np.zeros(n, bool)
    marks = np.zeros(n, bool)
    per_road = []
    for road in world.roads:
        c, s = np.cos(road.yaw_rad), np.sin(road.yaw_rad)
        rel = p[:, :2] - road.origin_xy_m
        along = rel[:, 0] * c + rel[:, 1] * s
        lateral = -rel[:, 0] * s + rel[:, 1] * c
        inside = np.abs(lateral) < road.half_width_m
        per_road.append((along, lateral, inside))
        on_road |= inside
        on_walk |= (np.abs(lateral) >= road.half_width_m) & (
            np.abs(lateral) < road.half_width_m + road.sidewalk_m)
    for r, road in enumerate(world.roads):
        along, lateral, inside = per_road[r]
        others = np.zeros(n, bool)
        for q, (_, _, inside_q) in enumerate(per_road):
            if q != r:
                others |= inside_q
        own = inside & ~others
        for offset, dashed in road.lane_lines_m:
            line = np.abs(lateral - offset) < 0.08
            if dashed:
                line &= np.mod(along, 9.0) < 3.0
            marks |= line & own
        for at in road.crosswalks_m:
            marks |= inside & (np.abs(along - at) < 1.8) & (np.mod(lateral, 1.2) < 0.6)
    on_walk &= ~on_road
    return on_road, on_walk, marks


def ground_reflectance(world: SequenceWorld, p: np.ndarray) -> np.ndarray:
    """(R,) LIDAR reflectance of ground points: markings 0.6, asphalt 0.12, other 0.25."""
    on_road, _, marks = ground_classes(world, p)
    return np.where(marks, 0.6, np.where(on_road, 0.12, 0.25))


def ground_albedo(world: SequenceWorld, p: np.ndarray) -> np.ndarray:
    """(R, 3) albedo of ground points p (R, 3) (world frame), with a grainy texture."""
    n = len(p)
    on_road, on_walk, marks = ground_classes(world, p)
    ix, iy = np.floor(p[:, 0] / 0.25), np.floor(p[:, 1] / 0.25)
    grain = 0.7 * _hash01(ix, iy) + 0.3 * _hash01(np.floor(ix / 8), np.floor(iy / 8), 1)
    albedo = np.empty((n, 3), np.float32)
    albedo[:] = np.array([0.22, 0.3, 0.14], np.float32) * (0.8 + 0.4 * grain[:, None])
    albedo[on_walk] = 0.38 + 0.1 * grain[on_walk, None]
    albedo[on_road] = 0.14 + 0.06 * grain[on_road, None]
    albedo[marks] = 0.72
    return albedo


def static_albedo(world: SequenceWorld, owner: np.ndarray, p: np.ndarray, normal: np.ndarray,
                  night: bool) -> tuple[np.ndarray, np.ndarray]:
    """(R, 3) albedo and (R, 3) emission of static-box hits (windows on building facades)."""
    rgb = np.array([b.rgb for b in world.statics], np.float32)[owner]
    building = np.array([b.material == "building" for b in world.statics])[owner]
    up = p[:, 2] - world.ground_z_m
    facade_along = np.where(np.abs(normal[:, 0]) > np.abs(normal[:, 1]), p[:, 1], p[:, 0])
    floor_i, col_i = np.floor(up / 3.2), np.floor(facade_along / 2.6)
    window = (building & (np.abs(normal[:, 2]) < 0.5) & (up > 1.0)
              & (np.mod(up, 3.2) > 1.1) & (np.mod(up, 3.2) < 2.5)
              & (np.mod(facade_along, 2.6) > 0.6) & (np.mod(facade_along, 2.6) < 2.0))
    albedo = np.where(window[:, None], np.float32(0.08), rgb).astype(np.float32)
    emission = np.zeros_like(albedo)
    if night:
        lit = window & (_hash01(floor_i, col_i, 7) < 0.3)
        emission[lit] = np.array([0.9, 0.7, 0.35], np.float32) * 0.12
    return albedo, emission


def actor_albedo(world: SequenceWorld, scene: FrameScene, k: np.ndarray, primitive: np.ndarray,
                 p_world: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(R, 3) albedo of actor hits: ``k`` (R,) scene actor slots, textures in the box frame."""
    index = scene.actor_index[k]
    part = scene.part_flat[scene.part_offset[k] + primitive]
    T = scene.T_world_from_box[k]                                   # (R, 4, 4)
    local = np.einsum("rji,rj->ri", T[:, :3, :3], p_world - T[:, :3, 3])   # R^T (p - t)
    actors = world.actors
    primary = np.array([a.appearance.primary_rgb for a in actors], np.float32)[index]
    secondary = np.array([a.appearance.secondary_rgb for a in actors], np.float32)[index]
    pattern = np.array([a.appearance.pattern for a in actors])[index]
    h = np.array([a.hwl_m[0] for a in actors], np.float32)[index]
    is_vehicle = np.array([a.kind in ("car", "van", "truck") for a in actors])[index]
    up = -local[:, 1] / h
    x = local[:, 0]
    colour = primary.copy()
    stripe = (pattern == 1) & (up > 0.33) & (up < 0.42)
    two_tone = (pattern == 2) & (up < 0.3)
    checker = (pattern == 3) & ((np.floor(x / 0.7) + np.floor(up * 6)) % 2 == 0)
    colour[stripe | two_tone] = secondary[stripe | two_tone]
    colour[checker] = 0.6 * primary[checker] + 0.4 * secondary[checker]
    colour[(part == PART_TOP)] = primary[part == PART_TOP]
    bottom = ~np.isin(part, [PART_TOP, PART_SKIN, PART_GLASS, PART_DARK, PART_CARGO])
    colour[bottom & ~is_vehicle] = secondary[bottom & ~is_vehicle]
    roof = (part == PART_GLASS) & (np.abs(normal[:, 2]) > 0.8)
    glass = (part == PART_GLASS) & ~roof
    colour[glass] = np.array([0.05, 0.06, 0.08], np.float32)
    colour[part == PART_DARK] = 0.04
    colour[part == PART_SKIN] = SKIN_RGB
    cargo = part == PART_CARGO
    colour[cargo] = 0.55 + 0.4 * secondary[cargo]
    tyres = is_vehicle & (up < 0.12) & (part != PART_CARGO)
    colour[tyres] = 0.03
    return colour


def render(world: SequenceWorld, frame: int, scene: FrameScene, rig: CameraRig,
           P2: np.ndarray, T_cam_from_world: np.ndarray, rng: np.random.Generator
           ) -> RenderOutput:
    """Render image_02 at ``frame``: shade the rig's rays (1/scale resolution), upsample the
    linear radiance to full resolution, then expose, tone-map and add full-resolution noise."""
    import cv2

    W_full, H_full = rig.image_wh
    H, W = rig.dirs_cam.shape[:2]
    light = world.lighting
    night = light.night
    rays_world = rays_to_world(np.linalg.inv(T_cam_from_world), rig.centre_cam, rig.dirs_cam)
    hits = scene.cast(rays_world)
    geometry, t = hits["geometry_ids"], hits["t_hit"]
    d = rays_world[:, 3:]
    o = rays_world[0, :3]
    hit = np.nonzero(geometry >= 0)[0]
    p = o + d[hit] * t[hit, None]
    n = hits["normals"][hit]
    n = n * -np.sign(np.einsum("ij,ij->i", n, d[hit]))[:, None]
    g = geometry[hit]
    albedo = np.zeros((len(hit), 3), np.float32)
    emission = np.zeros((len(hit), 3), np.float32)
    m = g == GROUND_ID
    albedo[m] = ground_albedo(world, p[m])
    m = g == STATIC_ID
    albedo[m], emission[m] = static_albedo(world, scene.static_owner[hits["primitive_ids"][hit][m]],
                                           p[m], n[m], night)
    m = g >= FIRST_ACTOR_ID
    albedo[m] = actor_albedo(world, scene, g[m] - FIRST_ACTOR_ID, hits["primitive_ids"][hit][m],
                             p[m], n[m])

    brightness = float(light.brightness[frame])
    sun = light.sun_dir / np.linalg.norm(light.sun_dir)
    lambert = np.clip(n @ sun.astype(np.float32), 0, None)
    if night:
        # Dusk sky light, the ego's low beams (a cone along its heading) and street lamps.
        irradiance = brightness * 0.25 * (0.6 + 0.4 * lambert)
        to_p = p - o
        dist = np.linalg.norm(to_p, axis=1) + 1e-6
        yaw = world.ego_yaw_rad[frame]
        forward = np.array([np.cos(yaw), np.sin(yaw), -0.05], np.float32)
        cos_axis = (to_p @ forward) / dist / np.linalg.norm(forward)
        cone = np.exp(-((1 - np.clip(cos_axis, -1, 1)) / 0.03) ** 2)
        facing = np.abs(np.einsum("ij,ij->i", n, to_p)) / dist
        irradiance = irradiance + 1.2 * cone * (0.3 + 0.7 * facing) / (1 + (dist / 8.0) ** 2)
        for lamp in _lamp_positions(world):
            r2 = ((p - lamp) ** 2).sum(axis=1)
            irradiance = irradiance + 0.25 / (1 + r2 / 12.0) * (0.3 + 0.7 * np.abs(n[:, 2]))
    else:
        irradiance = brightness * (0.45 + 0.75 * lambert)
    radiance = albedo * irradiance[:, None] + emission

    rows = np.arange(H, dtype=np.float32)[:, None] / H
    if night:
        sky_top, sky_horizon = (np.array([0.01, 0.015, 0.05], np.float32),
                                np.array([0.08, 0.06, 0.08], np.float32))
        sky_top, sky_horizon = sky_top * brightness / 0.12, sky_horizon * brightness / 0.12
    else:
        sky_top = np.array([0.3, 0.5, 0.85], np.float32) * brightness
        sky_horizon = np.array([0.78, 0.86, 0.95], np.float32) * brightness
    sky = (sky_top * (1 - rows[..., None] * 2.2).clip(0, 1)
           + sky_horizon * (rows[..., None] * 2.2).clip(0, 1))           # (H, 1, 3)
    image = np.broadcast_to(sky, (H, W, 3)).reshape(-1, 3).copy()
    haze = np.exp(-t[hit] / 350.0)[:, None].astype(np.float32)
    image[hit] = radiance * haze + sky_horizon * (1 - haze)
    image = image.reshape(H, W, 3)

    depth = np.where(np.isfinite(t), t, np.inf).astype(np.float32).reshape(H, W)
    actor_map = np.full(H * W, -1, np.int32)
    actor_hit = geometry >= FIRST_ACTOR_ID
    actor_map[actor_hit] = scene.actor_index[geometry[actor_hit] - FIRST_ACTOR_ID]
    actor_map = actor_map.reshape(H, W)

    if night:
        image += _glare(world, scene, depth, P2, T_cam_from_world, rig)
    exposure = float(light.exposure[frame])
    # Expose and tone-map (gamma 2.2 through a lookup table) at render resolution, upsample the
    # 8-bit image, then add full-resolution sensor noise.
    gain = exposure * _vignette(W, H)[..., None]
    tone = _GAMMA_LUT[np.minimum(image * gain * 4095.0, 4095.0).astype(np.int32)]
    if night:
        tone = 0.04 + 0.92 * tone        # sensor black level: lower contrast
    luminance = tone.mean(axis=2)
    seen = actor_map >= 0
    counts = np.bincount(actor_map[seen], minlength=len(world.actors))
    sums = np.bincount(actor_map[seen], weights=luminance[seen], minlength=len(world.actors))
    # Light on the actor's pixels as seen on a mid-grey surface (paint colour factored out).
    on_actor = g >= FIRST_ACTOR_ID
    grey = np.minimum(0.45 * irradiance[on_actor] * exposure * 4095.0, 4095.0)
    grey_sums = np.bincount(actor_map.reshape(-1)[hit[on_actor]],
                            weights=_GAMMA_LUT[grey.astype(np.int32)],
                            minlength=len(world.actors))
    with np.errstate(invalid="ignore", divide="ignore"):
        actor_luminance = np.where(counts > 0, sums / counts, np.nan)
        actor_exposure = np.where(counts > 0, grey_sums / counts, np.nan)
    small8 = (tone * 255.0 + 0.5).astype(np.uint8)
    full8 = cv2.resize(small8, (W * rig.scale, H * rig.scale),
                       interpolation=cv2.INTER_LINEAR)[:H_full, :W_full]
    image8 = _add_noise(full8, light.noise_sigma, rng)
    if night:
        image8 = cv2.GaussianBlur(image8, (3, 3), 0.6)
    actor_map_full = np.repeat(np.repeat(actor_map, rig.scale, 0), rig.scale, 1)
    return RenderOutput(image8, actor_map_full[:H_full, :W_full], actor_map, depth,
                        actor_luminance, actor_exposure)


@functools.lru_cache(maxsize=8)
def _noise_bank(shape: tuple[int, int, int], sigma: float) -> np.ndarray:
    """(4, H, W + 64, 3) int16 Gaussian noise images (fixed seed), sliced per frame: drawing
    1.4 M normals per frame costs more than the rest of the shading."""
    H, W, C = shape
    rng = np.random.default_rng(20240611)
    bank = np.rint(sigma * rng.standard_normal((4, H, W + 64, C), dtype=np.float32))
    bank = bank.astype(np.int16)
    bank.flags.writeable = False
    return bank


def _add_noise(image8: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Sensor noise: a random window of the noise bank plus a per-frame random row shift."""
    bank = _noise_bank(image8.shape, float(sigma))
    k, offset, shift = int(rng.integers(4)), int(rng.integers(64)), int(rng.integers(8))
    noise = bank[k, :, offset:offset + image8.shape[1]]
    noise = np.roll(noise, shift * 41, axis=0) if shift else noise
    return np.clip(image8.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def _lamp_positions(world: SequenceWorld) -> list[np.ndarray]:
    """World positions (3,) of street lamps (pole tops), lit at night."""
    return [np.array([*b.centre_xy_m, world.ground_z_m + b.size_m[2]], np.float32)
            for b in world.statics if b.material == "pole"]


def _glare(world: SequenceWorld, scene: FrameScene, depth: np.ndarray, P2: np.ndarray,
           T_cam_from_world: np.ndarray, rig: CameraRig) -> np.ndarray:
    """(h, w, 3) linear radiance (render resolution) of head-, tail- and street lights with
    blurred glare; ``depth`` (h, w) hides lights behind nearer surfaces."""
    import cv2

    W, H = rig.image_wh
    s = rig.scale
    h, w = depth.shape
    layer = np.zeros((h, w, 3), np.float32)
    sources = []                            # (world point, rgb, strength, needs_facing, normal)
    for k, a_index in enumerate(scene.actor_index):
        actor = world.actors[a_index]
        if not actor.lights:
            continue
        height, width, length = actor.hwl_m
        T = scene.T_world_from_box[k]
        for side in (-1, 1):
            front = T[:3, :3] @ np.array([length / 2, -0.35 * height, side * 0.36 * width]) \
                + T[:3, 3]
            rear = T[:3, :3] @ np.array([-length / 2, -0.5 * height, side * 0.40 * width]) \
                + T[:3, 3]
            axis = T[:3, :3] @ np.array([1.0, 0.0, 0.0])
            sources.append((front, np.array([1.0, 0.95, 0.8]), 5.0, axis))
            sources.append((rear, np.array([1.0, 0.05, 0.02]), 1.2, -axis))
    for lamp in _lamp_positions(world):
        sources.append((lamp, np.array([1.0, 0.75, 0.4]), 2.5, None))
    if not sources:
        return layer
    T_world_from_cam = np.linalg.inv(T_cam_from_world)
    cam_world = T_world_from_cam[:3, 3]
    for point, rgb, strength, axis in sources:
        if axis is not None and np.dot(axis, cam_world - point) <= 0:
            continue                        # the lamp faces away from the camera
        pc = T_cam_from_world[:3, :3] @ point + T_cam_from_world[:3, 3]
        if pc[2] < 1.0:
            continue
        uvw = P2[:, :3] @ pc + P2[:, 3]
        u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
        if not (0 <= u < W and 0 <= v < H):
            continue
        if depth[min(int(v / s), h - 1), min(int(u / s), w - 1)] < pc[2] - 0.4:
            continue                        # hidden behind something nearer
        radius = max(1, int(round(0.12 * P2[0, 0] / pc[2] / s)))
        intensity = strength / (1 + (pc[2] / 40.0) ** 2)
        cv2.circle(layer, (int(u / s), int(v / s)), radius, tuple(float(c) * intensity
                                                                  for c in rgb), -1)
    return cv2.GaussianBlur(layer, (0, 0), 3.0) * 2.5 + layer
