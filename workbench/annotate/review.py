"""``python -m workbench.review``: the report, served locally, with a tag selector on each error.

    python -m workbench.review --report DIR [--db PATH] [--data ROOT] [--results DIR]
                               [--port N] [--bind ADDR]

Serves the report folder (``index.html``, its PNGs, ``metrics.json``, ``errors.csv``) on
127.0.0.1 with the standard library's HTTP server, and injects one script and one style sheet
(``/_review/review.js``, ``/_review/review.css``, from this package; no build step, nothing
fetched from elsewhere) into every HTML page. The script gives every element carrying
``data-event-id="SEQ:FRAME:KIND:GT_ID:TRACK_ID"`` (gallery items, error rows) the tags that
apply to its event, a tag selector, a note field and a Save button, and adds a toolbar that
filters the items by tag and by source. Saving POSTs to the server, which checks the request
and writes to the same SQLite store as ``python -m workbench.annotate`` (a human tag on the
event: ``target = event``); a reload shows what is stored.

What the page needs from the report (the contract with ``workbench.report``):

* ``index.html``; every gallery item and error row carries ``data-event-id`` (a ``<tr>`` gets
  a review cell, any other element a review box appended inside it);
* ``errors.csv`` with an ``event_id`` column: the events that may be tagged (others are refused);
* the data root and the run: ``--data`` / ``--results``, else ``metrics.json``'s ``data_root``
  (or ``data``) and ``results`` keys (relative paths are taken from the current folder); the
  data root picks the default database and every tag is checked against its labels.

HTTP API (JSON): ``GET /_review/api/state`` (vocabulary, tags per event), ``POST
/_review/api/tags`` ``{"event_id", "tag", "note", "uid"}`` (201 with the event's tags; 400 with
``{"error"}`` when refused: nothing written), ``DELETE /_review/api/tags/ID`` (a human tag made
on an event of this report).

Exposure: binds 127.0.0.1 unless ``--bind ADDR`` is given explicitly (the library refuses any
other address without ``allow_remote``); anyone who can reach the port can write tags. On
loopback, requests whose ``Host`` is not this server's address are refused (against DNS
rebinding); writes
need ``Content-Type: application/json`` and, when the browser sends one, a same-origin
``Origin`` (a page on another site cannot post tags through the reviewer's browser).
"""

from __future__ import annotations

import argparse
import csv
import ipaddress
import json
import mimetypes
import re
import signal
import socket
import sys
import threading
from dataclasses import asdict
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

from tracker.cli.common import run_command
from tracker.errors import DataError

STATIC = Path(__file__).parent / "static"
PREFIX = "/_review/"
MAX_BODY_BYTES = 64 * 1024
MAX_NOTE_CHARS = 2000
DEFAULT_PORT = 8765


# ---------------------------------------------------------------------------------- the app
class ReviewApp:
    """What the server knows: the report's events, the database, the data root and the run."""

    def __init__(self, report: Path, db: Path, data_root: Path, results: Path | None = None,
                 model: str | None = None):
        from workbench.annotate.references import DataIndex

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
                    results: Path | None) -> ReviewApp:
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
        return cls(report, db, data_root, results, model)

    # ------------------------------------------------------------------------------ api
    def state(self) -> dict:
        from workbench.annotate.store import AnnotationStore, login_name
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
        from workbench.annotate.references import check_annotation, parse_event_id
        from workbench.annotate.store import UID, Annotation, AnnotationStore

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


