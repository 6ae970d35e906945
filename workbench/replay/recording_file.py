"""The recording file: written whole or not at all, and what is kept when it cannot be.

The replay writes to a temporary sibling (:func:`tracker.outputs.temporary_path`) and renames
it onto ``--save`` only when rerun has finished it (:func:`is_complete_recording`: rerun's
footer at the end). Ctrl-C keeps what was logged as ``SEQ.partial.rrd`` (:func:`keep_partial`).
A disk that fills up (or a quota, an I/O error) is found the same way: rerun's file writer
stops (it says why on stderr only; :func:`write_failure` asks the file system again), or the
file lacks rerun's footer; :func:`keep_cut_recording` keeps what was written as
``SEQ.partial.rrd`` and returns the one line that says the disk is full. Only a file that
starts as a Rerun recording (:func:`is_recording`) is ever replaced.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
from pathlib import Path

PARTIAL_SUFFIX = ".partial.rrd"


def partial_path(rrd: Path) -> Path:
    """Where an interrupted recording is kept: ``recordings/0000.rrd`` ->
    ``recordings/0000.partial.rrd``."""
    return rrd.with_name(f"{rrd.stem}{PARTIAL_SUFFIX}")


def is_recording(path: Path) -> bool:
    """Whether ``path`` starts as a Rerun recording does (``RRF2``, rerun's file magic): the
    only kind of file the replay replaces."""
    with open(path, "rb") as f:
        return f.read(4) == b"RRF2"


class RecordingWriteError(Exception):
    """rerun's file writer stopped before the recording was complete; ``cause`` is the
    OSError that writing the file gives now (None when it can be written again)."""

    def __init__(self, cause: OSError | None):
        super().__init__(str(cause) if cause is not None else "the file writer stopped")
        self.cause = cause


#: How a recording that rerun finished ends (rerun-sdk 0.41 to 0.47: its stream footer, then
#: the footer's version).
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


def keep_partial(rec, logger, tmp: Path, rrd: Path, logged: int, total: int) -> None:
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
