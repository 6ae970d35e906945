"""Replay a sequence through the tracker and put what it saw and decided on Rerun timelines.

    python -m workbench.replay --seq 0000            # sample data, saves recordings/0000.rrd

Data flow: the tracker runs on the whole sequence's detections first (tables only, thousands of
frames per second) and returns tracks plus per-window debug records; the metrics compare the
tracks with the ground truth and return per-event records. Then the frames are streamed: each
frame's LIDAR scan and image are read, logged and dropped, so memory does not grow with the
length of the sequence.

What is exposed: ``--save`` writes a file. ``--serve`` starts rerun's gRPC server on
``--bind`` (default 127.0.0.1, this machine only) so a viewer can connect live with
``rerun --connect``; ``--web`` also starts rerun's web-viewer HTTP server, which in rerun-sdk
0.41 binds every network interface (0.0.0.0) whatever ``--bind`` says.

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
import contextlib
import errno
import ipaddress
import math
import os
import shlex
import signal
import socket
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from tracker.cli.common import run_command
from tracker.errors import DataError
from tracker.outputs import check_output_file, remove_stale_temporaries, temporary_path
from tracker.sequence import Sequence, check_sequence_name, list_sequences
from workbench.replay import DEFAULT_MAX_POINTS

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
               "web-viewer HTTP server, which binds ALL network interfaces (0.0.0.0) in "
               "rerun-sdk 0.41.")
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
                        help="also open a native viewer (needs a display)")
    parser.add_argument("--serve", action="store_true",
                        help="also stream live over rerun's gRPC server; keeps serving until "
                             "Ctrl-C (or --linger seconds)")
    parser.add_argument("--bind", default="127.0.0.1", help="gRPC bind address for --serve")
    parser.add_argument("--port", type=int, default=9876, help="gRPC port for --serve (0 = any)")
    parser.add_argument("--web", action="store_true",
                        help="with --serve, also serve the web viewer (binds 0.0.0.0!)")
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


def is_recording(path: Path) -> bool:
    """Whether ``path`` starts as a Rerun recording does (``RRF2``, rerun's file magic): the
    only kind of file the replay replaces."""
    with open(path, "rb") as f:
        return f.read(4) == b"RRF2"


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


PARTIAL_SUFFIX = ".partial.rrd"


def partial_path(rrd: Path) -> Path:
    """Where an interrupted recording is kept: ``recordings/0000.rrd`` ->
    ``recordings/0000.partial.rrd``."""
    return rrd.with_name(f"{rrd.stem}{PARTIAL_SUFFIX}")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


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
    from workbench.annotate.rerun_tags import log_annotations_from_db
    from workbench.annotate.store import default_db_path
    from workbench.replay.logger import HISTOGRAM_NAMES, ReplayLogger
    from workbench.replay.rerun_log import (
        APPLICATION_ID,
        chunk_batcher_config,
        default_blueprint,
    )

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
    if args.spawn:
        sinks.extend(spawn_viewer(args.memory_limit))
    logged = 0
    try:
        multi_window = data.tracking is not None and len(data.tracking.windows) > 1
        rec.set_sinks(*sinks,
                      default_blueprint=default_blueprint(multi_window, HISTOGRAM_NAMES))
        rec.send_recording_name(f"KITTI tracking {seq.name} ({cls})")
        if grpc is not None:
            print(f"serving gRPC on {args.bind}: rerun --connect {grpc.uri}", flush=True)
            if args.web:
                web_port = args.web_port if args.web_port else free_port()
                rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc.uri)
                print(f"web viewer (binds 0.0.0.0) on http://127.0.0.1:{web_port}", flush=True)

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
        if grpc is not None:
            linger(args.linger)
        rec.disconnect()            # writes the footer: the file is complete
        if not is_complete_recording(tmp):
            # A write failure at the very end is reported by rerun on stderr only, and the
            # file lacks its footer: never rename a cut recording onto --save.
            raise RecordingWriteError(write_failure(tmp))
        os.replace(tmp, rrd)
    except KeyboardInterrupt:
        _keep_partial(rec, logger, tmp, rrd, logged, len(frames))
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


# ----------------------------------------------------------------- when the file cannot be written
class RecordingWriteError(Exception):
    """rerun's file writer stopped before the recording was complete; ``cause`` is the
    OSError that writing the file gives now (None when it can be written again)."""

    def __init__(self, cause: OSError | None):
        super().__init__(str(cause) if cause is not None else "the file writer stopped")
        self.cause = cause


#: How a recording that rerun finished ends (rerun-sdk 0.41: its stream footer, then the
#: footer's version).
RRD_FOOTER_MAGIC = b"RRF2FOOT"
#: Bytes appended to a recording (and cut off again) to learn why rerun could not write it.
PROBE_BYTES = 1 << 20


def write_failure(path: Path) -> OSError | None:
    """Why ``path`` cannot be written now: the OSError of appending :data:`PROBE_BYTES` to it
    (ENOSPC on a full disk), or None. A regular file is cut back to its size afterwards, so
    what rerun wrote stays as it was. (rerun's own error does not reach Python: its writer
    thread only logs it; so the file system is asked again.)"""
    if not path.exists() and not path.is_symlink():     # rerun could not even create it
        try:
            path.touch()
        except OSError as exc:
            return exc
    try:
        size = path.stat().st_size
        regular = path.is_file() and not path.is_symlink()
    except OSError as exc:
        return exc
    try:
        with open(path, "ab", buffering=0) as f:
            f.write(b"\0" * PROBE_BYTES)
            os.fsync(f.fileno())
    except OSError as exc:
        return exc
    finally:
        if regular:
            with contextlib.suppress(OSError):
                os.truncate(path, size)
    return None


def is_complete_recording(path: Path) -> bool:
    """Whether ``path`` ends as a recording that rerun finished does
    (:data:`RRD_FOOTER_MAGIC` in its last 16 bytes)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 16))
            return RRD_FOOTER_MAGIC in f.read()
    except OSError:
        return False