# ------------------------------------------------------------------------------- the server
def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback address."""
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return bool(infos) and all(ipaddress.ip_address(info[4][0].split("%")[0]).is_loopback
                               for info in infos)


class ReviewServer(ThreadingHTTPServer):
    """The HTTP server of a :class:`ReviewApp` (module docstring)."""

    daemon_threads = True

    def __init__(self, app: ReviewApp, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 allow_remote: bool = False):
        if not is_loopback(host) and not allow_remote:
            raise DataError(f"refusing to serve on {host}: the review page writes to the "
                            f"annotation database and has no login; it binds 127.0.0.1 unless "
                            f"--bind {host} is given explicitly")
        self.app = app
        super().__init__((host, port), _Handler)
        self.host = host
        bound = self.server_address[1]
        names = {"127.0.0.1", "localhost", "[::1]", host}
        #: Host headers accepted; None (any) once serving beyond loopback was asked for
        #: explicitly, as remote browsers name the machine however they reach it.
        self.allowed_hosts = {f"{name}:{bound}" for name in names} if is_loopback(host) \
            else None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.server_address[1]}/"


class _Handler(BaseHTTPRequestHandler):
    server: ReviewServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args) -> None:        # noqa: A002 (the base's name)
        pass                                               # quiet: the terminal is the user's

    # ---------------------------------------------------------------------------- verbs
    def do_GET(self) -> None:
        if not self._host_ok():
            return
        path = urlsplit(self.path).path
        if path == PREFIX + "api/state":
            self._json(HTTPStatus.OK, self.server.app.state())
        elif path in (PREFIX + "review.js", PREFIX + "review.css"):
            self._file(STATIC / path[len(PREFIX):])
        else:
            self._report_file(path)

    def do_POST(self) -> None:
        if not self._write_ok():
            return
        if urlsplit(self.path).path != PREFIX + "api/tags":
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path}"})
            return
        payload = self._body()
        if payload is None:
            return
        self._answer(HTTPStatus.CREATED, lambda: self.server.app.save(payload))

    def do_DELETE(self) -> None:
        if not self._write_ok():
            return
        match = re.fullmatch(re.escape(PREFIX) + r"api/tags/(\d+)", urlsplit(self.path).path)
        if match is None:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path}"})
            return
        self._answer(HTTPStatus.OK, lambda: self.server.app.delete(int(match[1])))

    # ---------------------------------------------------------------------------- checks
    def _host_ok(self) -> bool:
        allowed = self.server.allowed_hosts
        if allowed is not None and self.headers.get("Host") not in allowed:
            self._json(HTTPStatus.FORBIDDEN, {"error": f"unexpected Host header "
                                                       f"{self.headers.get('Host')!r}"})
            return False
        return True

    def _write_ok(self) -> bool:
        if not self._host_ok():
            return False
        origin = self.headers.get("Origin")
        if origin is not None and origin != f"http://{self.headers.get('Host')}":
            self._json(HTTPStatus.FORBIDDEN, {"error": f"cross-origin write from {origin!r}"})
            return False
        if self.command == "POST" and \
                self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            self._json(HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                       {"error": "send Content-Type: application/json"})
            return False
        return True

    def _body(self):
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            length = -1
        if not 0 < length <= MAX_BODY_BYTES:
            self._json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE if length > MAX_BODY_BYTES
                       else HTTPStatus.BAD_REQUEST,
                       {"error": f"a JSON body of 1 to {MAX_BODY_BYTES} bytes"})
            return None
        try:
            return json.loads(self.rfile.read(length).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": f"not JSON: {exc}"})
            return None

    def _answer(self, status: HTTPStatus, action) -> None:
        try:
            result = action()
        except DataError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
            return
        except Exception as exc:   # a bug: say so in one line, keep serving
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR,
                       {"error": f"internal error: {type(exc).__name__}: {exc}"})
            print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
            return
        self._json(status, result)

    # ---------------------------------------------------------------------------- replies
    def _send(self, status: HTTPStatus, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json; charset=utf-8")

    def _file(self, path: Path) -> None:
        content_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        if content_type.startswith("text/") or content_type.endswith("javascript"):
            content_type += "; charset=utf-8"
        self._send(HTTPStatus.OK, path.read_bytes(), content_type)

    def _report_file(self, url_path: str) -> None:
        report = self.server.app.report
        path = (report / unquote(url_path).lstrip("/")).resolve()
        if path != report and report not in path.parents:
            self._json(HTTPStatus.FORBIDDEN, {"error": "outside the report folder"})
            return
        if path.is_dir():
            path = path / "index.html"
        if not path.is_file() and url_path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")   # no console error
            return
        if not path.is_file():
            self._json(HTTPStatus.NOT_FOUND, {"error": f"not found: {url_path}"})
            return
        if path.suffix.lower() in (".html", ".htm"):
            self._send(HTTPStatus.OK, inject(path.read_text(encoding="utf-8")).encode(),
                       "text/html; charset=utf-8")
        else:
            self._file(path)


def inject(html: str) -> str:
    """The page with the review style sheet and script added before ``</body>`` (or at the
    end when it has none)."""
    tags = (f'<link rel="stylesheet" href="{PREFIX}review.css">\n'
            f'<script src="{PREFIX}review.js" defer></script>\n')
    index = html.lower().rfind("</body>")
    return html + tags if index < 0 else html[:index] + tags + html[index:]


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
                        help=f"port (default {DEFAULT_PORT}; 0 = any free port)")
    parser.add_argument("--bind", default=None,
                        help="address to serve on (default 127.0.0.1: this machine only; any "
                             "other address lets everyone who reaches it write tags)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    app = ReviewApp.from_report(args.report, args.db, args.data, args.results)
    host = args.bind if args.bind is not None else "127.0.0.1"
    server = ReviewServer(app, host, args.port, allow_remote=args.bind is not None)
    if not is_loopback(host):
        print(f"warning: serving on {host}: everyone who can reach port "
              f"{server.server_address[1]} can read the report and write tags",
              file=sys.stderr)
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown).start())
    print(f"review page: {server.url} ({len(app.events)} events of {app.report}); tags go to "
          f"{app.db}; Ctrl-C to stop", flush=True)
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()
    print("review server stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
