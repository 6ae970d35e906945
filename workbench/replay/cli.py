"""Replay a sequence through the tracker and put what it saw and decided on Rerun timelines.

    python -m workbench.replay --seq 0000            # sample data, saves recordings/0000.rrd

Data flow: the tracker runs on the whole sequence's detections first (tables only, thousands of
frames per second) and returns tracks plus per-window debug records; the metrics compare the
tracks with the ground truth and return per-event records. Then the frames are streamed: each
frame's LIDAR scan and image are read, logged and dropped, so memory does not grow with the
length of the sequence.

What is exposed: ``--save`` writes a file. ``--serve`` starts rerun's gRPC server on
``--bind`` (default 127.0.0.1, this machine only) so a viewer can connect live with
``rerun --connect``; ``--web`` also starts rerun's web-viewer HTTP server, on ``--bind`` too
(rerun-sdk 0.47 binds where it is told; 0.41 bound every interface). ``--spawn`` opens a native
viewer and, once the recording is logged, moves its time cursor to the first error, paused
(:mod:`workbench.replay.viewer`).

Reliability: every option is checked before anything is rendered or tracked (:func:`check_args`;
a port already in use is found before the replay says it serves there). The recording is
written to a temporary sibling (``.SEQ.tmp-PID.rrd``, :mod:`tracker.outputs`) and renamed onto
``--save`` only when complete, so a failure (a bad PNG at frame 5) or a second replay with the
same ``--save`` never leaves a truncated or mixed file there. Ctrl-C keeps what was logged, as
``SEQ.partial.rrd`` beside ``--save``, and says so; the previous recording stays untouched.
A disk that fills up (or a quota, an I/O error) is found the same way: rerun's file writer
stops (it says why on stderr only; :func:`write_failure` asks the file system again), or the
file lacks rerun's footer; the replay keeps what was written as ``SEQ.partial.rrd`` and exits 2
with one line saying the disk is full; ``--save`` is never written.

The manifest decides: with ``--results`` of a run that has a ``config.json`` (``tracker.track``,
``workbench.batch``), the class is the run's; a ``--cls`` that contradicts it is refused. A run
with no detection (or result) of the class is refused naming the classes the files hold, instead
of being scored as every object missed. The headline is the frames replayed (``--frames``); a
ratio without labelled objects reads ``n/a``. Without a display the last lines are the recipe
that opens the recording in a browser (``rerun FILE`` needs a display).
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import socket
import sys
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

from tracker.cli.common import run_command
from tracker.errors import DataError
from tracker.outputs import check_output_file, remove_stale_temporaries, temporary_path
from tracker.sequence import Sequence, check_sequence_name, list_sequences
from workbench.replay import DEFAULT_MAX_POINTS
from workbench.replay.recording_file import (
    PARTIAL_SUFFIX,
    RecordingWriteError,
    is_complete_recording,
    is_recording,
    keep_cut_recording,
    keep_partial,
    partial_path,
    write_failure,
)
from workbench.replay.viewer import free_port, jump_to_frame, linger, open_hint, spawn_viewer

__all__ = ["main", "partial_path", "run"]

DEFAULT_RECORDINGS = Path("recordings")
FLUSH_EVERY_FRAMES = 100
#: The sequence shown by default: on the sample, the richest scenario (occlusion, truncation,
#: distance).
DEFAULT_SEQUENCE = "0000"


# ----------------------------------------------------------------------------- the CLI
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m workbench.replay",
        description="Replay a KITTI-format sequence through the tracker into a Rerun recording.",
        epilog="Exposure: --save writes a file only. --serve starts rerun's gRPC server on "
               "--bind (default 127.0.0.1: this machine only). --web additionally starts rerun's "
               "web-viewer HTTP server on --bind.")
    parser.add_argument("--seq", default=DEFAULT_SEQUENCE,
                        help=f"sequence name (default {DEFAULT_SEQUENCE})")
    parser.add_argument("--data", type=Path, default=None,
                        help="dataset root holding training/ (default: the sample data, "
                             "rendered on first use)")
    parser.add_argument("--dets", type=Path, default=None,
                        help="detections folder with 00NN.txt (default: the data's "
                             "detections/{sim,pointrcnn}/CLS)")
    parser.add_argument("--cls", default=None,
                        help="class to track (any case; default: with --results the class of "
                             "the run, from its config.json, else Car)")
    parser.add_argument("--results", type=Path, default=None,
                        help="replay saved tracks (folder of 00NN.txt or one file) instead of "
                             "running the tracker")
    parser.add_argument("--model", type=Path, default=None,
                        help="model file: a fitted .json or a learned .npz (default: the "
                             "class's shipped model)")
    parser.add_argument("--solver", choices=("lp", "mcf"), default=None,
                        help="default: the model's (the same as python -m tracker.track)")
    parser.add_argument("--window", type=int, default=None,
                        help="frames per window (0 = whole sequence; default: the model's)")
    parser.add_argument("--overlap", type=int, default=None)
    parser.add_argument("--frames", default=None, help="A:B, the frames to log (default all)")
    parser.add_argument("--save", type=Path, default=None,
                        help="output .rrd (default recordings/SEQ.rrd)")
    parser.add_argument("--spawn", action="store_true",
                        help="also open a native viewer (needs a display), paused at the "
                             "first error")
    parser.add_argument("--serve", action="store_true",
                        help="also stream live over rerun's gRPC server; keeps serving until "
                             "Ctrl-C (or --linger seconds)")
    parser.add_argument("--bind", default="127.0.0.1", help="gRPC bind address for --serve")
    parser.add_argument("--port", type=int, default=9876, help="gRPC port for --serve (0 = any)")
    parser.add_argument("--web", action="store_true",
                        help="with --serve, also serve the web viewer (on --bind)")
    parser.add_argument("--web-port", type=int, default=9090)
    parser.add_argument("--linger", type=float, default=None,
                        help="with --serve: seconds to keep serving after logging "
                             "(default: until interrupted)")
    parser.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS,
                        help=f"downsample each LIDAR scan to at most N points (default "
                             f"{DEFAULT_MAX_POINTS}: keeps a recording under 0.8 MB a frame)")
    parser.add_argument("--full-density", action="store_true",
                        help="log every LIDAR point (about 2 MB a frame on the sample)")
    parser.add_argument("--colour-points", choices=("height", "reflectance", "box"),
                        default="height")
    parser.add_argument("--db", type=Path, default=None,
                        help="annotation database whose tags to show (default: the data "
                             "root's, when it exists; see python -m workbench.annotate info)")
    parser.add_argument("--memory-limit", default="25%",
                        help="memory limit of a spawned viewer (default 25%%)")
    return parser


def parse_frames(text: str | None, num_frames: int) -> range:
    if text is None:
        return range(num_frames)
    try:
        a, b = (part.strip() for part in text.split(":"))
        start = int(a) if a else 0
        stop = int(b) if b else num_frames
    except ValueError:
        raise DataError(f"--frames {text!r}: expected A:B, e.g. 10:50") from None
    if not 0 <= start < stop <= num_frames:
        raise DataError(f"--frames {text!r}: must satisfy 0 <= A < B <= {num_frames}")
    return range(start, stop)


def check_args(args: argparse.Namespace) -> None:
    """DataError naming the option for any option value that cannot work (before any work)."""
    for name in ("window", "overlap"):
        value = getattr(args, name)
        if value is not None and value < 0:
            raise DataError(f"--{name} must be >= 0, got {value}")
    if args.window and args.overlap is not None and args.overlap >= args.window:
        raise DataError(f"--overlap must be < --window ({args.window}), got {args.overlap}")
    if args.max_points is not None and args.max_points < 1:
        raise DataError(f"--max-points must be >= 1, got {args.max_points}")
    for name in ("port", "web_port"):
        value = getattr(args, name)
        if not 0 <= value <= 65535:
            raise DataError(f"--{name.replace('_', '-')} must be in 0..65535, got {value}")
    if args.linger is not None and not (math.isfinite(args.linger) and args.linger >= 0):
        raise DataError(f"--linger must be a number of seconds >= 0, got {args.linger}")
    if args.serve:
        check_bind(args.bind, args.port)
    if args.save is not None:
        if args.save.name.endswith(PARTIAL_SUFFIX):
            raise DataError(f"--save {args.save}: the name {PARTIAL_SUFFIX} is kept for "
                            f"interrupted recordings")
        check_output_file(args.save, "--save", overwrite=True, is_own=is_recording,
                          what="a Rerun recording")


def check_bind(host: str, port: int) -> None:
    """DataError unless ``host`` is an address of this machine and ``port`` is free there."""
    try:
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
    except ValueError:
        raise DataError(f"--bind {host!r}: not an IP address (e.g. 127.0.0.1, or 0.0.0.0 for "
                        f"every interface)") from None
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == 98:         # EADDRINUSE
                raise DataError(f"--port {port}: already in use on {host} (another replay or "
                                f"viewer?); pick another --port, or 0 for a free one") from None
            raise DataError(f"--bind {host} --port {port}: cannot listen there "
                            f"({exc.strerror})") from None


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), run, argv)


def run(args: argparse.Namespace) -> int:
    import rerun as rr

    from tracker.metrics.io import results_settings
    from workbench.analysis.run import (
        check_class_present,
        check_data_root,
        check_detections_folder,
        check_results,
        default_detections,
        prepare_run,
    )
    from workbench.annotate.store import default_db_path
    from workbench.replay.blueprint import default_blueprint, fit_top_down
    from workbench.replay.logger import HISTOGRAM_NAMES, ReplayLogger
    from workbench.replay.rerun_log import APPLICATION_ID, chunk_batcher_config
    from workbench.replay.tags import log_annotations_from_db

    check_args(args)
    if args.results is not None and not args.results.exists():
        raise DataError(f"--results {args.results}: no such file or folder")
    # The class: --cls, else the saved run's manifest (a contradicting --cls is refused).
    cls, _ = results_settings(args.results, args.cls, None)
    if args.data is None:
        from workbench.sim.sample_data import ensure_sample_data

        root = ensure_sample_data()
        available = list_sequences(root)
    else:
        root = args.data
        available = check_data_root(root)
    try:
        check_sequence_name(args.seq, available)
    except DataError as exc:
        raise DataError(f"--seq: {exc}") from None
    if args.seq not in available:
        raise DataError(f"sequence {args.seq} not found under {root / 'training'} "
                        f"(available: {', '.join(available)})")
    check_detections_folder(args.dets, [args.seq])
    check_results(args.results, [args.seq], cls)
    dets = args.dets if args.dets is not None else default_detections(root, cls)
    seq = Sequence(root, args.seq, detections=dets)
    if args.results is None:
        if not seq.sensors["detections"]:
            raise DataError(f"no detections of {cls} for sequence {args.seq}: pass --dets DIR "
                            f"(looked in {root / 'detections'}/{{sim,pointrcnn}}/{cls})")
        # Detections of other classes only: refused. An empty file is no contradiction (a
        # detector may find nothing in a sequence, and a batch replays its sequences one by
        # one): the recording then shows the ground truth, every object missed.
        check_class_present({seq.name: seq.detections}, cls, dets, empty_ok=True)
        if len(seq.detections) == 0:
            print(f"note: {seq.detections_path} holds no detections: nothing to track",
                  file=sys.stderr)
    missing = [name for name, present in seq.sensors.items() if not present]
    if missing:
        print(f"sequence {seq.name}: no {', '.join(missing)} (those layers are not logged)",
              file=sys.stderr)
    frames = parse_frames(args.frames, seq.num_frames)
    if args.db is not None and not args.db.is_file():
        raise DataError(f"--db {args.db}: no annotation database there")
    rrd = args.save if args.save is not None else DEFAULT_RECORDINGS / f"{seq.name}.rrd"
    rrd = check_output_file(rrd, "--save", overwrite=True, is_own=is_recording,
                            what="a Rerun recording")

    data = prepare_run(seq, cls, args.results, args.model, args.solver, args.window,
                       args.overlap)
    if data.domain is not None and data.domain.warning():
        print(data.domain.warning(), file=sys.stderr)

    remove_stale_temporaries(rrd)
    tmp = temporary_path(rrd)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"seq-{seq.name}",
                             batcher_config=chunk_batcher_config())
    # The logger's analysis (explanations, blame, margins) runs before any file is opened:
    # a failure or Ctrl-C there leaves nothing behind.
    logger = ReplayLogger(rec, data, max_points=None if args.full_density else args.max_points,
                          colour_points=args.colour_points, missing_sensors=missing)
    sinks: list = [rr.FileSink(str(tmp))]
    grpc = None
    if args.serve:
        # Port 0 would leave the real port unknown (the sink reports 0): pick a free one here.
        grpc = rr.GrpcServerSink(bind_ip=args.bind,
                                 port=args.port if args.port else free_port(args.bind))
        sinks.append(grpc)
    viewer_url = None
    if args.spawn:
        spawned, viewer_url = spawn_viewer(args.memory_limit)
        sinks.extend(spawned)
    logged = 0
    try:
        multi_window = data.tracking is not None and len(data.tracking.windows) > 1
        blueprint = default_blueprint(multi_window, HISTOGRAM_NAMES,
                                      fit_top_down(logger.error_positions_velo(frames)))
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        rec.send_recording_name(f"KITTI tracking {seq.name} ({cls})")
        if grpc is not None:
            print(f"serving gRPC on {args.bind}: rerun --connect {grpc.uri}", flush=True)
            if args.web:
                web_port = args.web_port if args.web_port else free_port()
                rr.serve_web_viewer(bind_ip=args.bind, web_port=web_port, open_browser=False,
                                    connect_to=grpc.uri)
                print(f"web viewer on http://{args.bind}:{web_port}/?url="
                      f"{urllib.parse.quote(grpc.uri, safe='')}", flush=True)

        logger.log_static()
        for i, frame in enumerate(progress(frames, desc=f"replay {seq.name}")):
            logger.log_frame(frame)
            logged = i + 1
            if i % FLUSH_EVERY_FRAMES == FLUSH_EVERY_FRAMES - 1:
                # Without a flush the SDK queues rows faster than the sink drains them:
                # flushing keeps memory flat in the sequence length. Between flushes the thin
                # rows pile up into one chunk per entity (rerun_log.chunk_batcher_config).
                rec.flush()
        tagged = log_annotations_from_db(rec, args.db or default_db_path(root), data, frames)
        if tagged:
            print(f"logged {tagged} annotations from {args.db or default_db_path(root)}")
        logger.close()
        rec.flush()
        if viewer_url is not None:
            jump_to_first_error(viewer_url, logger.first_error_frame(frames), frames.start)
        if grpc is not None:
            linger(args.linger)
        rec.disconnect()            # writes the footer: the file is complete
        if not is_complete_recording(tmp):
            # A write failure at the very end is reported by rerun on stderr only, and the
            # file lacks its footer: never rename a cut recording onto --save.
            raise RecordingWriteError(write_failure(tmp))
        os.replace(tmp, rrd)
    except KeyboardInterrupt:
        keep_partial(rec, logger, tmp, rrd, logged, len(frames))
        raise
    except (RuntimeError, RecordingWriteError) as exc:
        # rerun raises RuntimeError when its file writer has died ("File-writer thread shut
        # down prematurely", "Failed to encode LogMsg") and says why on stderr only: ask the
        # file system again; a failure it does not explain is a bug, raised as it is.
        cause = exc.cause if isinstance(exc, RecordingWriteError) else write_failure(tmp)
        if cause is None and not isinstance(exc, RecordingWriteError):
            raise
        rec.disconnect()
        raise DataError(keep_cut_recording(cause, tmp, rrd, logged, len(frames))) from None
    finally:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
    headline = logger.headline(frames)
    if data.choice is not None:
        print(data.choice.line())                 # which model ran and why
    if headline is not None:
        print(headline)
    print(f"saved {rrd} ({rrd.stat().st_size / 1e6:.1f} MB, {len(frames)} frames)")
    print(open_hint(rrd))
    return 0


def jump_to_first_error(viewer_url: str, first_error: int | None, first_frame: int) -> None:
    """``--spawn``: move the native viewer to the first error frame (else the first frame),
    paused; a viewer that does not answer (closed by its user) is a warning."""
    frame = first_error if first_error is not None else first_frame
    try:
        jump_to_frame(viewer_url, frame)
        print(f"viewer paused at frame {frame}" + (" (the first error)" if first_error is not
                                                   None else ""), flush=True)
    except Exception as exc:        # rr.Viewer raises RuntimeError / ConnectionError types
        print(f"--spawn: could not move the viewer to frame {frame} ({exc})", file=sys.stderr)


def progress(frames: range, desc: str) -> Iterator[int]:
    from tqdm import tqdm

    yield from tqdm(frames, desc=desc, unit="frame", file=sys.stderr,
                    disable=None if sys.stderr.isatty() else False, mininterval=0.5)

