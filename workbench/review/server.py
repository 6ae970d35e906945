"""The review page's HTTP server: the standard library's threading server, hardened.

Serves :class:`workbench.review.app.ReviewApp` (the API is described there): report files
with the review script and style injected, ``/_review/`` static files, the JSON API.

Robustness: the request body is at most :data:`MAX_BODY_BYTES` and its JSON at most
:data:`MAX_JSON_DEPTH` levels deep (checked before parsing: the parser recurses); each read
waits at most :data:`READ_TIMEOUT_S` and a whole body at most :data:`BODY_DEADLINE_S`, so a
client that sends less than its ``Content-Length`` gets a 408 instead of holding a thread; the
listen queue holds :data:`LISTEN_BACKLOG` connections (a page of saves at once, or 60
scripted clients, are all answered). Every malformed request gets a 4xx JSON answer (a NUL in
the path, a huge id, an unknown method: 400, 404, 405), never a traceback or a dropped
connection; a 500 means a bug. The database may be read-only: the page shows its tags and a
save answers 400 saying so.

Exposure: binds 127.0.0.1 unless ``--bind ADDR`` is given explicitly (the library refuses any
other address without ``allow_remote``); anyone who can reach the port can write tags. On
loopback, requests whose ``Host`` is not this server's address are refused (against DNS
rebinding); writes need ``Content-Type: application/json`` and, when the browser sends one, a
same-origin ``Origin`` (a page on another site cannot post tags through the reviewer's
browser).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import mimetypes
import re
import socket
import sys
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import parse_qs, unquote, urlsplit

from tracker.errors import DataError


class ReviewBackend(Protocol):
    """What the server serves: :class:`workbench.review.app.ReviewApp` (the API is
    described there); the server needs only this of it, so it imports nothing of the app."""

    report: Path
    viewer: Any

    def state(self) -> dict: ...

    def save(self, payload: Any) -> dict: ...

    def delete(self, annotation_id: int) -> dict: ...

STATIC = Path(__file__).parent / "static"
PREFIX = "/_review/"
MAX_BODY_BYTES = 64 * 1024
#: A tag is a flat object: two levels are all it needs, 8 leave room and stop a nested bomb.
MAX_JSON_DEPTH = 8
READ_TIMEOUT_S = 10.0
BODY_DEADLINE_S = 30.0
LISTEN_BACKLOG = 128
LINGER_S = 2.0
LINGER_MAX_BYTES = 16 * MAX_BODY_BYTES
DEFAULT_PORT = 8765

def check_port(port) -> None:
    """DataError unless ``port`` is a TCP port number (0: any free one)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise DataError(f"--port {port!r}: must be 0 to 65535 (0: any free port)")


