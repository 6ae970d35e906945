"""The replay as a command: what it prints, the options it refuses (checked before any work),
serving (a busy port refused before it says it serves), --save whole or absent (a failure,
Ctrl-C, two replays at once), --cls in any case, a full disk.

Each test runs ``python -m workbench.replay`` (in this process, or as a child where the
process matters) on the small test world or KITTI and reads what a user reads: the headline,
the last lines, the one error line, the files left behind.
"""

from __future__ import annotations

import os
import queue
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.commands import assert_user_error, run_cli, start_cli, wait_for
from tests.workbench.rrd import column, entity_paths
from workbench.replay.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def rerun_enabled(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)      # RERUN=off would silently write nothing

def test_bad_input_is_a_clear_error(kitti_root, tmp_path, capsys):
    assert main(["--data", str(kitti_root), "--seq", "0000", "--frames", "50:10",
                 "--save", str(tmp_path / "x.rrd")]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main(["--data", str(kitti_root), "--seq", "0042",
                 "--save", str(tmp_path / "y.rrd")]) == 2
    assert "sequence 0042 not found" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "y.rrd").exists()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_binds_grpc_to_localhost_and_shuts_down_cleanly(kitti_root, tmp_path):
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench.replay", "--data", str(kitti_root), "--seq", "0000",
         "--frames", "0:5", "--save", str(tmp_path / "live.rrd"), "--serve", "--port", str(port),
         "--linger", "60"], cwd=REPO, env=env, stdout=subprocess.PIPE,
        stderr=(tmp_path / "stderr.txt").open("w"), text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout],
                     daemon=True).start()
    out = []
    try:
        deadline = time.monotonic() + 60
        # The server's own word that logging is done and it serves until interrupted.
        while time.monotonic() < deadline and not any("Ctrl-C to stop" in o for o in out):
            try:
                out.append(lines.get(timeout=max(deadline - time.monotonic(), 0.01)))
            except queue.Empty:
                break
        assert any("Ctrl-C to stop" in o for o in out), out
        listening = [c for c in psutil.Process(proc.pid).net_connections("tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
        assert listening, "gRPC server is not listening"
        assert {c.laddr.ip for c in listening} == {"127.0.0.1"}
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, (tmp_path / "stderr.txt").read_text()
    assert any("serving gRPC on 127.0.0.1" in o for o in out)
    assert "/world/ego/tracks" in entity_paths(tmp_path / "live.rrd")


def test_the_command_prints_the_headline_and_where_the_errors_are(world_root, tmp_path,
                                                                  capsys, monkeypatch):
    """The last lines a user reads: the recording's headline metrics (the same numbers as its
    summary panel), the error kinds and the first error frame, then where the file is and,
    with a display, the command that opens it."""
    monkeypatch.setenv("DISPLAY", ":0")
    rrd = tmp_path / "head.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--save", str(rrd),
                 "--max-points", "500"]) == 0
    out = capsys.readouterr().out.splitlines()
    headline = next(line for line in out if line.startswith("0000 Car: MOTA "))
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    mota = headline.split("MOTA ")[1].split(" %")[0]
    assert f"**MOTA {mota} %**" in summary
    first = summary.split("first error at frame ")[1].split(";")[0]
    assert f"first error at frame {first};" in headline
    assert out[-2].startswith(f"saved {rrd}") and out[-1] == f"open it with: rerun {rrd}"


def headline_of(capsys) -> str:
    return next(line for line in capsys.readouterr().out.splitlines() if " MOTA " in line)


