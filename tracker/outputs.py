"""Outputs that are whole or absent, and one rule for replacing them.

**The rule, the same for every writer** (``tracker.track``, ``tracker.fit``, ``tracker.train``,
``workbench.replay``, ``workbench.report``, ``workbench.generate``, ``workbench.batch``,
``workbench.annotate export``): a target that exists and was not written by this command is
refused (a :class:`~tracker.errors.DataError`, exit 2, one line) before any work starts; a
target the command itself wrote is replaced with ``--overwrite`` (the replay and the report,
whose outputs are views rebuilt from the data all the time, replace their own without it), and
only when it holds nothing the command did not write (a report nested inside a report, a
database beside the results, ...). How a target is known as the command's own:

- a folder holds the :data:`STAMP` file the command left there (:func:`write_stamp`): who wrote
  it and the entries it wrote; every entry of the folder must be one of those;
- a file is recognised by its content, with a predicate the command gives (an ``.rrd``'s magic
  bytes, a model file's keys, an export's header).

How outputs stay whole:

- :func:`atomic_folder` yields a temporary folder beside the target (``.NAME.tmp-PID``); when
  the body completes, the stamp is written and the folder renamed into place (a rename is
  atomic on one file system), replacing the previous one; if the body fails or is interrupted,
  the temporary folder is removed and the target is untouched.
- :func:`write_file_atomically` and :func:`temporary_path` do the same for one file (the replay
  keeps an interrupted recording as ``NAME.partial.rrd``).
- Temporaries left by a process that no longer runs (killed with SIGKILL, a power cut) are
  removed by the next writer of the same target (:func:`remove_stale_temporaries`).
- :func:`exclusive_lock` serialises two processes writing one target (the second waits).

The swap itself (rename the old folder aside, rename the new one in, delete the old) holds a
lock on the parent folder, so two runs finishing at once never interleave: the last one to
finish wins, whole. Manifests are JSON; :func:`read_manifest` reads one back.

A results folder's manifest (:data:`MANIFEST`, ``config.json``: :func:`build_manifest`, the
same for ``tracker.track`` and ``workbench.batch``) records what made it, as every output does
(:func:`settings_record`: the model file, its SHA-256 and the effective tracker settings).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from tracker.errors import DataError
from tracker.textfile import parse_json

#: A results folder's manifest and the command that writes such folders.
MANIFEST = "config.json"
WRITER = "python -m tracker.track"


def temporary_path(target: str | Path, pid: int | None = None) -> Path:
    """The temporary sibling of ``target``: ``.NAME.tmp-PID`` (a file keeps its suffix:
    ``.0000.tmp-PID.rrd``)."""
    target = Path(target)
    pid = os.getpid() if pid is None else pid
    return target.with_name(f".{target.stem}.tmp-{pid}{target.suffix}")


def _temporary_pattern(target: Path) -> re.Pattern:
    return re.compile(rf"\.{re.escape(target.stem)}\.(?:tmp|old)-(\d+){re.escape(target.suffix)}")


_TEMPORARY = re.compile(r"\..+\.(?:tmp|old)-\d+(?:\.\w+)?")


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


#: The file every folder writer leaves in its output: ``{"written_by": COMMAND, "entries":
#: [names]}``, the command that wrote the folder and the top-level entries it wrote there.
STAMP = ".written-by.json"


def read_stamp(folder: str | Path) -> dict[str, Any] | None:
    """The stamp of an output folder (:data:`STAMP`), or None when it has none or it is not
    the JSON this module writes."""
    data = read_manifest(folder, STAMP)
    if data is None or not isinstance(data.get("written_by"), str) \
            or not isinstance(data.get("entries"), list):
        return None
    return data


def write_stamp(folder: str | Path, writer: str, extra: list[str] | tuple[str, ...] = ()
                ) -> None:
    """Stamp ``folder`` as ``writer``'s output: its entries now (and ``extra``, names it will
    write later). Writers that fill their folder step by step (training, the batch) call it
    again after each step; :func:`atomic_folder` calls it once, before the swap."""
    folder = Path(folder)
    names = sorted({p.name for p in folder.iterdir() if p.name != STAMP} | set(extra))
    write_manifest(folder, STAMP, {"written_by": writer, "entries": names})


def _shown(names: list[str]) -> str:
    return ", ".join(names[:5]) + (" ..." if len(names) > 5 else "")


def check_output_folder(out: str | Path, overwrite: bool, writer: str,
                        option: str = "--out") -> Path:
    """The absolute target folder, or DataError when ``writer`` may not write it (the rule of
    the module docstring).

    Refused: a path that exists and is not a folder; a non-empty folder ``writer`` did not
    write (no stamp, or another command's); one that holds entries ``writer`` did not write; a
    previous output of ``writer`` without ``overwrite``.
    """
    out = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise DataError(f"{option} {out}: exists and is not a folder; choose another path")
    if not out.is_dir():
        return out
    try:
        entries = sorted(p.name for p in out.iterdir() if p.name != STAMP)
    except OSError as exc:
        raise DataError(f"{option} {out}: cannot list the folder ({exc.strerror})") from None
    if not entries:
        return out
    stamp = read_stamp(out)
    if stamp is None or stamp["written_by"] != writer:
        who = f"written by {stamp['written_by']}" if stamp is not None else \
            "not an output of this project's commands"
        raise DataError(f"{option} {out}: not empty ({len(entries)} entries: "
                        f"{_shown(entries)}) and {who}, so {writer} never replaces it; choose "
                        f"another folder")
    # (Temporaries ``.NAME.tmp-PID`` of a killed run are this project's too.)
    foreign = [name for name in entries if name not in set(stamp["entries"])
               and not _TEMPORARY.fullmatch(name)]
    if foreign:
        raise DataError(f"{option} {out}: holds {_shown(foreign)}, which {writer} did not "
                        f"write, so it is never replaced; move that out or choose another "
                        f"folder")
    if not overwrite:
        raise DataError(f"{option} {out}: holds an earlier output of {writer}; pass "
                        f"--overwrite to replace it whole, or choose another folder")
    return out


def check_output_file(path: str | Path, option: str = "--out", *, overwrite: bool = False,
                      is_own: Callable[[Path], bool] | None = None,
                      what: str = "an output of this command") -> Path:
    """The absolute path of an output file, its folder created; DataError when it may not be
    written (checked before any long work starts).

    Refused: a folder; a folder that cannot be written; an existing file that is not ``what``
    (``is_own(path)`` false, or no ``is_own``: the command recognises none of its own); an
    existing file of this command's without ``overwrite``.
    """
    path = Path(os.path.abspath(path))
    if path.is_dir():
        raise DataError(f"{option} {path}: is a folder, expected a file name")
    if path.exists() or path.is_symlink():
        own = False
        if is_own is not None and path.is_file():
            try:
                own = bool(is_own(path))
            except (OSError, ValueError):
                own = False
        if not own:
            raise DataError(f"{option} {path}: exists and is not {what}, so it is never "
                            f"replaced; choose another file name")
        if not overwrite:
            raise DataError(f"{option} {path}: exists ({what}); pass --overwrite to replace "
                            f"it, or choose another file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{option} {path}: cannot create {path.parent} ({exc.strerror})"
                        ) from None
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise DataError(f"{option} {path}: the folder {path.parent} is not writable")
    return path


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w", **kwargs) -> Iterator[IO]:
    """A temporary sibling of ``path`` open for writing (``open``'s ``mode`` and arguments),
    renamed onto ``path`` when the body completes: ``path`` is whole or as it was."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_file_atomically(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, whatever the locale) to a temporary sibling and rename it onto
    ``path`` (whole or absent)."""
    with atomic_file(path, "w", encoding="utf-8") as f:
        f.write(text)


@contextlib.contextmanager
def atomic_folder(out: str | Path, overwrite: bool, writer: str,
                  option: str = "--out") -> Iterator[Path]:
    """Yield a temporary folder to fill; stamp it as ``writer``'s and rename it to ``out`` when
    the body completes.

    ``out`` is checked first (:func:`check_output_folder`) and again at the swap (another run
    may have written it meanwhile). On any exception, KeyboardInterrupt included, the temporary
    folder is removed and ``out`` is left as it was.
    """
    out = check_output_folder(out, overwrite, writer, option)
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
        write_stamp(tmp, writer)
        with _folder_lock(parent):
            check_output_folder(out, overwrite, writer, option)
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


def load_manifest(folder: str | Path, name: str = MANIFEST) -> dict[str, Any]:
    """The manifest of an output folder ({} when it has none); DataError naming the file when
    it is not a JSON object (for commands that rely on it, unlike :func:`read_manifest`)."""
    path = Path(folder) / name
    if not path.is_file():
        return {}
    try:
        data = parse_json(path.read_text(), path)
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not JSON ({exc})") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a JSON object")
    return data


def read_manifest(folder: str | Path, name: str = MANIFEST) -> dict[str, Any] | None:
    """The manifest of an output folder, or None when it has none (or it is not JSON)."""
    path = Path(folder) / name
    if not path.is_file():
        return None
    try:
        data = parse_json(path.read_text(), path)
    except (ValueError, OSError):           # DataError and UnicodeDecodeError are ValueErrors
        return None
    return data if isinstance(data, dict) else None


# ------------------------------------------------------------------ what made an output
def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def settings_record(model_path: str | Path | None, config: Any) -> dict[str, Any]:
    """What made an output, the one record of it (``config.json``, a recording's info,
    ``metrics.json``): ``model_path`` (str, or None for the untuned defaults),
    ``model_sha256`` (hex of the file's bytes, or None) and ``tracker``
    (:meth:`tracker.config.TrackerConfig.to_dict` of ``config``)."""
    return {"model_path": str(model_path) if model_path is not None else None,
            "model_sha256": file_sha256(model_path) if model_path is not None else None,
            "tracker": config.to_dict()}


def build_manifest(written_by: str, config: Any, model: Any, model_path: Path | None,
                   data: str | Path, dets: str | Path, names: list[str],
                   frames: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The manifest (:data:`MANIFEST`) of a results folder: who wrote it, what made it
    (:func:`settings_record`, and the cost model's ``to_dict``), the sequences and their
    result files, and per sequence its frame count, where the count came from and the window
    that tracked it (``frames[name]``, as :func:`frame_entry` gives)."""
    return {"written_by": written_by, **settings_record(model_path, config),
            "cost_model": model.to_dict(), "data": str(data), "dets": str(dets),
            "sequences": list(names), "result_files": [f"{name}.txt" for name in names],
            "frames": frames}


def frame_entry(seq: Any, config: Any) -> dict[str, Any]:
    """A sequence's entry of the manifest's ``frames``: its frame count, where the count came
    from, and the window and overlap that tracked it (``seq`` a
    :class:`tracker.sequence.Sequence`, ``config`` a :class:`tracker.config.TrackerConfig`)."""
    from tracker.config import effective_window

    window, overlap = effective_window(config, seq.num_frames)
    return {"num_frames": seq.num_frames, "source": seq.frame_count[1], "window": window,
            "overlap": overlap}
