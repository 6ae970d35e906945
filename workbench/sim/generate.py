"""The simulated sample world in the KITTI tracking layout (:func:`generate`).

Output (``NN`` = sequence, ``FFFFFF`` = frame)::

    DIR/training/calib/00NN.txt, label_02/00NN.txt, oxts/00NN.txt, seqmap.txt (frame counts)
    DIR/training/velodyne/00NN/FFFFFF.bin        float32 x, y, z, reflectance (velodyne frame)
    DIR/training/image_02/00NN/FFFFFF.png        1242 x 375 RGB
    DIR/detections/sim/{Car,Pedestrian,Cyclist}/00NN.txt        PointRCNN comma format
    DIR/detections/sim_kitti/{Car,Pedestrian,Cyclist}/00NN.txt  KITTI object format + frame
    DIR/sim_truth/00NN.csv       per labelled object and frame: exact occluded fraction, LIDAR
                                 points, luminance, darkness, whether the detector found it
    DIR/sim_truth/masks/00NN/FFFFFF.png   (with masks) uint16 actor id + 1 per pixel, 0 = none
    DIR/scenes.json, DIR/README.md, DIR/generator_config.json

Deterministic: the same config gives byte-identical files, whatever the number of workers (each
sequence, component and frame draws from its own ``numpy.random.Generator`` seeded by (seed,
sequence, component, frame); Open3D's per-ray results do not depend on its threads). Timing:
about 57 CPU seconds for 3 x 100 frames at full LIDAR density, so about 30 s on two idle cores.
A complete world ends with ``.stamp`` (the config's hash), so one made with the default config
at ``sample_data/rendered`` is the sample itself. Worker processes ignore Ctrl-C (the parent
stops them at once) and exit when their parent dies, even by SIGKILL.
"""

from __future__ import annotations

import functools
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.calib import kitti_reference_calib, write_calib
from tracker.classes import TRACKED_CLASSES
from tracker.geometry import KITTI_IMAGE_WH, project_boxes_to_image
from tracker.kitti import write_detections, write_seqmap, write_tracking_file
from tracker.oxts import poses_to_oxts, write_oxts

