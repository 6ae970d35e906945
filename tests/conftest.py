"""Shared fixtures: the real KITTI train split beside the checkout (skipped when absent), a
headless browser, a tiny simulated world, commands run in this process."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_KITTI = REPO.parent / "shared" / "kitti"
TRAIN_SEQS = ("0000", "0002", "0003", "0004", "0005", "0007", "0009", "0011", "0017", "0020")


def pytest_configure(config):
    """Ctrl-C as a terminal delivers it, whatever started the tests. A shell that runs a job in
    the background (``cmd &``, nohup) starts it with SIGINT ignored, and an ignored signal
    stays ignored in every child: the commands the interrupt tests start would then never see
    their SIGINT. A handler (unlike SIG_IGN) is reset to the default in a child."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="module")
def one_torch_thread():
    """The learned nets are tiny: one torch thread is several times faster on a shared 2-core
    machine (modules opt in with ``pytestmark = pytest.mark.usefixtures(...)``)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def browser_session():
    """One headless Chromium (Selenium) for the session; skips with the reason where none can
    be started."""
    from tests.browser import missing_browser, open_browser

    reason = missing_browser()
    if reason is not None:
        pytest.skip(f"no headless browser: {reason}")
    driver = open_browser()
    yield driver
    driver.quit()


@pytest.fixture
def browser(browser_session):
    """The session's browser on a blank page with its console log drained, so a test sees only
    the messages of the pages it opens."""
    browser_session.get("about:blank")
    browser_session.get_log("browser")
    return browser_session


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """Root of ../shared/kitti (training/label_02, training/calib, detections/)."""
    if not (SHARED_KITTI / "training" / "label_02").is_dir():
        pytest.skip(f"real KITTI data not found at {SHARED_KITTI}")
    return SHARED_KITTI


@pytest.fixture
def call(capsys, monkeypatch):
    """Run a command's ``main(argv)`` in this process (the same ``run_command`` wrapper as
    ``python -m``, without a fresh interpreter's start-up): ``call("tracker.track", ...)``
    returns its code and output as a ``CompletedProcess`` (:data:`tests.commands.MAINS`)."""
    import importlib
    import subprocess

    from tests.commands import MAINS

    monkeypatch.delenv("RERUN", raising=False)

    def run(module: str, *args) -> subprocess.CompletedProcess:
        capsys.readouterr()
        code = importlib.import_module(MAINS[module]).main([str(a) for a in args])
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess([module, *args], code, out, err)

    return run


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """One simulated sequence of 12 frames (LIDAR, images, oxts, labels, detections); tests
    that change it work on a copy."""
    from workbench.sim.generate import GenerateConfig, generate

    return generate(tmp_path_factory.mktemp("tiny") / "world",
                    GenerateConfig(num_sequences=1, num_frames=12, seed=1, lidar_density=0.1),
                    progress=False, workers=1)
