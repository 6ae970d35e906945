"""KITTI tracking I/O: labels, results, detections, velodyne scans, images and lazy sequences.

Layout (as in the KITTI tracking download)::

    ROOT/training/label_02/00NN.txt      ground truth, 17 fields per line
    ROOT/training/calib/00NN.txt         calibration
    ROOT/training/oxts/00NN.txt          GPS/IMU, one line per frame
    ROOT/training/velodyne/00NN/FFFFFF.bin   float32 x, y, z, reflectance
    ROOT/training/image_02/00NN/FFFFFF.png
    DETS/00NN.txt                        detections of one class, one file per sequence

Tracking label / result line (single spaces)::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

Detections are auto-detected per file: the comma-separated PointRCNN / AB3DMOT format
``frame,type_id,x1,y1,x2,y2,score,h,w,l,x,y,z,rot_y,alpha`` (type ids 1 Pedestrian, 2 Car,
3 Cyclist), or the KITTI object format with a leading frame column
``frame type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score``, or the tracking
format above.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.boxes import DONTCARE, KITTI_CLASSES, BoxesCam, BoxesError
from tracker.calib import Calib, load_calib
from tracker.errors import DataError
from tracker.oxts import load_oxts, oxts_to_poses

TRACKING_FIELDS = ("frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1",
                   "x2", "y2", "h", "w", "l", "x", "y", "z", "rotation_y", "score")
OBJECT_FIELDS = ("frame", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h",
                 "w", "l", "x", "y", "z", "rotation_y", "score")
POINTRCNN_FIELDS = ("frame", "type_id", "x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y",
                    "z", "rotation_y", "alpha")
POINTRCNN_TYPE_IDS = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
_CLASS_BY_LOWER = {c.lower(): c for c in KITTI_CLASSES}
_INT_FIELDS = {"frame", "track_id", "occluded", "type_id"}

#: Frame counts of the KITTI tracking training sequences (the devkit's seqmap).
KITTI_TRAIN_FRAMES = {
    "0000": 154, "0001": 447, "0002": 233, "0003": 144, "0004": 314, "0005": 297, "0006": 270,
    "0007": 800, "0008": 390, "0009": 803, "0010": 294, "0011": 373, "0012": 78, "0013": 340,
    "0014": 106, "0015": 376, "0016": 209, "0017": 145, "0018": 339, "0019": 1059, "0020": 837,
}


# ----------------------------------------------------------------------------------- parsing
def _parse_table(path: Path, names: tuple[str, ...], counts: tuple[int, ...],
                 sep: str | None) -> list[list[str]]:
    """Split the non-blank lines of a file into fields, checking the field count."""
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = [p.strip() for p in line.split(sep)] if sep else line.split()
        if len(parts) not in counts:
            want = " or ".join(str(c) for c in counts)
            raise DataError(f"{path}:{line_no}: expected {want} fields "
                            f"({' '.join(names[:max(counts)])}), got {len(parts)}")
        rows.append([str(line_no), *parts])
    return rows


def _column(path: Path, rows: list[list[str]], index: int, name: str) -> np.ndarray:
    """Field ``index`` (0-based, after the line number) of every row as float64 or int64."""
    try:
        values = np.array([row[index + 1] for row in rows], dtype=np.float64)
    except (ValueError, IndexError):
        values = _column_slow(path, rows, index, name)
    if name in _INT_FIELDS:
        bad = ~np.isfinite(values)
        if bad.any():
            raise DataError(f"{path}:{rows[int(np.argmax(bad))][0]}: field {name}: not finite")
        return values.astype(np.int64)   # int(float(text)), as the devkit reads it
    return values


def _column_slow(path: Path, rows: list[list[str]], index: int, name: str) -> np.ndarray:
    """Row-by-row parse that names the offending line (only used when the fast path fails)."""
    values = np.empty(len(rows))
    for r, row in enumerate(rows):
        try:
            values[r] = float(row[index + 1])
        except ValueError:
            raise DataError(f"{path}:{row[0]}: field {name}: not a number ({row[index + 1]!r})"
                            ) from None
        except IndexError:
            values[r] = -1.0       # optional trailing score
    return values


def _class_column(path: Path, rows: list[list[str]], index: int) -> np.ndarray:
    names = []
    for row in rows:
        name = _CLASS_BY_LOWER.get(row[index + 1].lower())
        if name is None:
            raise DataError(f"{path}:{row[0]}: field type: unknown class {row[index + 1]!r} "
                            f"(known: {', '.join(KITTI_CLASSES)})")
        names.append(name)
    return np.array(names, dtype="<U16")


def _build(path: Path, rows: list[list[str]], **columns) -> BoxesCam:
    """Make a BoxesCam, re-raising validation errors with the file and line."""
    try:
        return BoxesCam.create(**columns)
    except BoxesError as exc:
        message = str(exc)
        if " row " in message:
            row = int(message.rsplit(" row ", 1)[1].split()[0])
            field = message.split("'")[1]
            raise DataError(f"{path}:{rows[row][0]}: field {field}: {message}") from None
        raise DataError(f"{path}: {message}") from None


def _tracking_boxes(path: Path, rows: list[list[str]]) -> BoxesCam:
    f = {name: i for i, name in enumerate(TRACKING_FIELDS)}

    def col(name):
        return _column(path, rows, f[name], name)

    xyz = np.stack([col("x"), col("y"), col("z")], axis=1)
    hwl = np.stack([col("h"), col("w"), col("l")], axis=1)
    box2d = np.stack([col("x1"), col("y1"), col("x2"), col("y2")], axis=1)
    return _build(path, rows, frame=col("frame"), track_id=col("track_id"),
                  cls_name=_class_column(path, rows, f["type"]), truncation=col("truncated"),
                  occlusion=col("occluded"), alpha_rad=col("alpha"), box2d_px=box2d,
                  hwl_m=hwl, xyz_cam_m=xyz, rotation_y_rad=col("rotation_y"),
                  score=col("score"))


def load_tracking_file(path: str | Path) -> BoxesCam:
    """Read a tracking label or result file (17 fields, or 18 with a score), DontCare included.

    The rows keep the file's order (the devkit's matching depends on it). Raises
    :class:`DataError` naming the file, line and field on malformed input.
    """
    path = Path(path)
    rows = _parse_table(path, TRACKING_FIELDS, (17, 18), sep=None)
    return _tracking_boxes(path, rows)



def _format_line(frame, track_id, cls, trunc, occ, alpha, box2d, hwl, xyz, ry, score) -> str:
    x1, y1, x2, y2 = box2d
    h, w, l = hwl
    x, y, z = xyz
    line = (f"{frame} {track_id} {cls} {trunc:g} {occ} {alpha:.6f} {x1:.6f} {y1:.6f} {x2:.6f} "
            f"{y2:.6f} {h:.6f} {w:.6f} {l:.6f} {x:.6f} {y:.6f} {z:.6f} {ry:.6f}")
    return line if score is None else f"{line} {score:.6f}"


def write_tracking_file(path: str | Path, boxes: BoxesCam, *, with_score: bool = True) -> None:
    """Write boxes as tracking labels (``with_score=False``) or devkit results (with score).

    Rows are written sorted by frame (stable), with single spaces, as the devkit expects.
    """
    order = np.argsort(boxes.frame, kind="stable")
    b = boxes[order]
    lines = [
        _format_line(int(b.frame[i]), int(b.track_id[i]), b.cls[i], float(b.truncation[i]),
                     int(b.occlusion[i]), float(b.alpha_rad[i]), b.box2d_px[i], b.hwl_m[i],
                     b.xyz_cam_m[i], float(b.rotation_y_rad[i]),
                     float(b.score[i]) if with_score else None)
        for i in range(len(b))
    ]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


def write_results(path: str | Path, tracks: BoxesCam) -> None:
    """Write tracks in the KITTI tracking result format read by the official devkit."""
    write_tracking_file(path, tracks.replace(truncation=np.full(len(tracks), -1.0),
                                             occlusion=np.full(len(tracks), -1)),
                        with_score=True)


# -------------------------------------------------------------------------------- detections
def load_detections(path: str | Path) -> BoxesCam:
    """Read one sequence's detections, auto-detecting the format (see the module docstring).

    Returns boxes with ``track_id == -1`` and the detector score; sorted by frame (stable).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: detection file not found")
    first = next((line for line in path.read_text().splitlines() if line.strip()), None)
    if first is None:
        return BoxesCam.empty()
    if "," in first:
        boxes = _load_pointrcnn(path)
    else:
        fields = first.split()
        if len(fields) > 1 and fields[1].lower() in _CLASS_BY_LOWER:
            boxes = _load_object_format(path)
        else:
            boxes = load_tracking_file(path)
            boxes = boxes.replace(track_id=np.full(len(boxes), -1, np.int64))
    boxes = boxes[~boxes.is_dontcare]
    return boxes[np.argsort(boxes.frame, kind="stable")]


