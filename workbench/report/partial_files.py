"""The report's partials on disk: one pair of files per sequence under a partials folder,
pickle-free, and what the gallery reads back of them.

``NAME.npz`` holds the arrays (the error rows' columns, the tracks' and detections' boxes, the
CLEAR MOT term arrays), packed into two members: their bytes one after the other and an index
(``__index__``, JSON: each array's dtype, byte offset and shape), because a member costs 0.1-0.4
ms to read whatever its size and a partial has some 200 arrays (:func:`pack_arrays`,
:func:`unpack_arrays`; a partial written before the packing, one member per array, reads as
well). ``NAME.json`` holds everything else, written last, so a partial with its JSON is whole
(:func:`write_partial`, :func:`read_partial`); a partials folder holds partials only
(:func:`check_partials_folder`).
:func:`gallery_sources` reads back only the boxes of the sequences whose errors the gallery
shows. The partial itself and its merge: :mod:`workbench.report.partial`.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.errors import DataError
from tracker.metrics import MotCounts
from tracker.metrics.hota import HotaCounts
from tracker.metrics.identity import IdentityCounts
from tracker.metrics.records import ErrorRecords
from tracker.outputs import atomic_file, write_file_atomically
from workbench.analysis.errors import CSV_COLUMNS, ErrorTable, csv_rows, per_event_columns
from workbench.analysis.histograms import BY_NAME, ConditionHistogram, ConditionValues
from workbench.report.partial import (
    DecisionSummary,
    FragileDecisions,
    MatchingPart,
    SequencePartial,
)

# ------------------------------------------------------------------------------ files
_INDEX, _BYTES = "__index__", "__bytes__"


def pack_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Two npz members for ``arrays``: their bytes one after the other (each at a multiple of
    8) and the index that takes them apart again, UTF-8 JSON of key -> [dtype, byte offset,
    shape] (module docstring)."""
    index: dict[str, list] = {}
    parts, offset = [], 0
    for key, value in arrays.items():
        value = np.asarray(value)            # (ascontiguousarray would make a 0-d array 1-d)
        if value.dtype.hasobject:
            raise TypeError(f"{key}: object arrays cannot be written without pickle")
        index[key] = [value.dtype.str, offset, list(value.shape)]
        raw = np.ascontiguousarray(value.reshape(-1)).view(np.uint8)
        pad = -len(raw) % 8
        parts += [raw, np.zeros(pad, np.uint8)]
        offset += len(raw) + pad
    return {_BYTES: np.concatenate(parts) if parts else np.zeros(0, np.uint8),
            _INDEX: np.frombuffer(json.dumps(index).encode(), np.uint8)}


def unpack_arrays(z, wanted=lambda key: True) -> dict[str, np.ndarray]:
    """The arrays of an open npz ``z`` whose key ``wanted`` accepts: each a copy (so a kept
    array does not hold the whole buffer), as written; a partial of one member per array
    (written before the packing) the same."""
    if _INDEX not in z.files:
        return {k: z[k] for k in z.files if wanted(k)}
    index = json.loads(z[_INDEX].tobytes().decode())
    buffer = z[_BYTES]
    out = {}
    for key, (dtype, offset, shape) in index.items():
        if wanted(key):
            count = math.prod(shape)
            out[key] = np.frombuffer(buffer, np.dtype(dtype), count, offset
                                     ).reshape(shape).copy()
    return out


def _boxes_arrays(prefix: str, boxes: BoxesCam) -> dict[str, np.ndarray]:
    return {f"{prefix}.{f.name}": getattr(boxes, f.name) for f in fields(BoxesCam)}


def _boxes(arrays, prefix: str) -> BoxesCam:
    return BoxesCam(**{f.name: arrays[f"{prefix}.{f.name}"] for f in fields(BoxesCam)})


