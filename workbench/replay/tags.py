"""Annotations in a replay recording: a log line per tag, a label on the tagged box or link.

(Moved from ``workbench.annotate.rerun_tags``: every module that imports rerun is in
:mod:`workbench.replay`, the ``viz`` extra's home.)

Entity paths (a public interface, listed in the README):

====================================  ==========================================================
``annotations/log``                   one text entry per annotation at its first frame; level
                                      ``HUMAN`` or ``AUTO`` (the viewer filters by level)
``world/ego/annotations/human``       boxes of human-tagged GT objects, tracks, detections and
                                      events, labelled ``#tag`` (several tags: one box)
``world/ego/annotations/auto``        boxes of automatically tagged error events
``world/ego/annotations/links``       tagged links between two detections (3D lines)
``world/ego/annotations/corrections`` label corrections as their own boxes: the corrected or
                                      added box (solid), a deleted box (red wireframe)
====================================  ==========================================================

Everything under ``world/ego/annotations`` is in the rectified camera frame (a static
transform, as for ``world/ego/gt``). Boxes are logged at the frames they are tagged on and
cleared at the next frame without any, so nothing lingers. Track ids are those of the replayed
run: a track tag made on another run shows on the current run's track of that id.

:func:`log_annotations` is self-contained (it needs the recording and the replay's
:class:`~workbench.analysis.run.RunData`); :func:`log_annotations_from_db` is the replay's one
call (``--db``). Logging does not depend on the frame loop: rows carry their own frame time.
"""

from __future__ import annotations

import colorsys
import hashlib
from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr

from tracker.boxes import BoxesCam
from tracker.kitti import load_detections
from workbench.analysis.run import RunData
from workbench.annotate.records import Annotation
from workbench.annotate.references import parse_event_id
from workbench.annotate.store import AnnotationStore
from workbench.replay.rerun_log import boxes_archetype

ROOT = "world/ego/annotations"
LOG = "annotations/log"
TAG_COLOURS = {
    "occlusion": (255, 150, 30), "truncation": (170, 90, 255), "lighting": (255, 235, 60),
    "distance": (60, 150, 255), "label-error": (255, 40, 40), "detector-miss": (255, 110, 180),
    "detector-false-positive": (230, 40, 230), "association": (0, 230, 230),
    "other": (200, 200, 200),
}
CORRECTED_COLOUR = (40, 255, 140)
DELETED_COLOUR = (255, 40, 40)


def tag_colour(tag: str) -> tuple[int, int, int]:
    """The tag's colour (added tags: a stable hue from the name)."""
    if tag in TAG_COLOURS:
        return TAG_COLOURS[tag]
    hue = int(hashlib.sha256(tag.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
    return tuple(int(255 * c) for c in colorsys.hsv_to_rgb(hue, 0.7, 1.0))


def log_annotations_from_db(rec: rr.RecordingStream, db: str | Path, run: RunData,
                            frames: range | None = None) -> int:
    """Log the annotations of ``run``'s sequence and data root stored in ``db`` (opened
    read-only; a missing file logs nothing). Returns how many were logged."""
    with AnnotationStore(db, readonly=True) as store:
        annotations = store.query(seq=run.sequence.name,
                                  data_root=str(run.sequence.root.expanduser().resolve()))
    return log_annotations(rec, annotations, run, frames)


def log_annotations(rec: rr.RecordingStream, annotations: list[Annotation], run: RunData,
                    frames: range | None = None) -> int:
    """Log ``annotations`` (of ``run``'s sequence) on the recording (module docstring).

    ``frames``: the replayed frames (default all); annotations outside are skipped. Returns
    the number of annotations logged.
    """
    seq = run.sequence
    frames = frames if frames is not None else range(seq.num_frames)
    annotations = [a for a in annotations if a.seq == seq.name
                   and range(max(a.frames.start, frames.start), min(a.frames.stop, frames.stop))]
    if not annotations:
        return 0
    T = seq.calib.T_cam_from_velo
    rec.log(ROOT, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3],
                                 relation=rr.TransformRelation.ChildFromParent), static=True)
    resolver = _Resolver(run)
    # entity -> frame -> key -> [boxes (1 row), colour, labels, ids]
    boxes: dict[str, dict[int, dict]] = defaultdict(lambda: defaultdict(dict))
    links: dict[int, list] = defaultdict(list)
    texts: list[tuple[int, str, str]] = []
    for a in annotations:
        shown = [f for f in a.frames if f in frames]
        texts.append((shown[0], _log_line(a), a.source.upper()))
        if a.correction is not None:
            for frame, box, label, colour in resolver.corrections(a, shown):
                _merge(boxes["corrections"][frame], ("c", a.id), box, colour, label, a)
            continue
        if a.target == "link":
            ends = resolver.link(a)
            if ends is not None:
                links[a.frame].append((*ends, a))
            continue
        entity = "auto" if a.source == "auto" else "human"
        for frame in shown:
            for key, box in resolver.boxes(a, frame):
                _merge(boxes[entity][frame], key, box, tag_colour(a.tag), f"#{a.tag}", a)
    _log_texts(rec, texts)
    for entity, by_frame in boxes.items():
        _log_boxes(rec, f"{ROOT}/{entity}", by_frame, frames)
    _log_links(rec, links, frames)
    return len(annotations)


