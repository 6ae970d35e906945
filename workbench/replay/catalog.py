"""Recordings served to rerun's web viewer so that a link lands on a frame, paused, in the
recording's own layout: a local Rerun DB (rerun-sdk 0.47's catalog) and the web viewer's page.

Why a catalog and not the ``.rrd`` itself: rerun's web viewer honours ``#when=frame@N`` on a
dataset segment's URL (``rerun+http://HOST:PORT/dataset/ID?segment_id=RECORDING_ID#when=...``)
and opens it paused there; on a served file (``rerun --serve-web FILE``, an ``.rrd`` over
HTTP) the fragment is ignored and the recording plays from frame 0 (checked with 0.41 and
0.47 in headless Chromium). The blueprint a dataset shows is the one registered as its
default, one per dataset: each recording is its own dataset here, with the blueprint the
replay wrote into the file registered as that dataset's default, so every link opens in its
recording's layout (the top-down framing, the LP-per-window chart differ per sequence).

:class:`RecordingCatalog` holds a ``rerun.server.Server`` (Rerun DB Local, ``temporary``:
its storage is a private folder removed at shutdown; the recordings are registered by
``file://`` URI, not copied) and rerun's web-viewer HTTP server, both bound to 127.0.0.1
unless told otherwise. :meth:`add` (re)registers a recording after it was (re)written;
:meth:`page_url` is the address a review link redirects to. With a ``box``, the fragment also
selects that instance of the error boxes (``&selection=/world/ego/errors[#K]``, rerun's URL
fragment syntax; checked in 0.47's web viewer: ``viewer_get_selection`` names it).
"""

from __future__ import annotations

import threading
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

from workbench.replay.viewer import free_port

#: The entity of the error boxes (:func:`workbench.replay.rerun_log.log_boxes`, ``errors``):
#: instance K of a frame is box K of :func:`workbench.analysis.errors.box_instances`.
ERROR_BOXES = "/world/ego/errors"
#: How long :meth:`RecordingCatalog.close` waits for the catalog's shutdown.
SHUTDOWN_WAIT_S = 3.0


@dataclass(frozen=True)
class _Registered:
    dataset: object          # rerun.catalog.DatasetEntry
    segment_id: str
    stamp: tuple[int, int]   # the file's (mtime_ns, size) when registered


def recording_id(sequence: str) -> str:
    """The recording id the replay gives a sequence's recording (its catalog segment id)."""
    return f"seq-{sequence}"


class RecordingCatalog:
    """A local catalog of recordings and the web viewer that opens them (module docstring)."""

    def __init__(self, host: str = "127.0.0.1", web_port: int | None = None):
        import rerun as rr
        from rerun.server import Server

        self.host = host
        self.server = Server(host=host, port=None, temporary=True)
        self.client = self.server.client()
        self.web_port = web_port or free_port(host)
        # rerun-sdk 0.47 binds the web viewer where it is told (0.41: every interface).
        rr.serve_web_viewer(bind_ip=host, web_port=self.web_port, open_browser=False)
        self._lock = threading.Lock()
        self._registered: dict[str, _Registered] = {}
        self._generation = 0

    @property
    def url(self) -> str:
        """The catalog's gRPC URL (``rerun+http://127.0.0.1:PORT``)."""
        return self.server.url()

    @property
    def web_viewer(self) -> str:
        """The web viewer page's base URL."""
        return f"http://{self.host}:{self.web_port}/"

    def add(self, sequence: str, rrd: Path) -> None:
        """Register the recording of ``sequence`` (again, when the file changed since), with
        its own blueprint as its dataset's default."""
        rrd = Path(rrd).resolve()
        stat = rrd.stat()
        stamp = (stat.st_mtime_ns, stat.st_size)
        with self._lock:
            old = self._registered.get(sequence)
            if old is not None and old.stamp == stamp:
                return
            if old is not None:
                old.dataset.delete()
            self._generation += 1
            dataset = self.client.create_dataset(f"{sequence}-{self._generation}")
            (segment,) = dataset.register([rrd.as_uri()]).wait().segment_ids
            dataset.write_blueprint(str(rrd), set_default=True).wait()
            self._registered[sequence] = _Registered(dataset, segment, stamp)

    def has(self, sequence: str) -> bool:
        with self._lock:
            return sequence in self._registered

    def data_url(self, sequence: str, frame: int, box: int | None = None) -> str:
        """The segment's URL with the time cursor at ``frame`` (``#when=frame@N``) and, with
        ``box``, that error box selected."""
        with self._lock:
            entry = self._registered[sequence]
        url = entry.dataset.segment_url(entry.segment_id, "frame", int(frame))
        if box is not None:
            url += f"{'&' if '#' in url else '#'}selection={ERROR_BOXES}[#{int(box)}]"
        return url

    def page_url(self, sequence: str, frame: int, control=None, box: int | None = None) -> str:
        """The web viewer's page on ``sequence`` at ``frame``, paused, error box ``box``
        selected; with ``control`` (a :class:`workbench.replay.viewer_control.
        WebViewerControl`) the page also connects back to it, so its selection can be read."""
        data = self.data_url(sequence, frame, box)
        if control is not None:
            return control.page_url(self.web_viewer, data)
        return f"{self.web_viewer}?url={urllib.parse.quote(data, safe='')}"

    def close(self, wait_s: float = SHUTDOWN_WAIT_S) -> None:
        """Stop the catalog, waiting at most ``wait_s`` (the web viewer's HTTP server lives
        until the process exits: rerun has no call that stops it).

        rerun-sdk 0.47's ``Server.shutdown()`` is graceful: it waits for its clients, and a
        web viewer page still open on a recording keeps its stream open for as long as the
        page lives (seen: a review server that never exited on SIGTERM). So the shutdown runs
        in a daemon thread and is abandoned after ``wait_s``; the process exits anyway."""
        if self.server.is_running():
            stopping = threading.Thread(target=self.server.shutdown, daemon=True)
            stopping.start()
            stopping.join(wait_s)
