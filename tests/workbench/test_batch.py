"""workbench.batch: the same outputs as the serial commands, locally and on a real local Ray
instance (shared by the Ray tests of this module: its start-up costs seconds), with real faults:
a corrupt input file, a worker that SIGKILLs itself once, Ctrl-C of a batch subprocess."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests.conftest import TRAIN_SEQS
from workbench.batch.cli import build_parser, main, resolve
from workbench.batch.executors import start_ray
from workbench.batch.run import Batch
from workbench.batch.tasks import FAULT_ENV, TEMPORARY

REPO = Path(__file__).resolve().parents[2]
WORLD_SEQS = ("0000", "0001")


@pytest.fixture(autouse=True)
def rerun_enabled(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)      # RERUN=off would silently write nothing
    monkeypatch.delenv(FAULT_ENV, raising=False)


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance with 2 CPUs for the module; the batch uses it as it finds it."""
    ray = pytest.importorskip("ray")
    started, _, workers = start_ray(None, 2)
    assert started and workers == 2
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def serial(world_root, tmp_path_factory) -> Path:
    """The serial commands on the small world: python -m tracker.track over both sequences,
    python -m workbench.replay for each."""
    from tracker.cli.track import main as track_main
    from workbench.replay.cli import main as replay_main

    out = tmp_path_factory.mktemp("serial")
    dets = world_root / "detections" / "sim" / "Car"
    assert track_main(["--data", str(world_root), "--dets", str(dets),
                       "--out", str(out / "results")]) == 0
    for name in WORLD_SEQS:
        assert replay_main(["--data", str(world_root), "--seq", name, "--save",
                            str(out / "recordings" / f"{name}.rrd")]) == 0
    return out


def run_batch(*argv: str) -> int:
    return main([str(a) for a in argv])


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def leftovers(out: Path) -> list[str]:
    """Temporaries or partial recordings anywhere under ``out``."""
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if TEMPORARY.fullmatch(p.name))


def recording_contents(rrd: Path) -> dict:
    """What a recording shows, independent of when it was made: per (entity, static, column),
    the sorted (frame, value) rows. Row ids, log_time, the recording's start time and the
    measured solve times (``*_ms`` series) are clocks, and rows may be split into chunks
    differently, so those are left out."""
    from rerun.chunk import RrdReader

    contents: dict = {}
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path.endswith("_ms"):
            continue
        table = chunk.to_record_batch()
        frames = (table.column("frame").to_pylist() if "frame" in table.column_names
                  else [-1] * table.num_rows)
        for name in table.column_names:
            if name in ("rerun.controls.RowId", "frame", "log_time",
                        "RecordingInfo:start_time") or name in chunk.timeline_names:
                continue
            rows = contents.setdefault((chunk.entity_path, chunk.is_static, name), [])
            column = table.column(name)
            rows += [(f, digest(column.slice(i, 1))) for i, f in enumerate(frames)]
    return {key: sorted(rows) for key, rows in contents.items()}


def digest(cell) -> str:
    """One cell of a column as text: numbers (LIDAR points, pixels) as a hash of their bytes
    (to_pylist over every point would take minutes), anything else as its Python value."""
    import hashlib

    import pyarrow as pa

    flat, nulls = cell, cell.null_count
    while pa.types.is_list(flat.type) or pa.types.is_large_list(flat.type) or \
            pa.types.is_fixed_size_list(flat.type):
        flat = flat.flatten()
    if pa.types.is_integer(flat.type) or pa.types.is_floating(flat.type):
        data = flat.to_numpy(zero_copy_only=False).tobytes()
        return f"{nulls}:{flat.type}:{len(flat)}:{hashlib.sha1(data).hexdigest()}"
    return repr(cell.to_pylist())


