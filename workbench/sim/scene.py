"""Meshes of the simulated world and one Open3D ``RaycastingScene`` per frame.

Actor meshes are built in the KITTI box frame (x' along the length = heading, y' down, z' along
the width; origin at the bottom centre), inside the box ``[-l/2, l/2] x [-h, 0] x [-w/2, w/2]``
and touching its faces, so the label box is tight around what the LIDAR and camera see. A car is
a body plus a tapered cabin, a truck a cab plus a cargo box, a pedestrian legs, torso and head, a
cyclist a thin bike plus a rider. Each triangle carries a ``part`` code used for shading.

Geometry ids in a frame scene: 0 the ground plane, 1 all static boxes (buildings, walls, poles),
2 + k the k-th actor of :attr:`FrameScene.actor_index`.

Open3D is imported inside the functions (it is slow to import and the CLI loads it only when
generating).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.calib import Calib
from tracker.geometry import rotation_y
from workbench.sim.world import SequenceWorld, StaticBox

# Part codes of actor triangles.
PART_PAINT, PART_GLASS, PART_DARK, PART_SKIN, PART_TOP, PART_BOTTOM, PART_CARGO = range(7)
GROUND_ID, STATIC_ID, FIRST_ACTOR_ID = 0, 1, 2
#: Actors farther than this from the ego are left out of a frame's scene.
SCENE_RADIUS_M = 160.0

# Quad faces of a hexahedron given by 8 corners in tracker.geometry's corner order.
_QUADS = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6],
                   [3, 0, 4, 7]])
HEX_TRIANGLES = np.concatenate([_QUADS[:, [0, 1, 2]], _QUADS[:, [0, 2, 3]]])       # (12, 3)


def hexahedron(x_bottom: tuple[float, float], x_top: tuple[float, float],
               z_bottom: float, z_top: float, up: tuple[float, float]) -> np.ndarray:
    """(8, 3) corners (box frame, y' down) of a frustum: x' range and half width z' at the
    bottom and the top, height range ``up`` = (u0, u1) above the ground (y' = -u)."""
    (xb0, xb1), (xt0, xt1) = x_bottom, x_top
    u0, u1 = up
    return np.array([[xb1, -u0, z_bottom], [xb1, -u0, -z_bottom], [xb0, -u0, -z_bottom],
                     [xb0, -u0, z_bottom], [xt1, -u1, z_top], [xt1, -u1, -z_top],
                     [xt0, -u1, -z_top], [xt0, -u1, z_top]])


def actor_mesh_local(kind: str, hwl_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mesh of one actor in its box frame: vertices (V, 3), triangles (T, 3) int32 and the part
    code (T,) int32 of each triangle."""
    h, w, l = (float(v) for v in hwl_m)
    hl, hw = l / 2, w / 2
    if kind == "car":
        parts = [(hexahedron((-hl, hl), (-hl, hl), hw, hw, (0, 0.55 * h)), PART_PAINT),
                 (hexahedron((-0.40 * l, 0.22 * l), (-0.30 * l, 0.06 * l), 0.47 * w, 0.40 * w,
                             (0.55 * h, h)), PART_GLASS)]
    elif kind == "van":
        parts = [(hexahedron((-hl, hl), (-hl, hl), hw, hw, (0, 0.48 * h)), PART_PAINT),
                 (hexahedron((-hl, 0.36 * l), (-hl, 0.24 * l), hw, 0.46 * w, (0.48 * h, h)),
                  PART_GLASS)]
    elif kind == "truck":
        parts = [(hexahedron((-hl, hl), (-hl, hl), 0.42 * w, 0.42 * w, (0, 0.16 * h)), PART_DARK),
                 (hexahedron((-hl, 0.24 * l), (-hl, 0.24 * l), hw, hw, (0.16 * h, h)),
                  PART_CARGO),
                 (hexahedron((0.27 * l, hl), (0.27 * l, 0.45 * l), 0.48 * w, 0.46 * w,
                             (0.16 * h, 0.78 * h)), PART_PAINT)]
    elif kind == "pedestrian":
        parts = [(hexahedron((-hl, hl), (-0.15 * l, 0.15 * l), 0.25 * w, 0.3 * w, (0, 0.48 * h)),
                  PART_BOTTOM),
                 (hexahedron((-0.25 * l, 0.25 * l), (-0.2 * l, 0.2 * l), hw, 0.42 * w,
                             (0.48 * h, 0.86 * h)), PART_TOP),
                 (hexahedron((-0.14 * l, 0.14 * l), (-0.12 * l, 0.12 * l), 0.16 * w, 0.15 * w,
                             (0.86 * h, h)), PART_SKIN)]
    elif kind == "cyclist":
        parts = [(hexahedron((-hl, hl), (-hl, hl), 0.1 * w, 0.1 * w, (0, 0.5 * h)), PART_DARK),
                 (hexahedron((-0.2 * l, 0.08 * l), (-0.16 * l, 0.02 * l), hw, 0.4 * w,
                             (0.5 * h, 0.87 * h)), PART_TOP),
                 (hexahedron((-0.1 * l, 0.02 * l), (-0.09 * l, 0.01 * l), 0.15 * w, 0.14 * w,
                             (0.87 * h, h)), PART_SKIN)]
    else:
        raise ValueError(f"unknown actor kind {kind!r}")
    vertices = np.concatenate([corners for corners, _ in parts])
    triangles = np.concatenate([HEX_TRIANGLES + 8 * i for i in range(len(parts))])
    part = np.repeat([code for _, code in parts], 12)
    return vertices, triangles.astype(np.int32), part.astype(np.int32)


def static_mesh(statics: list[StaticBox], ground_z_m: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame mesh of all static boxes: vertices (V, 3), triangles (T, 3), and the index
    (T,) of the box each triangle belongs to."""
    if not statics:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int32)
    verts, tris = [], []
    for i, box in enumerate(statics):
        length, width, height = box.size_m
        local = hexahedron((-length / 2, length / 2), (-length / 2, length / 2), width / 2,
                           width / 2, (0.0, height))
        c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
        # box frame (x' length, y' down, z' width) -> world (x, y, z up): z' is the left side.
        x = box.centre_xy_m[0] + c * local[:, 0] - s * local[:, 2]
        y = box.centre_xy_m[1] + s * local[:, 0] + c * local[:, 2]
        verts.append(np.stack([x, y, ground_z_m - local[:, 1]], axis=1))
        tris.append(HEX_TRIANGLES + 8 * i)
    owner = np.repeat(np.arange(len(statics)), 12)
    return np.concatenate(verts), np.concatenate(tris).astype(np.int32), owner.astype(np.int32)


def rotation_y_from_heading(heading_cam: np.ndarray) -> np.ndarray:
    """(N,) KITTI rotation_y of headings given as (N, 3) directions in the camera frame
    (box front = R_y(ry) @ (1, 0, 0) = (cos ry, 0, -sin ry))."""
    return np.arctan2(-heading_cam[:, 2], heading_cam[:, 0])


def actor_boxes_cam(world: SequenceWorld, frame: int, T_cam_from_world: np.ndarray) -> BoxesCam:
    """Ground-truth boxes of all actors at ``frame`` in the rectified camera frame (class, size,
    bottom centre, rotation_y, track id; 2D box, truncation and occlusion unset)."""
    actors = world.actors
    xy = np.array([a.xy_m[frame] for a in actors]).reshape(-1, 2)
    yaw = np.array([a.yaw_rad[frame] for a in actors])
    bottom = np.column_stack([xy, np.full(len(actors), world.ground_z_m)])
    heading = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(len(actors))])
    R, t = T_cam_from_world[:3, :3], T_cam_from_world[:3, 3]
    xyz_cam = bottom @ R.T + t
    ry = rotation_y_from_heading(heading @ R.T)
    x, z = xyz_cam[:, 0], xyz_cam[:, 2]
    alpha = np.arctan2(np.sin(ry - np.arctan2(x, z)), np.cos(ry - np.arctan2(x, z)))
    return BoxesCam.create(
        xyz_cam_m=xyz_cam, hwl_m=np.array([a.hwl_m for a in actors]).reshape(-1, 3),
        rotation_y_rad=ry, frame=frame, track_id=[a.track_id for a in actors],
        cls_name=[a.label_class for a in actors] or "Car", alpha_rad=alpha)


