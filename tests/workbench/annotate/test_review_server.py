"""The review server under hostile and heavy use (workbench.review.server): a real
server process on 127.0.0.1, raw sockets for requests no well-behaved client sends, 60 clients
at once."""

from __future__ import annotations

import http.client
import json
import socket
import sqlite3
import threading
import time
import uuid
from urllib.parse import urlsplit

import pytest

from tests.workbench.annotate.conftest import request, run_cli, start_server, stop_server
from tests.workbench.report_fixture import report_events
from workbench.review.server import MAX_BODY_BYTES, READ_TIMEOUT_S, json_depth


@pytest.fixture(scope="module")
def served(report, tmp_path_factory):
    """One server for the module's requests (each test checks it still serves); its stderr
    must hold no traceback and no internal error at the end."""
    db = tmp_path_factory.mktemp("served") / "review.sqlite"
    proc, url = start_server(report, db)
    yield url, db, proc
    _, err = stop_server(proc)
    assert "Traceback" not in err and "internal error" not in err, err


def raw(url: str, data: bytes, timeout: float = 20) -> bytes:
    """Send ``data`` as it is on a new connection; everything the server answers until it
    closes the connection (or ``timeout``)."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=timeout) as sock:
        sock.sendall(data)
        chunks = []
        try:
            while chunk := sock.recv(65536):
                chunks.append(chunk)
        except TimeoutError:
            pass
    return b"".join(chunks)


def status_of(answer: bytes) -> int:
    assert answer.startswith(b"HTTP/1."), answer[:200]
    return int(answer.split()[1])


def host(url: str) -> str:
    return urlsplit(url).netloc


def post_bytes(url: str, body: bytes, path: str = "/_review/api/tags") -> bytes:
    return (f"POST {path} HTTP/1.1\r\nHost: {host(url)}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n").encode() + body


NESTED_LIST = b"[" * 30_000 + b"]" * 30_000                       # 60 KB, under the size limit
NESTED_OBJECT = b'{"a":' * 9_000 + b"1" + b"}" * 9_000


@pytest.mark.parametrize("case", [
    "GET /%00", "GET /%01", "GET a 5000-character name", "POST 60 KB of nested lists",
    "POST 60 KB of nested objects", "DELETE a 40-digit id", "PUT", "a made-up method",
    "POST Content-Length abc", "POST Content-Length -5", "POST a body over the limit",
    "POST bytes that are not UTF-8", "POST to an unknown endpoint", "HEAD /"])
def test_every_malformed_request_gets_a_4xx_and_the_server_keeps_serving(served, case):
    url, db, proc = served
    h = host(url)
    requests = {
        "GET /%00": f"GET /%00 HTTP/1.1\r\nHost: {h}\r\nConnection: close\r\n\r\n".encode(),
        "GET /%01": f"GET /a%01b.png HTTP/1.1\r\nHost: {h}\r\nConnection: close\r\n\r\n".encode(),
        "GET a 5000-character name": f"GET /{'n' * 5000}.png HTTP/1.1\r\nHost: {h}\r\n"
                                     f"Connection: close\r\n\r\n".encode(),
        "POST 60 KB of nested lists": post_bytes(url, NESTED_LIST),
        "POST 60 KB of nested objects": post_bytes(url, NESTED_OBJECT),
        "DELETE a 40-digit id": f"DELETE /_review/api/tags/{'9' * 40} HTTP/1.1\r\nHost: {h}"
                                f"\r\nConnection: close\r\n\r\n".encode(),
        "PUT": post_bytes(url, b"{}").replace(b"POST", b"PUT", 1),
        "a made-up method": f"BREW / HTTP/1.1\r\nHost: {h}\r\nConnection: close\r\n\r\n"
                            .encode(),
        "POST Content-Length abc": post_bytes(url, b"{}").replace(b"Content-Length: 2",
                                                                   b"Content-Length: abc"),
        "POST Content-Length -5": post_bytes(url, b"{}").replace(b"Content-Length: 2",
                                                                  b"Content-Length: -5"),
        "POST a body over the limit": post_bytes(url, b" " * (MAX_BODY_BYTES + 1)),
        "POST bytes that are not UTF-8": post_bytes(url, b'{"tag": "\xff\xfe"}'),
        "POST to an unknown endpoint": post_bytes(url, b"{}", "/_review/api/nothing"),
        "HEAD /": f"HEAD /nothing-here HTTP/1.1\r\nHost: {h}\r\nConnection: close\r\n\r\n"
                  .encode(),
    }
    answer = raw(url, requests[case])
    assert 400 <= status_of(answer) < 500, answer[:300]
    if not case.startswith("HEAD"):
        body = answer.split(b"\r\n\r\n", 1)[1]
        assert "error" in json.loads(body), body[:300]
    status, state = request(url, "GET", "/_review/api/state")      # still serving
    assert status == 200 and "vocabulary" in state
    assert proc.poll() is None and not db.exists()                 # nothing was written


def test_json_depth_counts_brackets_outside_strings_only():
    assert json_depth('{"a": [1, {"b": "[[[{{{"}]}') == 3
    assert json_depth('"\\"[["') == 0 and json_depth("[]") == 1 and json_depth("1") == 0


@pytest.mark.slow
def test_a_body_shorter_than_its_content_length_gets_408_and_holds_no_thread(served):
    """Three clients that promise 100 bytes and send 10 (a slow or broken client): each gets a
    408 once the read timeout passes; meanwhile every other request is answered at once."""
    url, db, _ = served
    h = host(url)
    short = (f"POST /_review/api/tags HTTP/1.1\r\nHost: {h}\r\nContent-Type: application/json"
             f"\r\nContent-Length: 100\r\n\r\n").encode() + b'{"event_id"'
    answers: list[bytes] = []
    started = time.monotonic()
    clients = [threading.Thread(target=lambda: answers.append(raw(url, short, timeout=60)))
               for _ in range(3)]
    for client in clients:
        client.start()
    time.sleep(0.5)
    for _ in range(5):
        t0 = time.monotonic()
        assert request(url, "GET", "/_review/api/state")[0] == 200
        assert time.monotonic() - t0 < READ_TIMEOUT_S / 2
    for client in clients:
        client.join(timeout=READ_TIMEOUT_S + 30)
    elapsed = time.monotonic() - started
    assert [status_of(a) for a in answers] == [408, 408, 408], answers
    assert READ_TIMEOUT_S - 1 < elapsed < READ_TIMEOUT_S + 20
    assert not db.exists()


def test_sixty_simultaneous_posts_are_all_answered_and_stored(report, tmp_path, world_root,
                                                               sim_results):
    """60 real clients, each on its own connection, released at the same moment."""
    events = [e["event_id"] for e in report_events(world_root, sim_results)[:12]]
    db = tmp_path / "busy.sqlite"
    proc, url = start_server(report, db)
    parts = urlsplit(url)
    barrier = threading.Barrier(60)
    results: dict[int, object] = {}
    uids = [uuid.uuid4().hex for _ in range(60)]

    def client(i: int) -> None:
        body = json.dumps({"event_id": events[i % len(events)], "tag": "other",
                           "note": f"client {i}", "uid": uids[i]})
        con = http.client.HTTPConnection(parts.hostname, parts.port, timeout=120)
        try:
            barrier.wait(timeout=60)
            con.request("POST", "/_review/api/tags", body=body,
                        headers={"Content-Type": "application/json"})
            response = con.getresponse()
            results[i] = (response.status, json.loads(response.read()))
        except Exception as exc:              # a reset or a timeout is the failure looked for
            results[i] = exc
        finally:
            con.close()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(60)]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=300)
    finally:
        _, err = stop_server(proc)
    failures = {i: r for i, r in results.items() if not (isinstance(r, tuple) and r[0] == 201)}
    assert len(results) == 60 and failures == {}, failures
    assert "Traceback" not in err
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    stored = sorted(r[0] for r in con.execute("SELECT uid FROM annotations"))
    con.close()
    assert stored == sorted(uids)


@pytest.mark.parametrize("port", ["99999", "-1"])
def test_a_port_out_of_range_is_exit_2_naming_the_option(report, tmp_path, port):
    result = run_cli("--report", str(report), "--db", str(tmp_path / "x.sqlite"), "--port",
                     port, module="workbench.review", timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0] == f"error: --port {port}: must be 0 to 65535 (0: any free port)"
