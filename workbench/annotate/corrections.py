"""Label corrections: "this GT box is wrong, here it is fixed", and corrected label_02 files.

A correction is an annotation on a ``gt`` target whose ``correction`` holds one of::

    {"op": "modify", "fields": {"h": 1.62, "track_id": 9}}   # changed fields (a range of frames
                                                             # with frame_stop: every frame there)
    {"op": "delete"}                                         # the box is not an object
    {"op": "add", "fields": {every label field}}             # a missed object (one frame)

Field names are the label_02 columns (:data:`tracker.kitti.TRACKING_FIELDS` without ``frame``
and ``score``). An added box needs ``type``, ``track_id``, ``h w l x y z rotation_y``; its
image box is the projection of the 3D box with the sequence's P2 (clipped to the image) and its
``alpha`` the observation angle ``rotation_y - atan2(x, z)`` unless given; truncated and
occluded default to 0. The completed fields are stored, so an export never depends on the code
that completed them.

:func:`export_label_02` writes a data root ``OUT/`` that the tracker, ``tracker.evaluate``, the
replay and the report read like the original: ``training/label_02`` (corrected sequences
rewritten line by line: untouched lines stay byte-identical, a modified line changes only its
corrected fields, an added line goes after the last line of its frame; other sequences copied),
``training/calib`` and ``training/oxts`` copied, ``training/velodyne``, ``training/image_02`` and
``detections`` as symbolic links to the original, and ``corrections.json`` (what was applied,
from which database). Corrections apply in the order they were made; a later one sees the
earlier ones' result.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.boxes import (
    MAX_ABS_PIXEL,
    MAX_ABS_ROTATION_RAD,
    MAX_ABS_XZ_M,
    MAX_ABS_Y_M,
    MAX_SIZE_M,
    BoxesCam,
    BoxesError,
)
from tracker.calib import load_calib
from tracker.classes import DONTCARE, KITTI_CLASSES, kitti_class
from tracker.errors import DataError
from tracker.geometry import project_boxes_to_image
from tracker.kitti import INT_FIELD_RANGES, TRACKING_FIELDS, load_tracking_file
from tracker.outputs import atomic_folder, check_output_folder
from workbench.annotate.records import Annotation, utc_now

#: Fields a correction may set, in label_02 column order.
LABEL_FIELDS = TRACKING_FIELDS[1:17]
OPS = ("modify", "delete", "add")
_COLUMN = {name: i for i, name in enumerate(TRACKING_FIELDS)}
_REQUIRED_TO_ADD = ("type", "track_id", "h", "w", "l", "x", "y", "z", "rotation_y")
MARKER = "corrections.json"
WRITER = "python -m workbench.annotate export"


def parse_fields(text: str) -> dict:
    """``"h=1.62,track_id=9,type=Van"`` -> typed values (DataError naming the field)."""
    values = {}
    for item in (part.strip() for part in str(text).split(",")):
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise DataError(f"correction {item!r}: expected FIELD=VALUE (fields: "
                            f"{', '.join(LABEL_FIELDS)})")
        values[name] = value.strip()
    if not values:
        raise DataError("correction: no FIELD=VALUE given")
    return check_fields(values)


#: Inclusive range of each numeric label field a correction may set: the integer ranges the
#: label reader enforces (:data:`tracker.kitti.INT_FIELD_RANGES`; a correction's track id is an
#: object's, so not -1, DontCare's) and the plausible box of :mod:`tracker.boxes` (metres,
#: radians, pixels), so a stored correction always exports as a label file the readers take.
FIELD_RANGES: dict[str, tuple[float, float]] = {
    "track_id": (0, INT_FIELD_RANGES["track_id"][1]),
    "occluded": (0, INT_FIELD_RANGES["occluded"][1]),
    "truncated": (0.0, 2.0),                    # a fraction, or KITTI tracking's levels 0/1/2
    "alpha": (-MAX_ABS_ROTATION_RAD, MAX_ABS_ROTATION_RAD),
    **{name: (-MAX_ABS_PIXEL, MAX_ABS_PIXEL) for name in ("x1", "y1", "x2", "y2")},
    **{name: (0.0, MAX_SIZE_M) for name in ("h", "w", "l")},   # and > 0
    "x": (-MAX_ABS_XZ_M, MAX_ABS_XZ_M),
    "y": (-MAX_ABS_Y_M, MAX_ABS_Y_M),
    "z": (-MAX_ABS_XZ_M, MAX_ABS_XZ_M),
    "rotation_y": (-MAX_ABS_ROTATION_RAD, MAX_ABS_ROTATION_RAD),
}
_INTEGER_FIELDS = ("track_id", "occluded")


def check_fields(values) -> dict:
    """Typed, range-checked label fields (DataError "field NAME: ..."): a known class for
    ``type``, every number finite and within :data:`FIELD_RANGES`, integers for track_id and
    occluded (``7`` or ``7.0``; ``1e30`` is out of range, never truncated), sizes > 0."""
    if not isinstance(values, dict):
        raise DataError(f"field correction: fields must be an object {{NAME: VALUE}}, got "
                        f"{type(values).__name__}")
    out = {}
    for name, value in values.items():
        if name not in LABEL_FIELDS:
            raise DataError(f"field {name}: not a label field (one of {', '.join(LABEL_FIELDS)})")
        if name == "type":
            cls = kitti_class(str(value)) if isinstance(value, str) else None
            if cls is None or cls == DONTCARE:
                raise DataError(f"field type: {value!r} is not an object class (one of "
                                f"{', '.join(c for c in KITTI_CLASSES if c != DONTCARE)})")
            out[name] = cls
            continue
        number = _integer(name, value) if name in _INTEGER_FIELDS else _number(name, value)
        lo, hi = FIELD_RANGES[name]
        if name in ("h", "w", "l") and number <= 0:
            raise DataError(f"field {name}: a size must be positive, got {number}")
        if not lo <= number <= hi and not (name == "alpha" and number == -10):
            given = value.strip() if isinstance(value, str) else _shown(number)
            raise DataError(f"field {name}: {given} is outside [{_shown(lo)}, "
                            f"{_shown(hi)}]{' (-10: unknown)' if name == 'alpha' else ''}")
        out[name] = number
    return out


def _shown(number: float) -> str:
    return str(number) if isinstance(number, int) else f"{number:g}"


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise DataError(f"field {name}: not a number ({value!r})")
    try:
        number = float(value)
    except (ValueError, OverflowError):
        raise DataError(f"field {name}: not a number ({value!r})") from None
    if not math.isfinite(number):
        raise DataError(f"field {name}: not finite ({value!r})")
    return number


def _integer(name: str, value) -> int:
    """An integer from ``7``, ``"7"`` or an integral ``7.0`` (text parsed exactly, so a large
    id is not rounded through a float)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, str):
        with contextlib.suppress(ValueError):
            return int(value.strip())
    number = _number(name, value)
    if number != int(number):
        raise DataError(f"field {name}: expected an integer, got {value!r}")
    return int(number)