def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback address."""
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return bool(infos) and all(ipaddress.ip_address(info[4][0].split("%")[0]).is_loopback
                               for info in infos)


class ReviewServer(ThreadingHTTPServer):
    """The HTTP server of a :class:`ReviewBackend` (module docstring)."""

    daemon_threads = True
    request_queue_size = LISTEN_BACKLOG

    def __init__(self, app: ReviewBackend, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 allow_remote: bool = False):
        check_port(port)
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
    timeout = READ_TIMEOUT_S              # every read of the socket (StreamRequestHandler)

    def log_message(self, format, *args) -> None:        # noqa: A002 (the base's name)
        pass                                               # quiet: the terminal is the user's

    def finish(self) -> None:
        super().finish()
        if self.close_connection:
            self._linger()

    def _linger(self) -> None:
        """Before closing, read what the client still sends (a body that was refused unread),
        for at most :data:`LINGER_S`: closing a socket with unread data makes the kernel send
        a reset, and the client would lose the answer it was given."""
        with contextlib.suppress(OSError):
            self.connection.shutdown(socket.SHUT_WR)
            self.connection.settimeout(LINGER_S)
            deadline, left = time.monotonic() + LINGER_S, LINGER_MAX_BYTES
            while left > 0 and time.monotonic() < deadline:
                chunk = self.connection.recv(65536)
                if not chunk:
                    break
                left -= len(chunk)

    # ---------------------------------------------------------------------------- verbs
    def do_GET(self) -> None:
        self._guarded(self._get)

    do_HEAD = do_GET                                       # _send leaves the body out

    def do_POST(self) -> None:
        self._guarded(self._post)

    def do_DELETE(self) -> None:
        self._guarded(self._delete)

    def __getattr__(self, name: str):
        # Any other method (PUT, PATCH, OPTIONS, made-up ones): 405, not the base's 501.
        if name.startswith("do_"):
            return lambda: self._guarded(self._not_allowed)
        raise AttributeError(name)

    def _guarded(self, handler) -> None:
        """Run one request; whatever happens, the client gets one answer."""
        try:
            handler()
        except TimeoutError:
            self.close_connection = True
            self._json(HTTPStatus.REQUEST_TIMEOUT, {"error": f"the request was not received "
                                                             f"within {READ_TIMEOUT_S:g} s"})
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True            # the client left: nobody to answer
        except Exception as exc:    # a bug: say so in one line, keep serving
            print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
            self.close_connection = True
            with contextlib.suppress(OSError):
                self._json(HTTPStatus.INTERNAL_SERVER_ERROR,
                           {"error": f"internal error: {type(exc).__name__}: {exc}"})

    def _get(self) -> None:
        if not self._host_ok():
            return
        path = self._url_path()
        if path is None:
            return
        if path == PREFIX + "api/state":
            self._answer(HTTPStatus.OK, self.server.app.state)
        elif path in (PREFIX + "review.js", PREFIX + "review.css"):
            self._file(STATIC / path[len(PREFIX):])
        elif path == PREFIX + "view":
            self._view()
        elif path.startswith(PREFIX + "api/recordings/"):
            self._viewer_json(lambda v: v.status(path.rsplit("/", 1)[1]).as_dict())
        elif path == PREFIX + "api/selection":
            self._viewer_json(lambda v: v.selection())
        elif re.fullmatch(re.escape(PREFIX) + r"recordings/[\w.-]{1,40}\.rrd", path):
            self._recording_file(path.rsplit("/", 1)[1][:-len(".rrd")])
        else:
            self._report_file(path)

    # ---------------------------------------------------------------------------- viewer
    def _viewer(self):
        """The app's viewer, or None after a 503 saying why there is none."""
        viewer = self.server.app.viewer
        if viewer is None:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE,
                       {"error": "this review server has no viewer (started with --no-viewer)"})
        return viewer

    def _view(self) -> None:
        """``/_review/view?seq=S&frame=N[&box=K]``: a redirect to rerun's web viewer on the
        recording at that frame, paused, error box K of the frame selected; while it is being
        rendered, a page showing the progress that comes back here once it is done."""
        viewer = self._viewer()
        if viewer is None:
            return
        query = parse_qs(urlsplit(self.path).query)
        sequence = (query.get("seq") or [""])[0]
        frame_text = (query.get("frame") or [""])[0]
        box_text = (query.get("box") or [None])[0]
        if not frame_text.isdigit() or len(frame_text) > 9:
            self._json(HTTPStatus.BAD_REQUEST, {"error": "frame: a frame number, e.g. frame=42"})
            return
        if box_text is not None and (not box_text.isdigit() or len(box_text) > 6):
            self._json(HTTPStatus.BAD_REQUEST,
                       {"error": "box: an error box's number in its frame, e.g. box=0"})
            return
        from workbench.review.viewer import ViewerUnavailableError

        try:
            url, status = viewer.open(sequence, int(frame_text),
                                      None if box_text is None else int(box_text))
        except DataError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
            return
        except ViewerUnavailableError as exc:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": str(exc)})
            return
        if url is not None:
            self._send(HTTPStatus.FOUND, b"", "text/plain", {"Location": url})
            return
        self._send(HTTPStatus.OK, progress_page(sequence, int(frame_text), status).encode(),
                   "text/html; charset=utf-8")

    def _viewer_json(self, action) -> None:
        viewer = self._viewer()
        if viewer is None:
            return
        from workbench.review.viewer import ViewerUnavailableError

        try:
            self._answer(HTTPStatus.OK, lambda: action(viewer))
        except ViewerUnavailableError as exc:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": str(exc)})

    def _recording_file(self, sequence: str) -> None:
        viewer = self._viewer()
        if viewer is None:
            return
        if sequence not in viewer.jobs.sequences or not viewer.jobs.path(sequence).is_file():
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no recording of {sequence!r} yet (open "
                                                       f"{PREFIX}view?seq=SEQ&frame=0 first)"})
            return
        self._file(viewer.jobs.path(sequence))

    def _post(self) -> None:
        if not self._write_ok():
            return
        if urlsplit(self.path).path != PREFIX + "api/tags":
            self._discard_body()
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path!r}"})
            return
        payload = self._body()
        if payload is None:
            return
        self._answer(HTTPStatus.CREATED, lambda: self.server.app.save(payload))

    def _delete(self) -> None:
        if not self._write_ok():
            return
        match = re.fullmatch(re.escape(PREFIX) + r"api/tags/(\d{1,30})",
                             urlsplit(self.path).path)
        if match is None:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path!r}"})
            return
        self._answer(HTTPStatus.OK, lambda: self.server.app.delete(int(match[1])))

    def _not_allowed(self) -> None:
        self.close_connection = True                # its body, if any, is not read
        self._json(HTTPStatus.METHOD_NOT_ALLOWED,
                   {"error": f"method {self.command!r} not allowed (GET, HEAD, POST, DELETE)"},
                   {"Allow": "GET, HEAD, POST, DELETE"})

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

    def _url_path(self) -> str | None:
        """The decoded path of the request, or None after a 400 (NUL or other control
        characters: no file is named so, and the OS refuses a NUL)."""
        path = unquote(urlsplit(self.path).path)
        if any(ord(c) < 0x20 or ord(c) == 0x7f for c in path):
            self._json(HTTPStatus.BAD_REQUEST, {"error": "control characters in the path"})
            return None
        return path

    def _content_length(self) -> int | None:
        text = self.headers.get("Content-Length", "0").strip()
        return int(text) if text.isdigit() and len(text) < 20 else None

    def _discard_body(self) -> None:
        length = self._content_length()
        if length is None or length > MAX_BODY_BYTES:
            self.close_connection = True
        elif length:
            self._read_exactly(length)

    def _read_exactly(self, length: int) -> bytes:
        """``length`` bytes of the body: TimeoutError when a read waits longer than the socket
        timeout or the whole body longer than :data:`BODY_DEADLINE_S` (a slow drip)."""
        deadline = time.monotonic() + BODY_DEADLINE_S
        chunks, left = [], length
        while left:
            chunk = self.rfile.read1(min(left, 65536))
            if not chunk:
                raise TimeoutError("the body ended before its Content-Length")
            chunks.append(chunk)
            left -= len(chunk)
            if left and time.monotonic() > deadline:
                raise TimeoutError("the body took too long")
        return b"".join(chunks)

    def _body(self):
        """The parsed JSON body, or None after a 4xx answer."""
        length = self._content_length()
        if length is None or not 0 < length <= MAX_BODY_BYTES:
            self.close_connection = True            # the body is not read: no keep-alive
            self._json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE
                       if length is not None and length > MAX_BODY_BYTES
                       else HTTPStatus.BAD_REQUEST,
                       {"error": f"a JSON body of 1 to {MAX_BODY_BYTES} bytes, with its "
                                 f"Content-Length"})
            return None
        raw = self._read_exactly(length)
        try:
            text = raw.decode("utf-8")
            if json_depth(text) > MAX_JSON_DEPTH:
                raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")
            return json.loads(text)
        except (ValueError, RecursionError) as exc:     # (JSONDecodeError, UnicodeDecodeError)
            self._json(HTTPStatus.BAD_REQUEST, {"error": f"not JSON: {exc}"})
            return None

    def _answer(self, status: HTTPStatus, action) -> None:
        try:
            result = action()
        except DataError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
            return
        self._json(status, result)

    # ---------------------------------------------------------------------------- replies
    def _send(self, status: HTTPStatus, body: bytes, content_type: str,
              headers: dict | None = None) -> None:
        self.send_response(status)
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload, headers: dict | None = None) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json; charset=utf-8",
                   headers)

    def _file(self, path: Path) -> None:
        content_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        if content_type.startswith("text/") or content_type.endswith("javascript"):
            content_type += "; charset=utf-8"
        self._send(HTTPStatus.OK, path.read_bytes(), content_type)

    def _report_file(self, url_path: str) -> None:
        report = self.server.app.report
        try:
            path = (report / url_path.lstrip("/")).resolve()
            if path != report and report not in path.parents:
                self._json(HTTPStatus.FORBIDDEN, {"error": "outside the report folder"})
                return
            if path.is_dir():
                path = path / "index.html"
            found = path.is_file()
        except OSError:                     # a name too long for the file system, ...
            found = False
        if not found and url_path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")   # no console error
            return
        if not found:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"not found: {url_path!r}"[:300]})
            return
        if path.suffix.lower() in (".html", ".htm"):
            self._send(HTTPStatus.OK, inject(path.read_text(encoding="utf-8")).encode(),
                       "text/html; charset=utf-8")
        else:
            self._file(path)


