"""KITTI oxts (GPS/IMU) packets and the poses the KITTI devkit derives from them.

Each oxts line has 30 space-separated fields: lat lon alt roll pitch yaw vn ve vf vl vu ax ay az
af al au wx wy wz wf wl wu pos_accuracy vel_accuracy navstat numsats posmode velmode orimode.
Poses follow the devkit's ``convertOxtsToPose``: a Mercator projection scaled by the latitude of
the first frame, rotation Rz(yaw) Ry(pitch) Rx(roll), everything relative to the first pose, so
``T_world_from_imu[0]`` is the identity and the world is the first IMU frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.errors import DataError

OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az",
    "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy",
    "navstat", "numsats", "posmode", "velmode", "orimode",
)
EARTH_RADIUS_M = 6378137.0


def load_oxts(path: str | Path) -> np.ndarray:
    """(F, 30) float64 oxts packets, one row per frame (a tracking sequence's single file)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: oxts file not found")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != len(OXTS_FIELDS):
            raise DataError(f"{path}:{line_no}: expected {len(OXTS_FIELDS)} fields, "
                            f"got {len(parts)}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            bad = next(i for i, v in enumerate(parts) if not _is_float(v))
            raise DataError(f"{path}:{line_no}: field {OXTS_FIELDS[bad]}: not a number "
                            f"({parts[bad]!r})") from None
    return np.array(rows, dtype=np.float64).reshape(-1, len(OXTS_FIELDS))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_oxts(path: str | Path, oxts: np.ndarray) -> None:
    lines = [" ".join(_format_oxts_value(i, v) for i, v in enumerate(row)) for row in oxts]
    Path(path).write_text("\n".join(lines) + "\n")


def _format_oxts_value(index: int, value: float) -> str:
    return str(int(value)) if index >= 25 else f"{value:.12g}"


def oxts_to_poses(oxts: np.ndarray) -> np.ndarray:
    """(F, 4, 4) ``T_world_from_imu`` per frame, exactly as the KITTI devkit computes them."""
    oxts = np.asarray(oxts, dtype=np.float64)
    if len(oxts) == 0:
        return np.zeros((0, 4, 4))
    lat, lon, alt = oxts[:, 0], oxts[:, 1], oxts[:, 2]
    scale = np.cos(np.deg2rad(lat[0]))
    tx = scale * EARTH_RADIUS_M * np.deg2rad(lon)
    ty = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat) / 2))
    T = np.tile(np.eye(4), (len(oxts), 1, 1))
    T[:, :3, :3] = rpy_to_rotation(oxts[:, 3], oxts[:, 4], oxts[:, 5])
    T[:, :3, 3] = np.stack([tx, ty, alt], axis=1)
    return np.linalg.inv(T[0]) @ T


def rpy_to_rotation(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(F, 3, 3) Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty((len(np.atleast_1d(roll)), 3, 3))
    R[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=1)
    R[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], axis=1)
    return R


def poses_to_oxts(T_world_from_imu: np.ndarray, lat0_deg: float = 49.0,
                  lon0_deg: float = 8.4, alt0_m: float = 110.0) -> np.ndarray:
    """(F, 30) oxts packets whose :func:`oxts_to_poses` gives back the poses (for simulated data).

    The poses' rotations must be Rz Ry Rx decomposable (any rotation is). Velocities and rates
    are left 0 except navstat/numsats/modes, which get plausible constants.
    """
    T = np.asarray(T_world_from_imu, dtype=np.float64)
    R = T[:, :3, :3]
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1, 1))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    scale = np.cos(np.deg2rad(lat0_deg))
    tx0 = scale * EARTH_RADIUS_M * np.deg2rad(lon0_deg)
    ty0 = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat0_deg) / 2))
    # World = first IMU frame, whose absolute pose is the first packet's; start with yaw 0 there.
    tx = tx0 + T[:, 0, 3]
    ty = ty0 + T[:, 1, 3]
    lon = np.rad2deg(tx / (scale * EARTH_RADIUS_M))
    lat = np.rad2deg(2 * np.arctan(np.exp(ty / (scale * EARTH_RADIUS_M)))) - 90.0
    oxts = np.zeros((len(T), 30))
    oxts[:, 0], oxts[:, 1], oxts[:, 2] = lat, lon, alt0_m + T[:, 2, 3]
    oxts[:, 3], oxts[:, 4], oxts[:, 5] = roll, pitch, yaw
    oxts[:, 25:30] = [4, 10, 4, 4, 4]
    return oxts
