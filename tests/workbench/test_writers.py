"""The one rule for every writer (tracker.outputs), as a user meets it in the workbench's four
writing commands: replay ``--save``, report ``--out``, batch ``--out``, generate ``--out``.

A target that another command or a person wrote is refused with exit 2 and one line before any
work (real subprocesses: the exit code and stderr are what a shell sees), and left as it was; the
command's own previous output is replaced as documented (the replay and the report without
asking, the batch and the generator with ``--overwrite``); nothing else is ever replaced. And
the README's two report commands write two reports side by side.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tracker.outputs import STAMP, read_stamp, write_stamp

REPO = Path(__file__).resolve().parents[2]
GENERATE = ["--seqs", "1", "--frames", "2", "--lidar-density", "0.05", "--workers", "1",
            "--quiet"]


def run_cli(module: str, *args, cwd: Path = REPO) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def snapshot(path: Path) -> dict[str, str]:
    """Every file under ``path`` (or ``path`` itself) with a hash of its bytes."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p.relative_to(path.parent)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files}


def a_folder_by_hand(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "notes.txt").write_text("my notes\n")
    return path


def a_folder_of_another_command(path: Path) -> Path:
    """A folder as ``tracker.track`` leaves it: result files, its manifest, its stamp."""
    path.mkdir(parents=True)
    (path / "0000.txt").write_text("")
    (path / "config.json").write_text('{"written_by": "python -m tracker.track"}\n')
    write_stamp(path, "python -m tracker.track")
    return path


def a_file_by_hand(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("not a recording\n")
    return path


def a_file_of_another_command(path: Path) -> Path:
    """A KITTI result file (what tracker.track writes), named like a recording."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("0 1 Car 0 0 -10 10 10 50 50 1.5 1.6 3.9 1 1.6 20 0 5\n")
    return path


def writer_args(writer: str, world: Path, target: Path) -> tuple[str, list]:
    if writer == "replay":
        return "workbench.replay", ["--data", world, "--seq", "0000", "--save", target]
    if writer == "report":
        return "workbench.report", ["--data", world, "--out", target, "--no-blame"]
    if writer == "batch":
        return "workbench.batch", ["--data", world, "--out", target]
    return "workbench.generate", ["--out", target, *GENERATE]


CASES = [("replay", a_file_by_hand), ("replay", a_file_of_another_command),
         ("report", a_folder_by_hand), ("report", a_folder_of_another_command),
         ("batch", a_folder_by_hand), ("batch", a_folder_of_another_command),
         ("generate", a_folder_by_hand), ("generate", a_folder_of_another_command)]


@pytest.mark.parametrize("writer, make", CASES,
                         ids=[f"{w}-{m.__name__.removeprefix('a_')}" for w, m in CASES])
def test_a_target_another_command_or_a_person_wrote_is_refused_before_any_work(
        writer, make, world_root, tmp_path):
    name = "0000.rrd" if writer == "replay" else "target"
    target = make(tmp_path / "place" / name)
    before = snapshot(target)
    module, args = writer_args(writer, world_root, target)
    extra = ["--overwrite"] if writer in ("batch", "generate") else []
    proc = run_cli(module, *args, *extra)
    assert proc.returncode == 2, proc.stderr[-2000:]
    # One line, the error itself: no progress bar, no note of work begun.
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert str(target) in lines[0] and "never replace" in lines[0], lines[0]
    assert snapshot(target) == before
    assert sorted(p.name for p in target.parent.iterdir()) == [name]     # no temporaries


def rrd_frames(rrd: Path) -> list[int]:
    from tests.workbench.rrd import rows_per_frame

    return sorted(rows_per_frame(rrd, "/world/ego/tracks"))


@pytest.mark.slow
def test_its_own_previous_output_is_replaced_as_documented(world_root, tmp_path, capsys,
                                                          monkeypatch):
    """The replay and the report replace their own output without asking (they are views
    rebuilt from the data); the batch and the generator need --overwrite and then replace
    theirs whole; a stamp's entries are exactly what was written the second time."""
    from workbench.batch.cli import main as batch
    from workbench.replay.cli import main as replay
    from workbench.report.cli import main as report
    from workbench.sim.cli.generate import main as generate

    monkeypatch.delenv("RERUN", raising=False)
    rrd = tmp_path / "rec" / "0000.rrd"
    base = ["--data", str(world_root), "--seq", "0000", "--max-points", "100", "--save",
            str(rrd)]
    assert replay([*base, "--frames", "0:3"]) == 0
    assert replay([*base, "--frames", "0:5"]) == 0
    assert rrd_frames(rrd) == list(range(5))
    assert sorted(p.name for p in rrd.parent.iterdir()) == ["0000.rrd"]

    out = tmp_path / "report"
    args = ["--data", str(world_root), "--out", str(out), "--no-blame", "--no-images",
            "--gallery", "0"]
    assert report([*args, "--seqs", "0000,0001"]) == 0
    assert report([*args, "--seqs", "0001"]) == 0
    assert json.loads((out / "metrics.json").read_text())["sequences"] == ["0001"]
    assert set(read_stamp(out)["entries"]) == {p.name for p in out.iterdir()} - {STAMP}

    out = tmp_path / "batch"
    assert batch(["--data", str(world_root), "--out", str(out), "--seqs", "0000"]) == 0
    capsys.readouterr()
    assert batch(["--data", str(world_root), "--out", str(out), "--seqs", "0001"]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert batch(["--data", str(world_root), "--out", str(out), "--seqs", "0001",
                       "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "results").iterdir()) == ["0001.txt", "config.json"]

    out = tmp_path / "world"
    assert generate(["--out", str(out), *GENERATE]) == 0
    capsys.readouterr()
    assert generate(["--out", str(out), *GENERATE, "--seed", "4"]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert generate(["--out", str(out), *GENERATE, "--seed", "4", "--overwrite"]) == 0
    assert '"seed": 4' in (out / "generator_config.json").read_text()


def test_the_readmes_two_report_commands_write_two_reports(world_root, tmp_path, monkeypatch):
    """``workbench.report`` then ``workbench.report --data ../shared/kitti --out report/kitti``
    then the first again: the default --out depends on the data (report/NAME; report/sample
    for the sample), so neither report replaces the other (before, report/ was replaced whole
    and report/kitti inside it went with it)."""
    from workbench.report.cli import DEFAULT_OUT, default_out, main
    from workbench.sim.sample_data import default_root

    assert default_out(None) == default_out(default_root()) == DEFAULT_OUT / "sample"
    assert default_out(Path("../shared/kitti")) == DEFAULT_OUT / "kitti"
    monkeypatch.chdir(tmp_path)
    fast = ["--no-blame", "--no-images", "--gallery", "0", "--seqs", "0000"]
    assert main(["--data", str(world_root), *fast]) == 0
    first = tmp_path / "report" / world_root.name
    assert (first / "index.html").is_file()
    assert main(["--data", str(world_root), "--out", "report/kitti", *fast]) == 0
    kept = snapshot(tmp_path / "report" / "kitti")
    assert main(["--data", str(world_root), *fast]) == 0
    assert snapshot(tmp_path / "report" / "kitti") == kept
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == ["kitti", world_root.name]
