"""KITTI tracking file formats: labels, results, detections, velodyne scans and images.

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
format above (18 fields: a tracking file without the score column is not a detection file).

Reading is strict, and every error names the file, the line and the field: integer fields
(frame, track id, occlusion, type id) must be integers in :data:`INT_FIELD_RANGES`, every other
number finite, class names known (any case); detections must carry a score and lie inside the
plausible range of :func:`tracker.boxes.check_detection_limits`. Files are read through
:mod:`tracker.tables` (typed columns; UTF-8 text in chunks, :mod:`tracker.textfile`).

Repeated rows are refused, naming the line of the repeat and of the first occurrence:

- a label or result file holds one row per (frame, track id, class): a track is one object,
  seen once per frame. A second row of the same track in a frame (a line pasted twice, two
  objects given one id) would let the devkit match it as a second object (the devkit itself
  refuses such results); the labels of the KITTI train split have none. The class is part of
  the key because the devkit evaluates each class on its own: a submission that joins the
  results of per-class trackers may reuse an id across classes. DontCare rows (track id -1)
  may repeat.
- a detection file lists each detection once: a row equal to an earlier one in every field
  (frame, class, boxes, score) is an error, not dropped. Two detections of one object with
  the same score cannot be told apart by any tracker: the duplicate becomes a false positive
  or a second track (MOTA -171 % on the train split with every row doubled). Exact repeats
  do not come from a detector (its near-duplicates differ in the box or the score) but from
  a file written twice or a bad merge, after which the rest of the file is suspect too, so
  the file is refused rather than silently repaired. The PointRCNN files of the train split
  have none.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam, BoxesError, check_detection_limits
from tracker.classes import CLASS_BY_LOWER, KITTI_CLASSES, POINTRCNN_TYPE_IDS
from tracker.errors import DataError
from tracker.tables import Table, parse_int, read_table
from tracker.textfile import iter_lines

TRACKING_FIELDS = ("frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1",
                   "x2", "y2", "h", "w", "l", "x", "y", "z", "rotation_y", "score")
OBJECT_FIELDS = ("frame", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h",
                 "w", "l", "x", "y", "z", "rotation_y", "score")
POINTRCNN_FIELDS = ("frame", "type_id", "x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y",
                    "z", "rotation_y", "alpha")

#: Largest frame index any reader accepts (a day at 10 Hz is 864,000 frames). A sequence's own
#: frame count (:attr:`tracker.sequence.Sequence.num_frames`) is the tighter bound where known.
MAX_FRAME = 1_000_000
#: Integer fields: inclusive range of each. They are read as integers (``7``, or an integral
#: decimal such as ``7.0``); ``2.7``, ``1e308`` and ids beyond int64 are errors, never truncated.
INT_FIELD_RANGES: dict[str, tuple[int, int]] = {
    "frame": (0, MAX_FRAME),
    "track_id": (-1, 2**63 - 1),
    "occluded": (-1, 3),
    "type_id": (-2**63, 2**63 - 1),          # then checked against the known ids
}
_OPTIONAL_SCORE = "-1"      # a tracking line without the 18th field has score -1 (the devkit's)


# ----------------------------------------------------------------------------------- parsing
def _read_table(path: Path, names: tuple[str, ...], counts: tuple[int, ...], sep: str | None,
                what: str, max_frame: int | None = None, frames_source: str = "") -> Table:
    """:func:`tracker.tables.read_table` with KITTI's typing: fields named in
    :data:`INT_FIELD_RANGES` are strict integers, ``type`` a KITTI class (any case), every
    other field a finite float; a missing trailing score is -1 (the devkit's). ``max_frame``:
    the sequence's last frame when known (``frames_source`` says where it came from), a tighter
    bound of the frame field than :data:`MAX_FRAME`."""
    bounds = {} if max_frame is None else {
        "frame": (max_frame, f"is outside the sequence (frames 0..{max_frame}, "
                             f"{frames_source or 'its frame count'})")}
    return read_table(path, names, counts, sep, what, INT_FIELD_RANGES, {"type": _parse_classes},
                      bounds, _OPTIONAL_SCORE)


def _parse_classes(path: Path, line: np.ndarray, texts: list[str]) -> np.ndarray:
    """(N,) KITTI class names of a ``type`` column (any case in the file); DataError naming the
    line of an unknown one. The few distinct spellings are looked up, not every row."""
    raw, index = np.unique(np.asarray(texts, dtype=str), return_inverse=True)
    names = []
    for r, text in enumerate(raw.tolist()):
        name = CLASS_BY_LOWER.get(text.lower())
        if name is None:
            row = int(np.argmax(index.reshape(-1) == r))
            raise DataError(f"{path}:{line[row]}: field type: unknown class {text!r} "
                            f"(known: {', '.join(KITTI_CLASSES)})")
        names.append(name)
    return np.array(names, dtype="<U16")[index.reshape(-1)] if names else np.zeros(0, "<U16")


def _build(table: Table, detections: bool = False, **columns) -> BoxesCam:
    """A BoxesCam, re-raising validation errors (and, for ``detections``, the plausible-range
    check :func:`tracker.boxes.check_detection_limits`) with the file and line."""
    try:
        boxes = BoxesCam.create(**columns)
        if detections:
            check_detection_limits(boxes)
    except BoxesError as exc:
        if exc.row is not None:
            raise DataError(f"{table.where(exc.row)}: field {exc.field}: {exc}") from None
        raise DataError(f"{table.path}: {exc}") from None
    return boxes


def _boxes_columns(c: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return dict(box2d_px=np.stack([c["x1"], c["y1"], c["x2"], c["y2"]], axis=1),
                hwl_m=np.stack([c["h"], c["w"], c["l"]], axis=1),
                xyz_cam_m=np.stack([c["x"], c["y"], c["z"]], axis=1),
                rotation_y_rad=c["rotation_y"], alpha_rad=c["alpha"], score=c["score"])


def _tracking_table(path: Path, what: str, max_frame: int | None = None,
                    frames_source: str = "") -> Table:
    return _read_table(path, TRACKING_FIELDS, (17, 18), None, what, max_frame, frames_source)


def _tracking_boxes(table: Table, detections: bool = False) -> BoxesCam:
    c = table.columns
    return _build(table, detections, frame=c["frame"], track_id=c["track_id"],
                  cls_name=c["type"], truncation=c["truncated"], occlusion=c["occluded"],
                  **_boxes_columns(c))


def load_tracking_file(path: str | Path, max_frame: int | None = None,
                       frames_source: str = "") -> BoxesCam:
    """Read a tracking label or result file (17 fields, or 18 with a score), DontCare included.

    The rows keep the file's order (the devkit's matching depends on it). ``max_frame``: the
    last frame of the sequence, when known; a row beyond it is an error (``frames_source`` says
    where the bound came from, for the message). Raises :class:`DataError` naming the file, line
    and field on malformed input, and for a second row of one track in one frame (module
    docstring).
    """
    path = Path(path)
    table = _tracking_table(path, "tracking file", max_frame, frames_source)
    _check_one_row_per_track(table)
    return _tracking_boxes(table)


def _check_one_row_per_track(table: Table) -> None:
    """DataError at the first line (in file order) that repeats the (frame, track id, class)
    of an earlier line; track id -1 (DontCare) may repeat."""
    c = table.columns
    rows = np.flatnonzero(c["track_id"] >= 0)
    if len(rows) < 2:
        return
    frame, track, cls = c["frame"][rows], c["track_id"][rows], _class_codes(c["type"][rows])
    order = np.lexsort((rows, cls, track, frame))
    same = ((np.diff(frame[order]) == 0) & (np.diff(track[order]) == 0)
            & (np.diff(cls[order]) == 0))
    if not same.any():
        return
    # The repeat that comes first in the file, and the first row of its (frame, id, class).
    at = int(order[np.flatnonzero(same) + 1].min())
    key = (frame == frame[at]) & (track == track[at]) & (cls == cls[at])
    repeat, first = int(rows[at]), int(rows[np.flatnonzero(key)[0]])
    raise DataError(f"{table.where(repeat)}: track {int(c['track_id'][repeat])} "
                    f"({c['type'][repeat]}) is already in frame {int(c['frame'][repeat])} (line "
                    f"{int(table.line[first])}); a label or result file has one row per track "
                    f"and frame")


def _class_codes(names: np.ndarray) -> np.ndarray:
    """(N,) int64 index of each KITTI class name (canonical spelling) in the sorted table."""
    return np.searchsorted(np.array(sorted(KITTI_CLASSES)), names).astype(np.int64)


def _check_no_repeated_rows(table: Table) -> None:
    """DataError at the first line (in file order) equal in every field to an earlier line.

    Vectorised: a 64-bit hash of each row's values, the rows sorted by it, and neighbours with
    equal hashes compared field by field (a hash collision is never taken for a repeat).
    """
    n = len(table.line)
    if n < 2:
        return
    columns = []
    for name, values in table.columns.items():
        if name == "type":
            values = _class_codes(values)
        columns.append(np.ascontiguousarray(values).view(np.uint64) if values.dtype.itemsize
                       == 8 else values.astype(np.uint64))
    h = np.full(n, 0xCBF29CE484222325, np.uint64)
    for bits in columns:
        h ^= bits
        h *= np.uint64(0x100000001B3)
        h ^= h >> np.uint64(29)
    order = np.argsort(h, kind="stable")
    candidate = np.flatnonzero(h[order][1:] == h[order][:-1])
    if len(candidate) == 0:
        return
    a, b = order[candidate], order[candidate + 1]
    equal = np.ones(len(candidate), bool)
    for bits in columns:
        equal &= bits[a] == bits[b]
    if not equal.any():
        return
    first, repeat = np.minimum(a, b)[equal], np.maximum(a, b)[equal]
    k = int(np.argmin(repeat))
    raise DataError(f"{table.where(int(repeat[k]))}: the same detection as line "
                    f"{int(table.line[first[k]])} (every field repeated: was the file written "
                    f"twice?); a detection file lists each detection once")


_LINE_FORMAT = ("%d %d %s %s %d %.6f %.6f %.6f %.6f %.6f %.6f %.6f %.6f %.6f %.6f %.6f %.6f")
#: Rows converted to text at a time by :func:`write_tracking_file`.
WRITE_CHUNK_ROWS = 1 << 14


def write_tracking_file(path: str | Path, boxes: BoxesCam, *, with_score: bool = True) -> None:
    """Write boxes as tracking labels (``with_score=False``) or devkit results (with score).

    Rows are written sorted by frame (stable), with single spaces, as the devkit expects. One
    printf-style template over whole columns (``.tolist()`` converts each column at once):
    five times faster than formatting field by field, the same bytes. The columns are
    converted :data:`WRITE_CHUNK_ROWS` rows at a time: as Python objects a million rows take
    about 600 MB (17 lists of a million floats), a chunk a few MB.
    """
    order = np.argsort(boxes.frame, kind="stable")
    template = _LINE_FORMAT + (" %.6f" if with_score else "") + "\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as out:
        for start in range(0, len(order), WRITE_CHUNK_ROWS):
            rows = order[start:start + WRITE_CHUNK_ROWS]
            columns = [boxes.frame[rows].tolist(), boxes.track_id[rows].tolist(),
                       boxes.cls[rows].tolist(),
                       [format(t, "g") for t in boxes.truncation[rows].tolist()],
                       boxes.occlusion[rows].tolist(), boxes.alpha_rad[rows].tolist(),
                       *boxes.box2d_px[rows].T.tolist(), *boxes.hwl_m[rows].T.tolist(),
                       *boxes.xyz_cam_m[rows].T.tolist(), boxes.rotation_y_rad[rows].tolist()]
            if with_score:
                columns.append(boxes.score[rows].tolist())
            out.write("".join(template % row for row in zip(*columns, strict=True)))


def write_results(path: str | Path, tracks: BoxesCam) -> None:
    """Write tracks in the KITTI tracking result format read by the official devkit."""
    write_tracking_file(path, tracks.replace(truncation=np.full(len(tracks), -1.0),
                                             occlusion=np.full(len(tracks), -1)),
                        with_score=True)


# -------------------------------------------------------------------------------- detections
DETECTION_FORMATS = {
    "pointrcnn": "PointRCNN / AB3DMOT comma format (15 fields)",
    "object": "KITTI object format with a leading frame (17 fields, the last the score)",
    "tracking": "KITTI tracking format (18 fields, the last the score)",
}


def detection_format(path: str | Path) -> str | None:
    """The format of a detection file, guessed from its first non-blank line (None: empty)."""
    for _, text in iter_lines(path, "detection file", chunk_lines=64):
        if not text.strip():
            continue
        if "," in text:
            return "pointrcnn"
        fields = text.split()
        return "object" if len(fields) > 1 and fields[1].lower() in CLASS_BY_LOWER \
            else "tracking"
    return None


def load_detections(path: str | Path, max_frame: int | None = None,
                    frames_source: str = "") -> BoxesCam:
    """Read one sequence's detections, auto-detecting the format (see the module docstring).

    Every row needs a score (a file without the score column, e.g. a label file, is an error
    naming the format it was read as) and must lie in the plausible range of
    :func:`tracker.boxes.check_detection_limits`; a row that repeats an earlier one in every
    field is an error (module docstring); ``max_frame`` as in :func:`load_tracking_file`.
    Returns boxes with ``track_id == -1`` and the detector score;
    DontCare rows dropped; sorted by frame (stable).
    """
    path = Path(path)
    fmt = detection_format(path)
    if fmt is None:
        return BoxesCam.empty()
    if fmt == "pointrcnn":
        table = _read_table(path, POINTRCNN_FIELDS, (15,), ",", "detection file", max_frame,
                            frames_source)
        c = table.columns
        ids = np.array(sorted(POINTRCNN_TYPE_IDS))
        unknown = ~np.isin(c["type_id"], ids)
        if unknown.any():
            r = int(np.argmax(unknown))
            raise DataError(f"{table.where(r)}: field type_id: unknown class id "
                            f"{int(c['type_id'][r])} (1 Pedestrian, 2 Car, 3 Cyclist)")
        _check_no_repeated_rows(table)
        names = np.array([POINTRCNN_TYPE_IDS[i] for i in ids.tolist()], dtype="<U16")
        cls_col = names[np.searchsorted(ids, c["type_id"])]
        boxes = _build(table, True, frame=c["frame"], cls_name=cls_col, **_boxes_columns(c))
    else:
        table = (_read_table(path, OBJECT_FIELDS, (16, 17), None, "detection file", max_frame,
                             frames_source)
                 if fmt == "object" else
                 _tracking_table(path, "detection file", max_frame, frames_source))
        full = len(OBJECT_FIELDS) if fmt == "object" else len(TRACKING_FIELDS)
        short = table.n_fields < full
        if short.any():
            r = int(np.argmax(short))
            raise DataError(f"{table.where(r)}: no score column: read as "
                            f"{DETECTION_FORMATS[fmt]}, got {int(table.n_fields[r])} fields; "
                            f"detections need a score (is this a label folder?)")
        _check_no_repeated_rows(table)
        if fmt == "object":
            c = table.columns
            boxes = _build(table, True, frame=c["frame"], cls_name=c["type"],
                           truncation=c["truncated"], occlusion=c["occluded"],
                           **_boxes_columns(c))
        else:
            boxes = _tracking_boxes(table, detections=True)
            boxes = boxes.replace(track_id=np.full(len(boxes), -1, np.int64))
    # Copies only where rows change (a million detections are 200 MB a copy).
    dontcare = boxes.is_dontcare
    if dontcare.any():
        boxes = boxes[~dontcare]
    if np.any(boxes.frame[1:] < boxes.frame[:-1]):
        boxes = boxes[np.argsort(boxes.frame, kind="stable")]
    return boxes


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


# ----------------------------------------------------------------------------------- seqmap
def load_seqmap(path: str | Path) -> dict[str, int]:
    """Frame counts N per sequence from a devkit seqmap (``NAME empty FIRST LAST`` per line).

    The devkit evaluates frames FIRST..LAST (``LAST - FIRST + 1``, one more than the sequence
    has: its extra empty frame), so N = LAST - FIRST. DataError naming the file and line for a
    malformed line or a repeated name.
    """
    path = Path(path)
    frames: dict[str, int] = {}
    for line_no, text in iter_lines(path, "seqmap"):
        fields = text.split()
        if not fields:
            continue
        if len(fields) != 4:
            raise DataError(f"{path}:{line_no}: expected 4 fields (name empty first last), "
                            f"got {len(fields)}")
        first = parse_int(path, line_no, fields[2], "first", 0, MAX_FRAME)
        last = parse_int(path, line_no, fields[3], "last", 0, MAX_FRAME)
        if last < first or fields[0] in frames:
            problem = "last < first" if last < first else f"sequence {fields[0]} repeated"
            raise DataError(f"{path}:{line_no}: {problem}")
        frames[fields[0]] = last - first
    return frames


def write_seqmap(path: str | Path, frames: dict[str, int]) -> None:
    """Write a devkit seqmap: ``NAME empty 000000 NNNNNN`` (N = frame count) per sequence."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{name} empty 000000 {n:06d}\n" for name, n in frames.items()))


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