def _table_arrays(table: ErrorTable) -> dict[str, np.ndarray]:
    out = {f"records.{f.name}": getattr(table.records, f.name) for f in fields(ErrorRecords)}
    out.update({f"conditions.{k}": v for k, v in table.conditions.values.items()})
    out.update({f"removed_by.{k}": v for k, v in table.removed_by.items()})
    for f in per_event_columns():            # (text columns read back are Python strings)
        column = getattr(table, f.name)
        out[f"errors.{f.name}"] = column.astype(str) if column.dtype == object else column
    out["errors.event_id"] = table.event_id
    out["errors.box2d_px"] = table.box2d_px
    return out


def _table(arrays: dict[str, np.ndarray]) -> ErrorTable:
    def part(prefix: str) -> dict[str, np.ndarray]:
        return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}

    # Text columns as Python strings: a fixed-width column of the merged table would cost 4
    # bytes x the longest text of all rows for every row (3 KB a row on KITTI, 0.5 KB so).
    columns = {k: v.astype(object) if v.dtype.kind == "U" and k != "event_id" else v
               for k, v in part("errors.").items()}
    return ErrorTable(ErrorRecords(**part("records.")), columns.pop("event_id"),
                      columns.pop("box2d_px"), ConditionValues(part("conditions.")),
                      removed_by=part("removed_by."), **columns)


def _counts_record(counts: MotCounts | None, arrays: dict, key: str) -> dict | None:
    if counts is None:
        return None
    record = {}
    for f in fields(MotCounts):
        if f.name.endswith("_terms"):
            arrays[f"{key}.{f.name}"] = getattr(counts, f.name)
        else:
            record[f.name] = int(getattr(counts, f.name))
    return record


def _counts(record: dict | None, arrays, key: str) -> MotCounts | None:
    if record is None:
        return None
    return MotCounts(**record, motp_terms=arrays[f"{key}.motp_terms"],
                     modp_terms=arrays[f"{key}.modp_terms"])


def write_partial(folder: Path, partial: SequencePartial) -> None:
    """``folder/NAME.npz`` then ``folder/NAME.json`` (module docstring), each whole or
    absent."""
    folder.mkdir(parents=True, exist_ok=True)
    p = partial
    arrays = {**_table_arrays(p.errors), **_boxes_arrays("tracks", p.tracks),
              **_boxes_arrays("detections", p.detections)}
    for mode, h in p.hota.items():
        arrays.update({f"hota.{mode}.{f.name}": getattr(h, f.name) for f in fields(HotaCounts)})
    for h in p.histograms:
        key = f"hist.{h.condition.name}"
        arrays.update({f"{key}.detections": h.detections, f"{key}.links": h.links,
                       f"{key}.link_errors": h.link_errors})
        arrays.update({f"{key}.errors.{k}": v for k, v in h.errors.items()})
        arrays.update({f"{key}.codes.{k}": v for k, v in h.codes.items()})
    record = {"name": p.name, "num_frames": p.num_frames, "missing": p.missing,
              "counts": _counts_record(p.counts, arrays, "counts"),
              "hota": list(p.hota), "histograms": [h.condition.name for h in p.histograms],
              "identity": None if p.identity is None else
              {"idtp": p.identity.idtp, "idfn": p.identity.idfn, "idfp": p.identity.idfp},
              "oracles": None if p.oracles is None else
              {name: _counts_record(c, arrays, f"oracle.{name}") for name, c in p.oracles.items()},
              "sources": p.sources, "baseline_reproduced": p.baseline_reproduced,
              "decisions": None, "matching": None, "model": p.model,
              "timings_s": p.timings_s}
    if p.decisions is not None:
        d = p.decisions
        record["decisions"] = {"count": d.count}
        arrays["decisions.correct_counts"] = d.correct_counts
        arrays["decisions.wrong_counts"] = d.wrong_counts
        arrays.update({f"fragile.{f.name}": getattr(d.fragile, f.name)
                       for f in fields(FragileDecisions)})
    if p.matching is not None:
        m = p.matching
        record["matching"] = {"methods": list(m.scores), "true_detections": m.true_detections,
                              "has_images": m.has_images, "learned": m.learned,
                              "trained_on": m.trained_on}
        arrays.update({f"matching.{k}": v for k, v in m.scores.items()})
        arrays["matching_positive"] = m.positive
    with atomic_file(folder / f"{p.name}.csv", "w", newline="") as f:
        write_csv_rows(f, p.errors)
    with atomic_file(folder / f"{p.name}.npz", "wb") as f:
        np.savez(f, **pack_arrays(arrays))
    write_file_atomically(folder / f"{p.name}.json", json.dumps(record, allow_nan=True) + "\n")


