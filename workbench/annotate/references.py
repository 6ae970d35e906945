"""What an annotation refers to must exist in the data: checks against a data root and a run.

:class:`DataIndex` reads each table it needs once (labels, detection files, result files) and
answers "does sequence S have frame F / GT object G / detection K / result track T there?".
:func:`check_annotation` raises :class:`~tracker.errors.DataError` naming the field and what
exists instead; the callers (the CLI, import, the review server) check before they write, so a
refused annotation writes nothing.

Frame counts come from :attr:`tracker.sequence.Sequence.num_frames` (oxts, images or scans,
else one past the last labelled or detected frame), taking the detections of the annotation's
``dets`` folder into account.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from tracker.boxes import BoxesCam
from tracker.errors import DataError
from tracker.kitti import load_detections, load_tracking_file
from tracker.sequence import Sequence, list_sequences
from workbench.annotate.records import Annotation


@dataclass(frozen=True)
class EventKey:
    """The parts of an event id ``SEQ:FRAME:KIND:GT_ID:TRACK_ID`` (-1 where a side is absent)."""

    seq: str
    frame: int
    kind: str
    gt_id: int
    track_id: int

    def __str__(self) -> str:
        return f"{self.seq}:{self.frame}:{self.kind}:{self.gt_id}:{self.track_id}"


def parse_event_id(text: str) -> EventKey:
    """``"0001:120:IDS:7:15"`` -> :class:`EventKey`; DataError on anything else."""
    from workbench.analysis.events import ERROR_KINDS  # (it imports the metrics: scipy)

    parts = str(text).strip().split(":")
    usage = "expected SEQ:FRAME:KIND:GT_ID:TRACK_ID, e.g. 0001:120:IDS:7:15"
    if len(parts) != 5:
        raise DataError(f"event id {text!r}: {usage}")
    seq, frame, kind, gt_id, track_id = parts
    if kind not in ERROR_KINDS:
        raise DataError(f"event id {text!r}: kind {kind!r} is not one of "
                        f"{', '.join(ERROR_KINDS)}")
    try:
        key = EventKey(seq, int(frame), kind, int(gt_id), int(track_id))
    except ValueError:
        raise DataError(f"event id {text!r}: {usage}") from None
    needs = {"FP": (False, True), "FN": (True, False), "IDS": (True, True), "FRAG": (True, True)}
    has_gt, has_track = needs[kind]
    if (key.gt_id >= 0) != has_gt or (key.track_id >= 0) != has_track:
        raise DataError(f"event id {text!r}: a {kind} event has "
                        f"{'a' if has_gt else 'no'} GT id and {'a' if has_track else 'no'} "
                        f"track id (-1 where absent)")
    if key.frame < 0:
        raise DataError(f"event id {text!r}: negative frame")
    return key


def parse_range(text: str) -> tuple[int, int]:
    """``"100:130"`` -> (100, 130), the half-open frame range [100, 130)."""
    try:
        a, b = (int(part) for part in str(text).split(":"))
    except ValueError:
        raise DataError(f"frame range {text!r}: expected A:B (frames A to B-1), e.g. "
                        f"100:130") from None
    if not 0 <= a < b:
        raise DataError(f"frame range {text!r}: needs 0 <= A < B")
    return a, b


def parse_link(text: str, frame: int) -> tuple[int, int, int]:
    """``"3:7"`` (detection 3 of frame - 1 to detection 7 of ``frame``) or ``"118/3:7"``
    (detection 3 of frame 118) -> (src_frame, src, dst)."""
    try:
        src, dst = str(text).split(":")
        if "/" in src:
            src_frame, src = (int(part) for part in src.split("/"))
        else:
            src_frame, src = frame - 1, int(src)
        dst = int(dst)
    except ValueError:
        raise DataError(f"--link {text!r}: expected SRC:DST or SRC_FRAME/SRC:DST (detection "
                        f"indices within their frame), e.g. 3:7 or 118/3:7") from None
    return src_frame, src, dst


def _ids(values) -> str:
    values = sorted(set(int(v) for v in values))
    if not values:
        return "none"
    shown = ", ".join(map(str, values[:20]))
    return shown + (f" ... ({len(values)} in all)" if len(values) > 20 else "")


class DataIndex:
    """Existence checks against one data root (module docstring); tables are read once."""

    def __init__(self, root: str | Path):
        self.root = Path(root).expanduser().resolve()
        if not (self.root / "training").is_dir():
            raise DataError(f"{self.root}: not a data root (no training/ folder)")
        self.sequences = list_sequences(self.root)

    # ------------------------------------------------------------------------------ tables
    def check_sequence(self, seq: str) -> None:
        if seq not in self.sequences:
            raise DataError(f"field seq: sequence {seq!r} not found under "
                            f"{self.root / 'training' / 'calib'} (have: "
                            f"{', '.join(self.sequences) or 'none'})")

    @functools.lru_cache(maxsize=64)  # noqa: B019 (one index per command; it lives as long)
    def num_frames(self, seq: str, dets: str | None = None) -> int:
        sequence = Sequence(self.root, seq, detections=self._dets_file(seq, dets))
        n = sequence.num_frames
        if dets is not None:
            n = max(n, Sequence(self.root, seq).num_frames)
        return n

    @functools.lru_cache(maxsize=64)  # noqa: B019
    def gt(self, seq: str) -> BoxesCam:
        """All labelled objects of a sequence (DontCare dropped), frame-sorted."""
        boxes = Sequence(self.root, seq).gt
        return boxes[~boxes.is_dontcare]

    @functools.lru_cache(maxsize=64)  # noqa: B019
    def detections(self, seq: str, dets: str) -> BoxesCam:
        """A sequence's detection file as :func:`tracker.kitti.load_detections` reads it."""
        return load_detections(self._dets_file(seq, dets))

    @functools.lru_cache(maxsize=64)  # noqa: B019
    def results(self, seq: str, results: str) -> BoxesCam:
        path = Path(results)
        path = path / f"{seq}.txt" if path.is_dir() else path
        if not path.is_file():
            raise DataError(f"field results: no result file {path} for sequence {seq}")
        return load_tracking_file(path)

    def _dets_file(self, seq: str, dets: str | None) -> Path | None:
        if dets is None:
            return None
        path = Path(dets)
        if path.is_dir():
            path = path / f"{seq}.txt"
        if not path.is_file():
            raise DataError(f"field dets: no detection file {path} for sequence {seq}")
        return path

    def detections_in_frame(self, seq: str, dets: str, frame: int) -> BoxesCam:
        boxes = self.detections(seq, dets)
        return boxes[boxes.frame == frame]

    # ------------------------------------------------------------------------------ checks
    def check_frames(self, seq: str, frames: range, dets: str | None = None) -> None:
        n = self.num_frames(seq, dets)
        if frames.start < 0 or frames.stop > n:
            raise DataError(f"field frame: {_frames_text(frames)} outside sequence {seq} "
                            f"(frames 0 to {n - 1})")

    def check_gt(self, seq: str, gt_id: int, frames: range) -> None:
        _check_id_in(self.gt(seq), gt_id, frames, "field gt_id: no GT object",
                     f"in sequence {seq}", "objects")

    def check_track(self, seq: str, track_id: int, frames: range, results: str | None) -> None:
        if results is None:
            raise DataError("field results: a track reference needs the run it belongs to "
                            "(--results DIR)")
        _check_id_in(self.results(seq, results), track_id, frames, "field track_id: no track",
                     f"in {results} sequence {seq}", "tracks")

    def check_detection(self, seq: str, frame: int, index: int, dets: str | None,
                        name: str = "det") -> None:
        if dets is None:
            raise DataError("field dets: a detection reference needs the detections folder "
                            "(--dets DIR)")
        count = len(self.detections_in_frame(seq, dets, frame))
        if not 0 <= index < count:
            raise DataError(f"field {name}: no detection {index} in frame {frame} of "
                            f"{self._dets_file(seq, dets)} (it has {count}: 0 to {count - 1})"
                            if count else f"field {name}: frame {frame} of "
                            f"{self._dets_file(seq, dets)} has no detections")

    def check_event(self, a: Annotation, require_results: bool) -> None:
        key = parse_event_id(a.event_id)
        if (key.seq, key.frame) != (a.seq, a.frame):
            raise DataError(f"field event_id: {a.event_id} is not in sequence {a.seq} frame "
                            f"{a.frame}")
        if key.gt_id >= 0:
            self.check_gt(a.seq, key.gt_id, range(a.frame, a.frame + 1))
        if key.track_id >= 0 and (a.results is not None or require_results):
            self.check_track(a.seq, key.track_id, range(a.frame, a.frame + 1), a.results)