def test_the_headline_is_the_frames_replayed(world_root, tmp_path, capsys):
    """``--frames A:B``: the headline counts the events of those frames (it reported the whole
    sequence). From frame 0 they are the devkit's metrics of the truncated sequence, evaluated
    here independently; further on, the events of the range (the error log's rows)."""
    from tracker.metrics import EvalConfig, evaluate
    from tracker.sequence import Sequence
    from workbench.analysis.run import prepare_run

    run = prepare_run(Sequence(world_root, "0000", world_root / "detections/sim/Car"), "Car")
    gt, tracks = run.sequence.gt, run.tracks
    base = ["--data", str(world_root), "--seq", "0000", "--max-points", "100"]
    assert main([*base, "--frames", "0:12", "--save", str(tmp_path / "a.rrd")]) == 0
    headline = headline_of(capsys)
    t = evaluate({"0000": gt[gt.frame < 12]}, {"0000": tracks[tracks.frame < 12]},
                 {"0000": 12}, EvalConfig()).total
    assert headline.startswith(f"0000 Car frames 0-11 of 0-29: MOTA {100 * t.mota:.2f} %, "
                               f"IDS {t.ids}, FRAG {t.frag}, FP {t.fp}, FN {t.fn} ("), headline
    whole = run.evaluation.total
    assert (t.fn, t.fp) != (whole.fn, whole.fp)       # the range, not the whole sequence
    assert main([*base, "--frames", "12:30", "--save", str(tmp_path / "b.rrd")]) == 0
    rest = headline_of(capsys)
    fn = int(rest.split("FN ")[1].split(" ")[0])
    assert rest.startswith("0000 Car frames 12-29 of 0-29: ") and fn == whole.fn - t.fn
    events = run.evaluation.records
    first = int(events.frame[(events.frame >= 12)
                             & np.isin(events.kind, ["FP", "FN", "IDS", "FRAG"])].min())
    assert f"first error at frame {first};" in rest


def test_undefined_metrics_read_n_a(world_root, tmp_path, capsys):
    """A sequence without a labelled object of the class: MOTA and MOTP are undefined, printed
    ``n/a`` as tracker.evaluate prints them, never ``MOTA -inf %`` (in the headline and the
    recording's summary). The test world's 0001 with its pedestrian labels taken out, tracked
    as Pedestrian (detections only: calibration, oxts, labels, detections)."""
    root = tmp_path / "data"
    for part in ("calib", "oxts", "label_02"):
        (root / "training" / part).mkdir(parents=True)
        text = (world_root / "training" / part / "0001.txt").read_text()
        if part == "label_02":
            text = "".join(line for line in text.splitlines(keepends=True)
                           if line.split(" ")[2] != "Pedestrian")
        (root / "training" / part / "0001.txt").write_text(text)
    dets = world_root / "detections" / "sim" / "Pedestrian"
    rrd = tmp_path / "p.rrd"
    assert main(["--data", str(root), "--dets", str(dets), "--seq", "0001", "--cls",
                 "pedestrian", "--save", str(rrd)]) == 0
    headline = headline_of(capsys)
    assert headline.startswith("0001 Pedestrian: MOTA n/a, ") and "inf" not in headline
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    assert "**MOTA n/a** · MOTP n/a" in summary and "inf" not in summary


def test_without_a_display_the_replay_ends_with_the_serve_web_recipe(world_root, tmp_path,
                                                                    capsys, monkeypatch):
    """No DISPLAY and no WAYLAND_DISPLAY (a server, a container): ``rerun FILE`` fails there,
    so the last lines give the README's recipe (rerun's web viewer on 127.0.0.1, the page's
    address with the same ports). That the recipe serves is checked by the slow test below,
    that the page shows the recording by test_the_web_viewer_shows_... (the same recipe)."""
    from workbench.replay.viewer import SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "with space" / "0000.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:2",
                 "--max-points", "100", "--save", str(rrd)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert not any(line.startswith("open it with") for line in out)
    command = out[-2].split("serve it to a browser with: ")[1]
    assert shlex.split(command) == ["rerun", "--serve-web", "--bind", "127.0.0.1", "--port",
                                    str(SERVE_WEB_PORT), "--web-viewer-port",
                                    str(SERVE_WEB_VIEWER_PORT), str(rrd)]
    source = urllib.parse.quote(f"rerun+http://127.0.0.1:{SERVE_WEB_PORT}/relay", safe="")
    assert out[-1].startswith(f"then open http://127.0.0.1:{SERVE_WEB_VIEWER_PORT}/?url={source} ")