def _load_pointrcnn(path: Path) -> BoxesCam:
    rows = _parse_table(path, POINTRCNN_FIELDS, (15,), sep=",")
    f = {name: i for i, name in enumerate(POINTRCNN_FIELDS)}

    def col(name):
        return _column(path, rows, f[name], name)

    type_ids = col("type_id")
    unknown = ~np.isin(type_ids, list(POINTRCNN_TYPE_IDS))
    if unknown.any():
        row = rows[int(np.argmax(unknown))]
        raise DataError(f"{path}:{row[0]}: field type_id: unknown class id {row[2]!r} "
                        f"(1 Pedestrian, 2 Car, 3 Cyclist)")
    cls_names = np.array([POINTRCNN_TYPE_IDS[t] for t in type_ids], dtype="<U16")
    score = col("score")
    _check_score(path, rows, score)
    return _build(path, rows, frame=col("frame"), cls_name=cls_names,
                  box2d_px=np.stack([col("x1"), col("y1"), col("x2"), col("y2")], axis=1),
                  score=score, hwl_m=np.stack([col("h"), col("w"), col("l")], axis=1),
                  xyz_cam_m=np.stack([col("x"), col("y"), col("z")], axis=1),
                  rotation_y_rad=col("rotation_y"), alpha_rad=col("alpha"))


