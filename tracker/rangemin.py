"""Leftmost minimum of many ranges of one array at once (range-minimum queries), in numpy.

:func:`range_argmin` answers Q queries ``[a, b]`` (inclusive) over an array of U values in
O(U + Q) memory and about O((U + Q) log U) time, where a loop of ``values[a:b + 1].argmin()``
costs O(Q x U) when the ranges are long. The array is cut into blocks of :data:`BLOCK`
values: a query that spans blocks takes the minimum of the end of its first block (a suffix
minimum), the whole blocks between (a sparse table over the blocks' minima) and the start of
its last block (a prefix minimum); a query inside one block is scanned. Ties go to the
leftmost position everywhere, so the answer is exactly ``a + values[a:b + 1].argmin()``.
"""

from __future__ import annotations

import numpy as np

#: Values per block (a query inside one block scans at most this many).
BLOCK = 64
#: In-block queries scanned at a time (a (chunk, BLOCK) gather).
_SCAN_CHUNK = 1 << 14


def range_argmin(values: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Q,) int64: for each query the leftmost position of the minimum of ``values[a:b + 1]``
    (``0 <= a <= b < len(values)``; finite values)."""
    values = np.asarray(values, np.float64)
    if not np.isfinite(values).all():
        raise ValueError("range_argmin: the values must be finite")
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    if len(a) == 0:
        return np.zeros(0, np.int64)
    if (a > b).any() or a.min() < 0 or b.max() >= len(values):
        raise ValueError("range_argmin: every query needs 0 <= a <= b < len(values)")
    n_blocks = -(-len(values) // BLOCK)
    padded = np.full(n_blocks * BLOCK, np.inf)
    padded[:len(values)] = values
    blocks = padded.reshape(n_blocks, BLOCK)
    base = np.arange(n_blocks, dtype=np.int64)[:, None] * BLOCK
    prefix_arg = _running_argmin(blocks, strict=True) + base        # [block start, i]
    suffix_arg = (BLOCK - 1 - _running_argmin(blocks[:, ::-1], strict=False))[:, ::-1] + base
    prefix_arg, suffix_arg = prefix_arg.reshape(-1), suffix_arg.reshape(-1)
    block_arg = blocks.argmin(axis=1) + base[:, 0]                  # leftmost in each block
    table = _sparse_table(padded, block_arg)

    out = np.empty(len(a), np.int64)
    first, last = a // BLOCK, b // BLOCK
    inside = first == last
    if inside.any():
        out[inside] = _scan(padded, a[inside], b[inside])
    across = np.flatnonzero(~inside)
    if len(across):
        best = suffix_arg[a[across]]                         # the end of the first block
        lo, hi = first[across] + 1, last[across] - 1
        middle = lo <= hi                                    # whole blocks between
        if middle.any():
            mid = _table_query(padded, table, lo[middle], hi[middle])
            best[middle] = np.where(padded[mid] < padded[best[middle]], mid, best[middle])
        tail = prefix_arg[b[across]]                         # the start of the last block
        out[across] = np.where(padded[tail] < padded[best], tail, best)
    return out


def _running_argmin(blocks: np.ndarray, strict: bool) -> np.ndarray:
    """(n, B) position within the block of the running minimum over columns 0..i: the first
    position reaching it (``strict``) or the last (not strict: reversed, the leftmost)."""
    running = np.minimum.accumulate(blocks, axis=1)
    previous = np.concatenate([np.full((len(blocks), 1), np.inf), running[:, :-1]], axis=1)
    new = blocks < previous if strict else blocks <= previous
    new[:, 0] = True
    columns = np.where(new, np.arange(blocks.shape[1]), 0)
    return np.maximum.accumulate(columns, axis=1)


def _sparse_table(padded: np.ndarray, block_arg: np.ndarray) -> list[np.ndarray]:
    """Level k: for each block i the leftmost argmin (a position in ``padded``) over blocks
    i .. i + 2**k - 1."""
    table = [block_arg]
    span = 1
    while 2 * span <= len(block_arg):
        prev = table[-1]
        left, right = prev[:len(prev) - span], prev[span:]
        table.append(np.where(padded[right] < padded[left], right, left))
        span *= 2
    return table


def _table_query(padded: np.ndarray, table: list[np.ndarray], lo: np.ndarray, hi: np.ndarray
                 ) -> np.ndarray:
    """Leftmost argmin over whole blocks lo..hi (inclusive), each query."""
    level = np.floor(np.log2(hi - lo + 1)).astype(np.int64)
    out = np.empty(len(lo), np.int64)
    for k in np.unique(level).tolist():
        rows = np.flatnonzero(level == k)
        left = table[k][lo[rows]]
        right = table[k][hi[rows] - (1 << k) + 1]
        out[rows] = np.where(padded[right] < padded[left], right, left)
    return out


def _scan(padded: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Leftmost argmin of queries inside one block, by a masked gather: queries of lengths
    up to 2, 4, .., BLOCK together, so a short range reads about twice its length."""
    out = np.empty(len(a), np.int64)
    length = b - a + 1
    width_class = np.ceil(np.log2(length)).astype(np.int64)
    for k in np.unique(width_class).tolist():
        rows = np.flatnonzero(width_class == k)
        offsets = np.arange(1 << k)
        for start in range(0, len(rows), _SCAN_CHUNK):
            r = rows[start:start + _SCAN_CHUNK]
            idx = np.minimum(a[r][:, None] + offsets, len(padded) - 1)
            window = np.where(offsets < length[r][:, None], padded[idx], np.inf)
            out[r] = a[r] + window.argmin(axis=1)
    return out