@pytest.mark.slow
def test_the_printed_serve_web_recipe_serves_the_recording(world_root, tmp_path, capsys,
                                                          monkeypatch):
    """The printed command, run (with two free ports in place of the README's, which another
    process may hold on a shared machine): the web viewer's page answers at the printed
    address and rerun's gRPC server listens on the printed port, on 127.0.0.1 only."""
    from tests.workbench.rerun_web import rerun_binary

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "0000.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:2",
                 "--max-points", "100", "--save", str(rrd)]) == 0
    out = capsys.readouterr().out.splitlines()
    argv = shlex.split(out[-2].split("serve it to a browser with: ")[1])
    url = out[-1].split("then open ")[1].split(" ")[0]
    grpc, web = free_port(), free_port()
    swap = {argv[argv.index("--port") + 1]: str(grpc),
            argv[argv.index("--web-viewer-port") + 1]: str(web)}
    argv = [str(rerun_binary()), *(swap.get(a, a) for a in argv[1:])]
    for old, new in swap.items():
        url = url.replace(f"%3A{old}%2F", f"%3A{new}%2F").replace(f":{old}/", f":{new}/")
    server = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "RUST_LOG": "error"})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                page = urllib.request.urlopen(url, timeout=2).read()
                break
            except OSError:
                assert time.monotonic() < deadline and server.poll() is None
                time.sleep(0.2)
        assert b"<html" in page.lower() or b"<!doctype html" in page.lower()
        listening = {c.laddr.ip for c in psutil.Process(server.pid).net_connections("tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == grpc}
        assert listening == {"127.0.0.1"}
    finally:
        server.terminate()
        server.wait(timeout=10)


# ------------------------------------------------------- a newcomer's mistakes (issue 19)
@pytest.fixture(scope="module")
def pedestrian_run(world_root, tmp_path_factory) -> Path:
    """python -m tracker.track --cls Pedestrian over the test world: a results folder whose
    manifest (config.json) says Pedestrian."""
    from tracker.cli.track import main as track_main

    out = tmp_path_factory.mktemp("pedestrian") / "results"
    assert track_main(["--data", str(world_root), "--dets",
                       str(world_root / "detections" / "sim" / "Pedestrian"), "--cls",
                       "Pedestrian", "--out", str(out)]) == 0
    return out


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_saved_runs_manifest_gives_the_class(world_root, pedestrian_run, tmp_path, capsys):
    """--results of a Pedestrian run without --cls: replayed and scored as Pedestrian (it was
    scored as Car: every car missed); a --cls that contradicts the run is refused naming both."""
    rrd = tmp_path / "ped.rrd"
    assert main(["--data", str(world_root), "--seq", "0001", "--results", str(pedestrian_run),
                 "--max-points", "100", "--save", str(rrd)]) == 0
    assert headline_of(capsys).startswith("0001 Pedestrian: MOTA ")
    assert main(["--data", str(world_root), "--seq", "0001", "--results", str(pedestrian_run),
                 "--cls", "car", "--save", str(tmp_path / "car.rrd")]) == 2
    line = one_error_line(capsys)
    assert "--cls Car contradicts" in line and "the run tracked Pedestrian" in line
    assert not (tmp_path / "car.rrd").exists()


def test_detections_of_another_class_are_one_clear_line_end_to_end(world_root, tmp_path):
    """Pedestrian detections with the default --cls Car, as a user runs it: it printed
    ``MOTA 0.00 %`` with every car missed (or ``-inf``) and exit 0; now exit 2 and one line
    naming the file, the classes it holds and the fix, and no recording."""
    dets = world_root / "detections" / "sim" / "Pedestrian"
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.run([sys.executable, "-m", "workbench.replay", "--data", str(world_root),
                           "--seq", "0000", "--dets", str(dets), "--save",
                           str(tmp_path / "x.rrd")], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    from tracker.kitti import load_detections

    held = len(load_detections(dets / "0000.txt"))
    assert errors == [f"error: --dets {dets / '0000.txt'}: no Car detection (the file holds "
                      f"Pedestrian {held}); pass --cls Pedestrian, or --dets with Car "
                      f"detections"], proc.stderr
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("case", ["data typo", "data is training/", "dets missing",
                                  "results of another class, no manifest"])
def test_a_mistyped_or_mismatched_input_is_named(case, world_root, tmp_path, capsys):
    """Each mistake says what is wrong with the path the user gave (``--dets /nonexistent``
    named the data's detection folder; ``--data ../shared/kiti`` said 'available: none')."""
    args = {"--data": str(world_root), "--seq": "0000", "--save": str(tmp_path / "x.rrd")}
    if case == "data typo":
        args["--data"] = str(tmp_path / "kiti")
        expected = f"--data {tmp_path / 'kiti'}: no such folder"
    elif case == "data is training/":
        args["--data"] = str(world_root / "training")
        expected = f"pass {world_root}, the folder holding training/"
    elif case == "dets missing":
        args["--dets"] = "/nonexistent"
        expected = "--dets /nonexistent: no such folder"
    else:
        results = tmp_path / "results"
        results.mkdir()
        from tracker.kitti import load_tracking_file, write_results

        labels = load_tracking_file(world_root / "training" / "label_02" / "0000.txt")
        walkers = labels[labels.cls == "Pedestrian"]
        write_results(results / "0000.txt", walkers.replace(score=np.ones(len(walkers))))
        args["--results"] = str(results)
        expected = (f"--results {results / '0000.txt'}: no Car result (the file holds "
                    f"Pedestrian {len(walkers)}); pass --cls Pedestrian")
    assert main([str(a) for kv in args.items() for a in kv]) == 2
    assert expected in one_error_line(capsys)
    assert not (tmp_path / "x.rrd").exists()


# ------------------------------------------------------------------------- a full disk
def test_a_full_disk_is_said_and_the_previous_recording_is_kept(world_root, tmp_path,
                                                                capsys):
    """The recording's temporary file (``.SEQ.tmp-PID.rrd``, this process) is /dev/full, which
    fails every write with ENOSPC as a full disk does: exit 2, one line that says the disk is
    full, the previous recording at --save untouched, no temporary left. (It was an internal
    error, exit 1.)"""
    from tracker.outputs import temporary_path

    save = tmp_path / "0000.rrd"
    save.write_bytes(b"RRF2 the previous recording")
    temporary_path(save).symlink_to("/dev/full")
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:3",
                 "--max-points", "100", "--save", str(save)]) == 2
    line = one_error_line(capsys)
    assert f"--save {save}: the disk is full (No space left on device" in line, line
    assert save.read_bytes() == b"RRF2 the previous recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0000.rrd"]


