"""Reading and driving rerun's web viewer from Python: its state, its selection, its time cursor.

A web viewer runs in the browser and has no gRPC server, so ``rr.Viewer`` (which dials a
viewer's gRPC endpoint) cannot reach it. rerun-sdk 0.47 has another way in: ``rerun mcp`` (the
viewer's MCP server, stdio JSON-RPC) starts a *reverse* viewer-control endpoint on a free port
of 127.0.0.1 (its ``viewer_open_web`` tool) and gives a page link holding that endpoint and a
secret; a web viewer page opened with ``?viewer_control=ENDPOINT`` and
``#viewer_control_secret=SECRET`` connects back to it, and the MCP tools then act on that page
(``viewer_get_state``, ``viewer_get_selection``, ``viewer_set_time_cursor``,
``viewer_save_screenshot``). The link MCP returns points at app.rerun.io; :meth:`page_url`
puts the same two parameters on the local web viewer instead (no request leaves the machine).

:class:`WebViewerControl` is that client: one ``rerun mcp --toolsets viewer`` child process,
one JSON-RPC request at a time (a lock: the review server is threaded). The last page opened
with its link is the one it drives. Every call has a deadline; a child that died or does not
answer raises :class:`ViewerControlError`.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import subprocess
import threading
import urllib.parse
from pathlib import Path

PROTOCOL_VERSION = "2025-06-18"
CALL_TIMEOUT_S = 30.0


class ViewerControlError(RuntimeError):
    """``rerun mcp`` is gone, did not answer in time, or refused a call (its message)."""


def rerun_binary() -> Path:
    """The viewer binary of the rerun-sdk wheel (the ``rerun`` script on PATH is a Python
    wrapper whose child would outlive a terminate())."""
    import rerun_cli

    return Path(rerun_cli.__file__).parent / "rerun"


class WebViewerControl:
    """A ``rerun mcp`` child that drives the web viewer page opened with :meth:`page_url`."""

    def __init__(self, timeout_s: float = CALL_TIMEOUT_S):
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._replies: queue.Queue[dict | None] = queue.Queue()
        self._process = subprocess.Popen(
            [str(rerun_binary()), "mcp", "--toolsets", "viewer"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            env={**os.environ, "RUST_LOG": "error"})
        threading.Thread(target=self._read, daemon=True).start()
        self._request("initialize", {"protocolVersion": PROTOCOL_VERSION, "capabilities": {},
                                     "clientInfo": {"name": "mot-workbench", "version": "0"}})
        self._send({"jsonrpc": "2.0", "method": "notifications/initialized"})
        link = self.call("viewer_open_web")["link"]
        parts = urllib.parse.urlsplit(link)
        self.endpoint = urllib.parse.parse_qs(parts.query)["viewer_control"][0]
        self.secret = urllib.parse.parse_qs(parts.fragment)["viewer_control_secret"][0]

    # ------------------------------------------------------------------------- JSON-RPC
    def _read(self) -> None:
        for line in self._process.stdout:
            try:
                self._replies.put(json.loads(line))
            except json.JSONDecodeError:
                continue
        self._replies.put(None)                     # the child is gone

    def _send(self, message: dict) -> None:
        try:
            self._process.stdin.write(json.dumps(message) + "\n")
            self._process.stdin.flush()
        except (BrokenPipeError, ValueError, OSError) as exc:
            raise ViewerControlError(f"rerun mcp is not running ({exc})") from None

    def _request(self, method: str, params: dict) -> dict:
        with self._lock:
            request_id = next(self._ids)
            self._send({"jsonrpc": "2.0", "id": request_id, "method": method,
                        "params": params})
            while True:
                try:
                    reply = self._replies.get(timeout=self.timeout_s)
                except queue.Empty:
                    raise ViewerControlError(f"rerun mcp did not answer {method} within "
                                             f"{self.timeout_s:g} s") from None
                if reply is None:
                    raise ViewerControlError("rerun mcp exited")
                if reply.get("id") == request_id:
                    if "error" in reply:
                        raise ViewerControlError(str(reply["error"].get("message", reply)))
                    return reply["result"]

    def call(self, tool: str, **arguments) -> dict:
        """One MCP tool call; returns its answer (a JSON object; ``{}`` for a tool that answers
        none, such as a screenshot).

        A result holds the answer (``structuredContent``, or a text content that is a JSON
        object) and, as another text content, the viewer's log since the previous call
        ("Viewer log since the previous tool call: ..."), which is not the answer and may come
        first (rerun-sdk 0.47)."""
        result = self._request("tools/call", {"name": tool, "arguments": arguments})
        texts = [c.get("text", "") for c in result.get("content", []) if c.get("type") == "text"]
        if result.get("isError"):
            raise ViewerControlError(f"{tool}: {' '.join(texts)}")
        if isinstance(result.get("structuredContent"), dict):
            return result["structuredContent"]
        for text in texts:
            try:
                answer = json.loads(text)
            except json.JSONDecodeError:
                continue
            if isinstance(answer, dict):
                return answer
        return {}

    # ---------------------------------------------------------------------------- pages
    def page_url(self, web_viewer: str, data_url: str | None = None) -> str:
        """The local web viewer's page (``web_viewer``, e.g. ``http://127.0.0.1:9090/``)
        opening ``data_url``, connected back to this client."""
        query = {"viewer_control": self.endpoint}
        if data_url is not None:
            query["url"] = data_url
        base = web_viewer if web_viewer.endswith("/") else web_viewer + "/"
        return (f"{base}?{urllib.parse.urlencode(query, quote_via=urllib.parse.quote)}"
                f"#viewer_control_secret={self.secret}")

    # ---------------------------------------------------------------------------- tools
    def connected(self) -> bool:
        """Whether a page opened with :meth:`page_url` has connected back."""
        try:
            self.call("viewer_get_location")
            return True
        except ViewerControlError:
            return False

    def state(self) -> dict:
        """``viewer_get_state``: the open recordings with their timelines, time cursor and play
        state, the views of the blueprint, the servers."""
        return self.call("viewer_get_state")

    def selection(self) -> dict:
        """``viewer_get_selection``: ``{"store_id", "items": [...]}``, in selection order."""
        return self.call("viewer_get_selection")

    def save_screenshot(self, path: Path, view_id: str | None = None) -> None:
        arguments = {"file_path": str(path)}
        if view_id is not None:
            arguments["view_id"] = view_id
        self.call("viewer_save_screenshot", **arguments)

    def close(self) -> None:
        if self._process.poll() is None:
            self._process.kill()
        self._process.wait(timeout=10)

    def __enter__(self) -> WebViewerControl:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def active_recording(state: dict) -> dict | None:
    """The active recording's entry of a :meth:`WebViewerControl.state` (None: none yet)."""
    active = state.get("active_store_id")
    for recording in state.get("recordings", []):
        if recording.get("store_id") == active:
            return recording
    return None


def time_cursor(state: dict, timeline: str = "frame") -> tuple[int | None, str | None]:
    """(time cursor on ``timeline``, play state such as ``PLAY_STATE_PAUSED``) of the active
    recording; (None, None) before one is open."""
    recording = active_recording(state)
    if recording is None:
        return None, None
    current = recording.get("current_time") or {}
    if current.get("timeline", {}).get("name") != timeline:
        return None, recording.get("play_state")
    # Canonical protobuf JSON leaves default values out: no "time" is time 0.
    return int(current.get("time", {}).get("time", 0)), recording.get("play_state")
