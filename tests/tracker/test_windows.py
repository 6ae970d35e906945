"""Long sequences: tracked in windows by default, with working memory bounded by the window,
not by the sequence."""

from __future__ import annotations

import numpy as np
import pytest

from tests.synthetic import scene
from tracker.boxes import BoxesCam
from tracker.config import LONG_SEQUENCE_WINDOW, TrackerConfig, effective_window
from tracker.model_io import default_model_path, load_model
from tracker.tracking import Tracker


def test_long_sequences_default_to_windows():
    config = TrackerConfig(window=0, overlap=10)
    assert effective_window(config, 1059) == (0, 10)              # every KITTI sequence
    assert effective_window(config, 20_000) == (LONG_SEQUENCE_WINDOW, 10)
    assert effective_window(TrackerConfig(window=50, overlap=5), 20_000) == (50, 5)


@pytest.mark.slow
def test_tracker_working_memory_does_not_grow_with_the_sequence():
    """Peak traced memory of one tracking call minus its input and output arrays, at one
    detection density, for 2100 and 6300 frames (both windowed): flat. (Keeping the window
    records instead, it doubles: measured 12 -> 19 -> 38 MB for 2100, 4200, 8400 frames.)"""
    import tracemalloc

    model, config = load_model(default_model_path("Car"))

    def long_scene(n_frames: int) -> BoxesCam:
        rng = np.random.default_rng(0)
        chunks = [scene(rng, n_frames=100, n_objects=3, n_false=1)
                  for _ in range(n_frames // 100)]
        return BoxesCam.concatenate([c.replace(frame=c.frame + 100 * k)
                                     for k, c in enumerate(chunks)])

    Tracker(model, config).track_detections(long_scene(2100), 2100)   # one-time imports
    working = {}
    for n_frames in (2100, 6300):
        dets = long_scene(n_frames)
        tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
        tracemalloc.start()
        tracks = tracker.track_detections(dets, n_frames).tracks
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        row_bytes = sum(getattr(dets, f).nbytes for f in dets.__dataclass_fields__) / len(dets)
        working[n_frames] = peak - row_bytes * (len(dets) + len(tracks))
    assert working[6300] < 1.3 * working[2100], working