def _namespaces_work() -> bool:
    try:
        return subprocess.run(["unshare", "-rm", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.slow
@pytest.mark.skipif(not _namespaces_work(), reason="no user and mount namespaces (unshare -rm) "
                    "here, so no small file system to fill")
def test_a_disk_that_fills_up_mid_replay_keeps_what_was_written(world_root, tmp_path):
    """A real file system that fills up: a 3 MB tmpfs in a user and mount namespace (no root
    needed where unprivileged namespaces are allowed), the replay saving into it at full LIDAR
    density. rerun's file writer stops with ENOSPC part way; the replay says the disk is full
    (exit 2, one line), keeps what was written as 0000.partial.rrd, as Ctrl-C does (rerun's
    stream reader reads its chunks), and never writes --save: the previous recording there
    stays as it was."""
    mount = tmp_path / "small"
    mount.mkdir()
    save = mount / "0000.rrd"
    script = (f"mount -t tmpfs -o size=3m tmpfs {mount} && "
              f"printf 'RRF2 previous' > {save} && "
              f"{sys.executable} -m workbench.replay --data {world_root} --seq 0000 "
              f"--full-density --save {save} 2> {tmp_path / 'stderr.txt'}; echo rc=$?; "
              f"cat {save}; echo; echo listing: $(ls -A {mount}); "
              f"{sys.executable} -c \"from pathlib import Path; "
              f"p = Path('{mount / '0000.partial.rrd'}'); "
              f"print('partial', p.stat().st_size, p.read_bytes()[:4])\"; "
              f"echo chunks: $(rerun rrd print {mount / '0000.partial.rrd'} 2>/dev/null "
              f"| grep -c '^Chunk(')")
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    err = (tmp_path / "stderr.txt").read_text()
    out = proc.stdout.splitlines()
    assert "rc=2" in out, (proc.stdout, proc.stderr, err[-3000:])
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err[-3000:]
    assert f"--save {save}: the disk is full (No space left on device" in errors[0]
    assert f"is kept in {mount / '0000.partial.rrd'}" in errors[0]
    assert "RRF2 previous" in out                            # --save untouched
    listing = next(line for line in out if line.startswith("listing: "))
    assert listing.split()[1:] == ["0000.partial.rrd", "0000.rrd"]
    partial = next(line for line in out if line.startswith("partial "))
    assert int(partial.split()[1]) > 100_000 and "b'RRF2'" in partial
    chunks = next(line for line in out if line.startswith("chunks: "))
    assert int(chunks.split()[1]) > 5, proc.stdout


def test_a_recording_cut_short_is_told_from_a_finished_one(world_root, tmp_path):
    """rerun reports a write failure during its last flush on stderr only; the replay then
    finds the file without rerun's footer and never renames it onto --save."""
    from workbench.replay.recording_file import is_complete_recording

    rrd = tmp_path / "whole.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:2",
                 "--max-points", "100", "--save", str(rrd)]) == 0
    kitti_rrd = rrd
    data = kitti_rrd.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) - 40])
    assert is_complete_recording(kitti_rrd) and not is_complete_recording(cut)
    assert not is_complete_recording(tmp_path / "absent.rrd")