def T_cam_from_box(boxes: BoxesCam) -> np.ndarray:
    """(N, 4, 4) box frame -> camera frame transforms."""
    T = np.tile(np.eye(4), (len(boxes), 1, 1))
    T[:, :3, :3] = rotation_y(boxes.rotation_y_rad)
    T[:, :3, 3] = boxes.xyz_cam_m
    return T


@dataclass(eq=False)
class FrameScene:
    """The ray-casting scene of one frame and what its geometry ids and triangles mean.

    ``actor_index`` (K,) indices into ``world.actors`` of the actors in the scene (geometry id
    ``2 + k``); ``T_world_from_box`` (K, 4, 4); ``part_offset`` (K,) start of each actor's
    triangles in ``part_flat``; ``static_owner`` (T_s,) static box index per static triangle;
    ``threads`` Open3D threads per query (0 = all cores).
    """

    raycaster: object
    threads: int
    actor_index: np.ndarray
    T_world_from_box: np.ndarray
    part_flat: np.ndarray
    part_offset: np.ndarray
    static_owner: np.ndarray

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of (R, 6) float32 world rays: ``t_hit`` (R,) (inf = miss), ``geometry_ids``
        (R,) int64 (-1 = miss), ``primitive_ids`` (R,) int64, ``normals`` (R, 3)."""
        import open3d as o3d

        out = self.raycaster.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)),
                                       nthreads=self.threads)
        t = out["t_hit"].numpy()
        geometry = out["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        geometry[~hit] = -1
        return {"t_hit": t, "geometry_ids": geometry,
                "primitive_ids": out["primitive_ids"].numpy().astype(np.int64),
                "normals": out["primitive_normals"].numpy()}

    def hit_sets(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All (ray, geometry) pairs hit by (R, 6) world rays, not only the first: unique
        ``ray_ids`` and ``geometry_ids`` (both (M,) int64); for occlusion reasoning."""
        import open3d as o3d

        out = self.raycaster.list_intersections(
            o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)), nthreads=self.threads)
        n_geometry = FIRST_ACTOR_ID + len(self.actor_index)
        key = (out["ray_ids"].numpy().astype(np.int64) * n_geometry
               + out["geometry_ids"].numpy().astype(np.int64))
        # Set semantics through a dense flag array: sorted, independent of the hit order the
        # threads produce, and much faster than np.unique on pairs.
        seen = np.zeros(len(rays) * n_geometry, bool)
        seen[key] = True
        key = np.flatnonzero(seen)
        return key // n_geometry, key % n_geometry


