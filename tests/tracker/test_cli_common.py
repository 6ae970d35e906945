"""The commands' one wrapper (tracker.cli.common): exit codes, an internal error in one line
(its traceback only with --debug), sequence names checked alike by every command."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from tests.commands import assert_user_error, listing
from tests.synthetic import write_root
from tracker.cli.common import run_command

REPO = Path(__file__).resolve().parents[2]


def test_exit_codes_internal_error_one_line_traceback_only_with_debug(capsys):
    import argparse

    def broken(_args):
        raise RuntimeError("a bug")

    assert run_command(argparse.ArgumentParser(), broken, []) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: RuntimeError: a bug" in err
    with pytest.raises(RuntimeError):
        run_command(argparse.ArgumentParser(), broken, ["--debug"])


def test_sequence_names_are_checked_by_every_command(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 10, "0002": 10})
    (tmp_path / "x.txt").write_text("outside\n")
    out = tmp_path / "results"
    for module, extra in (("tracker.track", ["--dets", dets, "--out", out]),
                          ("tracker.evaluate", ["--results", out]),
                          ("tracker.fit", ["--dets", dets, "--out", tmp_path / "m.json"])):
        assert_user_error(call(module, "--data", root, *extra, "--seqs", "../x"),
                          "--seqs: sequence name '../x'")
    assert (tmp_path / "x.txt").read_text() == "outside\n"
    assert_user_error(call("workbench.replay", "--data", root, "--seq", "../x"),
                      "--seq: sequence name '../x'")
    ok = call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                 "--seqs", "0000, 0002", "--cls", "car")
    assert ok.returncode == 0, ok.stderr
    assert listing(out) == ["0000.txt", "0002.txt", "config.json"]


def test_a_command_runs_with_one_blas_thread_and_train_keeps_the_default():
    """The tracker's products are small: commands run with one BLAS thread (a second one only
    spins); the limit is lifted when the command returns, and blas_threads=None (train) keeps
    the libraries' own pools."""
    from threadpoolctl import threadpool_info

    def blas_threads(_args) -> int:
        return max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")

    default = blas_threads(None)
    assert run_command(argparse.ArgumentParser(), blas_threads, []) == 1
    assert blas_threads(None) == default
    assert run_command(argparse.ArgumentParser(), blas_threads, [],
                       blas_threads=None) == min(default, 255)


def test_the_blas_limit_holds_for_a_command_that_imports_numpy_late():
    """A fresh process whose command module has not imported numpy yet: the limit still
    applies (threadpoolctl limits only the libraries already loaded; a spinning second
    OpenBLAS thread cost half again the CPU time of ``python -m tracker.track``)."""
    import subprocess
    import sys

    code = ("import argparse, sys\n"
            "from tracker.cli.common import run_command\n"
            "assert 'numpy' not in sys.modules\n"
            "def command(_args):\n"
            "    import numpy\n"
            "    from threadpoolctl import threadpool_info\n"
            "    print(max(p['num_threads'] for p in threadpool_info()\n"
            "              if p['user_api'] == 'blas'))\n"
            "    return 0\n"
            "sys.exit(run_command(argparse.ArgumentParser(), command, []))\n")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["PYTHONPATH"] = str(REPO)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1"]
