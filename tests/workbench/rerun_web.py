"""Rerun's own web viewer in a real headless browser, and what it shows (tests only).

rerun-sdk 0.47: the page is read through ``rerun mcp``'s reverse viewer control
(:class:`workbench.replay.viewer_control.WebViewerControl`: the page opened with its
``viewer_control`` parameters connects back to it), which answers in JSON: the open
recordings with their timelines, time cursor and play state, the blueprint's views, and
screenshots of a view. (0.41's tests decoded the wasm handle's protobuf by field number.)

``served_viewer(rrd)`` serves a file with ``rerun --serve-web`` (127.0.0.1), ``open_viewer``
opens any page URL built by a function of the control; both wait until the recording is
loaded.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

from tests.browser import open_browser
from workbench.replay.viewer_control import (
    ViewerControlError,
    WebViewerControl,
    active_recording,
    rerun_binary,
    time_cursor,
)

__all__ = ["WebViewer", "open_viewer", "rerun_binary", "served_viewer"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class WebViewer:
    """A loaded web viewer page, read through its control."""

    def __init__(self, driver, control: WebViewerControl):
        self.driver, self.control = driver, control

    def state(self) -> dict:
        return self.control.state()

    def current_time(self) -> int | None:
        """The active recording's time cursor on ``frame``."""
        return time_cursor(self.state())[0]

    def play_state(self) -> str | None:
        """``PLAY_STATE_PAUSED``, ``PLAY_STATE_PLAYING`` or ``PLAY_STATE_FOLLOWING``."""
        return time_cursor(self.state())[1]

    def frame_range(self) -> tuple[int, int] | None:
        """(first, last) frame the viewer holds of the active recording so far."""
        recording = active_recording(self.state()) or {}
        for timeline in recording.get("timelines", []):
            if timeline.get("timeline", {}).get("name") == "frame":
                span = timeline.get("time_range", {})
                return int(span.get("start", 0)), int(span.get("end", 0))
        return None

    def views(self) -> dict[str, dict[str, str]]:
        """Views of the blueprint by name: id, class and origin."""
        return {v.get("name", ""): {"id": v.get("view_id", ""), "class": v.get("class", ""),
                                    "origin": v.get("origin", "")}
                for v in self.state().get("views", [])}

    def screenshot_view(self, view_id: str, tries: int = 3) -> bytes:
        """PNG of one view, as the viewer paints it. ``rerun mcp`` gives the page 15 s to
        answer; a viewer still ingesting on a loaded machine (headless Chromium paints in
        software) can miss that, so a timeout is tried again."""
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "view.png"
            for attempt in range(tries):
                try:
                    self.control.save_screenshot(path, view_id)
                    return path.read_bytes()
                except ViewerControlError as exc:
                    if "did not answer" not in str(exc) or attempt == tries - 1:
                        raise
        raise AssertionError("unreachable")


@contextlib.contextmanager
def open_viewer(page: Callable[[WebViewerControl], str], driver=None,
                last_frame: int | None = None, timeout_s: float = 120.0) -> Iterator[WebViewer]:
    """The page ``page(control)`` in ``driver`` (a Selenium WebDriver; default: a fresh
    headless Chromium, quit afterwards), once the viewer has connected back and loaded the
    recording (with ``last_frame``: its data up to that frame too)."""
    own = driver is None
    control = WebViewerControl()
    try:
        if own:
            driver = open_browser(1600, 1000)
        driver.get(page(control))
        viewer = WebViewer(driver, control)
        deadline = time.monotonic() + timeout_s

        def loaded() -> bool:
            try:
                state = viewer.state()
            except ViewerControlError:
                return False                        # not connected back yet
            if active_recording(state) is None:
                return False
            span = viewer.frame_range()
            return last_frame is None or (span is not None and span[1] >= last_frame)

        while not loaded():
            if time.monotonic() > deadline:
                raise RuntimeError("the web viewer did not load the recording in time")
            time.sleep(0.5)
        yield viewer
    finally:
        if own and driver is not None:
            driver.quit()
        elif driver is not None:
            driver.get("about:blank")          # unload the viewer (memory) for the next test
        control.close()


@contextlib.contextmanager
def served_viewer(rrd: Path, driver=None, last_frame: int | None = None,
                  timeout_s: float = 120.0) -> Iterator[WebViewer]:
    """The recording in rerun's web viewer (``rerun --serve-web``, 127.0.0.1 only)."""
    grpc_port, web_port = _free_port(), _free_port()
    server = subprocess.Popen(
        [str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
         "--web-viewer-port", str(web_port), str(rrd)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "RUST_LOG": "error"})
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2)
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError("rerun --serve-web did not come up") from None
                time.sleep(0.2)
        with open_viewer(lambda control: control.page_url(
                f"http://127.0.0.1:{web_port}/", f"rerun+http://127.0.0.1:{grpc_port}/relay"),
                driver, last_frame, timeout_s) as viewer:
            yield viewer
    finally:
        server.terminate()
        server.wait(timeout=10)