def _load_object_format(path: Path) -> BoxesCam:
    rows = _parse_table(path, OBJECT_FIELDS, (16, 17), sep=None)
    f = {name: i for i, name in enumerate(OBJECT_FIELDS)}

    def col(name):
        return _column(path, rows, f[name], name)

    score = col("score")
    _check_score(path, rows, score)
    return _build(path, rows, frame=col("frame"), cls_name=_class_column(path, rows, f["type"]),
                  truncation=col("truncated"), occlusion=col("occluded"), alpha_rad=col("alpha"),
                  box2d_px=np.stack([col("x1"), col("y1"), col("x2"), col("y2")], axis=1),
                  hwl_m=np.stack([col("h"), col("w"), col("l")], axis=1),
                  xyz_cam_m=np.stack([col("x"), col("y"), col("z")], axis=1),
                  rotation_y_rad=col("rotation_y"), score=score)


def _check_score(path: Path, rows: list[list[str]], score: np.ndarray) -> None:
    bad = ~np.isfinite(score)
    if bad.any():
        raise DataError(f"{path}:{rows[int(np.argmax(bad))][0]}: field score: NaN or infinite")


def write_detections(path: str | Path, boxes: BoxesCam, fmt: str = "pointrcnn") -> None:
    """Write detections as ``pointrcnn`` (comma-separated) or ``kitti`` (object format + frame)."""
    order = np.argsort(boxes.frame, kind="stable")
    b = boxes[order]
    type_ids = {name: i for i, name in POINTRCNN_TYPE_IDS.items()}
    lines = []
    for i in range(len(b)):
        x1, y1, x2, y2 = b.box2d_px[i]
        h, w, l = b.hwl_m[i]
        x, y, z = b.xyz_cam_m[i]
        if fmt == "pointrcnn":
            if b.cls[i] not in type_ids:
                raise DataError(f"{path}: class {b.cls[i]!r} has no PointRCNN type id")
            lines.append(f"{b.frame[i]},{type_ids[b.cls[i]]},{x1:.4f},{y1:.4f},{x2:.4f},{y2:.4f},"
                         f"{b.score[i]:.4f},{h:.4f},{w:.4f},{l:.4f},{x:.4f},{y:.4f},{z:.4f},"
                         f"{b.rotation_y_rad[i]:.4f},{b.alpha_rad[i]:.4f}")
        elif fmt == "kitti":
            lines.append(f"{b.frame[i]} {b.cls[i]} {b.truncation[i]:.2f} {b.occlusion[i]} "
                         f"{b.alpha_rad[i]:.6f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {h:.6f} "
                         f"{w:.6f} {l:.6f} {x:.6f} {y:.6f} {z:.6f} {b.rotation_y_rad[i]:.6f} "
                         f"{b.score[i]:.6f}")
        else:
            raise ValueError(f"unknown detection format {fmt!r} (pointrcnn or kitti)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


# ---------------------------------------------------------------------------------- sensors
def load_velodyne(path: str | Path) -> np.ndarray:
    """(N, 4) float32 x, y, z, reflectance in the velodyne frame."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: velodyne scan not found")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 4:
        raise DataError(f"{path}: size {raw.size * 4} bytes is not a multiple of 16 "
                        f"(float32 x, y, z, reflectance)")
    return raw.reshape(-1, 4)


def write_velodyne(path: str | Path, points: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 4).tofile(path)


def load_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB image."""
    import cv2

    path = Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: image not found or unreadable")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------------- sequences
@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a sequence. Sensor data is read from disk only when asked for.

    ``T_world_from_imu`` is None when the sequence has no oxts; ``gt`` is empty when it has no
    labels (DontCare rows included when present).
    """

    sequence: Sequence
    index: int
    gt: BoxesCam
    detections: BoxesCam
    T_world_from_imu: np.ndarray | None

    def points_velo(self) -> np.ndarray | None:
        """(N, 4) float32 LIDAR scan, or None when the sequence has none."""
        path = self.sequence.velodyne_path(self.index)
        return load_velodyne(path) if path is not None and path.is_file() else None

    def image(self) -> np.ndarray | None:
        """(375, 1242, 3) uint8 RGB image_02, or None when the sequence has none."""
        path = self.sequence.image_path(self.index)
        return load_image(path) if path is not None and path.is_file() else None

    @property
    def T_world_from_cam(self) -> np.ndarray | None:
        if self.T_world_from_imu is None:
            return None
        return self.T_world_from_imu @ self.sequence.calib.T_imu_from_cam


class _FrameIndex:
    """Rows of a frame-sorted BoxesCam by frame, in O(log N) per lookup."""

    def __init__(self, boxes: BoxesCam):
        order = np.argsort(boxes.frame, kind="stable")
        self.boxes = boxes[order]

    def __call__(self, frame: int) -> BoxesCam:
        lo, hi = np.searchsorted(self.boxes.frame, [frame, frame + 1])
        return self.boxes[lo:hi]


class Sequence:
    """A KITTI tracking sequence with lazy per-frame access.

    Text tables (labels, detections, oxts: a few hundred kB) are read when first used; LIDAR scans
    and images are read per frame, so a 1000-frame sequence is never in memory whole.

    Args:
        root: dataset root holding ``training/`` (or ``testing/``).
        name: sequence name, e.g. ``"0000"``.
        detections: one detection file (or a folder holding ``{name}.txt``), optional.
        split: ``training`` or ``testing``.
    """

    def __init__(self, root: str | Path, name: str, detections: str | Path | None = None,
                 split: str = "training"):
        self.root = Path(root)
        self.name = name
        self.split_dir = self.root / split
        if detections is not None:
            detections = Path(detections)
            if detections.is_dir():
                detections = detections / f"{name}.txt"
        self.detections_path = detections
        self.calib: Calib = load_calib(self.split_dir / "calib" / f"{name}.txt")

    # paths
    @property
    def label_path(self) -> Path:
        return self.split_dir / "label_02" / f"{self.name}.txt"

    @property
    def oxts_path(self) -> Path:
        return self.split_dir / "oxts" / f"{self.name}.txt"

    def velodyne_path(self, frame: int) -> Path | None:
        return self.split_dir / "velodyne" / self.name / f"{frame:06d}.bin"

    def image_path(self, frame: int) -> Path | None:
        return self.split_dir / "image_02" / self.name / f"{frame:06d}.png"

    @functools.cached_property
    def sensors(self) -> dict[str, bool]:
        """Which modalities this sequence has on disk."""
        return {
            "labels": self.label_path.is_file(),
            "detections": self.detections_path is not None and self.detections_path.is_file(),
            "oxts": self.oxts_path.is_file(),
            "velodyne": (self.split_dir / "velodyne" / self.name).is_dir(),
            "image_02": (self.split_dir / "image_02" / self.name).is_dir(),
        }

    # tables
    @functools.cached_property
    def gt(self) -> BoxesCam:
        """All label rows (DontCare included), frame-sorted; empty without labels."""
        if not self.label_path.is_file():
            return BoxesCam.empty()
        return self._gt_index.boxes

    @functools.cached_property
    def _gt_index(self) -> _FrameIndex:
        boxes = load_tracking_file(self.label_path) if self.label_path.is_file() \
            else BoxesCam.empty()
        return _FrameIndex(boxes)

    @functools.cached_property
    def detections(self) -> BoxesCam:
        return self._det_index.boxes

    @functools.cached_property
    def _det_index(self) -> _FrameIndex:
        if self.detections_path is None:
            return _FrameIndex(BoxesCam.empty())
        return _FrameIndex(load_detections(self.detections_path))

    @functools.cached_property
    def poses(self) -> np.ndarray | None:
        """(F, 4, 4) ``T_world_from_imu`` from oxts, or None without oxts."""
        return oxts_to_poses(load_oxts(self.oxts_path)) if self.oxts_path.is_file() else None

    @functools.cached_property
    def num_frames(self) -> int:
        """Frame count: the oxts length, else the image / scan count, else one past the last
        labelled or detected frame (on the KITTI train split this equals the devkit's seqmap,
        :data:`KITTI_TRAIN_FRAMES`)."""
        if self.poses is not None:
            return len(self.poses)
        for modality in ("image_02", "velodyne"):
            folder = self.split_dir / modality / self.name
            if folder.is_dir():
                return len(list(folder.iterdir()))
        last = [int(b.frame.max()) for b in (self.gt, self.detections) if len(b)]
        return max(last) + 1 if last else 0

    def frame(self, index: int) -> Frame:
        if not 0 <= index < self.num_frames:
            raise DataError(f"sequence {self.name}: frame {index} out of range "
                            f"[0, {self.num_frames})")
        pose = self.poses[index] if self.poses is not None else None
        return Frame(self, index, self._gt_index(index), self._det_index(index), pose)

    def __len__(self) -> int:
        return self.num_frames

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            yield self.frame(i)


def list_sequences(root: str | Path, split: str = "training") -> list[str]:
    """Sequence names that have a calib file (sorted)."""
    folder = Path(root) / split / "calib"
    return sorted(p.stem for p in folder.glob("*.txt"))


def objects(boxes: BoxesCam) -> BoxesCam:
    """The rows that are not DontCare."""
    return boxes[boxes.cls != DONTCARE]
