"""``python -m workbench.review``: the report, served locally, with a tag selector on each error.

    python -m workbench.review --report DIR [--db PATH] [--data ROOT] [--results DIR]
                               [--port N] [--bind ADDR] [--recordings DIR]
                               [--no-viewer] [--no-selection]

Serves the report folder (``index.html``, its PNGs, ``metrics.json``, ``errors.csv``) on
127.0.0.1 with the standard library's HTTP server, and injects one script and one style sheet
(``/_review/review.js``, ``/_review/review.css``, from this package; no build step, nothing
fetched from elsewhere) into every HTML page. The script gives every element carrying
``data-event-id="SEQ:FRAME:KIND:GT_ID:TRACK_ID"`` (gallery items, error rows) the tags that
apply to its event, a tag selector, a note field and a Save button, and adds a toolbar that
filters the items by tag and by source. Saving POSTs to the server, which checks the request
and writes to the same SQLite store as ``python -m workbench.annotate`` (a human tag on the
event: ``target = event``); a reload shows what is stored.

The viewer (:mod:`.review_viewer`): every link ``_review/view?seq=S&frame=N&box=K`` of the
report (gallery items, error rows, blame cells: :func:`workbench.report.html.viewer_link`) is
answered with a redirect to rerun's web viewer on that sequence's recording at frame N, paused,
error box K of the frame selected (:func:`workbench.analysis.errors.box_instances`), in the
recording's own layout (a local Rerun DB, :mod:`workbench.replay.catalog`, on
127.0.0.1); a recording not yet made is rendered first by the replay, with the report's run
(``--recordings DIR``, default ``recordings/review/NAME-HASH``), while a page shows its
progress. ``GET /_review/recordings/SEQ.rrd`` downloads one. ``GET /_review/api/selection``
reads what the user selected in the last viewer page opened from the report (through ``rerun
mcp``, :mod:`workbench.replay.viewer_control`) and which of the report's events that is; the
page's "viewer selection" bar tags them.

What the page needs from the report (the contract with ``workbench.report``):

* ``index.html``; every gallery item and error row carries ``data-event-id`` (a ``<tr>`` gets
  a review cell, any other element a review box appended inside it);
* ``errors.csv`` with an ``event_id`` column: the events that may be tagged (others are refused);
  its ``sequence``, ``frame``, ``error`` and ``gt_id`` columns name the events on each error
  box, for the viewer's selection (without them a selection names no event);
* the data root and the run: ``--data`` / ``--results``, else ``metrics.json``'s ``data_root``
  (or ``data``) and ``results`` keys (relative paths are taken from the current folder); the
  data root picks the default database and every tag is checked against its labels.

HTTP API (JSON): ``GET /_review/api/recordings/SEQ`` (``state`` ready / rendering / failed,
``done`` and ``total`` frames, ``message``; starts the rendering), ``GET /_review/api/selection``
(``events``: the report's event ids the viewer's selection names, ``sequence``, ``frame``,
``items``), ``GET /_review/api/state`` (vocabulary, tags per event), ``POST
/_review/api/tags`` ``{"event_id", "tag", "note", "uid"}`` (201 with the event's tags; 400 with
``{"error"}`` when refused: nothing written), ``DELETE /_review/api/tags/ID`` (a human tag made
on an event of this report).

The HTTP server, its limits and its exposure: :mod:`.review_server` (binds 127.0.0.1 unless
``--bind ADDR`` is given; anyone who can reach the port can write tags).
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import sys
import threading
from dataclasses import asdict
from pathlib import Path

from tracker.cli.common import run_command
from tracker.errors import DataError
from workbench.annotate.review_server import DEFAULT_PORT

MAX_NOTE_CHARS = 2000


# ---------------------------------------------------------------------------------- the app
class ReviewApp:
    """What the server knows: the report's events, the database, the data root and the run."""

    def __init__(self, report: Path, db: Path, data_root: Path, results: Path | None = None,
                 model: str | None = None, viewer=None):
        """``viewer``: the :class:`~workbench.annotate.review_viewer.ReviewViewer` behind the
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
        there when missing; default :func:`~workbench.annotate.recordings.default_folder`);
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
            from workbench.annotate.recordings import (
                RecordingJobs,
                default_folder,
                replay_arguments,
            )
            from workbench.annotate.review_viewer import ReviewViewer, read_report_boxes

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


# ---------------------------------------------------------------------------------- the CLI
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench.review", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--report", type=Path, required=True,
                        help="report folder (index.html, errors.csv, metrics.json)")
    parser.add_argument("--db", type=Path, default=None,
                        help="annotation database (default: the data root's, see "
                             "python -m workbench.annotate info)")
    parser.add_argument("--data", type=Path, default=None,
                        help="data root (default: the report's metrics.json data_root)")
    parser.add_argument("--results", type=Path, default=None,
                        help="the run's results folder (default: metrics.json results)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"port 0 to 65535 (default {DEFAULT_PORT}; 0 = any free port)")
    parser.add_argument("--bind", default=None,
                        help="address to serve on (default 127.0.0.1: this machine only; any "
                             "other address lets everyone who reaches it write tags)")
    parser.add_argument("--recordings", type=Path, default=None,
                        help="folder of the report's recordings, SEQ.rrd (rendered there on "
                             "first use; default recordings/review/NAME-HASH)")
    parser.add_argument("--no-viewer", action="store_true",
                        help="no viewer links (no recordings, no rerun)")
    parser.add_argument("--no-selection", action="store_true",
                        help="do not read the viewer's selection (no rerun mcp child)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from workbench.annotate.review_server import ReviewServer, check_port, is_loopback

    check_port(args.port)                   # before reading the report
    app = ReviewApp.from_report(args.report, args.db, args.data, args.results,
                                recordings=args.recordings, viewer=not args.no_viewer,
                                selection=not args.no_selection)
    host = args.bind if args.bind is not None else "127.0.0.1"
    server = ReviewServer(app, host, args.port, allow_remote=args.bind is not None)
    if not is_loopback(host):
        print(f"warning: serving on {host}: everyone who can reach port "
              f"{server.server_address[1]} can read the report and write tags",
              file=sys.stderr)
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown).start())
    print(f"review page: {server.url} ({len(app.events)} events of {app.report}); tags go to "
          f"{app.db}; Ctrl-C to stop", flush=True)
    if app.viewer is not None:
        print(f"viewer links open rerun's web viewer (on 127.0.0.1); recordings in "
              f"{app.viewer.jobs.folder} (rendered on first use)", flush=True)
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()
        if app.viewer is not None:
            app.viewer.close()
    print("review server stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
