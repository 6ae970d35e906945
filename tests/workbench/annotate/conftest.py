"""Fixtures of the annotation tests: a tracked run on the small simulated world, a database
home that is never the user's (``XDG_DATA_HOME`` per test), a report folder and a review
server process, and a way to run a command as a user who may not write a file."""

from __future__ import annotations

import ctypes
import http.client
import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from tracker.sequence import Sequence

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(autouse=True)
def data_home(monkeypatch, tmp_path) -> Path:
    """Default databases go under the test's own folder, never ~/.local/share."""
    home = tmp_path / "xdg"
    monkeypatch.setenv("XDG_DATA_HOME", str(home))
    return home


@pytest.fixture(scope="session")
def sim_results(world_root, tmp_path_factory) -> Path:
    """``python -m tracker.track`` on the simulated world (2 sequences x 30 frames, Car)."""
    from tracker.cli.track import main

    out = tmp_path_factory.mktemp("results") / "car"
    assert main(["--data", str(world_root), "--dets", str(world_root / "detections/sim/Car"),
                 "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def refs(world_root, sim_results) -> dict:
    """Ids that exist in sequence 0000 at frame 5: a GT object, a result track, a detection."""
    from tracker.kitti import load_detections, load_tracking_file

    gt = Sequence(world_root, "0000").gt
    gt = gt[(gt.frame == 5) & ~gt.is_dontcare]
    tracks = load_tracking_file(sim_results / "0000.txt")
    tracks = tracks[tracks.frame == 5]
    dets = load_detections(world_root / "detections/sim/Car/0000.txt")
    assert len(gt) >= 2 and len(tracks) >= 1 and (dets.frame == 4).sum() >= 1 \
        and (dets.frame == 5).sum() >= 2
    return {"gt": int(gt.track_id[0]), "gt_ids": sorted(set(gt.track_id.tolist())),
            "track": int(tracks.track_id[0]), "n_dets": int((dets.frame == 5).sum())}


# ------------------------------------------------------------------------------ in process
def annotate(capsys, *args) -> tuple[int, str, str]:
    """``python -m workbench.annotate ARGS`` in this process: (exit code, stdout, stderr); the
    code is the one the process would exit with (``sys.exit(main())``). Without ``capsys``
    (in a fixture wider than a test) the output is left to pytest and returned empty."""
    from workbench.annotate.cli import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr() if capsys is not None else ("", "")
    return code, out, err


def refused(capsys, *args) -> str:
    """The one ``error:`` line of an annotate command that must exit 2 (run in this
    process)."""
    code, _, err = annotate(capsys, *args)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (code, err)
    return lines[0]


def one_error_line(result: subprocess.CompletedProcess) -> str:
    """The one ``error:`` line of a process that must exit 2."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), \
        (result.returncode, result.stderr)
    return lines[0]


def file_state(path: Path) -> tuple[bytes, int] | None:
    return (path.read_bytes(), path.stat().st_mtime_ns) if path.exists() else None


def add_one_of_each(capsys, db: Path, world: Path, results: Path, refs: dict) -> None:
    """Every target kind, a label correction of each kind, notes that stress csv quoting."""
    from tests.workbench.report_fixture import report_events

    event = next(e for e in report_events(world, results, ["0000"])
                 if e["kind"] == "FN")["event_id"]       # a GT event: no run needed
    base = ["--db", db, "--data", world]
    commands = [
        ["add", "--seq", "0000", "--frame", 5, "--gt", refs["gt"], "--tag", "occlusion",
         "--note", 'behind the "truck", mostly\nsecond line, ünïcode'],
        ["add", "--seq", "0000", "--frame", 5, "--track", refs["track"], "--results", results,
         "--tag", "association", "--note", "jumps to the van"],
        ["add", "--seq", "0000", "--frame", 5, "--det", 1, "--tag", "detector-false-positive"],
        ["add", "--seq", "0000", "--frame", 5, "--link", "4/0:1", "--tag", "association"],
        ["add", "--seq", "0000", "--frames", "10:20", "--tag", "lighting"],
        ["add", "--seq", "0000", "--frames", "3:9", "--gt", refs["gt"], "--tag", "distance"],
        ["add", "--event", event, "--tag", "label-error", "--note", "the GT box is loose"],
        ["correct", "--seq", "0000", "--frame", 5, "--gt", refs["gt"], "--set",
         "h=1.9,w=1.7"],
        ["correct", "--seq", "0000", "--frame", 6, "--gt", refs["gt_ids"][1], "--delete"],
        ["correct", "--seq", "0000", "--frame", 7, "--add",
         "type=Car,track_id=900,h=1.5,w=1.6,l=4,x=2,y=1.7,z=20,rotation_y=0.3"],
    ]
    for command in commands:
        code, out, err = annotate(capsys, *base, *command)
        assert code == 0, (command, err)
        assert capsys is None or out.startswith("added "), out

# ------------------------------------------------------------------- a user who cannot write
#: prctl(PR_CAPBSET_DROP) and the capabilities that let root write any file.
_PR_CAPBSET_DROP = 24
_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH, _CAP_FOWNER = 1, 2, 3


def _drop_override_capabilities() -> None:
    """In the child, before exec: drop root's capabilities to ignore file modes from the
    bounding set, so the program it runs is held to the permission bits like any user (root
    keeps its uid, so it can still run the interpreter under /root)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH, _CAP_FOWNER):
        if libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def as_reader(**kwargs) -> dict:
    """Popen/run keyword arguments that run the command as a user held to file modes: as
    root here (tests run as root), with the override capabilities dropped; as any other user,
    as that user."""
    return {**kwargs, "preexec_fn": _drop_override_capabilities} if os.geteuid() == 0 \
        else kwargs


def make_read_only(db: Path) -> None:
    """Mode 444 for the database, 555 for its folder (no -wal/-shm can be made there), and
    check that a process run with :func:`as_reader` really cannot write it."""
    db.chmod(0o444)
    db.parent.chmod(0o555)
    probe = subprocess.run([sys.executable, "-c", f"open({str(db)!r}, 'r+b')"],
                           capture_output=True, text=True, timeout=60, **as_reader())
    if probe.returncode == 0 or "PermissionError" not in probe.stderr:
        pytest.skip(f"cannot make a file unwritable for a test process here: {probe.stderr}")


def run_cli(*args: str, module: str = "workbench.annotate", timeout: float = 120,
            reader: bool = False) -> subprocess.CompletedProcess:
    """The command in a fresh process (what a user runs), from the repository root;
    ``reader``: as a user held to file modes (:func:`as_reader`)."""
    extra = as_reader() if reader else {}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, **extra)