def test_an_empty_detection_file_is_replayed_as_every_object_missed(world_root, tmp_path,
                                                                    capsys):
    """No detection at all in a sequence is no class mismatch (a detector may find nothing;
    a batch replays its sequences one by one): a note, then every object a MISS. It was an
    internal error (the margins of a window without detections)."""
    dets = tmp_path / "dets"
    dets.mkdir()
    (dets / "0001.txt").write_text("")
    assert main(["--data", str(world_root), "--seq", "0001", "--dets", str(dets),
                 "--frames", "0:5", "--max-points", "100",
                 "--save", str(tmp_path / "e.rrd")]) == 0
    out, err = capsys.readouterr()
    assert f"note: {dets / '0001.txt'} holds no detections: nothing to track" in err
    headline = next(line for line in out.splitlines() if " MOTA " in line)
    assert ", FP 0, " in headline and "(MISS " in headline and headline.endswith("frames none")


@pytest.mark.parametrize("args, snippet", [
    (["--window", "-1"], "--window must be >= 0"),
    (["--window", "10", "--overlap", "10"], "--overlap must be < --window"),
    (["--max-points", "-1"], "--max-points must be >= 1"),
    (["--serve", "--port", "99999"], "--port must be in 0..65535"),
    (["--serve", "--bind", "not-an-address"], "--bind 'not-an-address': not an IP address"),
    (["--serve", "--bind", "192.0.2.1"], "cannot listen there"),
    (["--save", "x.partial.rrd"], "kept for interrupted recordings"),
])
def test_replay_options_are_checked_before_any_work(call, tmp_path, args, snippet):
    out = call("workbench.replay", "--data", tmp_path / "nowhere", "--seq", "0000", *args)
    assert_user_error(out, snippet)
    assert "serving" not in out.stdout


