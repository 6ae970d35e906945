"""Memory of the output stage, which runs on a whole sequence's tracks (200 bytes a row: a
million detections over 20,000 frames peaked at 2.1 GB, 0.9 GB of it here): post-processing
copies the tracks only where rows change, and result files are written a chunk of rows at a
time, never as a million-row table of Python objects."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.postprocess import PostprocessConfig, postprocess_tracks

REPO = Path(__file__).resolve().parents[2]


def long_tracks(n_tracks: int, length: int, seed: int = 0) -> BoxesCam:
    """Straight tracks of ``length`` frames, every tenth frame missing (gaps to fill),
    frame-sorted then by id, as the tracker's assembly hands them over."""
    rng = np.random.default_rng(seed)
    start = rng.integers(0, 1000, n_tracks)
    k = np.tile(np.arange(length), n_tracks)
    k = k[k % 10 != 5]
    per_track = len(k) // n_tracks
    track_id = np.repeat(np.arange(n_tracks), per_track)
    frame = start[track_id] + k
    xyz = np.column_stack([0.1 * k, np.full(len(k), 1.6), 10 + 0.5 * k + track_id % 50])
    n = len(k)
    boxes = BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 3.9], (n, 1)),
                            rotation_y_rad=np.zeros(n), frame=frame, track_id=track_id,
                            score=np.full(n, 3.0), box2d_px=np.tile([100, 150, 200, 250],
                                                                     (n, 1)))
    return boxes[np.lexsort((boxes.track_id, boxes.frame))]


def nbytes(boxes: BoxesCam) -> int:
    return sum(getattr(boxes, f).nbytes for f in boxes.__dataclass_fields__)


def traced_peak(fn) -> tuple[object, int]:
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_nothing_to_post_process_makes_no_copy():
    tracks = long_tracks(2000, 100)                  # 180,000 rows, 36 MB
    out, peak = traced_peak(lambda: postprocess_tracks(tracks, PostprocessConfig()))
    assert out is tracks
    assert peak < 0.3 * nbytes(tracks)               # was 3 copies (filter, join, sort)


def test_post_processing_holds_at_most_the_output_and_its_work_arrays():
    """Gap filling, start extension and smoothing (the shipped settings): the output (one
    copy, in output order) plus the smoothing's work arrays; concatenating, then sorting,
    and sorted copies for the gaps and the starts took 3.4 copies."""
    tracks = long_tracks(2000, 100)
    settings = PostprocessConfig(interpolate_max_gap=8, extend_start_frames=1, smooth_frames=1)
    out, peak = traced_peak(lambda: postprocess_tracks(tracks, settings, num_frames=1200))
    assert len(out) > len(tracks)                    # gaps were filled, starts extended
    assert peak < 2.8 * nbytes(tracks)


@pytest.mark.slow
def test_writing_a_result_file_holds_a_chunk_not_the_file(tmp_path):
    """300,000 rows written in a fresh process: the resident memory grows by a chunk's worth
    of Python objects (23 MB measured), not by the whole table's (336 MB before)."""
    script = textwrap.dedent("""
        import resource, sys
        import numpy as np
        from tracker.boxes import BoxesCam
        from tracker.kitti import write_results
        n = 300_000
        rng = np.random.default_rng(0)
        boxes = BoxesCam.create(xyz_cam_m=rng.normal(size=(n, 3)), hwl_m=np.ones((n, 3)),
                                rotation_y_rad=np.zeros(n), frame=np.arange(n) // 50,
                                track_id=np.arange(n) % 50, score=rng.normal(size=n),
                                box2d_px=np.tile([100.0, 150.0, 200.0, 250.0], (n, 1)))
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        write_results(sys.argv[1], boxes)
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print((after - before) / 1024)
    """)
    out = tmp_path / "0000.txt"
    proc = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True,
                          text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert len(out.read_text().splitlines()) == 300_000
    grew_mb = float(proc.stdout.strip())
    assert grew_mb < 80, grew_mb
