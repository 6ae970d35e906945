"""One data model for 3D boxes: N boxes as parallel arrays, in KITTI rectified camera coordinates.

Camera frame (KITTI ``cam2`` rectified): x right, y down, z forward, metres. A box is given by its
bottom centre ``xyz_cam_m`` (the centre of the face touching the ground), its size ``hwl_m``
(height along -y, width along z before rotation, length along x before rotation) and its heading
``rotation_y_rad`` (rotation about the camera y axis; 0 = facing along +x). This is the layout of
KITTI labels, detections and results, so nothing is converted on the way in or out.

DontCare rows (``cls == "DontCare"``) carry only a 2D image box; their 3D fields are KITTI's
placeholders (-1 sizes, -1000 location) and are never used in 3D computations.

Detections must also lie in a plausible physical range (:func:`check_detection_limits`, limits
below): a row beyond it is a unit or format error (millimetres, a corrupted line), and one such
row would otherwise dominate every cost of its window. The limits are far beyond any real
detection (PointRCNN on the KITTI train split: |x| < 42 m, z < 73 m, sizes < 7.4 m, scores in
[-0.85, 16.4], |rotation_y| < 3.91 rad, image boxes inside the 1242 x 375 image).
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, fields

import numpy as np

from tracker.classes import DONTCARE

#: Plausible range of a detection (README, "Input limits").
MAX_ABS_XZ_M = 500.0            # |x|, |z| of the bottom centre (LIDAR range is ~120 m)
MAX_ABS_Y_M = 100.0             # |y| (height below the camera)
MAX_SIZE_M = 30.0               # h, w, l (the longest road vehicles are ~25 m)
MAX_ABS_SCORE = 1e4             # detector score / logit
MAX_ABS_ROTATION_RAD = 2 * np.pi    # |rotation_y|, |alpha| (degrees would exceed it)
MAX_ABS_PIXEL = 1e5             # 2D image box coordinates (the image is 1242 x 375)


class BoxesError(ValueError):
    """Invalid box arrays (wrong shape, NaN, non-positive size).

    ``field`` names the offending field and ``row`` the first bad row (None when the error is
    not about one row), so readers can point at the file line without parsing the message.
    """

    def __init__(self, message: str, field: str | None = None, row: int | None = None):
        super().__init__(message)
        self.field = field
        self.row = row


@dataclass(frozen=True, eq=False)
class BoxesCam:
    """N boxes in KITTI rectified camera coordinates, as parallel arrays (row i = box i).

    Attributes (N = number of boxes):
        frame:          (N,) int64, frame index within the sequence.
        track_id:       (N,) int64, track id; -1 when unknown (detections, DontCare).
        cls:            (N,) str, KITTI class name (``Car``, ``Pedestrian``, ``DontCare`` ...).
        truncation:     (N,) float64, fraction of the object outside the image, in [0, 1]
                        (tracking labels use 0/1/2 levels); -1 when unknown.
        occlusion:      (N,) int64, 0 fully visible, 1 partly, 2 largely occluded, 3 unknown;
                        -1 when unknown.
        alpha_rad:      (N,) float64, observation angle, [-pi, pi]; -10 when unknown.
        box2d_px:       (N, 4) float64, image box x1, y1, x2, y2 in image_02 pixels.
        hwl_m:          (N, 3) float64, height, width, length in metres.
        xyz_cam_m:      (N, 3) float64, bottom centre in the rectified camera frame, metres.
        rotation_y_rad: (N,) float64, heading about the camera y axis.
        score:          (N,) float64, detector / track confidence; -1 when absent (labels).

    Built with :meth:`create`, which validates shapes, NaN and sizes. Immutable: selection and
    edits return new objects.
    """

    frame: np.ndarray
    track_id: np.ndarray
    cls: np.ndarray
    truncation: np.ndarray
    occlusion: np.ndarray
    alpha_rad: np.ndarray
    box2d_px: np.ndarray
    hwl_m: np.ndarray
    xyz_cam_m: np.ndarray
    rotation_y_rad: np.ndarray
    score: np.ndarray

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(
        cls,
        *,
        xyz_cam_m: np.ndarray | SequenceABC,
        hwl_m: np.ndarray | SequenceABC,
        rotation_y_rad: np.ndarray | SequenceABC,
        frame: np.ndarray | SequenceABC | int = 0,
        track_id: np.ndarray | SequenceABC | int = -1,
        cls_name: np.ndarray | SequenceABC | str = "Car",
        truncation: np.ndarray | SequenceABC | float = -1.0,
        occlusion: np.ndarray | SequenceABC | int = -1,
        alpha_rad: np.ndarray | SequenceABC | float = -10.0,
        box2d_px: np.ndarray | SequenceABC | None = None,
        score: np.ndarray | SequenceABC | float = -1.0,
    ) -> BoxesCam:
        """Build and validate boxes; scalars broadcast to N rows. ``box2d_px=None`` means zeros."""
        xyz = np.asarray(xyz_cam_m, dtype=np.float64).reshape(-1, 3)
        n = len(xyz)

        def column(value, dtype) -> np.ndarray:
            arr = np.asarray(value, dtype=dtype)
            if arr.ndim == 0:
                # np.full with dtype str_ would keep one character: give strings a width.
                return np.full(n, arr, dtype="<U16" if dtype is np.str_ else dtype)
            return arr.reshape(-1)

        box2d = np.zeros((n, 4)) if box2d_px is None else np.asarray(box2d_px, np.float64)
        boxes = cls(
            frame=column(frame, np.int64),
            track_id=column(track_id, np.int64),
            cls=column(cls_name, np.str_).astype("<U16"),
            truncation=column(truncation, np.float64),
            occlusion=column(occlusion, np.int64),
            alpha_rad=column(alpha_rad, np.float64),
            box2d_px=box2d.reshape(-1, 4),
            hwl_m=np.asarray(hwl_m, dtype=np.float64).reshape(-1, 3),
            xyz_cam_m=xyz,
            rotation_y_rad=column(rotation_y_rad, np.float64),
            score=column(score, np.float64),
        )
        boxes.validate()
        return boxes

    @classmethod
    def empty(cls) -> BoxesCam:
        return cls.create(xyz_cam_m=np.zeros((0, 3)), hwl_m=np.zeros((0, 3)), rotation_y_rad=[])

    @classmethod
    def concatenate(cls, parts: SequenceABC[BoxesCam], order: np.ndarray | None = None
                    ) -> BoxesCam:
        """The rows of ``parts`` one after the other; with ``order`` (indices into that
        concatenation), in that order, gathered one column at a time, so the unordered
        concatenation is never held whole beside the ordered one (a sequence's tracks are
        a few hundred MB)."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        columns = {}
        for f in fields(cls):
            column = np.concatenate([getattr(p, f.name) for p in parts])
            columns[f.name] = column if order is None else column[order]
            del column
        return cls(**columns)

    def validate(self) -> None:
        """Raise :class:`BoxesError` on inconsistent shapes, NaN or non-positive sizes."""
        n = len(self.xyz_cam_m)
        for f in fields(self):
            arr = getattr(self, f.name)
            if len(arr) != n:
                raise BoxesError(f"field {f.name!r} has {len(arr)} rows, expected {n}", f.name)
        for name, width in (("box2d_px", 4), ("hwl_m", 3), ("xyz_cam_m", 3)):
            if getattr(self, name).shape != (n, width):
                raise BoxesError(f"field {name!r} must have shape ({n}, {width})", name)
        real = self.cls != DONTCARE
        for name in ("xyz_cam_m", "hwl_m", "rotation_y_rad", "box2d_px", "score"):
            values = getattr(self, name).reshape(n, -1 if n else 1)
            bad = ~np.isfinite(values).all(axis=1)
            if name != "box2d_px" and name != "score":
                bad &= real
            if bad.any():
                row = int(np.argmax(bad))
                raise BoxesError(f"field {name!r} is NaN or infinite in row {row}", name, row)
        bad = real & ~(self.hwl_m > 0).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise BoxesError(f"field 'hwl_m' must be positive, row {i} has "
                             f"{self.hwl_m[i].tolist()}", "hwl_m", i)

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self.xyz_cam_m)

    def __getitem__(self, index) -> BoxesCam:
        """Rows selected by a boolean mask, an index array or a slice (always a BoxesCam)."""
        if isinstance(index, (int, np.integer)):
            index = [index]
        return BoxesCam(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def replace(self, **changes) -> BoxesCam:
        """A copy with some fields replaced (validated)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        boxes = BoxesCam(**values)
        boxes.validate()
        return boxes

    def in_frame(self, frame: int) -> BoxesCam:
        return self[self.frame == frame]

    def is_class(self, name: str) -> np.ndarray:
        """(N,) bool: the rows of class ``name``, compared case-insensitively (the few
        distinct names are compared, not every row: ``np.char.lower`` is slow per row)."""
        if len(self) == 0:
            return np.zeros(0, bool)
        names, index = np.unique(self.cls.astype(str), return_inverse=True)
        wanted = np.array([n.lower() == name.lower() for n in names.tolist()], bool)
        return wanted[index.reshape(-1)]

    def class_counts(self) -> dict[str, int]:
        """Rows per KITTI class (``{"Car": 812, "Pedestrian": 3}``), most first; one comparison
        per class of the table, no sorted copy of a million class names."""
        from tracker.classes import KITTI_CLASSES

        counts = [(name, int(np.count_nonzero(self.cls == name))) for name in KITTI_CLASSES]
        return dict(sorted(((k, n) for k, n in counts if n), key=lambda item: -item[1]))

    def of_class(self, name: str) -> BoxesCam:
        """The rows of class ``name`` (case-insensitive, :meth:`is_class`)."""
        return self[self.is_class(name)]

    @property
    def is_dontcare(self) -> np.ndarray:
        return self.cls == DONTCARE

    @property
    def centre_cam_m(self) -> np.ndarray:
        """(N, 3) geometric centre (the bottom centre raised by h/2, i.e. y - h/2)."""
        centre = self.xyz_cam_m.copy()
        centre[:, 1] -= self.hwl_m[:, 0] / 2
        return centre

    @property
    def volume_m3(self) -> np.ndarray:
        return np.prod(self.hwl_m, axis=1)

    @property
    def distance_m(self) -> np.ndarray:
        """(N,) ground-plane distance from the camera, sqrt(x^2 + z^2)."""
        return np.hypot(self.xyz_cam_m[:, 0], self.xyz_cam_m[:, 2])

    @property
    def height_px(self) -> np.ndarray:
        return self.box2d_px[:, 3] - self.box2d_px[:, 1]


def check_detection_limits(boxes: BoxesCam) -> None:
    """Raise :class:`BoxesError` (field, first bad row) if a non-DontCare row lies outside the
    plausible range of a detection: ``|x|, |z| <= MAX_ABS_XZ_M``, ``|y| <= MAX_ABS_Y_M``, sizes
    ``<= MAX_SIZE_M``, ``|score| <= MAX_ABS_SCORE``, ``|rotation_y|, |alpha| <=
    MAX_ABS_ROTATION_RAD`` (alpha -10 = unknown is allowed), image box ``|px| <= MAX_ABS_PIXEL``.
    """
    real = boxes.cls != DONTCARE
    xyz = boxes.xyz_cam_m
    alpha = boxes.alpha_rad
    checks = (
        ("xyz_cam_m", np.maximum(np.abs(xyz[:, 0]), np.abs(xyz[:, 2])) > MAX_ABS_XZ_M,
         f"|x| and |z| must be <= {MAX_ABS_XZ_M:g} m"),
        ("xyz_cam_m", np.abs(xyz[:, 1]) > MAX_ABS_Y_M, f"|y| must be <= {MAX_ABS_Y_M:g} m"),
        ("hwl_m", (boxes.hwl_m > MAX_SIZE_M).any(axis=1),
         f"sizes must be <= {MAX_SIZE_M:g} m"),
        ("score", np.abs(boxes.score) > MAX_ABS_SCORE,
         f"|score| must be <= {MAX_ABS_SCORE:g}"),
        ("rotation_y_rad", np.abs(boxes.rotation_y_rad) > MAX_ABS_ROTATION_RAD,
         f"|rotation_y| must be <= {MAX_ABS_ROTATION_RAD:.4f} rad (2 pi)"),
        ("alpha_rad", (np.abs(alpha) > MAX_ABS_ROTATION_RAD) & (alpha != -10.0),
         f"|alpha| must be <= {MAX_ABS_ROTATION_RAD:.4f} rad (or -10, unknown)"),
        ("box2d_px", (np.abs(boxes.box2d_px) > MAX_ABS_PIXEL).any(axis=1),
         f"image box coordinates must be within +-{MAX_ABS_PIXEL:g} px"),
    )
    for field, bad, rule in checks:
        bad = bad & real
        if bad.any():
            row = int(np.argmax(bad))
            value = getattr(boxes, field)[row]
            shown = np.round(value, 6).tolist() if np.ndim(value) else float(value)
            raise BoxesError(f"outside the plausible range of a detection: {rule}, got "
                             f"{shown}", field, row)
