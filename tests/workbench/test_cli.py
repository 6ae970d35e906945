"""The ``mot-workbench`` console script as installed (``[project.scripts]``): ``--help`` lists
every command the docs name, and a subcommand runs the same ``main`` as its ``python -m``
module: the same output and exit code, on a good call and on a bad input."""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.commands import REPO
from workbench.cli import COMMANDS


def script() -> Path:
    """The console script of this environment (pip puts it beside the interpreter)."""
    path = Path(sys.executable).with_name("mot-workbench")
    assert path.is_file(), f"{path}: not installed (pip install -e .)"
    return path


def run(argv: list[str]) -> subprocess.CompletedProcess:
    """``argv`` from the repository root, importing this checkout (an editable install may
    point at another one)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    env.pop("RERUN", None)
    return subprocess.run([str(a) for a in argv], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)


def documented_commands() -> set[str]:
    """Every ``python -m tracker.X`` / ``workbench.X`` the README and docs/ name."""
    text = "\n".join(p.read_text() for p in [REPO / "README.md", *(REPO / "docs").glob("*.md")])
    return {m.rstrip(".") for m in re.findall(r"python -m ((?:tracker|workbench)\.[a-z_.]+)",
                                              text)}


def test_the_installed_entry_point_is_workbench_cli_main():
    (entry,) = importlib.metadata.entry_points(group="console_scripts", name="mot-workbench")
    assert entry.value == "workbench.cli:main"
    pyproject = (REPO / "pyproject.toml").read_text()
    scripts = re.search(r"^\[project\.scripts\]\n(.*?)(?:^\[|\Z)", pyproject, re.M | re.S)[1]
    assert scripts.split() == ["mot-workbench", "=", '"workbench.cli:main"']


def test_help_lists_every_command():
    proc = run([script(), "--help"])
    assert proc.returncode == 0, proc.stderr
    listed = dict(re.findall(r"^  (\S+) +same as python -m (\S+)$", proc.stdout, flags=re.M))
    assert listed == {name: module.removeprefix("python -m ")
                      for name, (_, module) in COMMANDS.items()}
    missing = documented_commands() - set(listed.values())
    assert not missing, f"documented but not a mot-workbench command: {sorted(missing)}"
    assert {"tracker.track", "workbench.batch", "workbench.generate"} <= set(listed.values())


def test_track_is_python_m_tracker_track_with_its_exit_code(tmp_path):
    """A bad input (a --data and --dets that do not exist) and a usage error: the same lines
    and exit code as ``python -m tracker.track``."""
    bad = ["--data", tmp_path / "nowhere", "--dets", tmp_path / "nowhere", "--out",
           tmp_path / "out"]
    for args in (bad, bad[:2]):
        ours = run([script(), "track", *args])
        theirs = run([sys.executable, "-m", "tracker.track", *args])
        assert ours.returncode == theirs.returncode == 2, (ours.stderr, theirs.stderr)
        assert (ours.stdout, ours.stderr) == (theirs.stdout, theirs.stderr)
        assert "error:" in ours.stderr and "Traceback" not in ours.stderr
    assert not (tmp_path / "out").exists()


def test_no_command_or_an_unknown_one_is_a_usage_error():
    bare = run([script()])
    assert bare.returncode == 2 and bare.stdout.startswith("usage: mot-workbench COMMAND")
    unknown = run([script(), "trak"])
    assert unknown.returncode == 2
    assert unknown.stderr.startswith("error: unknown command 'trak' (one of track, evaluate")


@pytest.mark.slow          # two interpreters per command
@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_is_its_python_m_module(name):
    """``mot-workbench NAME --help`` prints what ``python -m MODULE --help`` prints: the same
    parser, so the same main."""
    module = COMMANDS[name][1].removeprefix("python -m ")
    ours = run([script(), name, "--help"])
    theirs = run([sys.executable, "-m", module, "--help"])
    assert ours.returncode == theirs.returncode == 0, (ours.stderr, theirs.stderr)
    assert ours.stdout == theirs.stdout and f"usage: python -m {module}" in ours.stdout
