"""A Velodyne HDL-64E-like LIDAR by ray casting against the frame's meshes.

Pattern: 64 beams, +2.0 to -8.33 degrees in 1/3 degree steps (upper block) and -8.83 to -24.8
degrees in about 1/2 degree steps (lower block), full 360 degrees azimuth with
``round(2000 * density)`` steps per revolution (about 0.18 degrees at density 1), each beam with a
small fixed azimuth offset as in the real sensor. Returns beyond 120 m or onto the sky are lost;
some returns drop out (more for dark, far or grazing surfaces). Range noise is Gaussian (2 cm).

Output: (N, 4) float32 x, y, z, reflectance in the velodyne frame (x forward, y left, z up),
reflectance in [0, 1] from the surface material, incidence angle and range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.sim.scene import (
    FIRST_ACTOR_ID,
    GROUND_ID,
    PART_DARK,
    PART_GLASS,
    STATIC_ID,
    FrameScene,
    rays_to_world,
)

MAX_RANGE_M = 120.0
RANGE_NOISE_M = 0.02


@dataclass(frozen=True)
class LidarConfig:
    """HDL-64E-like scan pattern; ``density`` scales the azimuth steps (1.0 = 2000 per turn)."""

    density: float = 1.0
    azimuth_steps_full: int = 2000
    dropout: float = 0.03

    @property
    def azimuth_steps(self) -> int:
        return max(16, int(round(self.azimuth_steps_full * self.density)))


def beam_elevations_rad() -> np.ndarray:
    """(64,) beam elevation angles, top to bottom."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return np.deg2rad(np.concatenate([upper, lower]))


def scan_directions_velo(config: LidarConfig) -> np.ndarray:
    """(64 * A, 3) unit ray directions in the velodyne frame, beam-major."""
    elevation = beam_elevations_rad()
    steps = config.azimuth_steps
    # A fixed per-beam azimuth offset (the HDL-64E's lasers are not vertically aligned).
    offsets = np.deg2rad(np.linspace(-0.09, 0.09, 64)[np.argsort(np.arange(64) * 37 % 64)])
    azimuth = np.linspace(np.pi, -np.pi, steps, endpoint=False)[None, :] + offsets[:, None]
    el = np.broadcast_to(elevation[:, None], azimuth.shape)
    d = np.stack([np.cos(el) * np.cos(azimuth), np.cos(el) * np.sin(azimuth), np.sin(el)], -1)
    return d.reshape(-1, 3).astype(np.float32)


def surface_reflectance(scene: FrameScene, geometry: np.ndarray, primitive: np.ndarray,
                        actor_reflectance: np.ndarray, static_reflectance: np.ndarray,
                        ground_reflectance: np.ndarray) -> np.ndarray:
    """(R,) base reflectance in [0, 1] of each hit surface (per actor, part, static box;
    ``ground_reflectance`` (R,) is used for ground hits)."""
    refl = np.zeros(len(geometry))
    is_ground = geometry == GROUND_ID
    refl[is_ground] = ground_reflectance[is_ground]
    is_static = geometry == STATIC_ID
    refl[is_static] = static_reflectance[scene.static_owner[primitive[is_static]]]
    is_actor = geometry >= FIRST_ACTOR_ID
    k = geometry[is_actor] - FIRST_ACTOR_ID
    part = scene.part_flat[scene.part_offset[k] + primitive[is_actor]]
    base = actor_reflectance[scene.actor_index[k]]
    base = np.where(part == PART_GLASS, 0.08, base)
    base = np.where(part == PART_DARK, 0.06, base)
    refl[is_actor] = base
    return refl


def scan(scene: FrameScene, T_world_from_velo: np.ndarray, directions_velo: np.ndarray,
         reflectance_of, rng: np.random.Generator, config: LidarConfig
         ) -> tuple[np.ndarray, np.ndarray]:
    """Cast one revolution. ``reflectance_of(geometry, primitive, hit_world)`` gives the (R,)
    base reflectance of the hits.

    Returns (N, 4) float32 points (velodyne frame) and the (N,) geometry id of each point.
    """
    rays = rays_to_world(T_world_from_velo, np.zeros(3), directions_velo)
    t = rays[0, :3]
    d_world = rays[:, 3:]
    hits = scene.cast(rays)
    rng_range = hits["t_hit"]
    # Random numbers are drawn for every ray, hit or not: what one ray gets does not depend on
    # which other rays hit something.
    noise = RANGE_NOISE_M * rng.standard_normal(len(rays), dtype=np.float32)
    u_drop = rng.random(len(rays), dtype=np.float32)
    u_refl = 0.03 * rng.standard_normal(len(rays), dtype=np.float32)
    keep = np.isfinite(rng_range) & (rng_range < MAX_RANGE_M)
    idx = np.nonzero(keep)[0]
    geometry, primitive = hits["geometry_ids"][idx], hits["primitive_ids"][idx]
    r = rng_range[idx]
    hit_world = t + d_world[idx] * r[:, None]
    cos_inc = np.abs(np.einsum("ij,ij->i", hits["normals"][idx], d_world[idx]))
    base = reflectance_of(geometry, primitive, hit_world)
    refl = np.clip(base * (0.35 + 0.65 * cos_inc) + u_refl[idx], 0.0, 1.0)
    # Weak returns (dark, far, grazing) drop out more often.
    p_drop = config.dropout + 0.5 * np.clip(r / MAX_RANGE_M - refl, 0.0, 1.0) ** 2
    survive = u_drop[idx] >= p_drop
    idx, r, refl, geometry = idx[survive], r[survive], refl[survive], geometry[survive]
    out = np.empty((len(idx), 4), np.float32)
    out[:, :3] = directions_velo[idx] * (r + noise[idx])[:, None]
    out[:, 3] = refl
    return out, geometry
