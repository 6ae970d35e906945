"""A KITTI tracking sequence with lazy per-frame access (labels, detections, poses, sensors).

Text tables (labels, detections, oxts: a few hundred kB) are read once when first used; LIDAR
scans and images are read per frame, so a 1000-frame sequence is never in memory whole. File
formats live in :mod:`tracker.kitti`.

The frame count N comes from the data's frame table, never from the largest index a label file
happens to hold (:attr:`Sequence.frame_count`), in this order: a seqmap
(``ROOT/SPLIT/seqmap.txt``, the devkit's format; the simulated world writes one), the oxts file
(one packet per frame), the devkit's frame counts for the KITTI train sequences
(:data:`KITTI_TRAIN_FRAMES`; after the oxts, because the simulated world reuses the names 0000,
0001, ... with other lengths and always has oxts), the ``image_02`` / ``velodyne`` frame files
(``NNNNNN.png`` / ``.bin`` numbered 0..N-1; other files are ignored), and last the detections
(one past the last detected frame). Label and detection rows outside frames 0..N-1 are errors
naming the file and line. Tracking never reads the labels.

Sequence names are checked when a Sequence is made (:func:`check_sequence_name`): four digits,
or a name the data holds (a calibration file's stem), so a name cannot reach outside a folder.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.calib import Calib, load_calib
from tracker.classes import DONTCARE, TRACKED_CLASSES
from tracker.errors import DataError
from tracker.kitti import (
    load_detections,
    load_image,
    load_seqmap,
    load_tracking_file,
    load_velodyne,
)
from tracker.oxts import load_oxts, oxts_to_poses

#: Frame counts of the KITTI tracking training sequences (the devkit's seqmap).
KITTI_TRAIN_FRAMES = {
    "0000": 154, "0001": 447, "0002": 233, "0003": 144, "0004": 314, "0005": 297, "0006": 270,
    "0007": 800, "0008": 390, "0009": 803, "0010": 294, "0011": 373, "0012": 78, "0013": 340,
    "0014": 106, "0015": 376, "0016": 209, "0017": 145, "0018": 339, "0019": 1059, "0020": 837,
}
SEQMAP_NAME = "seqmap.txt"
#: A sequence name: four digits (KITTI's), or any name of this form that the data holds.
KITTI_NAME = re.compile(r"\d{4}")
DATA_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_FRAME_FILE = {"image_02": re.compile(r"\d{6}\.png"), "velodyne": re.compile(r"\d{6}\.bin")}


def check_sequence_name(name: str, available: Iterable[str] | None = None,
                        hint: Iterable[str] | None = None) -> str:
    """``name`` if it is a valid sequence name, else DataError.

    Valid: four digits, or one of ``available`` (the data's sequences, :func:`list_sequences`)
    made of letters, digits, ``_ . -`` only. So ``../x`` or ``a/b`` never names a sequence.
    The message lists ``hint`` (default ``available``): the sequences that have what the
    command needs (labels, detections), so the names it suggests work.
    """
    if not isinstance(name, str) or not name:
        raise DataError(f"sequence name {name!r}: empty")
    if KITTI_NAME.fullmatch(name):
        return name
    if available is not None and name in set(available) and DATA_NAME.fullmatch(name):
        return name
    shown = shown_names(hint if hint is not None else available or [])
    raise DataError(f"sequence name {name!r}: not a sequence of the data (four digits, e.g. "
                    f"0000, or a name the data holds){'; try ' + shown if shown else ''}")


def shown_names(names: Iterable[str], limit: int = 12) -> str:
    """Sorted names, comma-separated, the first ``limit`` of them ("..." after), for hints."""
    known = sorted(names)
    return ", ".join(known[:limit]) + (" ..." if len(known) > limit else "")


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


class _FrameIndex:
    """Rows of a frame-sorted BoxesCam by frame, in O(log N) per lookup."""

    def __init__(self, boxes: BoxesCam):
        # Detection files are read frame-sorted already: no copy of them then.
        sorted_ = not np.any(boxes.frame[1:] < boxes.frame[:-1])
        self.boxes = boxes if sorted_ else boxes[np.argsort(boxes.frame, kind="stable")]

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
        self.split = split
        self.split_dir = self.root / split
        self.name = check_sequence_name(name, None if KITTI_NAME.fullmatch(str(name))
                                        else list_sequences(root, split))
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
        if not self.label_path.is_file():
            return _FrameIndex(BoxesCam.empty())
        n, source = self.frame_count
        return _FrameIndex(load_tracking_file(self.label_path, max_frame=n - 1,
                                              frames_source=source))

    @functools.cached_property
    def detections(self) -> BoxesCam:
        return self._det_index.boxes

    @functools.cached_property
    def _det_index(self) -> _FrameIndex:
        if self.detections_path is None:
            return _FrameIndex(BoxesCam.empty())
        n, source = self.frame_count       # may itself read the detections (and set this)
        if "_det_index" in self.__dict__:
            return self.__dict__["_det_index"]
        return _FrameIndex(load_detections(self.detections_path, max_frame=n - 1,
                                           frames_source=source))

    @functools.cached_property
    def poses(self) -> np.ndarray | None:
        """(F, 4, 4) ``T_world_from_imu`` from oxts, or None without oxts."""
        return oxts_to_poses(load_oxts(self.oxts_path)) if self.oxts_path.is_file() else None

    @functools.cached_property
    def T_world_from_cam(self) -> np.ndarray | None:
        """(F, 4, 4) rectified camera -> world per frame, or None without oxts."""
        return None if self.poses is None else self.poses @ self.calib.T_imu_from_cam

    @functools.cached_property
    def T_world_from_velo(self) -> np.ndarray | None:
        """(F, 4, 4) velodyne -> world per frame, or None without oxts."""
        return None if self.poses is None else \
            self.poses @ np.linalg.inv(self.calib.T_velo_from_imu)

    @functools.cached_property
    def num_frames(self) -> int:
        """Frame count N (see :attr:`frame_count` and the module docstring)."""
        return self.frame_count[0]

    @functools.cached_property
    def frame_count(self) -> tuple[int, str]:
        """(N, where N came from): the seqmap, the oxts, the KITTI train frame table, the
        image_02 / velodyne frame files or the detections, in that order (module docstring).

        Raises DataError when the seqmap does not list the sequence, when frame files are not
        numbered 0..N-1, or when nothing tells the length (no detections either).
        """
        seqmap = self.split_dir / SEQMAP_NAME
        if seqmap.is_file():
            frames = load_seqmap(seqmap)
            if self.name not in frames:
                raise DataError(f"{seqmap}: does not list sequence {self.name}")
            if self.oxts_path.is_file() and len(self.poses) != frames[self.name]:
                raise DataError(f"{self.oxts_path}: {len(self.poses)} oxts packets, but {seqmap} "
                                f"gives sequence {self.name} {frames[self.name]} frames")
            return frames[self.name], f"from {seqmap}"
        if self.oxts_path.is_file():
            return len(self.poses), f"one oxts packet per frame in {self.oxts_path}"
        if self.split == "training" and self.name in KITTI_TRAIN_FRAMES:
            return KITTI_TRAIN_FRAMES[self.name], "the KITTI train split's frame table"
        for modality in ("image_02", "velodyne"):
            folder = self.split_dir / modality / self.name
            if folder.is_dir():
                return _count_frame_files(folder, _FRAME_FILE[modality]), f"frame files in {folder}"
        if self.detections_path is not None:
            boxes = load_detections(self.detections_path)
            self.__dict__["_det_index"] = _FrameIndex(boxes)
            return int(boxes.frame.max(initial=-1)) + 1, f"the last frame of {self.detections_path}"
        raise DataError(f"sequence {self.name}: its frame count is unknown (no seqmap, oxts, "
                        f"image_02 / velodyne frames or detections): write {seqmap} with a line "
                        f"'{self.name} empty 000000 N' (N frames)")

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


def _count_frame_files(folder: Path, pattern: re.Pattern) -> int:
    """N for frame files named 000000 .. N-1 (other files are ignored); DataError on a gap."""
    indices = sorted(int(p.name[:6]) for p in folder.iterdir() if pattern.fullmatch(p.name))
    if indices and indices[-1] != len(indices) - 1:
        missing = next(i for i, k in enumerate(indices) if i != k)
        raise DataError(f"{folder}: frame files are not numbered 0..{len(indices) - 1} "
                        f"(frame {missing:06d} is missing, the last is {indices[-1]:06d})")
    return len(indices)


def list_sequences(root: str | Path, split: str = "training") -> list[str]:
    """Sequence names that have a calib file (sorted)."""
    folder = Path(root) / split / "calib"
    return sorted(p.stem for p in folder.glob("*.txt"))


def check_data_root(root: str | Path, split: str = "training", option: str = "--data"
                    ) -> list[str]:
    """The sequences of a dataset root (:func:`list_sequences`), or a DataError that says what
    is wrong with ``root``: no such folder (a typo in the path), not a folder, no
    ``SPLIT/calib`` folder (not a KITTI root), or no calibration file in it."""
    root = Path(root)
    if not root.exists():
        raise DataError(f"{option} {root}: no such folder")
    if not root.is_dir():
        raise DataError(f"{option} {root}: not a folder (a dataset root holds {split}/calib, "
                        f"{split}/label_02 ...)")
    calib = root / split / "calib"
    if not calib.is_dir():
        above = f"; did you mean {root.parent}?" if (root / "calib").is_dir() else ""
        raise DataError(f"{option} {root}: not a dataset root (no {split}/calib folder; a root "
                        f"holds {split}/calib, {split}/label_02 ...){above}")
    names = list_sequences(root, split)
    if not names:
        raise DataError(f"{option} {root}: no sequences (no {calib}/*.txt calibration file)")
    return names


def check_dets_dir(dets_dir: str | Path, option: str = "--dets") -> Path:
    """``dets_dir`` as a Path, or a DataError: no such folder, or not a folder."""
    dets_dir = Path(dets_dir)
    if not dets_dir.is_dir():
        raise DataError(f"{option} {dets_dir}: no such folder" if not dets_dir.exists()
                        else f"{option} {dets_dir}: not a folder")
    return dets_dir


def labelled_sequences(root: str | Path, split: str = "training") -> list[str]:
    """Sequence names of the data that have a label file (sorted)."""
    labels = {p.stem for p in (Path(root) / split / "label_02").glob("*.txt")}
    return [name for name in list_sequences(root, split) if name in labels]


def sequences_with_detections(dets_dir: str | Path, available: Iterable[str]) -> list[str]:
    """Names of ``available`` that have a detection file ``dets_dir/NAME.txt`` (sorted)."""
    stems = {p.stem for p in Path(dets_dir).glob("*.txt")}
    return sorted(name for name in available if name in stems)


def check_labelled_inputs(root: str | Path, dets_dir: str | Path, names: list[str] | None,
                          purpose: str, split: str = "training", option: str = "--seqs"
                          ) -> list[str]:
    """The sequences a command that needs labels and detections reads (``purpose``: what
    needs them, for the message, e.g. ``"training"``), checked before anything is loaded.

    ``names`` None: every sequence with a label file and a detection file; else the names of
    the ``option`` that named them. A DataError names the folder or the file that is missing,
    and lists the sequences that have both.
    """
    available = check_data_root(root, split)
    dets_dir = check_dets_dir(dets_dir)
    both = sequences_with_detections(dets_dir, labelled_sequences(root, split))
    hint = f"sequences with labels and detections: {shown_names(both) or 'none'}"
    if names is None:
        if not both:
            raise DataError(f"no sequence has both labels under {Path(root) / split / 'label_02'}"
                            f" and a detection file in {dets_dir} ({purpose} needs both)")
        return both
    if not names:
        raise DataError(f"{option}: no sequence named")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise DataError(f"{option}: sequence {', '.join(repeated)} named twice")
    for name in names:
        try:
            check_sequence_name(name, available, both)
        except DataError as exc:
            raise DataError(f"{option}: {exc}") from None
        seq_dir = Path(root) / split
        if not (seq_dir / "label_02" / f"{name}.txt").is_file():
            raise DataError(f"{seq_dir / 'label_02' / f'{name}.txt'}: label file not found "
                            f"(sequence {name}; {purpose} needs labels; {hint})")
        if not (dets_dir / f"{name}.txt").is_file():
            raise DataError(f"{dets_dir / f'{name}.txt'}: detection file not found (sequence "
                            f"{name}; {hint})")
    return names


def objects(boxes: BoxesCam) -> BoxesCam:
    """The rows that are not DontCare."""
    return boxes[boxes.cls != DONTCARE]


#: Per-sequence notes of :meth:`ClassPresence.notes` beyond this become one line.
MAX_NOTES = 5


def _held(counts: dict[str, int]) -> str:
    return ", ".join(f"{n:,} {name}" for name, n in counts.items()) or "no detections"


@dataclass(frozen=True)
class ClassPresence:
    """What a run's detection (or result) files hold of its class (:func:`class_presence`).

    cls:          the run's class, KITTI spelling.
    per_sequence: {sequence: rows that count as ``cls``}, in the run's order.
    held:         {sequence: {class: rows}} of every file, most first (all classes).
    counted:      the lower-case class names that count as ``cls``.
    what:         ``"detection"`` or ``"result"``.
    """

    cls: str
    per_sequence: dict[str, int]
    held: dict[str, dict[str, int]]
    counted: tuple[str, ...]
    what: str = "detection"

    def headline(self) -> str:
        """``"28,022 Car detections; ignored: 6,648 Pedestrian"`` (the rows of other classes)."""
        others: dict[str, int] = {}
        for counts in self.held.values():
            for name, n in counts.items():
                if name.lower() not in self.counted:
                    others[name] = others.get(name, 0) + n
        others = dict(sorted(others.items(), key=lambda item: -item[1]))
        line = f"{sum(self.per_sequence.values()):,} {self.cls} {self.what}s"
        return line + (f"; ignored: {_held(others)}" if others else "")

    def notes(self) -> list[str]:
        """One line per sequence without a row of the class (what its file holds instead),
        one line for them all beyond :data:`MAX_NOTES`."""
        without = [name for name, n in self.per_sequence.items() if not n]
        if len(without) > MAX_NOTES:
            return [f"no {self.cls} {self.what}s in {len(without)} of {len(self.held)} "
                    f"sequences: {shown_names(without)}"]
        return [f"sequence {name}: no {self.cls} {self.what}s ("
                + (f"its file holds {_held(self.held[name])})" if self.held[name] else
                   "empty file)") for name in without]


def class_presence(counts: dict[str, dict[str, int]], cls: str, where: str | Path | None,
                   what: str = "detection", option: str = "--dets",
                   counted: tuple[str, ...] | None = None, empty_ok: bool = False
                   ) -> ClassPresence:
    """The one check that a run has rows of its class, for detections and results alike
    (``tracker.track``, ``tracker.train``, the replay, the report, the batch).

    ``counts``: per sequence, the rows per class of its file (:meth:`BoxesCam.class_counts`);
    ``where``: the folder (or file) they were read from, and ``option`` the option that named
    it, for the message; ``what``: ``"detection"`` or ``"result"``; ``counted``: the
    lower-case class names that count as ``cls`` (default ``cls`` alone; results of Car also
    count Van, as the evaluation loads them); ``empty_ok``: files without any row are no
    contradiction (a replay of one sequence, results: a run may track nothing).

    A run with no row of its class tracks nothing and is scored as every object missed
    (MOTA 0 %, exit 0), which is never what was meant: most often the files of another class
    (``--dets .../Pedestrian`` with the default ``--cls Car``). DataError then, naming the
    files, the classes they hold and the option that fixes it; also when every file is empty
    (unless ``empty_ok``). An empty file among others is no contradiction (a detector may find
    nothing in a sequence): :meth:`ClassPresence.notes` names it.
    """
    counted = counted or (cls.lower(),)
    per_sequence = {name: sum(n for c, n in held.items() if c.lower() in counted)
                    for name, held in counts.items()}
    presence = ClassPresence(cls, per_sequence, dict(counts), counted, what)
    if sum(per_sequence.values()):
        return presence
    held: dict[str, int] = {}
    for table in counts.values():
        for name, n in table.items():
            held[name] = held.get(name, 0) + n
    held = dict(sorted(held.items(), key=lambda kv: -kv[1]))
    names = list(counts)
    if len(names) == 1 and where is not None and Path(where).is_dir():
        files = f"{option} {Path(where) / (names[0] + '.txt')}"
    else:
        files = f"{option} {where}" + (f" ({len(names)} sequences)" if len(names) > 1 else "")
    if not held:
        if empty_ok:
            return presence
        raise DataError(f"{files}: no {what}s at all, so nothing of class {cls}")
    shown = ", ".join(f"{name} {n}" for name, n in held.items())
    most = max(held, key=held.get)
    holds = "the file holds" if len(names) == 1 else "the files hold"
    tracked = [name for name in held if name.lower() in TRACKED_CLASSES]
    fix = f"pass --cls {(tracked or [most])[0]}, or {option} with {cls} {what}s"
    raise DataError(f"{files}: no {cls} {what} ({holds} {shown}); {fix}")