def json_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in JSON text (brackets inside strings do not
    count), without parsing it: what :data:`MAX_JSON_DEPTH` is checked against."""
    depth = deepest = 0
    in_string = escaped = False
    for char in text:
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    return deepest


def progress_page(sequence: str, frame: int, status) -> str:
    """The page shown while a recording is rendered: it polls the recording's status, shows
    the frames logged so far, and comes back to the viewer link once it is ready."""
    from html import escape

    return (f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>rendering "
            f"{escape(sequence)}</title></head><body style='font:15px system-ui;margin:40px'>"
            f"<h1>Rendering the recording of sequence {escape(sequence)}</h1>"
            f"<p id=progress data-state='{escape(status.state)}'>starting the replay&hellip;</p>"
            f"<progress id=bar max=1 value=0 style='width:420px'></progress>"
            f"<p>It opens at frame {int(frame)}, paused, when it is done (the replay runs once "
            f"per sequence; the next link opens at once).</p><script>"
            f"const api='{PREFIX}api/recordings/'+encodeURIComponent({json.dumps(sequence)});"
            "async function poll(){let s;try{s=await (await fetch(api,{cache:'no-store'}))"
            ".json();}catch(e){setTimeout(poll,1000);return;}"
            "const p=document.getElementById('progress');p.dataset.state=s.state||'failed';"
            "if(s.state==='ready'){p.textContent='done: opening the viewer';"
            "location.reload();return;}"
            "if(s.state==='failed'||s.error){p.textContent='the replay failed: '+"
            "(s.message||s.error);return;}"
            "p.textContent='rendering: frame '+s.done+' of '+(s.total||'?');"
            "const b=document.getElementById('bar');b.max=s.total||1;b.value=s.done;"
            "setTimeout(poll,500);}poll();</script></body></html>")


def inject(html: str) -> str:
    """The page with the review style sheet and script added before ``</body>`` (or at the
    end when it has none)."""
    tags = (f'<link rel="stylesheet" href="{PREFIX}review.css">\n'
            f'<script src="{PREFIX}review.js" defer></script>\n')
    index = html.lower().rfind("</body>")
    return html + tags if index < 0 else html[:index] + tags + html[index:]