def _log_line(a: Annotation) -> str:
    where = f"frames {a.frame}:{a.frame_stop}" if a.frame_stop is not None else f"frame {a.frame}"
    target = "" if a.target == "frames" else f" {a.describe_target().split(' @ ')[0]}"
    correction = ""
    if a.correction is not None:
        c = a.correction_dict
        correction = f" correction {c['op']}" + (
            f" {', '.join(f'{k}={v}' for k, v in c['fields'].items())}"
            if c["op"] == "modify" else "")
    note = f": {a.note}" if a.note else ""
    return f"#{a.tag} {where}{target}{correction} [{a.source}, {a.author}, id {a.id}]{note}"


def _merge(slot: dict, key, box: BoxesCam, colour, label: str, a: Annotation) -> None:
    if key in slot:
        entry = slot[key]
        if label not in entry["labels"]:
            entry["labels"].append(label)
        entry["ids"].append(a.id)
    else:
        slot[key] = {"box": box, "colour": colour, "labels": [label], "ids": [a.id]}


def _clear_frames(content_frames: list[int], frames: range) -> list[int]:
    """Frames right after a frame with content that have none themselves (to clear there)."""
    have = set(content_frames)
    return sorted({f + 1 for f in have if f + 1 not in have and f + 1 in frames})


def _log_boxes(rec: rr.RecordingStream, entity: str, by_frame: dict[int, dict],
               frames: range) -> None:
    for frame in _clear_frames(list(by_frame), frames):
        rec.set_time("frame", sequence=frame)
        rec.log(entity, rr.Boxes3D.cleared())
    for frame in sorted(by_frame):
        entries = list(by_frame[frame].values())
        rec.set_time("frame", sequence=frame)
        b = BoxesCam.concatenate([e["box"] for e in entries])
        colours = np.array([e["colour"] for e in entries], dtype=np.uint8).reshape(-1, 3)
        rec.log(entity, boxes_archetype(b, colours, [" ".join(e["labels"]) for e in entries]),
                rr.AnyValues(annotation_ids=[",".join(map(str, e["ids"])) for e in entries],
                             track_id=b.track_id.astype(np.int64)))


def _log_links(rec: rr.RecordingStream, links: dict[int, list], frames: range) -> None:
    entity = f"{ROOT}/links"
    for frame in _clear_frames(list(links), frames):
        rec.set_time("frame", sequence=frame)
        rec.log(entity, rr.LineStrips3D.cleared())
    for frame in sorted(links):
        items = links[frame]
        rec.set_time("frame", sequence=frame)
        rec.log(entity, rr.LineStrips3D(
            np.stack([np.stack([s, e]) for s, e, _ in items]),
            colors=np.array([tag_colour(a.tag) for *_, a in items], dtype=np.uint8),
            radii=np.float32(0.25), labels=[f"#{a.tag}" for *_, a in items]),
            rr.AnyValues(annotation_ids=[str(a.id) for *_, a in items]))


def _log_texts(rec: rr.RecordingStream, texts: list[tuple[int, str, str]]) -> None:
    texts.sort(key=lambda t: t[0])
    rec.send_columns(LOG, indexes=[rr.TimeColumn("frame", sequence=[t[0] for t in texts])],
                     columns=rr.TextLog.columns(text=[t[1] for t in texts],
                                                level=[t[2] for t in texts]))