def test_replay_refuses_a_port_in_use_before_saying_it_serves(call, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = call("workbench.replay", "--data", tmp_path, "--seq", "0000", "--serve",
                      "--port", port)
    assert_user_error(out, f"--port {port}: already in use on 127.0.0.1")
    assert "serving" not in out.stdout


@pytest.mark.slow
def test_replay_failure_and_interrupt_never_leave_a_partial_file_at_save(kitti_root,
                                                                        tiny_world, tmp_path):
    from rerun.chunk import RrdReader

    # A bad PNG at frame 5: one message, nothing at --save, the old recording kept.
    world = tmp_path / "world"
    shutil.copytree(tiny_world, world)
    (world / "training" / "image_02" / "0000" / "000005.png").write_bytes(b"not a png")
    save = tmp_path / "rec" / "0000.rrd"
    save.parent.mkdir()
    save.write_bytes(b"RRF2 the previous recording")
    out = run_cli("workbench.replay", "--data", world, "--seq", "0000", "--save", save)
    assert_user_error(out, "000005.png")
    assert save.read_bytes() == b"RRF2 the previous recording"
    assert sorted(p.name for p in save.parent.iterdir()) == ["0000.rrd"]

    # Ctrl-C mid-replay: what was logged is kept as 0020.partial.rrd, and it says so.
    save = tmp_path / "rec" / "0020.rrd"
    proc = start_cli("workbench.replay", "--data", kitti_root, "--seq", "0020", "--save", save)
    tmp = save.with_name(f".0020.tmp-{proc.pid}.rrd")
    progress: list[str] = []             # stderr, read as it comes (the progress bar)
    reader = threading.Thread(target=lambda: progress.extend(iter(
        lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()

    def frames_logged() -> int:
        done = re.findall(r"(\d+)/837", "".join(progress))
        return int(done[-1]) if done else 0

    wait_for(lambda: (tmp.is_file() and frames_logged() >= 50) or proc.poll() is not None,
             what="a recording under way")
    assert proc.poll() is None, "the replay ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    reader.join(timeout=10)
    err = "".join(progress)
    assert proc.returncode == 130 and "Traceback" not in err, err
    partial = save.with_name("0020.partial.rrd")
    assert f"kept them in {partial}" in err
    assert not save.exists() and not tmp.exists()
    store = RrdReader(partial).store()                  # a complete, decodable recording
    assert "/world/ego/tracks" in store.schema().entity_paths()


@pytest.mark.slow
def test_two_replays_with_one_save_leave_a_decodable_recording(kitti_root, tmp_path):
    from rerun.chunk import RrdReader

    save = tmp_path / "same.rrd"
    runs = [start_cli("workbench.replay", "--data", kitti_root, "--seq", "0000", "--frames",
                      frames, "--save", save) for frames in ("0:30", "10:40")]
    assert [run.wait(timeout=120) for run in runs] == [0, 0]
    assert "/world/ego/tracks" in RrdReader(save).store().schema().entity_paths()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.rrd"]


def test_cls_is_case_insensitive_in_the_replay(call, kitti_root, tmp_path):
    from tests.workbench.rrd import column

    saves = {}
    for cls in ("car", "CAR", "Car"):
        saves[cls] = tmp_path / f"{cls}.rrd"
        out = call("workbench.replay", "--data", kitti_root, "--seq", "0003", "--frames",
                      "0:20", "--cls", cls, "--save", saves[cls])
        assert out.returncode == 0, out.stderr
    ids = {cls: [list(v) for _, v in column(path, "/world/ego/tracks", "track_id")]
           for cls, path in saves.items()}
    assert ids["car"] == ids["CAR"] == ids["Car"] and any(ids["Car"])