_PARTIAL_FILE = re.compile(r"[^/]+\.(?:json|npz|csv)|\..+\.tmp-\d+(?:\.\w+)?")


def check_partials_folder(folder: Path) -> Path:
    """``folder`` for partials (created): refused (DataError) when it holds anything else
    than partials and their temporaries (the writer rule, :mod:`tracker.outputs`)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise DataError(f"--write-partials {folder}: not a folder")
    if folder.is_dir():
        foreign = sorted(e.name for e in folder.iterdir() if not _PARTIAL_FILE.fullmatch(e.name))
        if foreign:
            raise DataError(f"--write-partials {folder}: holds {foreign[0]}, not a partial "
                            f"(a folder of partials holds NAME.json, NAME.npz and NAME.csv only)")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def read_partial(folder: Path, name: str, boxes: bool = True) -> SequencePartial:
    """The partial of sequence ``name`` under ``folder`` (DataError when it is not there);
    without ``boxes`` its tracks and detections are left on disk (empty here: the merge does
    not read them, the gallery reads them back for the sequences it shows)."""
    path = folder / f"{name}.json"
    if not path.is_file():
        raise DataError(f"{path}: no partial of sequence {name} (python -m workbench.report "
                        f"--write-partials {folder} --seqs {name} writes it)")
    r = json.loads(path.read_text())
    skipped = () if boxes else ("tracks.", "detections.")
    with np.load(folder / f"{name}.npz", allow_pickle=False) as z:
        arrays = unpack_arrays(z, lambda k: not (skipped and k.startswith(skipped)))
    histograms = []
    for cname in r["histograms"]:
        key = f"hist.{cname}"
        errors_prefix, codes_prefix = f"{key}.errors.", f"{key}.codes."
        histograms.append(ConditionHistogram(
            BY_NAME[cname], arrays[f"{key}.detections"], arrays[f"{key}.links"],
            arrays[f"{key}.link_errors"],
            {k[len(errors_prefix):]: v for k, v in arrays.items() if k.startswith(errors_prefix)},
            {k[len(codes_prefix):]: v for k, v in arrays.items() if k.startswith(codes_prefix)}))
    decisions = None
    if r["decisions"] is not None:
        decisions = DecisionSummary(
            r["decisions"]["count"], arrays["decisions.correct_counts"],
            arrays["decisions.wrong_counts"],
            FragileDecisions(**{f.name: arrays[f"fragile.{f.name}"]
                                for f in fields(FragileDecisions)}))
    matching = None
    if r["matching"] is not None:
        m = r["matching"]
        matching = MatchingPart({k: arrays[f"matching.{k}"] for k in m["methods"]},
                                arrays["matching_positive"], m["true_detections"],
                                m["has_images"], m["learned"], m["trained_on"])
    return SequencePartial(
        r["name"], r["num_frames"], r["missing"], _counts(r["counts"], arrays, "counts"),
        {mode: HotaCounts(**{f.name: arrays[f"hota.{mode}.{f.name}"]
                             for f in fields(HotaCounts)}) for mode in r["hota"]},
        None if r["identity"] is None else IdentityCounts(**r["identity"]), histograms,
        None if r["oracles"] is None else
        {n: _counts(c, arrays, f"oracle.{n}") for n, c in r["oracles"].items()},
        r["sources"], r["baseline_reproduced"], decisions, matching, r["model"],
        r["timings_s"], _table(arrays),
        *((_boxes(arrays, "tracks"), _boxes(arrays, "detections")) if boxes else
          (BoxesCam.empty(), BoxesCam.empty())))


# ------------------------------------------------------------------------------ the merge


# ------------------------------------------------------------------------------ the gallery
@dataclass(frozen=True, eq=False)
class GalleryRun:
    """What :func:`workbench.report.gallery.render` reads of a run: the sequence (images and
    labels read from the data root), the class, the tracks and the detections."""

    sequence: object
    cls: str
    tracks: BoxesCam
    detections: BoxesCam


@dataclass(frozen=True, eq=False)
class GallerySource:
    """A sequence for the gallery: its :class:`GalleryRun` as ``run``, as the analysis has it."""

    run: GalleryRun


def read_error_table(folder: Path, name: str) -> ErrorTable:
    """Only the error table of sequence ``name``'s partial under ``folder`` (the rest stays on
    disk): what errors.csv and the comparison stream, one sequence at a time."""
    prefixes = ("records.", "conditions.", "removed_by.", "errors.")
    with np.load(Path(folder) / f"{name}.npz", allow_pickle=False) as z:
        return _table(unpack_arrays(z, lambda k: k.startswith(prefixes)))


def gallery_sources(data, names: set[str]) -> dict[str, GallerySource]:
    """The runs of the sequences ``names`` of a report (:class:`~.build.ReportData`), their
    boxes read back from their partials (only the boxes: the rest of a partial stays on
    disk)."""
    from tracker.sequence import Sequence

    o = data.options
    out = {}
    for name in sorted(names):
        with np.load(Path(data.partials) / f"{name}.npz", allow_pickle=False) as z:
            arrays = unpack_arrays(z, lambda k: k.startswith(("tracks.", "detections.")))
        tracks, detections = _boxes(arrays, "tracks"), _boxes(arrays, "detections")
        out[name] = GallerySource(GalleryRun(Sequence(o.root, name, detections=o.dets), o.cls,
                                             tracks, detections))
    return out


def all_error_tables(data) -> Iterator[ErrorTable]:
    """Every error row of a report (:class:`~.build.ReportData`), one sequence's table at a
    time, in errors.csv's order: read back from the partials when the page lists fewer
    (:mod:`.listing`)."""
    if not data.errors_capped:
        yield data.errors
        return
    for name in data.options.seqs:
        table = read_error_table(Path(data.partials), name)
        yield replace(table, removed_by={}) if data.error_counts.uneven_removed_by else table


#: Rows of errors.csv made at a time (a row's text depends on that row alone).
CSV_CHUNK_ROWS = 2000


def write_csv_rows(f, table: ErrorTable) -> None:
    """The rows of ``table`` as errors.csv rows (:func:`workbench.analysis.errors.csv_rows`,
    no header) into the open text file ``f``, a chunk of rows at a time, so its rows as dicts
    never all exist at once."""
    writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
    for start in range(0, len(table), CSV_CHUNK_ROWS):
        writer.writerows(csv_rows(table[start:start + CSV_CHUNK_ROWS]))


def error_csv_parts(data) -> list[Path] | None:
    """The partials' errors.csv rows of a report (:class:`~.build.ReportData`), in its
    sequences' order, when they make its errors.csv as they are (None: format the rows again,
    :func:`all_error_tables`: a partial without them, or blame of some sequences only, whose
    merged table has no removed_by column)."""
    if data.partials is None or data.error_counts.uneven_removed_by:
        return None
    parts = [Path(data.partials) / f"{name}.csv" for name in data.options.seqs]
    return parts if all(p.is_file() for p in parts) else None