class _Resolver:
    """The boxes and link ends an annotation refers to, from the replayed run."""

    def __init__(self, run: RunData):
        self.run = run
        gt = run.sequence.gt
        self.gt = gt[~gt.is_dontcare]
        self._detections: dict[str, BoxesCam] = {}

    def _gt(self, gt_id: int, frame: int) -> BoxesCam:
        return self.gt[(self.gt.frame == frame) & (self.gt.track_id == gt_id)]

    def _track(self, track_id: int, frame: int) -> BoxesCam:
        tracks = self.run.tracks
        return tracks[(tracks.frame == frame) & (tracks.track_id == track_id)]

    def _detection(self, dets: str | None, frame: int, index: int) -> BoxesCam:
        if dets is None:
            return BoxesCam.empty()
        if dets not in self._detections:
            path = Path(dets)
            path = path / f"{self.run.sequence.name}.txt" if path.is_dir() else path
            self._detections[dets] = load_detections(path) if path.is_file() \
                else BoxesCam.empty()
        in_frame = self._detections[dets]
        in_frame = in_frame[in_frame.frame == frame]
        return in_frame[index:index + 1] if 0 <= index < len(in_frame) else BoxesCam.empty()

    def boxes(self, a: Annotation, frame: int) -> list[tuple[tuple, BoxesCam]]:
        if a.target == "gt":
            box, key = self._gt(a.gt_id, frame), ("gt", a.gt_id)
        elif a.target == "track":
            box, key = self._track(a.track_id, frame), ("track", a.track_id)
        elif a.target == "det":
            box, key = self._detection(a.dets, frame, a.det), ("det", a.det)
        elif a.target == "event":
            event = parse_event_id(a.event_id)
            if event.gt_id >= 0:
                box, key = self._gt(event.gt_id, frame), ("gt", event.gt_id)
            else:
                box, key = self._track(event.track_id, frame), ("track", event.track_id)
        else:
            return []
        return [(key, box[:1])] if len(box) else []

    def link(self, a: Annotation) -> tuple[np.ndarray, np.ndarray] | None:
        src = self._detection(a.dets, a.link_src_frame, a.link_src)
        dst = self._detection(a.dets, a.frame, a.link_dst)
        if not len(src) or not len(dst):
            return None
        start, end = src.centre_cam_m[0], dst.centre_cam_m[0]
        T_world_from_cam = self.run.sequence.T_world_from_cam
        if T_world_from_cam is not None:       # the earlier end, seen from the later frame
            T = np.linalg.inv(T_world_from_cam[a.frame]) @ T_world_from_cam[a.link_src_frame]
            start = T[:3, :3] @ start + T[:3, 3]
        return start, end

    def corrections(self, a: Annotation, frames: list[int]):
        c = a.correction_dict
        if c["op"] == "add":
            f = c["fields"]
            box = BoxesCam.create(
                frame=a.frame, track_id=int(f["track_id"]), cls_name=f["type"],
                truncation=f["truncated"], occlusion=int(f["occluded"]), alpha_rad=f["alpha"],
                box2d_px=[[f["x1"], f["y1"], f["x2"], f["y2"]]],
                hwl_m=[[f["h"], f["w"], f["l"]]], xyz_cam_m=[[f["x"], f["y"], f["z"]]],
                rotation_y_rad=[f["rotation_y"]])
            return [(a.frame, box, f"added gt {a.gt_id} #{a.tag}", CORRECTED_COLOUR)]
        out = []
        for frame in frames:
            original = self._gt(a.gt_id, frame)[:1]
            if not len(original):
                continue
            if c["op"] == "delete":
                out.append((frame, original, f"deleted gt {a.gt_id} #{a.tag}", DELETED_COLOUR))
                continue
            out.append((frame, _modified(original, c["fields"]),
                        f"corrected gt {a.gt_id} ({', '.join(c['fields'])}) #{a.tag}",
                        CORRECTED_COLOUR))
        return out


def _modified(box: BoxesCam, fields: dict) -> BoxesCam:
    """One GT box with label fields replaced."""
    hwl, xyz, box2d = box.hwl_m.copy(), box.xyz_cam_m.copy(), box.box2d_px.copy()
    changes = {}
    for name, value in fields.items():
        if name in ("h", "w", "l"):
            hwl[0, "hwl".index(name)] = value
        elif name in ("x", "y", "z"):
            xyz[0, "xyz".index(name)] = value
        elif name in ("x1", "y1", "x2", "y2"):
            box2d[0, ("x1", "y1", "x2", "y2").index(name)] = value
        else:
            column = {"track_id": "track_id", "type": "cls", "truncated": "truncation",
                      "occluded": "occlusion", "alpha": "alpha_rad",
                      "rotation_y": "rotation_y_rad"}[name]
            changes[column] = np.array([value], dtype=getattr(box, column).dtype)
    return box.replace(hwl_m=hwl, xyz_cam_m=xyz, box2d_px=box2d, **changes)