@dataclass(eq=False)
class WorldMeshes:
    """Per-sequence meshes that do not change between frames."""

    static_vertices: np.ndarray
    static_triangles: np.ndarray
    static_owner: np.ndarray
    actor_local: list[tuple[np.ndarray, np.ndarray, np.ndarray]]


def build_world_meshes(world: SequenceWorld) -> WorldMeshes:
    v, t, owner = static_mesh(world.statics, world.ground_z_m)
    return WorldMeshes(v, t, owner, [actor_mesh_local(a.kind, a.hwl_m) for a in world.actors])


def build_frame_scene(world: SequenceWorld, meshes: WorldMeshes, frame: int,
                      boxes_cam: BoxesCam, T_world_from_cam: np.ndarray,
                      threads: int = 0) -> FrameScene:
    """Ground + statics + the actors within :data:`SCENE_RADIUS_M` of the ego at ``frame``."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ego = world.ego_xy_m[frame]
    g = 600.0
    ground = np.array([[ego[0] - g, ego[1] - g, 0], [ego[0] + g, ego[1] - g, 0],
                       [ego[0] + g, ego[1] + g, 0], [ego[0] - g, ego[1] + g, 0]], np.float32)
    ground[:, 2] = world.ground_z_m
    scene.add_triangles(o3d.core.Tensor(ground),
                        o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)))
    sv = meshes.static_vertices if len(meshes.static_vertices) else np.zeros((3, 3))
    st = meshes.static_triangles if len(meshes.static_triangles) else np.zeros((1, 3))
    scene.add_triangles(o3d.core.Tensor(sv.astype(np.float32)),
                        o3d.core.Tensor(st.astype(np.uint32)))
    xy = np.array([a.xy_m[frame] for a in world.actors]).reshape(-1, 2)
    near = np.nonzero(np.linalg.norm(xy - ego, axis=1) < SCENE_RADIUS_M)[0]
    T_world_from_box = T_world_from_cam @ T_cam_from_box(boxes_cam[near])
    parts, offsets, offset = [], [], 0
    for k, a in enumerate(near):
        verts, tris, part = meshes.actor_local[a]
        world_verts = verts @ T_world_from_box[k, :3, :3].T + T_world_from_box[k, :3, 3]
        scene.add_triangles(o3d.core.Tensor(world_verts.astype(np.float32)),
                            o3d.core.Tensor(tris.astype(np.uint32)))
        parts.append(part)
        offsets.append(offset)
        offset += len(part)
    return FrameScene(scene, threads, near.astype(np.int64), T_world_from_box,
                      np.concatenate(parts) if parts else np.zeros(0, np.int32),
                      np.asarray(offsets, np.int64), meshes.static_owner)


@dataclass(frozen=True, eq=False)
class CameraRig:
    """Ray-casting camera for image_02, cast at 1/``scale`` resolution (each ray through the
    centre of a ``scale`` x ``scale`` pixel block) and upsampled to ``image_wh``.

    ``centre_cam`` (3,) the optical centre in the rectified camera frame (P2 has a baseline
    offset from the rectified origin); ``dirs_cam`` (h, w, 3) float32 ray directions with unit
    z, so a ray's ``t_hit`` is its depth; ``uv_px`` (h, w, 2) the full-resolution pixel
    coordinates each ray passes through.
    """

    centre_cam: np.ndarray
    dirs_cam: np.ndarray
    uv_px: np.ndarray
    image_wh: tuple[int, int]
    scale: int


def camera_rig(calib: Calib, image_wh: tuple[int, int], scale: int = 2) -> CameraRig:
    P = calib.P2
    K_inv = np.linalg.inv(P[:, :3])
    W, H = image_wh
    u, v = np.meshgrid(np.arange(0, W, scale) + scale / 2, np.arange(0, H, scale) + scale / 2)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    dirs = pix @ K_inv.T
    dirs /= dirs[..., 2:3]
    return CameraRig(-K_inv @ P[:, 3], dirs.astype(np.float32), np.stack([u, v], axis=-1),
                     image_wh, scale)


def rays_to_world(T_world_from_frame: np.ndarray, origin: np.ndarray, dirs: np.ndarray
                  ) -> np.ndarray:
    """(R, 6) float32 world rays from an origin (3,) and directions (..., 3) in a sensor frame."""
    R, t = T_world_from_frame[:3, :3], T_world_from_frame[:3, 3]
    d = dirs.reshape(-1, 3).astype(np.float32, copy=False)
    rays = np.empty((len(d), 6), np.float32)
    rays[:, :3] = (R @ origin + t).astype(np.float32)
    rays[:, 3:] = rotate(d, R)
    return rays


def rotate(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, 3) float32 ``points @ R.T``, by columns: a BLAS matmul with an inner size of 3 is
    slow and competes for threads with Open3D."""
    R = R.astype(np.float32)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    out = np.empty((len(points), 3), np.float32)
    for i in range(3):
        out[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z
    return out
