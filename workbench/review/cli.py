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

The viewer (:mod:`.viewer`): every link ``_review/view?seq=S&frame=N&box=K`` of the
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

The HTTP server, its limits and its exposure: :mod:`.server` (binds 127.0.0.1 unless
``--bind ADDR`` is given; anyone who can reach the port can write tags).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from tracker.cli.common import run_command
from workbench.review.app import ReviewApp
from workbench.review.server import DEFAULT_PORT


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
    from workbench.review.server import ReviewServer, check_port, is_loopback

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

