"""Layering: the core never loads the workbench's stack, and loads heavy libraries only where
they are used. Each case imports modules in a fresh interpreter and lists what got loaded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE_MODULES = "[m.name for m in pkgutil.walk_packages(tracker.__path__, 'tracker.')]"
CASES = {
    # every module of the core: no viewer, no plotting, no simulator, no workbench
    "core": (f"import importlib, pkgutil, tracker; "
             f"[importlib.import_module(m) for m in {CORE_MODULES}]",
             ("rerun", "matplotlib", "open3d", "workbench")),
    # tracking and evaluating: no torch (the shipped learned model runs in numpy), and ortools
    # only to solve
    "tracking": ("import tracker.track, tracker.fit, tracker.cli.track, tracker.metrics, "
                 "tracker.model_io, tracker.costs.learned, tracker.nets, "
                 "tracker.cli.evaluate_matching", ("torch", "ortools", "rerun", "matplotlib")),
    # batch runs: Ray only inside the Ray executor, the replay and the report only in their
    # tasks (a batch of track + evaluate loads neither)
    "batch": ("import workbench.batch, workbench.batch_tasks",
              ("ray", "rerun", "matplotlib", "open3d", "torch")),
    # annotations, the review server and the report's tag summary: the standard library and
    # the core's file readers; the evaluation (scipy) only for `annotate auto`
    "annotate": ("import workbench.annotate.cli, workbench.annotate.review, "
                 "workbench.annotate.summary, workbench.annotate.corrections",
                 ("rerun", "matplotlib", "open3d", "torch", "scipy", "ortools")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_imports_stay_in_their_layer(case):
    imports, forbidden = CASES[case]
    code = f"import sys; {imports}; print(sorted(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rerun', 'open3d', 'torch', 'matplotlib'):
            raise ImportError(f'{name} is not a core dependency')
sys.meta_path.insert(0, Block())
"""


def test_tracking_works_with_only_the_core_dependencies(kitti_root, tmp_path):
    """The extras (rerun, open3d, torch, matplotlib) made unimportable: the tracker runs end to
    end with the default model, which is the shipped learned one (numpy backend), not the
    spatial fallback; then tracker.evaluate (python -m tracker.track, tracker.evaluate)."""
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    code = BLOCKER + (
        "from tracker.cli import evaluate, track\n"
        f"assert track.main(['--data', {str(kitti_root)!r}, '--dets', {str(dets)!r}, "
        f"'--out', {str(tmp_path)!r}, '--seqs', '0017']) == 0\n"
        f"assert evaluate.main(['--data', {str(kitti_root)!r}, '--results', {str(tmp_path)!r}, "
        f"'--seqs', '0017']) == 0\n"
        "assert 'torch' not in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "0017.txt").stat().st_size > 0 and "TOTAL" in out.stdout
    model = json.loads((tmp_path / "config.json").read_text())["cost_model"]
    assert model["kind"] == "learned" and model["backend"] == "numpy", model
    assert model["source"].endswith("learned_car.npz")
    assert "spatial model" not in out.stderr            # no fallback note


@pytest.mark.slow
def test_tracking_imports_torch_only_for_training_or_appearance_models():
    """Both shipped models load without torch; training imports it."""
    code = ("import sys, tracker.track, tracker.model_io, tracker.cli.track, tracker.cli.train, "
            "tracker.cli.evaluate_matching; "
            "from tracker.classes import tracked_class; "
            "from tracker.model_io import load_model; "
            "load_model(tracked_class('Car').spatial_model_path); "
            "model, _ = load_model(tracked_class('Car').learned_model_path); "
            "assert model.backend == 'numpy'; "
            "print('torch' in sys.modules, end=' '); "
            "import tracker.learn.train; "
            "print('torch' in sys.modules, 'rerun' in sys.modules, 'workbench' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False True False False"
