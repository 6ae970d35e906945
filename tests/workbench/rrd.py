"""Reading .rrd recordings back with rerun's own API (rerun.chunk, rerun-sdk 0.47).

``column`` and ``rows_per_frame`` read chunks as they are stored; ``latest_at`` asks rerun's
own query (``ChunkStore.reader(fill_latest_at=True)``, the catalog extra's datafusion) what
the viewer shows at each frame: the values logged at that frame or, where none were, the last
ones before it (the latest-at rule a stale ``show_labels`` carried over by).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader


def entity_paths(rrd: Path) -> list[str]:
    return RrdReader(rrd).store().schema().entity_paths()


def rows_per_frame(rrd: Path, entity: str) -> Counter:
    """Number of temporal rows of an entity at each frame."""
    counts: Counter = Counter()
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path == entity and not chunk.is_static and "frame" in chunk.timeline_names:
            for frame in chunk.to_record_batch().column("frame").to_pylist():
                counts[frame] += 1
    return counts


def column(rrd: Path, entity: str, name: str, static: bool = False,
           timeline: str = "frame") -> list[tuple[int, object]]:
    """(time, cell) pairs of one column of an entity, sorted by time on ``timeline`` (-1 for
    static rows)."""
    out = []
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path != entity or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        if name not in batch.column_names:
            continue
        frames = batch.column(timeline).to_pylist() if not static else [-1] * batch.num_rows
        out += zip(frames, batch.column(name).to_pylist(), strict=True)
    out.sort(key=lambda pair: pair[0])
    return out


def scalar_series(rrd: Path, entity: str) -> tuple[list[int], np.ndarray]:
    pairs = column(rrd, entity, "Scalars:scalars")
    return [f for f, _ in pairs], np.array([v[0] for _, v in pairs])


def latest_at(rrd: Path, entity: str, names: list[str], frames) -> dict[str, list]:
    """Per frame of ``frames``, the latest-at value of each column ``names`` of ``entity``
    (``Boxes3D:labels``, ``event_id``, ...): ``{"frame": [...], name: [...]}``, None where
    nothing was logged yet."""
    frames = np.asarray(list(frames), np.int64)
    table = RrdReader(rrd).stream().collect().reader(
        index="frame", contents=entity, fill_latest_at=True,
        using_index_values=frames).to_arrow_table()
    out = {"frame": table.column("frame").to_pylist()}
    for name in names:
        key = f"{entity}:{name}"
        out[name] = table.column(key).to_pylist() if key in table.column_names \
            else [None] * table.num_rows
    return out
