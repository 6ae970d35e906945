"""The windows of a sequence and the stitching of their tracks (:mod:`tracker.tracking`).

A sequence is solved in windows of frames (``TrackerConfig.window``; ``window = 0``: the whole
sequence, up to :data:`~tracker.config.WHOLE_SEQUENCE_MAX_FRAMES` frames, beyond which windows
of :data:`~tracker.config.LONG_SEQUENCE_WINDOW` are used, :func:`tracker.config.
effective_window`). Windows of ``window`` frames start every ``window -
overlap`` frames; window w outputs its frames up to the middle of its overlap with window w + 1
(the last one outputs the rest). Each window is solved on its own; only the stitching of the
windows' local track labels into the sequence's ids is sequential (:class:`Assembly`), so the
windows may be solved anywhere and in any order and give the same tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.boxes import BoxesCam
from tracker.config import TrackerConfig
from tracker.postprocess import postprocess_tracks


@dataclass(frozen=True, eq=False)
class WindowPlan:
    """The windows of one sequence (:meth:`Tracker.plan`).

    detections:     the class-filtered, frame-sorted detections the windows index into.
    num_frames:     frames in the sequence.
    windows:        (first, stop) frame range each window solves.
    output_frames:  (first, stop) frames each window outputs (consecutive, covering the
                    sequence): up to the middle of its overlap with the next window.
    frame_start:    (num_frames + 1,) first detection row of each frame.
    """

    detections: BoxesCam
    num_frames: int
    windows: list[tuple[int, int]]
    output_frames: list[tuple[int, int]]
    frame_start: np.ndarray

    @classmethod
    def make(cls, detections: BoxesCam, num_frames: int, window: int, overlap: int
             ) -> WindowPlan:
        windows = window_ranges(num_frames, window, overlap)
        outputs, out_first = [], 0
        for w, (_, stop) in enumerate(windows):
            out_stop = stop if w == len(windows) - 1 else \
                max(out_first, windows[w + 1][0] + overlap // 2)
            outputs.append((out_first, out_stop))
            out_first = out_stop
        return cls(detections, num_frames, windows, outputs,
                   np.searchsorted(detections.frame, np.arange(num_frames + 1)))

    def rows(self, w: int) -> np.ndarray:
        """Detection rows of window ``w``."""
        first, stop = self.windows[w]
        return np.arange(self.frame_start[first], self.frame_start[stop])


class Assembly:
    """A sequence's tracks from its windows' local labels, added in window order.

    Windows are solved independently (:meth:`Tracker.solve_window`, anywhere: a batch solves
    them in parallel); only this part is sequential. A local track of window w takes the id of
    the window-(w - 1) track it shares the most detections with (one-to-one, maximum total
    overlap, by linear assignment); the others get fresh ids, counting from 0 per sequence.
    The output keeps each window's detections in its output frames, then post-processes them
    (``config.postprocess``).
    """

    def __init__(self, plan: WindowPlan, config: TrackerConfig):
        self.plan, self.config = plan, config
        self._next_id = 0
        self._prev_ids: dict[int, int] = {}      # detection row -> id in the previous window
        self._rows: list[np.ndarray] = []
        self._ids: list[np.ndarray] = []

    def add(self, w: int, labels: np.ndarray) -> np.ndarray:
        """Stitch window ``w``'s local labels (N,) (-1 = unselected); returns its ids (N,)."""
        if w != len(self._rows):
            raise ValueError(f"windows must be added in order: expected {len(self._rows)}, "
                             f"got {w}")
        rows = self.plan.rows(w)
        if len(labels) != len(rows):
            raise ValueError(f"window {w}: {len(labels)} labels for {len(rows)} detections")
        track_id = self._stitch(np.asarray(labels, np.int64), rows)
        selected = track_id >= 0
        self._prev_ids = dict(zip(rows[selected].tolist(), track_id[selected].tolist(),
                                  strict=True))
        out_first, out_stop = self.plan.output_frames[w]
        frames = self.plan.detections.frame[rows]
        keep = selected & (frames >= out_first) & (frames < out_stop)
        self._rows.append(rows[keep])
        self._ids.append(track_id[keep])
        return track_id

    def tracks(self) -> BoxesCam:
        """The sequence's post-processed tracks (every window added)."""
        if len(self._rows) != len(self.plan.windows):
            raise ValueError(f"{len(self._rows)} of {len(self.plan.windows)} windows added")
        rows = np.concatenate(self._rows) if self._rows else np.zeros(0, np.int64)
        ids = np.concatenate(self._ids) if self._ids else np.zeros(0, np.int64)
        return postprocess_tracks(self.plan.detections[rows].replace(track_id=ids),
                                  self.config.postprocess, self.plan.num_frames)

    def _stitch(self, labels: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Stitched ids (N,) for window-local track labels (N,), -1 = unselected.

        A local track takes the previous window's id it shares the most detections with
        (one-to-one, maximum total overlap); the others get fresh ids.
        """
        n_tracks = int(labels.max(initial=-1)) + 1
        if n_tracks == 0:
            return np.full(len(labels), -1, np.int64)
        mapping = np.full(n_tracks, -1, np.int64)
        if self._prev_ids:
            from scipy.optimize import linear_sum_assignment  # 0.15 s to import: windows only

            prev = np.array([self._prev_ids.get(r, -1) for r in rows.tolist()], np.int64)
            both = (labels >= 0) & (prev >= 0)
            if both.any():
                old_ids, old_index = np.unique(prev[both], return_inverse=True)
                votes = np.zeros((n_tracks, len(old_ids)))
                np.add.at(votes, (labels[both], old_index), 1.0)
                r, c = linear_sum_assignment(votes, maximize=True)
                good = votes[r, c] > 0
                mapping[r[good]] = old_ids[c[good]]
        fresh = mapping < 0
        mapping[fresh] = self._next_id + np.arange(int(fresh.sum()))
        self._next_id += int(fresh.sum())
        return np.where(labels >= 0, mapping[np.maximum(labels, 0)], -1)


def window_ranges(num_frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[(first, stop)] frame ranges of the windows (one range for window = 0)."""
    if num_frames <= 0:
        return [(0, 0)]
    if window == 0 or window >= num_frames:
        return [(0, num_frames)]
    step = window - overlap
    starts = list(range(0, num_frames - overlap, step)) or [0]
    return [(s, min(s + window, num_frames)) for s in starts]