def complete_added_fields(fields: dict, calib_path: Path) -> dict:
    """The fields of an added box with the derivable ones filled in (module docstring)."""
    missing = [name for name in _REQUIRED_TO_ADD if name not in fields]
    if missing:
        raise DataError(f"field {missing[0]}: an added box needs {', '.join(_REQUIRED_TO_ADD)} "
                        f"(missing: {', '.join(missing)})")
    out = {"truncated": 0.0, "occluded": 0, **fields}
    if "alpha" not in out:
        out["alpha"] = float(out["rotation_y"] - math.atan2(out["x"], out["z"]))
    if not all(k in out for k in ("x1", "y1", "x2", "y2")):
        box = BoxesCam.create(xyz_cam_m=[[out["x"], out["y"], out["z"]]],
                              hwl_m=[[out["h"], out["w"], out["l"]]],
                              rotation_y_rad=[out["rotation_y"]])
        box2d, visible = project_boxes_to_image(box, load_calib(calib_path).P2)
        if not visible[0]:
            raise DataError("field z: the added box is not in front of the camera / in the "
                            "image (give x1 y1 x2 y2 explicitly if it is)")
        out.update(zip(("x1", "y1", "x2", "y2"), (float(v) for v in box2d[0]), strict=True))
    return {name: out[name] for name in LABEL_FIELDS}


