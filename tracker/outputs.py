"""Outputs that are whole or absent: a temporary sibling, renamed into place when complete.

Every command that writes a folder or a file (``tracker.track --out``, ``workbench.replay
--save``, ``workbench.generate --out``, the sample render) writes it here:

- :func:`atomic_folder` yields a temporary folder beside the target
  (``.NAME.tmp-PID``); when the body completes, the folder is renamed into place (a rename is
  atomic on one file system), replacing the previous one; if the body fails or is interrupted,
  the temporary folder is removed and the target is untouched. A target that is not empty is
  refused unless ``overwrite``, and even then only replaced when it holds the command's
  manifest (so ``--overwrite`` can never delete a folder some other tool wrote).
- :func:`temporary_path` names the temporary sibling of a file (``.NAME.tmp-PID.SUFFIX``) for
  writers that rename it themselves (the replay keeps an interrupted recording as
  ``NAME.partial.rrd``).
- Temporaries left by a process that no longer runs (killed with SIGKILL, a power cut) are
  removed by the next writer of the same target (:func:`remove_stale_temporaries`).
- :func:`exclusive_lock` serialises two processes writing one target (the second waits).

The swap itself (rename the old folder aside, rename the new one in, delete the old) holds a
lock on the parent folder, so two runs finishing at once never interleave: the last one to
finish wins, whole. Manifests are JSON; :func:`read_manifest` reads one back.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tracker.errors import DataError


def temporary_path(target: str | Path, pid: int | None = None) -> Path:
    """The temporary sibling of ``target``: ``.NAME.tmp-PID`` (a file keeps its suffix:
    ``.0000.tmp-PID.rrd``)."""
    target = Path(target)
    pid = os.getpid() if pid is None else pid
    return target.with_name(f".{target.stem}.tmp-{pid}{target.suffix}")


def _temporary_pattern(target: Path) -> re.Pattern:
    return re.compile(rf"\.{re.escape(target.stem)}\.(?:tmp|old)-(\d+){re.escape(target.suffix)}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:         # somebody else's process: alive
        return True
    return True


def remove_stale_temporaries(target: str | Path) -> list[Path]:
    """Remove the temporaries of ``target`` whose process is gone; returns what was removed."""
    target = Path(target)
    parent = target.parent
    if not parent.is_dir():
        return []
    pattern = _temporary_pattern(target)
    removed = []
    for entry in parent.iterdir():
        match = pattern.fullmatch(entry.name)
        if match is None or int(match.group(1)) == os.getpid() or _pid_alive(int(match.group(1))):
            continue
        remove_entry(entry)
        removed.append(entry)
    return removed


def remove_entry(path: Path) -> None:
    """Remove a temporary file or folder (a link itself, never what it points to)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def exclusive_lock(lock_path: str | Path, waiting_message: str | None = None) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``lock_path`` (created); a second holder waits, after
    printing ``waiting_message`` to stderr. Released when the process dies, however."""
    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with lock_path.open("a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if waiting_message:
                print(waiting_message, file=sys.stderr, flush=True)
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def check_output_folder(out: str | Path, overwrite: bool, manifest: str,
                        option: str = "--out") -> Path:
    """The absolute target folder, or DataError when it may not be written.

    Refused: a path that exists and is not a folder; a non-empty folder without ``overwrite``;
    a non-empty folder without ``manifest`` (not this command's output) even with ``overwrite``.
    """
    out = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise DataError(f"{option} {out}: exists and is not a folder")
    if out.is_dir():
        try:
            entries = sorted(p.name for p in out.iterdir())
        except OSError as exc:
            raise DataError(f"{option} {out}: cannot list the folder ({exc.strerror})") from None
        if entries and not overwrite:
            shown = ", ".join(entries[:5]) + (" ..." if len(entries) > 5 else "")
            raise DataError(f"{option} {out}: not empty ({len(entries)} entries: {shown}); "
                            f"pass --overwrite to replace it whole, or choose another folder")
        if entries and not (out / manifest).is_file():
            raise DataError(f"{option} {out}: not empty and not an output of this command (no "
                            f"{manifest}), so it is never replaced; choose another folder")
    return out


def check_output_file(path: str | Path, option: str = "--out") -> Path:
    """The absolute path of an output file, its folder created; DataError when the path is a
    folder or its folder cannot be written (checked before any long work starts)."""
    path = Path(os.path.abspath(path))
    if path.is_dir():
        raise DataError(f"{option} {path}: is a folder, expected a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{option} {path}: cannot create {path.parent} ({exc.strerror})"
                        ) from None
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise DataError(f"{option} {path}: the folder {path.parent} is not writable")
    return path


def write_file_atomically(path: str | Path, text: str) -> None:
    """Write ``text`` to a temporary sibling and rename it onto ``path`` (whole or absent)."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_folder(out: str | Path, overwrite: bool = False, manifest: str = "config.json",
                  option: str = "--out") -> Iterator[Path]:
    """Yield a temporary folder to fill; rename it to ``out`` when the body completes.

    ``out`` is checked first (:func:`check_output_folder`) and again at the swap (another run
    may have written it meanwhile). On any exception, KeyboardInterrupt included, the temporary
    folder is removed and ``out`` is left as it was.
    """
    out = check_output_folder(out, overwrite, manifest, option)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{option} {out}: cannot create {parent} ({exc.strerror})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DataError(f"{option} {out}: the folder {parent} is not writable")
    remove_stale_temporaries(out)
    tmp = temporary_path(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        with _folder_lock(parent):
            check_output_folder(out, overwrite, manifest, option)
            if out.exists():
                old = out.with_name(f".{out.stem}.old-{os.getpid()}{out.suffix}")
                os.rename(out, old)
                os.rename(tmp, out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_manifest(folder: str | Path, name: str, payload: dict[str, Any]) -> Path:
    """Write ``payload`` as indented JSON to ``folder/name`` (whole or absent); returns the
    path."""
    path = Path(folder) / name
    write_file_atomically(path, json.dumps(payload, indent=2) + "\n")
    return path


def load_manifest(folder: str | Path, name: str = "config.json") -> dict[str, Any]:
    """The manifest of an output folder ({} when it has none); DataError naming the file when
    it is not a JSON object (for commands that rely on it, unlike :func:`read_manifest`)."""
    path = Path(folder) / name
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not JSON ({exc})") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a JSON object")
    return data


def read_manifest(folder: str | Path, name: str = "config.json") -> dict[str, Any] | None:
    """The manifest of an output folder, or None when it has none (or it is not JSON)."""
    path = Path(folder) / name
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (ValueError, OSError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None
