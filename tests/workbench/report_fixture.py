"""A small real report folder following the report's contract, for the review page tests.

The contract (see :mod:`workbench.review.cli`): ``index.html`` whose gallery items and
error rows carry ``data-event-id`` (plus ``data-seq``, ``data-frame``), ``errors.csv`` with an
``event_id`` column, ``metrics.json`` naming ``data_root`` and ``results``, and PNG plots.
"""

from __future__ import annotations

import csv
import html
import json
from pathlib import Path

import numpy as np


def write_report(folder: Path, data_root: Path, results: Path, events: list[dict]) -> Path:
    """Write ``folder`` with a gallery of the first events and a table of all of them.

    ``events``: dicts with ``event_id``, ``seq``, ``frame``, ``kind``, ``description``.
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    gallery = []
    for i, e in enumerate(events[:4]):
        image = np.full((40, 60, 3), 40 * i, dtype=np.uint8)
        cv2.rectangle(image, (10, 10), (50, 30), (0, 0, 255), 2)
        cv2.imwrite(str(folder / f"event_{i}.png"), image)
        gallery.append(
            f'<figure class="item" data-event-id="{html.escape(e["event_id"])}" '
            f'data-seq="{e["seq"]}" data-frame="{e["frame"]}"><img src="event_{i}.png" '
            f'alt="event"><figcaption>{html.escape(e["description"])}</figcaption></figure>')
    rows = [f'<tr data-event-id="{html.escape(e["event_id"])}" data-seq="{e["seq"]}" '
            f'data-frame="{e["frame"]}"><td>{e["seq"]}</td><td>{e["frame"]}</td>'
            f'<td>{e["kind"]}</td><td>{html.escape(e["description"])}</td></tr>'
            for e in events]
    (folder / "index.html").write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>Error report</title></head>"
        "<body><h1>Error report</h1><section id='gallery'>" + "".join(gallery) +
        "</section><table id='errors'><thead><tr><th>seq</th><th>frame</th><th>kind</th>"
        "<th>what</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table></body></html>")
    with (folder / "errors.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["event_id", "seq", "frame", "kind", "description"])
        writer.writeheader()
        writer.writerows(events)
    (folder / "metrics.json").write_text(json.dumps(
        {"data_root": str(data_root), "results": str(results), "total": {"mota": 0.5}}))
    return folder


def report_events(data_root: Path, results: Path, seqs: list[str] | None = None) -> list[dict]:
    """The error events of a run, as the report lists them (the shared event ids)."""
    from tracker.metrics import EvalConfig, evaluate_dirs
    from workbench.analysis.events import ERROR_KINDS, describe_event, event_ids

    evaluation = evaluate_dirs(data_root, results, seqs, EvalConfig("car"))
    records = evaluation.records.of_kind(*ERROR_KINDS)
    ids = event_ids(records)
    return [{"event_id": str(ids[i]), "seq": str(records.sequence[i]),
             "frame": int(records.frame[i]), "kind": str(records.kind[i]),
             "description": describe_event(str(records.kind[i]), int(records.gt_id[i]),
                                           int(records.track_id[i]),
                                           int(records.previous_track_id[i]))}
            for i in range(len(records))]