def keep_cut_recording(cause: OSError | None, tmp: Path, rrd: Path, logged: int,
                       total: int) -> str:
    """Keep what was written of a recording that could not be finished as
    ``SEQ.partial.rrd``, as Ctrl-C does (rerun's viewer opens a cut file up to the cut;
    moving it takes no space), and return the one line that says what happened. ``--save``
    is never written."""
    partial = partial_path(rrd)
    kept = ""
    try:
        if tmp.is_file() and tmp.stat().st_size > 0:
            os.replace(tmp, partial)
            kept = (f"what was written ({partial.stat().st_size / 1e6:.1f} MB, cut short) is "
                    f"kept in {partial}; ")
    except OSError:
        pass
    if cause is not None and cause.errno in (errno.ENOSPC, errno.EDQUOT):
        what = "the disk is full" if cause.errno == errno.ENOSPC else "the disk quota is used up"
        return (f"--save {rrd}: {what} ({cause.strerror}; noticed after logging {logged} of "
                f"{total} frames): {kept}{rrd.name} was not written; free some space and run "
                f"again")
    reason = cause.strerror if cause is not None else "rerun's file writer stopped"
    return (f"--save {rrd}: cannot write the recording ({reason}; noticed after logging "
            f"{logged} of {total} frames): {kept}{rrd.name} was not written")


def _keep_partial(rec, logger, tmp: Path, rrd: Path, logged: int, total: int) -> None:
    """After Ctrl-C: write out the rows still held (the logger's chunks, the SDK's batcher),
    close the recording and keep it as ``SEQ.partial.rrd``, saying so."""
    try:
        with contextlib.suppress(RuntimeError):     # a file writer that died (disk full)
            if logger is not None:
                logger.flush()
            rec.flush()
        rec.disconnect()
        if tmp.is_file():
            partial = partial_path(rrd)
            os.replace(tmp, partial)
            print(f"interrupted after {logged} of {total} frames: kept them in {partial} "
                  f"({rrd} was not written)", file=sys.stderr, flush=True)
    except KeyboardInterrupt:           # a second Ctrl-C: give up keeping anything
        pass


# ---------------------------------------------------------------------------- opening it
def has_display() -> bool:
    """Whether a native viewer can open here (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


#: The ports of the README's recipe for opening a recording without a display.
SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT = 9877, 9090


def open_hint(rrd: Path) -> str:
    """The last lines of a replay: how to open the recording on this machine.

    With a display: ``rerun FILE``. Without one (a server, a container, ssh) ``rerun FILE``
    fails (exit 1: no window can open, after opening a gRPC port on 0.0.0.0), so the hint is
    the README's recipe instead: rerun's own web viewer, served on this machine only, opened
    in a browser (from another machine through an ssh tunnel of both ports)."""
    path = shlex.quote(str(rrd))
    if has_display():
        return f"open it with: rerun {path}"
    grpc, web = SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT
    url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    return (f"no display here; serve it to a browser with: rerun --serve-web --bind 127.0.0.1 "
            f"--port {grpc} --web-viewer-port {web} {path}\n"
            f"then open {url} (from another machine: ssh -L {web}:127.0.0.1:{web} "
            f"-L {grpc}:127.0.0.1:{grpc} THIS_HOST first)")


def spawn_viewer(memory_limit: str) -> list:
    """Start a native viewer with a memory limit; returns the sink that streams to it."""
    import rerun as rr

    if not has_display():
        print("--spawn: no display here; saving the recording only", file=sys.stderr)
        return []
    port = free_port()
    rr.spawn(port=port, connect=False, memory_limit=memory_limit)
    return [rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy")]


def linger(seconds: float | None) -> None:
    """Keep serving until SIGINT / SIGTERM, or for ``seconds``."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("serving; Ctrl-C to stop", flush=True)
    stop.wait(timeout=seconds)


def progress(frames: range, desc: str) -> Iterator[int]:
    from tqdm import tqdm

    yield from tqdm(frames, desc=desc, unit="frame", file=sys.stderr,
                    disable=None if sys.stderr.isatty() else False, mininterval=0.5)


if __name__ == "__main__":
    sys.exit(main())