def evaluate_json(data: Path, results: Path, seqs, capsys) -> dict:
    from tracker.cli.evaluate import main as evaluate_main

    capsys.readouterr()
    assert evaluate_main(["--data", str(data), "--results", str(results), "--seqs",
                          ",".join(seqs), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


# -------------------------------------------------------- the same outputs as the serial commands
@pytest.mark.slow
def test_ray_batch_gives_the_serial_commands_outputs(world_root, serial, ray_instance, tmp_path,
                                                    capsys):
    """Ray with 2 workers: result files and manifest as tracker.track's (to the byte), each
    recording shows what the serial replay's shows, frame by frame; the combined metrics are
    tracker.evaluate's; the report is there and agrees; nothing temporary is left."""
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--out", out, "--do", "track,evaluate,replay,report",
                     "--executor", "ray", "--workers", 2) == 0
    printed = capsys.readouterr().out
    for name in WORLD_SEQS:
        assert (out / "results" / f"{name}.txt").read_bytes() == \
            (serial / "results" / f"{name}.txt").read_bytes()
    ours = json.loads((out / "results" / "config.json").read_text())
    theirs = json.loads((serial / "results" / "config.json").read_text())
    assert ours.pop("written_by") == "python -m workbench.batch"
    assert theirs.pop("written_by") == "python -m tracker.track"
    assert ours == theirs
    for name in WORLD_SEQS:
        got = recording_contents(out / "recordings" / f"{name}.rrd")
        want = recording_contents(serial / "recordings" / f"{name}.rrd")
        assert got.keys() == want.keys()
        assert ("/world/ego/tracks", False, "Boxes3D:centers") in got
        differing = [key for key in want if got[key] != want[key]]
        assert not differing, f"{name}: {differing[:5]}"

    info = summary(out)
    assert info["status"] == "complete" and info["executor"] == "ray"
    steps = [s for row in info["sequences"] for s in row["steps"].values()]
    assert len(steps) == 6 and all(s["status"] == "ok" for s in steps)
    assert all(s["pid"] != os.getpid() for s in steps)          # ran in Ray workers
    assert info["peak_rss_mb_per_worker"]
    assert (out / "report" / "index.html").is_file()
    assert info["report"]["status"] == "ok" and info["report"]["agrees_with_batch"] is True
    report_metrics = json.loads((out / "report" / "metrics.json").read_text())
    assert report_metrics["sequences"] == list(WORLD_SEQS)
    # The report merged from the Ray tasks' partials is the report command's, number for number.
    assert sorted(p.name for p in (out / "partials").iterdir()) == \
        sorted(f"{n}.{x}" for n in WORLD_SEQS for x in ("json", "npz", "csv"))
    from workbench.report.cli import main as report_main

    assert report_main(["--data", str(world_root), "--out", str(tmp_path / "serial_report")]) == 0
    serial_metrics = json.loads((tmp_path / "serial_report" / "metrics.json").read_text())
    for key in ("total", "per_sequence", "hota", "identity", "histograms", "oracle_mota",
                "matching", "errors", "error_codes", "blame"):
        assert report_metrics[key] == serial_metrics[key], key
    assert (out / "report" / "errors.csv").read_bytes() == \
        (tmp_path / "serial_report" / "errors.csv").read_bytes()

    evaluation = evaluate_json(world_root, serial / "results", WORLD_SEQS, capsys)
    assert info["combined"]["total"] == evaluation["total"]
    for row in info["sequences"]:
        assert row["mota"] == evaluation["per_sequence"][row["sequence"]]["mota"]
        assert row["frames"] == 30 and row["tracks"] > 0
    assert "TOTAL" in printed and all(f"\n{name} " in printed for name in WORLD_SEQS)
    assert leftovers(out) == []


@pytest.mark.slow
def test_combined_metrics_equal_tracker_evaluate_on_the_train_split(kitti_root, tmp_path,
                                                                     capsys):
    """The 10 real sequences in this process: the summary's combined metrics and every
    sequence's are tracker.evaluate's over the batch's result files (0017 has no GT car: its
    MOTA is undefined, null, and the combination must still be exact)."""
    out = tmp_path / "batch"
    assert run_batch("--data", kitti_root, "--out", out) == 0
    capsys.readouterr()
    info = summary(out)
    assert [row["sequence"] for row in info["sequences"]] == list(TRAIN_SEQS)
    evaluation = evaluate_json(kitti_root, out / "results", TRAIN_SEQS, capsys)
    assert info["combined"]["total"] == evaluation["total"]
    assert info["combined"]["sequences"] == list(TRAIN_SEQS)
    by_name = {row["sequence"]: row for row in info["sequences"]}
    assert by_name["0017"]["mota"] is None
    for name, metrics in evaluation["per_sequence"].items():
        assert by_name[name]["mota"] == metrics["mota"]


def test_the_batch_chooses_the_tracking_model_as_tracker_track_does(world_root, tmp_path,
                                                                   capsys):
    """Detections without image boxes: tracker.track falls back to the spatial model (the
    learned one needs 2D boxes); the batch makes the same choice, once, so its result files
    and manifest are the command's."""
    import numpy as np

    from tracker.cli.track import main as track_main
    from tracker.kitti import load_detections, write_detections

    dets = tmp_path / "dets"
    for name in WORLD_SEQS:
        boxes = load_detections(world_root / "detections" / "sim" / "Car" / f"{name}.txt")
        write_detections(dets / f"{name}.txt", boxes.replace(box2d_px=np.zeros((len(boxes), 4))))
    assert track_main(["--data", str(world_root), "--dets", str(dets),
                       "--out", str(tmp_path / "serial")]) == 0
    assert "using the spatial model" in capsys.readouterr().err
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--dets", dets, "--out", out, "--workers", 2) == 0
    assert "using the spatial model" in capsys.readouterr().err
    for name in WORLD_SEQS:
        assert (out / "results" / f"{name}.txt").read_bytes() == \
            (tmp_path / "serial" / f"{name}.txt").read_bytes()
    ours = json.loads((out / "results" / "config.json").read_text())
    theirs = json.loads((tmp_path / "serial" / "config.json").read_text())
    assert ours["model_path"] == theirs["model_path"] and ours["model_path"].endswith(".json")


def test_the_printed_evaluate_command_runs_as_printed(world_root, tmp_path, capsys):
    """A batch over some of the sequences (and a class other than Car) prints the
    tracker.evaluate command of its combined metrics with --data, --seqs and --cls: run as
    printed, it prints the same TOTAL row (without --seqs it failed on a result file the batch
    never wrote)."""
    import shlex

    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--out", out, "--seqs", "0001", "--cls",
                     "pedestrian", "--dets", world_root / "detections/sim/Pedestrian") == 0
    printed = capsys.readouterr().out.splitlines()
    intro = next(line for line in printed if line.startswith("combined metrics"))
    command = intro.split("the same as ", 1)[1].rstrip("):")
    argv = shlex.split(command)
    assert argv[:3] == ["python", "-m", "tracker.evaluate"]
    assert argv[argv.index("--seqs") + 1] == "0001" and argv[argv.index("--cls") + 1] == \
        "Pedestrian"
    proc = subprocess.run([sys.executable, *argv[1:]], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    total = next(line for line in printed if line.startswith("TOTAL"))
    assert total in proc.stdout.splitlines()


# ------------------------------------------------------------------ options and the output folder
def test_options_are_checked_and_an_earlier_folder_is_never_lost(world_root, tmp_path, capsys):
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--out", out, "--do", "evaluate") == 2
    assert "--do evaluate needs track" in capsys.readouterr().err
    assert run_batch("--data", world_root, "--out", out, "--do", "track,fly") == 2
    assert run_batch("--data", world_root, "--out", out, "--seqs", "0000,0009") == 2
    assert "0009" in capsys.readouterr().err
    assert run_batch("--data", world_root, "--out", out, "--workers", 0) == 2
    assert run_batch("--data", world_root, "--out", out, "--address", "auto") == 2
    assert not out.exists()                                  # nothing written by a refusal

    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    assert run_batch("--data", world_root, "--out", other, "--overwrite") == 2
    assert "not an output of this project's commands" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "keep me"

    assert run_batch("--data", world_root, "--out", out, "--seqs", "0000") == 0
    first = (out / "results" / "0000.txt").read_bytes()
    assert run_batch("--data", world_root, "--out", out) == 2                 # not empty
    assert (out / "results" / "0000.txt").read_bytes() == first
    # A batch writing the folder right now (its flock held): refused, nothing deleted.
    import fcntl

    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        assert run_batch("--data", world_root, "--out", out, "--overwrite") == 2
        assert "another batch is writing it" in capsys.readouterr().err
        assert (out / "results" / "0000.txt").read_bytes() == first
    finally:
        os.close(fd)
    assert run_batch("--data", world_root, "--out", out, "--seqs", "0001", "--overwrite") == 0
    assert sorted(p.name for p in (out / "results").iterdir()) == ["0001.txt", "config.json"]


def test_a_batch_of_another_classs_detections_is_refused_before_any_task(world_root, tmp_path):
    """Pedestrian detection files with the default --cls Car (a batch that would track
    nothing and report every car missed) and a misspelt --data: exit 2, one line, no OUT."""
    out = tmp_path / "batch"
    from tracker.kitti import load_detections

    dets = world_root / "detections" / "sim" / "Pedestrian"
    held = sum(len(load_detections(p)) for p in sorted(dets.glob("*.txt")))
    for args, expected in (
            (["--data", world_root, "--dets", dets],
             f"--dets {dets} (2 sequences): no Car detection (the files hold Pedestrian "
             f"{held})"),
            (["--data", tmp_path / "kiti"], f"--data {tmp_path / 'kiti'}: no such folder"),
            (["--data", world_root, "--dets", tmp_path / "nowhere"],
             f"--dets {tmp_path / 'nowhere'}: no such folder")):
        proc = subprocess.run([sys.executable, "-m", "workbench.batch", *map(str, args),
                               "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {expected}"), proc.stderr
    assert not out.exists()


# -------------------------------------------------------------- faults: bad input, killed workers
def corrupt_detections(world_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A detections folder of the same detector (``sim``: the same model is chosen) whose
    0001.txt has a bad number on line 3 (0000.txt intact)."""
    dets = tmp_path / "sim" / "Car"
    dets.mkdir(parents=True)
    source = world_root / "detections" / "sim" / "Car"
    (dets / "0000.txt").write_bytes((source / "0000.txt").read_bytes())
    lines = (source / "0001.txt").read_text().splitlines(keepends=True)
    fields = lines[2].split(",")
    fields[3] = "12x.5"
    lines[2] = ",".join(fields)
    (dets / "0001.txt").write_text("".join(lines))
    return dets, dets / "0001.txt"


@pytest.mark.parametrize("executor", ["local", pytest.param("ray", marks=pytest.mark.slow)])
def test_a_bad_sequence_fails_alone_with_its_message(executor, world_root, serial, tmp_path,
                                                     request, capsys):
    """0001's detection file is corrupt: 0000 still completes (its file is the serial one), the
    failure names the file and line, is not retried, is in the summary and the table; exit 2;
    the manifest lists only what was tracked."""
    if executor == "ray":
        request.getfixturevalue("ray_instance")
    dets, bad = corrupt_detections(world_root, tmp_path)
    out = tmp_path / "batch"
    code = run_batch("--data", world_root, "--dets", dets, "--out", out, "--executor", executor,
                     "--workers", 2 if executor == "ray" else 1)
    captured = capsys.readouterr()
    assert code == 2
    rows = {row["sequence"]: row for row in summary(out)["sequences"]}
    assert rows["0000"]["status"] == "ok"
    assert (out / "results" / "0000.txt").read_bytes() == \
        (serial / "results" / "0000.txt").read_bytes()
    failed = rows["0001"]
    assert failed["status"] == "failed"
    assert f"{bad}:3:" in failed["message"]
    assert failed["steps"]["track"]["error"] == "input"
    assert failed["steps"]["track"]["attempts"] == 1
    assert not (out / "results" / "0001.txt").exists()
    assert summary(out)["status"] == "failed"
    manifest = json.loads((out / "results" / "config.json").read_text())
    assert manifest["sequences"] == ["0000"] and manifest["result_files"] == ["0000.txt"]
    assert summary(out)["combined"]["sequences"] == ["0000"]
    assert f"{bad}:3:" in captured.out and "failed" in captured.err
    assert leftovers(out) == []


@pytest.mark.parametrize("executor", ["ray", "local"])
@pytest.mark.slow
def test_a_worker_killed_once_is_retried_and_the_output_is_complete(executor, world_root, serial,
                                                                   tmp_path, monkeypatch,
                                                                   request):
    """MOT_BATCH_KILL_ONCE: the track task of 0001 leaves a partial temporary and SIGKILLs its
    own worker once; the retry (Ray's max_retries, or the local pool's resubmission) runs in
    another process and the outputs equal the serial ones; no temporary is left."""
    if executor == "ray":
        request.getfixturevalue("ray_instance")
    marker = tmp_path / "killed-once"
    monkeypatch.setenv(FAULT_ENV, f"track:0001:{marker}")
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--out", out, "--executor", executor,
                     "--workers", 2) == 0
    assert marker.is_file()
    killed = int(marker.read_text())
    assert not psutil.pid_exists(killed) or psutil.Process(killed).status() == "zombie"
    rows = {row["sequence"]: row for row in summary(out)["sequences"]}
    retried = rows["0001"]["steps"]["track"]
    assert retried["status"] == "ok" and retried["pid"] != killed
    if executor == "local":
        assert retried["attempts"] == 2
    for name in WORLD_SEQS:
        assert (out / "results" / f"{name}.txt").read_bytes() == \
            (serial / "results" / f"{name}.txt").read_bytes()
    assert leftovers(out) == []

    # Without retries the same kill fails the sequence as a crash (exit 1). Ray knows whose
    # worker died: the other sequence completes. A broken local pool cannot tell which of the
    # tasks in flight killed it (concurrent.futures): each of them is charged the crash.
    monkeypatch.setenv(FAULT_ENV, f"track:0001:{tmp_path / 'killed-again'}")
    out = tmp_path / "no-retries"
    assert run_batch("--data", world_root, "--out", out, "--executor", executor,
                     "--workers", 2, "--retries", 0) == 1
    rows = {row["sequence"]: row for row in summary(out)["sequences"]}
    assert rows["0001"]["steps"]["track"]["error"] == "crash"
    if executor == "ray":
        assert rows["0000"]["status"] == "ok"
    assert not (out / "results" / "0001.txt").exists() and leftovers(out) == []


# ----------------------------------------------------------------------------------------- Ctrl-C
def fleet(world_root: Path, root: Path, copies: int) -> Path:
    """A data root of ``copies`` sequences, each a link to one of the world's (more tasks
    than workers, so a batch of it is still running when interrupted)."""
    training = root / "training"
    seqmap = []
    for i in range(copies):
        name, source = f"{i:04d}", WORLD_SEQS[i % len(WORLD_SEQS)]
        for folder in ("calib", "label_02", "oxts"):
            (training / folder).mkdir(parents=True, exist_ok=True)
            (training / folder / f"{name}.txt").symlink_to(
                world_root / "training" / folder / f"{source}.txt")
        for folder in ("image_02", "velodyne"):
            (training / folder).mkdir(parents=True, exist_ok=True)
            (training / folder / name).symlink_to(world_root / "training" / folder / source)
        dets = root / "detections" / "sim" / "Car"
        dets.mkdir(parents=True, exist_ok=True)
        (dets / f"{name}.txt").symlink_to(world_root / "detections" / "sim" / "Car" /
                                          f"{source}.txt")
        seqmap.append(f"{name} empty 000000 30\n")
    (training / "seqmap.txt").write_text("".join(seqmap))
    return root


@pytest.mark.parametrize("executor", ["ray", "local"])
@pytest.mark.slow
def test_ctrl_c_stops_the_whole_batch_within_seconds(executor, world_root, tmp_path):
    """Ctrl-C (SIGINT to the batch's process group, as a terminal sends it) while replays
    are being written: exit 130 within seconds, every worker process gone, no temporary or
    partial recording in OUT, the recordings there complete, summary.json says interrupted."""
    from rerun.chunk import RrdReader

    data = fleet(world_root, tmp_path / "fleet", 8)
    out = tmp_path / "batch"
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench.batch", "--data", str(data), "--out", str(out),
         "--do", "track,replay", "--executor", executor, "--workers", "2"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "recordings").glob(".*.tmp-*.rrd")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no replay started"
            time.sleep(0.05)
        family = psutil.Process(proc.pid).children(recursive=True)
        assert family, "the workers should be child processes of the batch"
        interrupted = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
        stopped_s = time.monotonic() - interrupted
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr[-3000:]
    assert stopped_s < 10, f"took {stopped_s:.1f} s to stop"
    gone, alive = psutil.wait_procs(family, timeout=10)
    assert not alive, [p.info for p in alive] if alive else None
    assert leftovers(out) == []
    info = summary(out)
    assert info["status"] == "interrupted"
    done = [s for row in info["sequences"] for s in row["steps"].values()]
    assert len(done) < 16                            # it really stopped early
    for step in done:
        assert Path(step["output"]).is_file()
    for rrd in (out / "recordings").glob("*.rrd"):
        assert RrdReader(rrd).store().schema().entity_paths()    # whole, readable
    # The last line says what OUT holds, as counted on disk.
    line = next(x for x in stderr.splitlines() if x.startswith("interrupted: "))
    assert f"{len(done)} of 16 tasks had completed" in line, line
    recordings = len(list((out / "recordings").glob("*.rrd")))
    results = len(list((out / "results").glob("*.txt")))
    assert (f"recordings/ ({recordings} recording(s))" in line) == (recordings > 0), line
    assert (f"results/ ({results} result file(s) and config.json)" in line) == (results > 0)
    if results:     # the results written so far form a run: its manifest lists them all
        manifest = json.loads((out / "results" / "config.json").read_text())
        assert sorted(manifest["result_files"]) == sorted(
            p.name for p in (out / "results").glob("*.txt"))


@pytest.mark.slow
def test_ctrl_c_before_any_output_says_nothing_was_written(world_root, tmp_path):
    """Ctrl-C while the first task (a replay) runs: nothing is written but summary.json, and
    the batch says exactly that."""
    out = tmp_path / "batch"
    proc = subprocess.Popen([sys.executable, "-m", "workbench.batch", "--data", str(world_root),
                             "--out", str(out), "--do", "replay"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "recordings").glob(".*.tmp-*.rrd")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no replay started"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr[-3000:]
    assert f"interrupted: 0 of 2 tasks had completed, but no output was written: {out} " \
        f"holds only summary.json" in stderr, stderr[-3000:]
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == [".written-by.json",
                                                                     "summary.json"]


def test_after_ctrl_c_completed_parts_are_not_called_outputs(world_root, tmp_path):
    """What the batch says after Ctrl-C is counted on disk: parts of a split sequence that
    completed wrote nothing (their windows are stitched when all parts are done), so 'N tasks
    had completed; their outputs are in OUT' was false there."""
    from workbench.batch.tasks import TaskResult

    args = build_parser().parse_args(["--data", str(world_root), "--out",
                                            str(tmp_path / "batch")])
    plan = resolve(args)
    plan.out.mkdir()
    run = Batch(plan)
    for part in ((0, 2), (2, 4), (4, 6)):
        spec = plan.spec("track", "0000", part)
        run.results[spec.key] = TaskResult("track", "0000")      # ok, and it wrote nothing
    run._write_summary()
    line = run._interrupted_line(12)
    assert line.startswith("interrupted: 3 of 12 tasks had completed, but no output was "
                           f"written: {plan.out} holds only summary.json"), line
    assert "3 completed part(s) of split sequences are not kept" in line


# --------------------------------------------------------------- long sequences: tasks of windows
def windowed_model(tmp_path: Path, window: int, overlap: int) -> Path:
    """The shipped spatial Car model with the tracker set to windows of ``window`` frames."""
    model = json.loads((REPO / "tracker" / "models" / "spatial_car.json").read_text())
    model["tracker"].update(window=window, overlap=overlap)
    path = tmp_path / f"spatial_window{window}.json"
    path.write_text(json.dumps(model))
    return path


@pytest.mark.parametrize("executor", ["ray", "local"])
@pytest.mark.slow
def test_a_long_sequence_split_into_window_tasks_gives_the_serial_file(executor, world_root,
                                                                       tmp_path, request):
    """Windows of 10 frames (overlap 4) on the 30-frame world and --split-frames 8: each
    sequence runs as 5 tasks of one window; stitched by the batch, the result files are
    tracker.track's to the byte, and the evaluation the same; the summary lists the parts."""
    if executor == "ray":
        request.getfixturevalue("ray_instance")
    from tracker.cli.track import main as track_main

    model = windowed_model(tmp_path, 10, 4)
    dets = world_root / "detections" / "sim" / "Car"
    assert track_main(["--data", str(world_root), "--dets", str(dets), "--model", str(model),
                       "--out", str(tmp_path / "serial")]) == 0
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--model", model, "--out", out, "--executor",
                     executor, "--workers", 2, "--split-frames", 8) == 0
    info = summary(out)
    for row in info["sequences"]:
        assert (out / "results" / f"{row['sequence']}.txt").read_bytes() == \
            (tmp_path / "serial" / f"{row['sequence']}.txt").read_bytes()
        parts = row["steps"]["track"]["parts"]
        assert [p["windows"] for p in parts] == [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]
        assert row["tracks"] > 0 and row["mota"] is not None
    whole = tmp_path / "whole"
    assert run_batch("--data", world_root, "--model", model, "--out", whole, "--workers", 2,
                     "--split-frames", 0) == 0
    assert summary(whole)["combined"] == info["combined"]
    assert all("parts" not in row["steps"]["track"] for row in summary(whole)["sequences"])
    serial = tmp_path / "serial-batch"     # one task at a time: parts would only cost
    assert run_batch("--data", world_root, "--model", model, "--out", serial,
                     "--split-frames", 8) == 0
    assert all("parts" not in row["steps"]["track"] for row in summary(serial)["sequences"])
    assert leftovers(out) == []


@pytest.mark.slow
def test_a_part_killed_once_is_retried_and_a_bad_part_fails_its_sequence(world_root, tmp_path,
                                                                         monkeypatch, capsys):
    """The kill lands on a part of 0001 (split into window tasks): retried by the local pool,
    the file is complete and the serial one. A corrupt detection file fails its sequence once,
    with the file and line, and the other sequence completes."""
    from tracker.cli.track import main as track_main

    model = windowed_model(tmp_path, 10, 4)
    dets = world_root / "detections" / "sim" / "Car"
    assert track_main(["--data", str(world_root), "--dets", str(dets), "--model", str(model),
                       "--out", str(tmp_path / "serial")]) == 0
    marker = tmp_path / "killed-once"
    monkeypatch.setenv(FAULT_ENV, f"track:0001:{marker}")
    out = tmp_path / "batch"
    assert run_batch("--data", world_root, "--model", model, "--out", out, "--workers", 2,
                     "--split-frames", 16) == 0
    assert marker.is_file()
    track = {row["sequence"]: row for row in summary(out)["sequences"]}["0001"]["steps"]["track"]
    assert track["attempts"] == 2 and max(p["attempts"] for p in track["parts"]) == 2
    assert (out / "results" / "0001.txt").read_bytes() == \
        (tmp_path / "serial" / "0001.txt").read_bytes()
    monkeypatch.delenv(FAULT_ENV)

    bad_dets, bad = corrupt_detections(world_root, tmp_path)
    out = tmp_path / "bad"
    assert run_batch("--data", world_root, "--dets", bad_dets, "--model", model, "--out", out,
                     "--workers", 2, "--split-frames", 16) == 2
    rows = {row["sequence"]: row for row in summary(out)["sequences"]}
    assert rows["0000"]["status"] == "ok"
    assert rows["0001"]["status"] == "failed" and f"{bad}:3:" in rows["0001"]["message"]
    assert "parts failed" in rows["0001"]["message"]
    assert not (out / "results" / "0001.txt").exists() and leftovers(out) == []


@pytest.mark.slow
def test_a_kitti_length_sequence_beyond_the_whole_sequence_limit_splits(kitti_root, tmp_path):
    """Sequence 0020 three times over (2511 frames, beyond the 2000 frames solved at once: the
    tracker uses windows of 500), with the default model: the batch's window tasks give the
    file python -m tracker.track writes."""
    from tracker.cli.track import main as track_main

    root = tmp_path / "long"
    training = root / "training"
    for folder in ("calib", "label_02"):
        (training / folder).mkdir(parents=True)
    (training / "calib" / "0100.txt").write_bytes(
        (kitti_root / "training" / "calib" / "0020.txt").read_bytes())
    source = kitti_root / "detections" / "pointrcnn" / "Car" / "0020.txt"
    rows = [line.split(",", 1) for line in source.read_text().splitlines() if line.strip()]
    dets = root / "dets"
    dets.mkdir()
    (dets / "0100.txt").write_text("".join(
        f"{int(frame) + 837 * k},{rest}\n" for k in range(3) for frame, rest in rows))
    (training / "seqmap.txt").write_text("0100 empty 000000 2511\n")
    assert track_main(["--data", str(root), "--dets", str(dets),
                       "--out", str(tmp_path / "serial")]) == 0
    out = tmp_path / "batch"
    assert run_batch("--data", root, "--dets", dets, "--out", out, "--do", "track",
                     "--workers", 2) == 0
    (row,) = summary(out)["sequences"]
    assert len(row["steps"]["track"]["parts"]) == 2 and row["frames"] == 2511
    assert (out / "results" / "0100.txt").read_bytes() == \
        (tmp_path / "serial" / "0100.txt").read_bytes()


@pytest.mark.slow
def test_a_worker_plans_a_sequence_once_for_all_its_parts(world_root, tmp_path):
    """The parts of one long sequence reuse the process's last plan; a changed detection file
    (size or modification time) or other settings plan again."""
    import shutil
    from dataclasses import replace

    from tracker.model_io import load_model
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker
    from workbench.batch.tasks import _sequence_plan

    root = tmp_path / "data"
    shutil.copytree(world_root, root)
    dets = root / "detections" / "sim" / "Car"
    model, config = load_model(Path(__file__).resolve().parents[2] / "tracker" / "models"
                               / "spatial_car.json")
    tracker = Tracker(model, config)
    first = _sequence_plan(tracker, Sequence(root, "0000", dets))
    assert _sequence_plan(tracker, Sequence(root, "0000", dets)) is first
    other = Tracker(model, replace(config, min_score=0.5))
    assert _sequence_plan(other, Sequence(root, "0000", dets)) is not first
    path = dets / "0000.txt"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: len(lines) // 2]))
    again = _sequence_plan(tracker, Sequence(root, "0000", dets))
    assert again is not first and len(again.detections) < len(first.detections)


# ---------------------------- Ray: a cluster at an address, an instance of its own, no Ray at all
@pytest.mark.slow
def test_the_batch_joins_a_running_ray_cluster_at_its_address(world_root, serial, tmp_path):
    """A Ray head started apart (``ray start --head --block``, as on a cluster's head node) and
    the batch, in its own process, joining it with ``--address HOST:PORT``: the tasks run in
    that cluster's workers, not in the batch's process, and the files are the serial ones."""
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_bin = Path(sys.executable).with_name("ray")
    head = subprocess.Popen([str(ray_bin), "start", "--head", "--block", "--port", str(port),
                             "--num-cpus", "3", "--include-dashboard", "false",
                             "--disable-usage-stats", "--node-ip-address", "127.0.0.1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out = tmp_path / "batch"
        deadline = time.monotonic() + 90
        while True:                     # the head takes a few seconds to accept drivers
            proc = subprocess.run([sys.executable, "-m", "workbench.batch", "--data",
                                   str(world_root), "--out", str(out), "--executor", "ray",
                                   "--address", f"127.0.0.1:{port}", "--overwrite"],
                                  cwd=REPO, capture_output=True, text=True, timeout=300)
            if proc.returncode == 0 or time.monotonic() > deadline:
                break
            assert "cannot connect to Ray" in proc.stderr, proc.stderr[-3000:]
            time.sleep(2)
        assert proc.returncode == 0, proc.stderr[-3000:]
        info = summary(out)
        assert info["status"] == "complete" and info["address"] == f"127.0.0.1:{port}"
        # The cluster's 3 CPUs set the tasks in flight (a local instance would have 2).
        assert info["ray_startup_s"] is not None and info["workers"] == 3
        tracks = [row["steps"]["track"] for row in info["sequences"]]
        assert all(t["pid"] != info["pid"] for t in tracks)       # in the cluster's workers
        for name in WORLD_SEQS:
            assert (out / "results" / f"{name}.txt").read_bytes() == \
                (serial / "results" / f"{name}.txt").read_bytes()
    finally:
        # The head's session holds the whole cluster (raylet, GCS, workers); a graceful stop
        # takes about 30 s, nothing here needs it.
        os.killpg(head.pid, signal.SIGKILL)
        head.communicate(timeout=60)


@pytest.mark.slow
def test_without_an_address_the_batch_starts_its_own_ray_instance(world_root, serial, tmp_path):
    """No --address: a new local instance, even where RAY_ADDRESS (or the file a crashed local
    instance leaves, /tmp/ray/ray_current_cluster) names a cluster that is gone; a bare
    ray.init() would try to join it and fail."""
    pytest.importorskip("ray")
    out = tmp_path / "batch"
    env = {**os.environ, "RAY_ADDRESS": "127.0.0.1:9"}       # nothing listens there
    proc = subprocess.run([sys.executable, "-m", "workbench.batch", "--data", str(world_root),
                           "--seqs", "0000", "--out", str(out), "--executor", "ray"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "results" / "0000.txt").read_bytes() == \
        (serial / "results" / "0000.txt").read_bytes()


RAY_BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] == 'ray':
            raise ImportError(f'{name} is not installed')
sys.meta_path.insert(0, Block())
"""


def test_the_local_executor_needs_no_ray(world_root, tmp_path):
    """Ray made unimportable: --executor local runs (one and two workers: spawned workers
    import the same modules) and never loads ray; --executor ray says which extra it needs."""
    code = RAY_BLOCKER + (
        "from workbench.batch.cli import main\n"
        f"assert main(['--data', {str(world_root)!r}, '--out', {str(tmp_path / 'one')!r}]) == 0\n"
        f"assert main(['--data', {str(world_root)!r}, '--out', {str(tmp_path / 'two')!r}, "
        f"'--workers', '2']) == 0\n"
        f"assert main(['--data', {str(world_root)!r}, '--out', {str(tmp_path / 'ray')!r}, "
        f"'--executor', 'ray']) == 2\n"
        "print('ray loaded:', any(m.split('.')[0] == 'ray' for m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ray loaded: False" in out.stdout
    assert "--executor ray needs ray" in out.stderr and "mot-workbench[scale]" in out.stderr
    assert not (tmp_path / "ray").exists()
    for name in WORLD_SEQS:
        assert (tmp_path / "one" / "results" / f"{name}.txt").read_bytes() == \
            (tmp_path / "two" / "results" / f"{name}.txt").read_bytes()
