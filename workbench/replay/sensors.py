"""A frame's sensors read ahead of the replay: scans, images, BEV occupancy, in two threads.

:class:`SensorPrefetcher` prepares frame t + 1 while frame t is logged, one frame ahead at
most, in two threads: images (PNG decoding, JPEG encoding: both release the GIL) and scans
(reading, sampling, then the caller's per-scan work: colours, the match-net inputs, which may
wait for the images they crop). Only the last few images are kept (the earlier end of a skip
link needs its crop), so memory is bounded by the window, not the sequence. Nothing is logged
here: the replay logs what this returns.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from tracker.features import BevGrid
from tracker.geometry import transform_points
from workbench.replay.rerun_log import encode_jpeg


@dataclass(frozen=True, eq=False)
class LinkFeatureImages:
    """The match-net inputs of one link, encoded: (entity, bytes, media type) per image, and
    the markdown line that names the link."""

    images: list[tuple[str, bytes, str]]
    text: str


@dataclass(frozen=True, eq=False)
class FrameSensors:
    """One frame's sensors, prepared for logging (None where the sequence has no such sensor).

    points:    (P, 4) velodyne scan, at most ``max_points`` rows (:func:`read_scan`).
    image:     (375, 1242, 3) uint8 RGB image_02; ``jpeg`` its encoding; ``integral`` the
               (H + 1, W + 1) integral image of its grey levels (box brightness).
    occupancy: (rows, cols) uint8 grey BEV occupancy of the full scan, points above the road.
    colours:   (P,) uint32 RGBA of the points; features: the frame's match-net inputs.
    """

    points: np.ndarray | None
    image: np.ndarray | None
    jpeg: bytes | None
    integral: np.ndarray | None
    occupancy: np.ndarray | None
    colours: np.ndarray | None = None
    features: LinkFeatureImages | None = None


@dataclass(frozen=True, eq=False)
class FrameImage:
    """One frame's camera image, decoded and encoded (None fields without images)."""

    image: np.ndarray | None
    jpeg: bytes | None
    integral: np.ndarray | None


#: The caller's work on a frame's scan, in the scan thread: (frame, (P, 4) points or None) ->
#: ((P,) uint32 colours or None, the frame's match-net inputs or None).
ScanWork = Callable[[int, np.ndarray | None], tuple[np.ndarray | None,
                                                    LinkFeatureImages | None]]


class SensorPrefetcher:
    """Frame t's sensors, prepared one frame ahead in two threads (module docstring).

    Args:
        seq: the sequence (:class:`tracker.sequence.Sequence`).
        max_points: LIDAR points kept per scan (None: all).
        grid: the BEV grid of the occupancy image.
        images_kept: how many frames' images stay available before the current one.
        scan_work: the caller's per-scan work (:data:`ScanWork`).
    """

    def __init__(self, seq, max_points: int | None, grid: BevGrid, images_kept: int,
                 scan_work: ScanWork):
        self.seq, self.max_points, self.grid = seq, max_points, grid
        self.images_kept, self.scan_work = images_kept, scan_work
        self._image_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="image-read")
        self._scan_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scan-read")
        self._images: dict[int, Future] = {}
        self._images_lock = threading.Lock()
        self._scans: dict[int, Future] = {}

    def get(self, t: int) -> FrameSensors:
        """Frame t's prepared sensors; frame t + 1's are started meanwhile."""
        for frame in (t, t + 1):
            if frame < self.seq.num_frames:
                self.image(frame)
                if frame not in self._scans:
                    self._scans[frame] = self._scan_pool.submit(self._prepare_scan, frame)
        image = self.image(t).result()
        points, colours, occupancy, features = self._scans.pop(t).result()
        for stale in [f for f in self._scans if f < t]:     # a --frames jump: never used
            self._scans.pop(stale).cancel()
        return FrameSensors(points, image.image, image.jpeg, image.integral, occupancy,
                            colours, features)

    def image(self, t: int) -> Future:
        """The future of frame t's :class:`FrameImage`; the last few are kept (skip-link
        crops need the earlier end's image). Called from both the main and the scan thread."""
        with self._images_lock:
            future = self._images.get(t)
            if future is None:
                future = self._images[t] = self._image_pool.submit(read_image, self.seq, t)
                for old in [f for f in self._images if f < t - self.images_kept]:
                    del self._images[old]            # memory stays bounded
            return future

    def _prepare_scan(self, t: int):
        points, occupancy = read_scan(self.seq, t, self.max_points, self.grid)
        colours, features = self.scan_work(t, points)
        return points, colours, occupancy, features

    def close(self) -> None:
        for pool in (self._scan_pool, self._image_pool):
            pool.shutdown(wait=True, cancel_futures=True)


def read_image(seq, t: int) -> FrameImage:
    """Frame t's image_02, its JPEG and the integral image of its grey levels (image thread)."""
    image = seq.frame(t).image()
    if image is None:
        return FrameImage(None, None, None)
    return FrameImage(image, encode_jpeg(image),
                      cv2.integral(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)))


def read_scan(seq, t: int, max_points: int | None, grid: BevGrid
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Frame t's scan, sampled to ``max_points`` (seeded by the frame: reproducible), and its
    BEV occupancy image (scan thread)."""
    points = seq.frame(t).points_velo()
    if points is None:
        return None, None
    full = len(points)
    if max_points is not None and full > max_points:
        rng = np.random.default_rng(t)
        points = points[np.sort(rng.choice(full, max_points, replace=False))]
    # From the sample, counts scaled back to the full scan: the same picture, 3x cheaper.
    occupancy = bev_occupancy_image(points, seq.calib.T_cam_from_velo, grid,
                                    full / max(len(points), 1))
    return points, occupancy


def bev_occupancy_image(points_velo: np.ndarray, T_cam_from_velo: np.ndarray,
                        grid: BevGrid, weight: float = 1.0) -> np.ndarray:
    """(rows, cols) uint8 grey level per BEV cell: log of the points above the road in it
    (each point counting ``weight``: a sample standing for a full scan)."""
    cam = transform_points(T_cam_from_velo, points_velo[:, :3])
    cell = np.floor(grid.to_pixels(cam[:, [0, 2]])).astype(np.int64)
    ok = (cell[:, 0] >= 0) & (cell[:, 0] < grid.cols) & (cell[:, 1] >= 0) \
        & (cell[:, 1] < grid.rows) & (cam[:, 1] < 1.4)       # above the road surface
    flat = cell[ok, 1] * grid.cols + cell[ok, 0]
    counts = np.bincount(flat, minlength=grid.rows * grid.cols).reshape(grid.rows, grid.cols)
    return np.clip(40 * np.log1p(weight * counts), 0, 160).astype(np.uint8)


def pair_image(grids: np.ndarray) -> np.ndarray:
    """(2, H, W) 0/1 grids -> (H, W, 3) uint8: first red, second green, both yellow."""
    image = np.zeros((*grids.shape[1:], 3), dtype=np.uint8)
    image[..., 0] = grids[0] * 255
    image[..., 1] = grids[1] * 255
    return image