def check_correction(index, a: Annotation, correction: dict) -> None:
    """Raise DataError unless ``correction`` applies to the labels of ``index`` (a
    :class:`workbench.annotate.references.DataIndex`)."""
    if not isinstance(correction, dict):
        raise DataError(f"field correction: expected an object {{\"op\": ...}}, got "
                        f"{type(correction).__name__}")
    unknown = sorted(set(correction) - {"op", "fields"})
    if unknown:
        raise DataError(f"field correction: unknown key(s) {', '.join(map(repr, unknown))} "
                        f"(a correction has op and fields)")
    op = correction.get("op")
    if not isinstance(op, str) or op not in OPS:
        raise DataError(f"field correction: op {op!r} is not one of {', '.join(OPS)}")
    if a.gt_id is None:
        raise DataError("field gt_id: missing")
    frames = a.frames
    gt = index.gt(a.seq)
    if op == "add":
        if a.frame_stop is not None:
            raise DataError("field frame_stop: an added box is on one frame")
        fields = check_fields(correction.get("fields", {}))
        missing = [name for name in LABEL_FIELDS if name not in fields]
        if missing:
            raise DataError(f"field correction: an added box needs every label field "
                            f"(missing: {', '.join(missing)})")
        if int(fields["track_id"]) != a.gt_id:
            raise DataError("field gt_id: must equal the added box's track_id")
        if ((gt.frame == a.frame) & (gt.track_id == a.gt_id)).any():
            raise DataError(f"field gt_id: sequence {a.seq} frame {a.frame} already has GT "
                            f"object {a.gt_id} (correct it with --gt {a.gt_id} --set ...)")
        return
    index.check_gt(a.seq, a.gt_id, frames)
    if op == "delete":
        if correction.keys() - {"op"}:
            raise DataError("field correction: a delete carries no fields")
        return
    fields = check_fields(correction.get("fields", {}))
    if not fields:
        raise DataError("field correction: a modify needs at least one FIELD=VALUE")
    new_id = fields.get("track_id")
    if new_id is not None and new_id != a.gt_id:
        in_range = (gt.frame >= frames.start) & (gt.frame < frames.stop)
        clash = np.intersect1d(gt.frame[in_range & (gt.track_id == new_id)],
                               gt.frame[in_range & (gt.track_id == a.gt_id)])
        if len(clash):
            raise DataError(f"field track_id: GT object {new_id} already exists in frame "
                            f"{int(clash[0])} of sequence {a.seq} (two boxes would share it)")


# ----------------------------------------------------------------------------------- apply
@dataclass(frozen=True)
class CorrectedLabels:
    """One sequence's corrected label file: its text, and what could not be applied."""

    text: str
    applied: list[Annotation]
    warnings: list[str]


def _format(name: str, value) -> str:
    if name in ("track_id", "occluded"):
        return str(int(value))
    if name == "type":
        return str(value)
    if name == "truncated":
        return f"{float(value):g}"
    return f"{float(value):.6f}"


def apply_corrections(label_path: Path, corrections: list[Annotation]) -> CorrectedLabels:
    """Apply one sequence's corrections (in the order given) to its label file's lines."""
    label_path = Path(label_path)
    load_tracking_file(label_path)                     # the original must parse
    # One entry per line: its tokens, or None once deleted; blank lines are kept as they are.
    lines: list[list[str] | str | None] = []
    for raw in label_path.read_text().splitlines():
        lines.append(raw.split() if raw.strip() else raw)
    applied, warnings = [], []
    for a in corrections:
        correction = a.correction_dict
        op = correction["op"]
        if op == "add":
            tokens = [str(a.frame)] + [_format(name, correction["fields"][name])
                                       for name in LABEL_FIELDS]
            _insert_in_frame(lines, a.frame, tokens)
            applied.append(a)
            continue
        hits = 0
        for i, tokens in enumerate(lines):
            if not isinstance(tokens, list) or tokens[_COLUMN["type"]] == DONTCARE:
                continue
            frame, track_id = int(float(tokens[0])), int(float(tokens[1]))
            if track_id != a.gt_id or frame not in a.frames:
                continue
            hits += 1
            if op == "delete":
                lines[i] = None
            else:
                for name, value in correction["fields"].items():
                    tokens[_COLUMN[name]] = _format(name, value)
        if hits:
            applied.append(a)
        else:
            warnings.append(f"annotation {a.id} ({a.uid}): no GT object {a.gt_id} left in "
                            f"sequence {a.seq} {a.describe_target()} (an earlier correction "
                            f"removed or renamed it); not applied")
    text = "".join((" ".join(t) if isinstance(t, list) else t) + "\n"
                   for t in lines if t is not None)
    return CorrectedLabels(text, applied, warnings)


def _insert_in_frame(lines: list, frame: int, tokens: list[str]) -> None:
    """Insert after the last line of ``frame`` (else before the first later frame, else last)."""
    position = len(lines)
    for i, t in enumerate(lines):
        if not isinstance(t, list):
            continue
        f = int(float(t[0]))
        if f == frame:
            position = i + 1
        elif f > frame and position == len(lines):
            position = i
            break
    lines.insert(position, tokens)


