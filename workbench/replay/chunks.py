"""Rows sent straight as chunks: the heavy entities (LIDAR scans, camera images) and the entities
with several rows a frame (the error log and table), bypassing the SDK's batcher.

Why: the batcher (:func:`workbench.replay.rerun_log.chunk_batcher_config`) holds the thin rows
until the replay's flush; heavy rows would make it flush constantly, and rows of one entity at
one frame would be cut into chunks of one or two rows.
"""

from __future__ import annotations

import numpy as np
import rerun as rr


class HeavyRows:
    """Rows sent straight as chunks, bypassing the batcher: the heavy entities (LIDAR scans,
    camera images) in chunks of about :data:`CHUNK_TARGET_BYTES`, and entities with several
    rows a frame (the error log and table).

    ``add(entity, frames, arrays, nbytes, columns)`` keeps one frame's rows (``frames``: the
    frame of each row; ``times``: other sequence timelines of each row, e.g. the error
    table's ``event``, the same names at every call for one entity); an entity's rows go out
    as one chunk once they reach the target size or ``max_frames`` frames, and everything at
    :meth:`flush`. ``columns(list of arrays)`` builds the chunk's component columns from the
    kept frames' arrays.
    """

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.pending: dict[str, tuple[dict[str, list[int]], list, int, object]] = {}

    def add(self, entity: str, frames: list[int], arrays, nbytes: int, columns,
            max_frames: int | None = None, times: dict[str, list[int]] | None = None) -> None:
        kept, rows, size, _ = self.pending.get(entity, ({}, [], 0, columns))
        for name, values in {"frame": frames, **(times or {})}.items():
            kept.setdefault(name, []).extend(values)
        rows.append(arrays)
        size += nbytes
        self.pending[entity] = (kept, rows, size, columns)
        # Bounded in frames too, so a live viewer (--serve) sees an image within a second.
        if size >= CHUNK_TARGET_BYTES or len(rows) >= (max_frames or CHUNK_MAX_FRAMES):
            self._send(entity)

    def _send(self, entity: str) -> None:
        times, rows, _, columns = self.pending.pop(entity)
        self.rec.send_columns(entity, indexes=[rr.TimeColumn(name, sequence=values)
                                               for name, values in times.items()],
                              columns=columns(rows))

    def flush(self) -> None:
        for entity in list(self.pending):
            self._send(entity)


#: Size of the heavy entities' chunks: the object-store target ``rerun rrd stats`` checks.
CHUNK_TARGET_BYTES = 2 << 20
CHUNK_MAX_FRAMES = 20


def point_columns(rows: list[tuple[np.ndarray, np.ndarray]]):
    """Points3D columns of several scans: rows of ((N, 3) float32 positions, (N,) colours)."""
    positions = np.concatenate([p for p, _ in rows])
    colours = np.concatenate([c for _, c in rows])
    return rr.Points3D.columns(positions=positions, colors=colours).partition(
        [len(p) for p, _ in rows])


def image_columns(rows: list[tuple[bytes, str]]):
    """EncodedImage columns of several frames: rows of (encoded bytes, media type)."""
    return rr.EncodedImage.columns(blob=[b for b, _ in rows], media_type=[m for _, m in rows])