# ------------------------------------------------------------------------ the review server
@pytest.fixture(scope="module")
def report(world_root, sim_results, tmp_path_factory) -> Path:
    """A report folder as the report issue writes it, with one extra item whose event is not
    in errors.csv (the page must refuse to tag it)."""
    from tests.workbench.report_fixture import report_events, write_report

    events = report_events(world_root, sim_results)
    folder = write_report(tmp_path_factory.mktemp("report") / "report", world_root,
                          sim_results, events[:12])
    index = folder / "index.html"
    # A stale item, and a gallery link (a widget inside it would follow the link when used).
    index.write_text(index.read_text().replace(
        "</section>", f'<figure class="item" data-event-id="{BOGUS_EVENT}">stale</figure>'
                      f'<a href="#top" data-event-id="{events[5]["event_id"]}"><img '
                      f'src="event_0.png" alt="linked"></a></section>'))
    return folder


BOGUS_EVENT = "0000:3:FP:-1:4242"


def start_server(report: Path, db: Path, *extra: str, reader: bool = False):
    """``python -m workbench.review`` on a free port; returns (process, base URL)."""
    options = as_reader() if reader else {}
    proc = subprocess.Popen([sys.executable, "-m", "workbench.review", "--report", str(report),
                             "--db", str(db), "--port", "0", *extra], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **options)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(proc.stdout.readline()), daemon=True).start()
    try:
        first = lines.get(timeout=60)
    except queue.Empty:
        proc.kill()
        raise AssertionError("the review server printed nothing in 60 s") from None
    assert first.startswith("review page: http://127.0.0.1:"), (first, proc.stderr.read())
    return proc, first.split()[2]


def stop_server(proc) -> tuple[str, str]:
    """Stop it with SIGTERM (a clean exit); returns its (stdout, stderr)."""
    proc.terminate()
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out, err


def request(url: str, method: str, path: str, body=None, headers=None, timeout: float = 10):
    """One HTTP request; (status, the decoded JSON body, {} for none, or the body's bytes when
    it is not JSON)."""
    parts = urlsplit(url)
    con = http.client.HTTPConnection(parts.hostname, parts.port, timeout=timeout)
    data = json.dumps(body).encode() if body is not None and not isinstance(body, bytes) \
        else body
    con.request(method, path, body=data, headers={"Content-Type": "application/json",
                                                  **(headers or {})})
    response = con.getresponse()
    raw = response.read()
    con.close()
    if not raw or response.getheader("Content-Type", "").startswith("application/json"):
        return response.status, json.loads(raw or b"{}")
    return response.status, raw
