"""The review app behind ``python -m workbench.review`` (:mod:`workbench.review.cli`): the
report's events, the annotation database, the data root and the run, and the JSON API the
review page calls (:class:`ReviewApp`; the HTTP server: :mod:`workbench.review.server`)."""

from __future__ import annotations

import csv
import json
import threading
from dataclasses import asdict
from pathlib import Path

from tracker.errors import DataError

MAX_NOTE_CHARS = 2000


# ---------------------------------------------------------------------------------- the app
class ReviewApp:
    """What the server knows: the report's events, the database, the data root and the run."""

    def __init__(self, report: Path, db: Path, data_root: Path, results: Path | None = None,
                 model: str | None = None, viewer=None):
        """``viewer``: the :class:`~workbench.review.viewer.ReviewViewer` behind the
        report's viewer links (None: the links answer 503, saying why)."""
        from workbench.annotate.references import DataIndex

        self.viewer = viewer
        self.report = Path(report).resolve()
        self.db = Path(db)
        self.data_root = Path(data_root).expanduser().resolve()
        self.results = str(Path(results).resolve()) if results is not None else None
        self.model = model
        self.index = DataIndex(self.data_root)
        self.events = read_report_events(self.report)
        self._index_lock = threading.Lock()       # DataIndex caches are not thread-safe

    @classmethod
    def from_report(cls, report: Path, db: Path | None, data_root: Path | None,
                    results: Path | None, recordings: Path | None = None,
                    viewer: bool = True, selection: bool = True) -> ReviewApp:
        """The app of a report folder; ``recordings``: where its recordings are (rendered
        there when missing; default :func:`~workbench.review.recordings.default_folder`);
        ``viewer`` False: no viewer links; ``selection`` False: no ``rerun mcp``."""
        from workbench.annotate.store import default_db_path

        report = Path(report)
        if not (report / "index.html").is_file():
            raise DataError(f"--report {report}: no index.html (a folder written by "
                            f"python -m workbench.report)")
        metrics = {}
        metrics_path = report / "metrics.json"
        if metrics_path.is_file():
            try:
                metrics = json.loads(metrics_path.read_text())
            except json.JSONDecodeError as exc:
                raise DataError(f"{metrics_path}:{exc.lineno}: not JSON ({exc.msg})") from None
        if data_root is None:
            named = metrics.get("data_root") or metrics.get("data")
            if not named:
                raise DataError(f"{metrics_path} names no data_root: pass --data ROOT (the data "
                                f"the report was made on)")
            data_root = Path(named)
            if not (data_root / "training").is_dir():
                raise DataError(f"{metrics_path}: its data root {named!r} is not a data root "
                                f"seen from here ({data_root.resolve()}; a relative path is "
                                f"relative to where the report was made): pass --data ROOT")
        if results is None and metrics.get("results"):
            results = Path(metrics["results"])
            if not results.is_dir():
                raise DataError(f"{metrics_path}: its results folder {str(results)!r} is not a "
                                f"folder seen from here: pass --results DIR")
        model = metrics.get("model")
        if results is not None and model is None:
            from tracker.outputs import load_manifest

            model = load_manifest(results).get("model_path")
        db = db if db is not None else default_db_path(data_root)
        review_viewer = None
        if viewer:
            from workbench.review.recordings import (
                RecordingJobs,
                default_folder,
                replay_arguments,
            )
            from workbench.review.viewer import ReviewViewer, read_report_boxes

            arguments = replay_arguments({**metrics, "data": str(Path(data_root).resolve()),
                                          "results": str(Path(results).resolve())
                                          if results is not None else None,
                                          # saved tracks are replayed as they are: no model
                                          "model": model if results is None else None})
            sequences = set(metrics.get("sequences") or
                            {e.split(":")[0] for e in read_report_events(report)})
            folder = recordings if recordings is not None else default_folder(report, arguments)
            review_viewer = ReviewViewer(RecordingJobs(folder, arguments, sequences),
                                         read_report_boxes(report), selection=selection)
        return cls(report, db, data_root, results, model, review_viewer)

    # ------------------------------------------------------------------------------ api
    def state(self) -> dict:
        from workbench.annotate.records import login_name
        from workbench.annotate.store import AnnotationStore
        from workbench.annotate.summary import tags_by_event

        with AnnotationStore(self.db, readonly=True) as store:
            vocabulary = [asdict(t) for t in store.tags()]
            tags = tags_by_event(store, self.events, data_root=self.data_root,
                                 results=self.results)
        return {"vocabulary": vocabulary, "author": login_name(), "database": str(self.db),
                "data_root": str(self.data_root), "results": self.results,
                "events": {e: [asdict(t) for t in items] for e, items in tags.items()}}

    def event_tags(self, event_id: str) -> list[dict]:
        from workbench.annotate.summary import tags_by_event

        tags = tags_by_event(self.db, [event_id], data_root=self.data_root,
                             results=self.results)
        return [asdict(t) for t in tags[event_id]]

    def save(self, payload) -> dict:
        """Check and store one human tag on an event; DataError (nothing written) when refused."""
        from workbench.annotate.records import UID, Annotation
        from workbench.annotate.references import check_annotation, parse_event_id
        from workbench.annotate.store import AnnotationStore

        if not isinstance(payload, dict):
            raise DataError("expected a JSON object")
        unknown = set(payload) - {"event_id", "tag", "note", "uid"}
        if unknown:
            raise DataError(f"unknown field(s): {', '.join(sorted(unknown))}")
        event_id, tag = payload.get("event_id"), payload.get("tag")
        note, uid = payload.get("note", ""), payload.get("uid")
        if not isinstance(event_id, str) or event_id not in self.events:
            raise DataError(f"field event_id: {event_id!r} is not an event of this report "
                            f"({self.report / 'errors.csv'})")
        if not isinstance(tag, str) or not tag:
            raise DataError("field tag: choose a tag")
        if not isinstance(note, str) or len(note) > MAX_NOTE_CHARS:
            raise DataError(f"field note: text of at most {MAX_NOTE_CHARS} characters")
        if uid is not None and (not isinstance(uid, str) or not UID.match(uid)):
            raise DataError("field uid: 32 lower-case hex digits")
        key = parse_event_id(event_id)
        extra = {"uid": uid} if uid is not None else {}
        annotation = Annotation(data_root=str(self.data_root), seq=key.seq, frame=key.frame,
                                target="event", event_id=event_id, tag=tag, note=note.strip(),
                                source="human", results=self.results, model=self.model, **extra)
        with AnnotationStore(self.db, readonly=True) as store:
            store.check_tag(tag)
        with self._index_lock:
            check_annotation(self.index, annotation, require_results=False)
        with AnnotationStore(self.db) as store:
            (stored,) = store.add([annotation])
        return {"annotation": stored.as_dict(), "tags": self.event_tags(event_id)}

    def delete(self, annotation_id: int) -> dict:
        from workbench.annotate.store import AnnotationStore

        if not self.db.is_file():
            raise DataError(f"no annotation {annotation_id}")
        with AnnotationStore(self.db) as store:
            a = store.get(annotation_id)
            if a is None or a.target != "event" or a.event_id not in self.events:
                raise DataError(f"no annotation {annotation_id} on an event of this report")
            if a.source != "human":
                raise DataError(f"annotation {annotation_id} is automatic: rerun `annotate "
                                f"auto` with other thresholds instead")
            store.remove([annotation_id])
        return {"removed": annotation_id, "tags": self.event_tags(a.event_id)}


def read_report_events(report: Path) -> dict[str, int]:
    """The event ids of the report's ``errors.csv`` (id -> row number)."""
    path = Path(report) / "errors.csv"
    if not path.is_file():
        raise DataError(f"{path}: not found (the report's table of error events)")
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames or "event_id" not in reader.fieldnames:
            raise DataError(f"{path}:1: no event_id column (header: "
                            f"{', '.join(reader.fieldnames or [])})")
        from workbench.annotate.references import parse_event_id

        events = {}
        for n, row in enumerate(reader, start=1):
            try:
                events[str(parse_event_id(row["event_id"]))] = n
            except DataError as exc:
                raise DataError(f"{path}:{reader.line_num}: field event_id: {exc}") from None
    return events