#: Bump when the generator's output changes for the same config (invalidates rendered samples).
GENERATOR_VERSION = "4"
#: The file a complete world holds: :meth:`GenerateConfig.stamp` of the config that made it.
VERSION_STAMP = ".stamp"
DETECTOR_NAME = "sim"
DETECTION_CLASSES = tuple(c.name for c in TRACKED_CLASSES.values())


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate. ``lidar_density`` scales the 2000 azimuth steps of the 64 beams."""

    num_sequences: int = 3
    num_frames: int = 100
    seed: int = 0
    lidar_density: float = 1.0
    write_masks: bool = False

    def stamp(self) -> str:
        """A hash of the config and the generator version (the sample's version stamp)."""
        text = json.dumps({"version": GENERATOR_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _rng(config: GenerateConfig, sequence: int, component: int,
         frame: int = -1) -> np.random.Generator:
    """The generator of one (sequence, component, frame): frames are independent of each other,
    so they can be rendered in any order and by any worker with identical results."""
    return np.random.default_rng([config.seed, sequence, component, frame + 1])


def _write_png(path: Path, image_rgb: np.ndarray) -> None:
    import cv2

    # Huffman only on the Sub filter: sensor noise leaves little for LZ matching and for the
    # adaptive filter choice, so this is 2-3x faster than the default at about the same size.
    ok, buffer = cv2.imencode(".png", np.ascontiguousarray(image_rgb[..., ::-1]),
                              [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                               cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY, cv2.IMWRITE_PNG_FILTER,
                               cv2.IMWRITE_PNG_FILTER_SUB])
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(buffer.tobytes())


@dataclass(eq=False)
class _SequenceContext:
    """What every frame of a sequence needs; built once per worker process."""

    name: str
    world: object
    poses: np.ndarray
    calib: object
    rig: object
    lidar_config: object
    lidar_dirs: np.ndarray
    meshes: object
    actor_reflectance: np.ndarray
    static_reflectance: np.ndarray


@functools.lru_cache(maxsize=4)
def _context(index: int, config: GenerateConfig) -> _SequenceContext:
    from workbench.sim import lidar, scene
    from workbench.sim.world import build_world

    world = build_world(index, config.num_frames, _rng(config, index, 0))
    calib = kitti_reference_calib()
    lidar_config = lidar.LidarConfig(density=config.lidar_density)
    return _SequenceContext(
        f"{index:04d}", world, world.T_world_from_imu(), calib,
        scene.camera_rig(calib, KITTI_IMAGE_WH), lidar_config,
        lidar.scan_directions_velo(lidar_config), scene.build_world_meshes(world),
        np.array([a.appearance.reflectance for a in world.actors]),
        np.array([0.5 if b.material == "pole" else 0.3 for b in world.statics]))


@dataclass(frozen=True, eq=False)
class _FrameResult:
    labels: BoxesCam
    detections: BoxesCam
    truth_rows: list


def _generate_frames(out: Path, index: int, frames: list[int], config: GenerateConfig,
                     threads: int) -> list[_FrameResult]:
    """Render, scan, label and detect some frames of a sequence; writes the image, scan (and
    mask) files and returns the table rows. Runs in worker processes."""
    return [_generate_frame(out, index, f, config, threads) for f in frames]


def _generate_task(task: tuple) -> tuple[int, int, list[_FrameResult]]:
    out, index, frames, config = task
    return index, frames[0], _generate_frames(out, index, frames, config, 1)


def _worker_init(parent_pid: int) -> None:
    """Worker start: leave Ctrl-C to the parent (which terminates the pool at once, instead of
    every worker printing a traceback) and die with the parent, even when it is SIGKILLed
    (no worker may outlive it holding memory)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:                                # Linux: the kernel kills us when the parent dies
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:      # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:                # elsewhere (and as a second guard): poll the parent
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _generate_frame(out: Path, index: int, f: int, config: GenerateConfig,
                    threads: int) -> _FrameResult:
    from workbench.sim import camera, detector, labels, lidar, scene

    ctx = _context(index, config)
    world, calib, rig = ctx.world, ctx.calib, ctx.rig
    training = out / "training"
    T_world_from_cam = ctx.poses[f] @ calib.T_imu_from_cam
    T_cam_from_world = np.linalg.inv(T_world_from_cam)
    boxes = scene.actor_boxes_cam(world, f, T_cam_from_world)
    frame_scene = scene.build_frame_scene(world, ctx.meshes, f, boxes, T_world_from_cam,
                                          threads)

    render = camera.render(world, f, frame_scene, rig, calib.P2, T_cam_from_world,
                           _rng(config, index, 2, f))
    _write_png(training / "image_02" / ctx.name / f"{f:06d}.png", render.image_rgb)
    if config.write_masks:
        _write_png_gray16(out / "sim_truth" / "masks" / ctx.name / f"{f:06d}.png",
                          render.actor_map)

    def reflectance_of(geometry, primitive, hit_world):
        ground = np.zeros(len(geometry))
        on_ground = geometry == scene.GROUND_ID
        ground[on_ground] = camera.ground_reflectance(world, hit_world[on_ground])
        return lidar.surface_reflectance(frame_scene, geometry, primitive,
                                         ctx.actor_reflectance, ctx.static_reflectance, ground)

    T_world_from_velo = ctx.poses[f] @ np.linalg.inv(calib.T_velo_from_imu)
    points, point_geometry = lidar.scan(frame_scene, T_world_from_velo, ctx.lidar_dirs,
                                        reflectance_of, _rng(config, index, 1, f),
                                        ctx.lidar_config)
    points.tofile(training / "velodyne" / ctx.name / f"{f:06d}.bin")
    on_actor = point_geometry >= scene.FIRST_ACTOR_ID
    lidar_points = np.bincount(
        frame_scene.actor_index[point_geometry[on_actor] - scene.FIRST_ACTOR_ID],
        minlength=len(world.actors))

    box2d, in_image = project_boxes_to_image(boxes, calib.P2, KITTI_IMAGE_WH)
    visibility = labels.measure_visibility(frame_scene, rig, render.actor_map_render, box2d,
                                           in_image, T_world_from_cam)
    frame_labels, row_of_actor = labels.make_labels(boxes, visibility, calib.P2,
                                                    KITTI_IMAGE_WH)
    labelled = np.nonzero(row_of_actor >= 0)[0]
    objects = frame_labels[row_of_actor[labelled]]

    def ground_point_cam(forward_m, left_m):
        c, s = np.cos(world.ego_yaw_rad[f]), np.sin(world.ego_yaw_rad[f])
        x = world.ego_xy_m[f, 0] + c * forward_m - s * left_m
        y = world.ego_xy_m[f, 1] + s * forward_m + c * left_m
        p = np.stack([x, y, np.full_like(x, world.ground_z_m)], axis=1)
        return p @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]

    dets, detected = detector.detect(
        f, objects, visibility.occluded_fraction[labelled], render.actor_exposure[labelled],
        lidar_points[labelled], world.lighting.night, float(world.lighting.exposure[f]),
        world.lighting.noise_sigma, ground_point_cam, calib.P2, KITTI_IMAGE_WH,
        _rng(config, index, 3, f))
    dark = detector.darkness(render.actor_exposure[labelled], world.lighting.noise_sigma)
    rows = [(f, int(objects.track_id[j]), str(objects.cls[j]), float(objects.distance_m[j]),
             float(visibility.occluded_fraction[a]), int(objects.occlusion[j]),
             float(objects.truncation[j]), int(lidar_points[a]),
             float(np.nan_to_num(render.actor_luminance[a], nan=0.0)), float(dark[j]),
             int(detected[j])) for j, a in enumerate(labelled)]
    return _FrameResult(frame_labels, dets, rows)


def _prepare_sequence(out: Path, index: int, config: GenerateConfig) -> None:
    """Folders, oxts and calib of one sequence (in the main process)."""
    ctx = _context(index, config)
    training = out / "training"
    for sub in ("calib", "label_02", "oxts"):
        (training / sub).mkdir(parents=True, exist_ok=True)
    for sub in ("image_02", "velodyne"):
        (training / sub / ctx.name).mkdir(parents=True, exist_ok=True)
    if config.write_masks:
        (out / "sim_truth" / "masks" / ctx.name).mkdir(parents=True, exist_ok=True)
    write_oxts(training / "oxts" / f"{ctx.name}.txt", poses_to_oxts(ctx.poses))
    write_calib(training / "calib" / f"{ctx.name}.txt", ctx.calib)


def _finish_sequence(out: Path, index: int, config: GenerateConfig,
                     results: list[_FrameResult]) -> dict:
    """Label, detection and truth tables of one sequence; returns its scenes.json entry."""
    ctx = _context(index, config)
    name = ctx.name
    gt = BoxesCam.concatenate([r.labels for r in results])
    write_tracking_file(out / "training" / "label_02" / f"{name}.txt", gt, with_score=False)
    dets = BoxesCam.concatenate([r.detections for r in results])
    for cls in DETECTION_CLASSES:
        of_class = dets[dets.cls == cls]
        write_detections(out / "detections" / DETECTOR_NAME / cls / f"{name}.txt", of_class,
                         "pointrcnn")
        write_detections(out / "detections" / f"{DETECTOR_NAME}_kitti" / cls / f"{name}.txt",
                         of_class.replace(truncation=np.full(len(of_class), -1.0),
                                          occlusion=np.full(len(of_class), -1)), "kitti")
    truth_rows = [row for r in results for row in r.truth_rows]
    _write_truth(out / "sim_truth" / f"{name}.csv", truth_rows)
    return _scene_entry(ctx.world, gt, truth_rows)


def _write_png_gray16(path: Path, actor_map: np.ndarray) -> None:
    import cv2

    ok, buffer = cv2.imencode(".png", (actor_map + 1).astype(np.uint16))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(buffer.tobytes())


TRUTH_COLUMNS = ("frame", "track_id", "type", "distance_m", "occluded_fraction", "occlusion",
                 "truncation", "lidar_points", "luminance", "darkness", "detected")


def _write_truth(path: Path, rows: list[tuple]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(TRUTH_COLUMNS)]
    for r in rows:
        lines.append(f"{r[0]},{r[1]},{r[2]},{r[3]:.3f},{r[4]:.4f},{r[5]},{r[6]:.2f},{r[7]},"
                     f"{r[8]:.4f},{r[9]:.4f},{r[10]}")
    path.write_text("\n".join(lines) + "\n")


def _ranges(frames: np.ndarray) -> list[list[int]]:
    """Sorted unique frames as inclusive [start, end] runs."""
    frames = np.unique(frames)
    if len(frames) == 0:
        return []
    breaks = np.nonzero(np.diff(frames) > 1)[0]
    starts = np.concatenate([[frames[0]], frames[breaks + 1]])
    ends = np.concatenate([frames[breaks], [frames[-1]]])
    return [[int(s), int(e)] for s, e in zip(starts, ends, strict=True)]


def _scene_entry(world, gt: BoxesCam, truth_rows: list[tuple]) -> dict:
    """The scenes.json entry of one sequence: lighting per frame and event frame ranges."""
    objects = gt[~gt.is_dontcare]
    events = []
    for ev in world.events:
        if ev.frames is not None:
            ranges = [[int(ev.frames[0]), int(ev.frames[1])]]
        else:
            rows = objects[np.isin(objects.track_id, ev.track_ids)]
            cond = {"occluded": rows.occlusion >= 1, "truncated": rows.truncation >= 0.1,
                    "far": rows.distance_m > 50.0,
                    "present": np.ones(len(rows), bool)}[ev.condition]
            ranges = _ranges(rows.frame[cond])
        events.append({"kind": ev.kind, "description": ev.description,
                       "track_ids": [int(t) for t in ev.track_ids], "frame_ranges": ranges})
    light = world.lighting
    return {
        "sequence": world.name,
        "title": world.title,
        "num_frames": world.num_frames,
        "lighting": light.condition,
        "brightness": [round(float(v), 4) for v in light.brightness],
        "exposure": [round(float(v), 4) for v in light.exposure],
        "noise_sigma": light.noise_sigma,
        "events": events,
        "actors": [{"track_id": a.track_id, "class": a.label_class, "kind": a.kind,
                    "role": a.role or "background"} for a in world.actors],
        "label_counts": {"objects": int(len(objects)),
                         "dontcare": int(gt.is_dontcare.sum()),
                         "occluded": int((objects.occlusion >= 1).sum()),
                         "truncated": int((objects.truncation >= 0.1).sum()),
                         "far": int((objects.distance_m > 50).sum())},
    }


def _readme(entries: list[dict], config: GenerateConfig) -> str:
    lines = ["# Simulated KITTI-format sample world", "",
             f"Generated by `python -m workbench.generate` (generator version "
             f"{GENERATOR_VERSION}, seed {config.seed}, {config.num_sequences} sequences x "
             f"{config.num_frames} frames at 10 Hz, LIDAR density {config.lidar_density}).",
             "Layout as the KITTI tracking download (`training/{calib,label_02,oxts,velodyne,"
             "image_02}`); detections of a simulated detector under `detections/sim/` "
             "(PointRCNN format) and `detections/sim_kitti/` (KITTI object format); exact "
             "per-object visibility in `sim_truth/`. Metadata: `scenes.json`.", ""]
    for e in entries:
        lines += [f"## Sequence {e['sequence']}: {e['title']}", "",
                  f"Lighting: {e['lighting']}. Labels: {e['label_counts']['objects']} objects, "
                  f"{e['label_counts']['dontcare']} DontCare; {e['label_counts']['occluded']} "
                  f"occluded, {e['label_counts']['truncated']} truncated, "
                  f"{e['label_counts']['far']} beyond 50 m.", ""]
        for ev in e["events"]:
            ranges = ", ".join(f"{a}-{b}" for a, b in ev["frame_ranges"]) or "none"
            tracks = (f" (tracks {', '.join(str(t) for t in ev['track_ids'][:8])}"
                      f"{'...' if len(ev['track_ids']) > 8 else ''})") if ev["track_ids"] else ""
            lines.append(f"- **{ev['kind']}**: {ev['description']}{tracks}; frames {ranges}")
        lines.append("")
    return "\n".join(lines)


def generate(out: str | Path, config: GenerateConfig = GenerateConfig(),
             progress: bool = True, workers: int = 2) -> Path:
    """Generate the whole world into ``out`` (created; existing files are overwritten).

    ``workers`` > 1 renders chunks of frames in that many processes (spawned, so Open3D never
    sees a fork); the output does not depend on it.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    F = config.num_frames
    for i in range(config.num_sequences):
        _prepare_sequence(out, i, config)
    chunk = 10
    tasks = [(i, list(range(a, min(a + chunk, F))))
             for i in range(config.num_sequences) for a in range(0, F, chunk)]
    results: dict[int, dict[int, list[_FrameResult]]] = {i: {} for i in
                                                         range(config.num_sequences)}
    with tqdm(total=config.num_sequences * F, desc="generating sample world", unit="frame",
              disable=not progress, file=sys.stderr) as bar:
        if workers <= 1:
            for i, frames in tasks:
                results[i][frames[0]] = _generate_frames(out, i, frames, config, 0)
                bar.update(len(frames))
        else:
            context = multiprocessing.get_context("spawn")
            pool = context.Pool(workers, initializer=_worker_init, initargs=(os.getpid(),))
            try:
                work = [(out, i, frames, config) for i, frames in tasks]
                for i, start, chunk_results in pool.imap_unordered(_generate_task, work):
                    results[i][start] = chunk_results
                    bar.update(len(chunk_results))
                pool.close()
            except BaseException:
                pool.terminate()        # Ctrl-C or a failure: stop every worker now
                raise
            finally:
                pool.join()
    entries = []
    for i in range(config.num_sequences):
        ordered = [r for start in sorted(results[i]) for r in results[i][start]]
        entries.append(_finish_sequence(out, i, config, ordered))
    write_seqmap(out / "training" / "seqmap.txt",
                 {f"{i:04d}": F for i in range(config.num_sequences)})
    (out / "scenes.json").write_text(json.dumps({"generator_version": GENERATOR_VERSION,
                                                 "sequences": entries}, indent=1) + "\n")
    (out / "README.md").write_text(_readme(entries, config))
    (out / "generator_config.json").write_text(
        json.dumps({"version": GENERATOR_VERSION, **asdict(config)}, indent=1,
                   sort_keys=True) + "\n")
    # Last: the version stamp that marks a complete world of this config and generator
    # (workbench.sim.sample_data uses a world made by hand with the sample's config as it is).
    (out / VERSION_STAMP).write_text(config.stamp() + "\n")
    return out


#: The writer of a generated world (:mod:`tracker.outputs`), its command.
WRITER = "python -m workbench.generate"
