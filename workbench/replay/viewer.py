"""Opening a recording: the hint the replay ends with, a native viewer for ``--spawn`` and moving
its time cursor to the first error, and serving until interrupted.

rerun-sdk 0.47 notes: the gRPC endpoint of a relay or a viewer is ``rerun+http://HOST:PORT/relay``
(0.41: ``/proxy``, still accepted); a viewer is driven from Python with ``rr.Viewer`` (0.41:
``rerun.experimental.ViewerClient``), whose ``set_time(timeline, sequence=N,
play_state="paused")`` moves a running viewer's cursor. A blueprint cannot place the cursor nor
pause (:mod:`workbench.replay.blueprint`), so ``--spawn`` jumps the viewer it started once the
recording is logged (:func:`jump_to_frame`).
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import sys
import threading
from pathlib import Path

#: The ports of the README's recipe for opening a recording without a display.
SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT = 9877, 9090


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def relay_url(host: str, port: int) -> str:
    """The gRPC URL of a relay or viewer (rerun-sdk 0.47: path ``/relay``)."""
    return f"rerun+http://{host}:{port}/relay"


def has_display() -> bool:
    """Whether a native viewer can open here (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_hint(rrd: Path) -> str:
    """The last lines of a replay: how to open the recording on this machine.

    With a display: ``rerun FILE``. Without one (a server, a container, ssh) ``rerun FILE``
    fails (no window can open), so the hint is the README's recipe instead: rerun's own web
    viewer, served on this machine only, opened in a browser (from another machine through an
    ssh tunnel of both ports). Either way the recording plays from its first frame: a
    blueprint cannot pause it (``python -m workbench.review`` links land paused at a frame).
    """
    path = shlex.quote(str(rrd))
    if has_display():
        return f"open it with: rerun {path}"
    grpc, web = SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT
    url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Frelay"
    return (f"no display here; serve it to a browser with: rerun --serve-web --bind 127.0.0.1 "
            f"--port {grpc} --web-viewer-port {web} {path}\n"
            f"then open {url} (from another machine: ssh -L {web}:127.0.0.1:{web} "
            f"-L {grpc}:127.0.0.1:{grpc} THIS_HOST first)")


def spawn_viewer(memory_limit: str) -> tuple[list, str | None]:
    """Start a native viewer with a memory limit: (the sinks that stream to it, the URL that
    drives it), or ([], None) without a display (it says so)."""
    import rerun as rr

    if not has_display():
        print("--spawn: no display here; saving the recording only", file=sys.stderr)
        return [], None
    port = free_port()
    rr.spawn(port=port, connect=False, memory_limit=memory_limit)
    url = relay_url("127.0.0.1", port)
    return [rr.GrpcSink(url)], url


def jump_to_frame(viewer_url: str, frame: int, timeline: str = "frame") -> None:
    """Move the time cursor of the viewer at ``viewer_url`` to ``frame``, paused.

    Raises what ``rr.Viewer`` raises when no viewer answers there (after its 15 s timeout);
    the replay turns that into a warning, as a viewer closed by its user is no error.
    """
    import rerun as rr

    viewer = rr.Viewer.connect(viewer_url)
    viewer.set_time(timeline, sequence=int(frame), play_state="paused")


def linger(seconds: float | None) -> None:
    """Keep serving until SIGINT / SIGTERM, or for ``seconds``."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("serving; Ctrl-C to stop", flush=True)
    stop.wait(timeout=seconds)
