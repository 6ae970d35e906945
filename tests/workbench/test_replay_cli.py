"""python -m workbench.replay as a command: options checked before any work, a busy port
refused before it says it serves, --save whole or absent (a failure, Ctrl-C, two replays at
once), --cls in any case."""

from __future__ import annotations

import re
import shutil
import signal
import socket
import threading

import pytest

from tests.commands import assert_user_error, run_cli, start_cli, wait_for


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
