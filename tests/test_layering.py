"""The core never loads the workbench's viewers: importing tracker must not import rerun."""

from __future__ import annotations

import subprocess
import sys


def test_importing_the_tracker_core_loads_neither_rerun_nor_matplotlib():
    code = ("import sys, tracker.kitti, tracker.geometry, tracker.features, tracker.metrics, "
            "tracker.graph, tracker.solve, tracker.costs, tracker.track; "
            "print(sorted(m for m in ('rerun', 'matplotlib', 'workbench', 'open3d') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
