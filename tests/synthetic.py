"""Small synthetic inputs: cars on straight lines with false positives, a detection-only data
root, one KITTI label line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.calib import kitti_reference_calib, write_calib
from tracker.kitti import write_detections, write_seqmap, write_tracking_file

#: One row of a KITTI tracking label file (frame 0, track 3, a car).
LABEL = ("0 3 Car 0 1 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 "
         "4.433886 -4.552284 1.858523 13.410495 -2.115488")


def scene(rng: np.random.Generator, n_frames: int = 20, n_objects: int = 4,
          n_false: int = 6) -> BoxesCam:
    """Cars on straight lines (noisy, some missed) plus scattered false positives."""
    start = np.column_stack([rng.uniform(-15, 15, n_objects), np.full(n_objects, 1.6),
                             rng.uniform(10, 40, n_objects)])
    velocity = np.column_stack([rng.uniform(-0.3, 0.3, n_objects), np.zeros(n_objects),
                                rng.uniform(-0.8, 0.8, n_objects)])
    frame = np.repeat(np.arange(n_frames), n_objects)
    obj = np.tile(np.arange(n_objects), n_frames)
    seen = rng.random(len(frame)) > 0.15
    frame, obj = frame[seen], obj[seen]
    xyz = start[obj] + velocity[obj] * frame[:, None] + rng.normal(0, 0.08, (len(obj), 3))
    score = rng.normal(4.0, 2.0, len(obj))
    false_frame = rng.integers(0, n_frames, n_false)
    false_xyz = np.column_stack([rng.uniform(-20, 20, n_false), np.full(n_false, 1.6),
                                 rng.uniform(8, 45, n_false)])
    frame = np.concatenate([frame, false_frame])
    xyz = np.concatenate([xyz, false_xyz])
    score = np.concatenate([score, rng.normal(-0.5, 0.5, n_false)])
    n = len(frame)
    order = np.argsort(frame, kind="stable")
    top = rng.uniform(120, 200, n)
    box2d = np.column_stack([rng.uniform(0, 1000, n), top, rng.uniform(1000, 1200, n),
                             top + rng.uniform(30, 120, n)])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 3.9], (n, 1)),
                           rotation_y_rad=np.full(n, 0.1), frame=frame, cls_name=["Car"] * n,
                           score=score, box2d_px=box2d)[order]


def write_root(root: Path, frames: dict[str, int], seed: int = 0, seqmap: bool = True,
               labels: bool = False) -> Path:
    """A detection-only dataset (calib, seqmap, PointRCNN detections); returns the dets dir."""
    dets_dir = root / "dets"
    for k, (name, n_frames) in enumerate(frames.items()):
        write_calib_file(root / "training" / "calib" / f"{name}.txt")
        dets = scene(np.random.default_rng(seed + k), n_frames=n_frames)
        write_detections(dets_dir / f"{name}.txt", dets)
        if labels:
            gt = dets[dets.score > 1.0].replace(track_id=np.arange(int((dets.score > 1).sum())))
            write_tracking_file(root / "training" / "label_02" / f"{name}.txt", gt,
                                with_score=False)
    if seqmap:
        write_seqmap(root / "training" / "seqmap.txt", frames)
    return dets_dir


def write_calib_file(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calib(path, kitti_reference_calib())
