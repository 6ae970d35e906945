"""The report's two data files: ``metrics.json`` (:func:`metrics_payload`) and ``errors.csv``
(every error row, streamed one sequence's table at a time when the page lists fewer:
:func:`workbench.report.partial_files.all_error_tables`)."""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Iterable
from pathlib import Path

from tracker.metrics import finite_or_none, finite_values
from workbench.analysis.blame import ORACLE_RUNS
from workbench.analysis.errors import CSV_COLUMNS, ErrorTable
from workbench.report.build import MatchingReport, ReportData
from workbench.report.partial_files import all_error_tables, error_csv_parts, write_csv_rows
from workbench.report.sequence_metrics import SequenceMetrics

#: The text a spooled section stands as in the payload (no metric's text starts with NUL).
SPOOLED = "\0spooled:"


def spooled(section: str) -> str:
    """The payload's stand-in for a per-sequence dict held in the report's spool
    (:class:`~workbench.report.sequence_metrics.SequenceMetrics`, its ``section``):
    :func:`write_metrics` writes the spool's entries in its place."""
    return SPOOLED + section


def metrics_payload(data: ReportData) -> dict:
    """The content of metrics.json (strict JSON: undefined ratios are null), its per-sequence
    dicts as :func:`spooled` stand-ins."""
    o = data.options
    payload = {
        # Absolute paths: the review server resolves the data and the run from them.
        "data": str(Path(o.root).resolve()), "sequences": list(o.seqs), "class": o.cls,
        "mode": o.mode, "detections": str(Path(o.dets).resolve()) if o.dets else None,
        "results": str(Path(o.results).resolve()) if o.results else None,
        # The review server replays the run with the same model (its viewer links).
        "model": str(Path(o.model).resolve()) if o.model else None,
        "config": data.config.as_dict() if data.config else None,
        "models": data.models,
        "total": finite_values(data.total.as_dict()) if data.total else None,
        "per_sequence": spooled("clear"),
        "hota": {mode: {"total": finite_values(h.as_dict()),
                        "per_sequence": spooled(f"hota/{mode}")}
                 for mode, h in data.hota.items()},
        "errors": dict(data.error_counts.kinds),
        "error_codes": dict(data.error_counts.codes),
        "identity": ({"mode": data.config.mode, "total": data.identity.as_dict(),
                      "per_sequence": spooled("identity")}
                     if data.identity is not None else None),
        "matching": _matching_payload(data.matching),
        "histograms": [h.as_dict() for h in data.histograms],
        "oracle_mota": {k: finite_or_none(v) for k, v in data.oracle_mota.items()},
        "oracle_runs": {k: list(v) for k, v in ORACLE_RUNS.items()},
        "oracle_sources": data.oracle_sources,
        "oracle_notes": data.oracle_notes,
        "baseline_reproduced": data.baseline_reproduced,
        "blame": data.error_counts.blame_counts() if data.has_blame else None,
        "timings_s": {k: round(v, 3) for k, v in data.timings_s.items()},
        "annotations": _annotations_payload(data),
    }
    if data.comparison is not None:
        c = data.comparison
        payload["compare"] = {"other": c.other, "changed": c.changed,
                              "deltas": {k: {"this": finite_or_none(a), "other": finite_or_none(b),
                                             "delta": finite_or_none(a - b)}
                                         for k, (a, b) in c.deltas.items()},
                              "fixed": len(c.fixed), "introduced": int(len(c.introduced))}
    return payload


def _matching_payload(matching: MatchingReport | None) -> dict | None:
    if matching is None:
        return None
    return {"methods": {m: {"error_rate": finite_or_none(r.error_rate),
                            "positive_error_rate": finite_or_none(r.positive_error_rate),
                            "negative_error_rate": finite_or_none(r.negative_error_rate),
                            "errors": r.errors,
                            "pooled_error_rate": finite_or_none(r.pooled_error_rate),
                            "thresholds": {s: finite_or_none(v) for s, v in r.thresholds.items()}}
                for m, r in matching.table.items()},
            "counts": matching.counts, "notes": matching.notes,
            "labelled_sequences": matching.labelled_sequences}


def _annotations_payload(data: ReportData) -> dict | None:
    """Tags per failure, grouped by tag with the human / auto split (None without a db)."""
    if data.options.db is None:
        return None
    table = data.tag_table
    return {"db": str(data.options.db), "split": table.split,
            "by_tag": {tag: {"events": events, "human": human, "auto": auto, "both": both}
                       for tag, (events, human, auto, both) in table.rows.items()}}


def write_data(data: ReportData, out: Path) -> None:
    """metrics.json and errors.csv into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    write_metrics(data, out / "metrics.json")
    parts = error_csv_parts(data)
    if parts is None:
        write_errors_csv(out / "errors.csv", all_error_tables(data))
        return
    with open(out / "errors.csv", "w", newline="") as f:      # the map step's rows, as made
        csv.DictWriter(f, fieldnames=CSV_COLUMNS).writeheader()
        for part in parts:
            with open(part, newline="") as rows:
                shutil.copyfileobj(rows, f)


def write_metrics(data: ReportData, path: Path) -> None:
    """metrics.json: :func:`write_json` of :func:`metrics_payload`."""
    write_json(metrics_payload(data), data.sequences, path)


def write_json(payload: dict, sequences: SequenceMetrics, path: Path) -> None:
    """The bytes ``json.dump(payload, f, indent=1)`` writes of ``payload`` with its
    :func:`spooled` stand-ins replaced by the dicts of ``sequences``' sections, streamed: the
    encoder's pieces are written as they come and each stand-in's section is copied from the
    spool at the encoder's indentation, so a fleet's per-sequence metrics (~9 kB of JSON a
    sequence) are never in memory. Stand-ins are dict values (the encoder yields a dict's
    string value as a piece of its own; in a list it would be written as text)."""
    stand_in = json.dumps(SPOOLED)[:-1]           # the encoded stand-ins' common start
    level = 0
    with open(path, "w") as f:
        for chunk in json.JSONEncoder(indent=1, allow_nan=False).iterencode(payload):
            if chunk.startswith(stand_in):
                sequences.write_section(f, json.loads(chunk)[len(SPOOLED):], level + 1)
                continue
            f.write(chunk)
            if "\n" in chunk:                    # the encoder's indentation: its items' level
                tail = chunk[chunk.rindex("\n") + 1:]
                level = len(tail) - len(tail.lstrip(" "))
        f.write("\n")


def write_errors_csv(path: Path, tables: Iterable[ErrorTable]) -> None:
    """errors.csv (:func:`workbench.analysis.errors.csv_rows`) of the rows of ``tables`` in
    turn, a chunk of rows at a time (the same bytes as
    :func:`workbench.analysis.errors.write_csv` of their concatenation)."""
    with open(path, "w", newline="") as f:
        csv.DictWriter(f, fieldnames=CSV_COLUMNS).writeheader()
        for table in tables:
            write_csv_rows(f, table)