def check_annotation(index: DataIndex, a: Annotation, require_results: bool = True) -> None:
    """Raise :class:`DataError` ("field NAME: ...") unless everything ``a`` refers to exists.

    ``require_results=False`` accepts an event's track id without the run's result files (the
    review page: the report that lists the event vouches for it).
    """
    if Path(a.data_root) != index.root:
        raise DataError(f"field data_root: {a.data_root} is not the data root checked "
                        f"against ({index.root})")
    index.check_sequence(a.seq)
    frames = a.frames
    if a.frame_stop is not None and a.target not in ("track", "gt", "frames"):
        raise DataError(f"field frame_stop: a {a.target} annotation is on one frame")
    if a.target == "frames" and a.frame_stop is None:
        raise DataError("field frame_stop: a frames annotation needs a range A:B")
    index.check_frames(a.seq, frames, a.dets)
    if a.target == "track":
        index.check_track(a.seq, _need(a.track_id, "track_id"), frames, a.results)
    elif a.target == "det":
        index.check_detection(a.seq, a.frame, _need(a.det, "det"), a.dets)
    elif a.target == "link":
        src_frame = _need(a.link_src_frame, "link_src_frame")
        if not 0 <= src_frame < a.frame:
            raise DataError(f"field link_src_frame: the earlier end's frame {src_frame} must "
                            f"be before frame {a.frame}")
        index.check_detection(a.seq, src_frame, _need(a.link_src, "link_src"), a.dets,
                              "link_src")
        index.check_detection(a.seq, a.frame, _need(a.link_dst, "link_dst"), a.dets,
                              "link_dst")
    elif a.target == "gt":
        correction = a.correction_dict
        if correction is not None:
            from workbench.annotate.corrections import check_correction

            check_correction(index, a, correction)
        else:
            index.check_gt(a.seq, _need(a.gt_id, "gt_id"), frames)
    elif a.target == "event":
        index.check_event(a, require_results)


def _frames_text(frames: range) -> str:
    return f"frame {frames.start}" if len(frames) == 1 else f"frames {frames.start}:{frames.stop}"


def _check_id_in(boxes: BoxesCam, id_: int, frames: range, missing: str, where: str,
                 noun: str) -> None:
    """DataError unless ``boxes`` hold track id ``id_`` in ``frames``, naming the ids there."""
    in_range = (boxes.frame >= frames.start) & (boxes.frame < frames.stop)
    if not (in_range & (boxes.track_id == id_)).any():
        raise DataError(f"{missing} {id_} {where} {_frames_text(frames)} ({noun} there: "
                        f"{_ids(boxes.track_id[in_range])})")


def _need(value: int | None, name: str) -> int:
    if value is None:
        raise DataError(f"field {name}: missing")
    return int(value)