def _check_unique_ids(path: Path, text: str, seq: str) -> None:
    """The devkit refuses two boxes of one id in one frame: say which correction did it."""
    tmp = path.with_suffix(".check")
    tmp.write_text(text)
    try:
        boxes = load_tracking_file(tmp)
    except DataError as exc:
        raise DataError(f"corrected labels of sequence {seq} do not parse: {exc}") from None
    finally:
        tmp.unlink()
    real = boxes[~boxes.is_dontcare]
    # (frame, id) rows, not frame * 10**6 + id: ids go up to 2**63 - 1.
    values, counts = np.unique(np.stack([real.frame, real.track_id], axis=1), axis=0,
                               return_counts=True)
    if (counts > 1).any():
        frame, track_id = (int(v) for v in values[np.argmax(counts > 1)])
        raise DataError(f"corrected labels of sequence {seq}: frame {frame} would have two "
                        f"GT boxes with id {track_id}; fix or remove one of the corrections")
    try:
        real.validate()
    except BoxesError as exc:
        raise DataError(f"corrected labels of sequence {seq}: {exc}") from None


# ---------------------------------------------------------------------------------- export
@dataclass(frozen=True)
class ExportSummary:
    out: Path
    corrected_sequences: list[str]
    applied: int
    warnings: list[str]


def export_label_02(data_root: str | Path, corrections: list[Annotation], out: str | Path,
                    database: str | Path | None = None, overwrite: bool = False
                    ) -> ExportSummary:
    """Write the corrected data root ``out`` (module docstring). ``corrections`` are the
    correction annotations of ``data_root``. An existing ``out`` is refused unless it is a
    previous export (:func:`tracker.outputs.check_output_folder`: its stamp says so, and it
    holds nothing else) and ``overwrite`` is given; then it is replaced whole.

    Each correction is checked again before anything is written (a database written by an
    older version may hold one out of range), naming its annotation."""
    root = Path(data_root).expanduser().resolve()
    out = Path(out).expanduser().absolute()
    label_dir = root / "training" / "label_02"
    if not label_dir.is_dir():
        raise DataError(f"{label_dir}: no label files to correct")
    if out.resolve() == root or root in out.resolve().parents:
        raise DataError(f"--out {out}: must not be inside the data root {root}")
    check_output_folder(out, overwrite, WRITER)
    by_seq: dict[str, list[Annotation]] = {}
    for a in sorted(corrections, key=lambda a: (a.created_utc, a.id or 0)):
        if a.correction is None:
            continue
        if Path(a.data_root).resolve() != root:
            raise DataError(f"annotation {a.id}: made on {a.data_root}, not {root}")
        try:
            correction = a.correction_dict
            if not isinstance(correction, dict) or correction.get("op") not in OPS:
                raise DataError("field correction: not a correction this program wrote")
            if "fields" in correction:
                check_fields(correction["fields"])
        except DataError as exc:
            raise DataError(f"annotation {a.id} ({a.uid}): {exc}; remove it (annotate remove "
                            f"{a.id}) and make it again") from None
        by_seq.setdefault(a.seq, []).append(a)
    unknown = sorted(set(by_seq) - {p.stem for p in label_dir.glob("*.txt")})
    if unknown:
        raise DataError(f"corrections for sequence(s) without a label file: {', '.join(unknown)}")

    applied, warnings, record = 0, [], []
    # Replaced whole (temporary sibling, then rename), checked again at the swap.
    with atomic_folder(out, overwrite=overwrite, writer=WRITER) as tmp:
        labels_out = tmp / "training" / "label_02"
        labels_out.mkdir(parents=True)
        for path in sorted(label_dir.glob("*.txt")):
            target = labels_out / path.name
            if path.stem not in by_seq:
                shutil.copyfile(path, target)
                continue
            result = apply_corrections(path, by_seq[path.stem])
            _check_unique_ids(target, result.text, path.stem)
            target.write_text(result.text)
            applied += len(result.applied)
            warnings += result.warnings
            record += [{"id": a.id, "uid": a.uid, "seq": a.seq, "frame": a.frame,
                        "frame_stop": a.frame_stop, "gt_id": a.gt_id, "author": a.author,
                        "note": a.note, "correction": a.correction_dict}
                       for a in result.applied]
        for name in ("calib", "oxts"):
            if (root / "training" / name).is_dir():
                shutil.copytree(root / "training" / name, tmp / "training" / name)
        for relative in ("training/velodyne", "training/image_02", "detections"):
            if (root / relative).exists():
                (tmp / relative).symlink_to(root / relative, target_is_directory=True)
        (tmp / MARKER).write_text(json.dumps({
            "data_root": str(root), "database": str(database) if database else None,
            "made_utc": utc_now(), "applied": record, "warnings": warnings}, indent=2) + "\n")
    return ExportSummary(out, sorted(by_seq), applied, warnings)
