"""Compiled (numba) kernels of the tracker's hot loops, with the same results as the numpy code.

:func:`convex_intersection_area` is the per-pair loop of
:func:`tracker.geometry.convex_intersection_area` (Green's theorem over edges clipped by
Cyrus-Beck), written so that every pair performs the same IEEE operations in the same order as
the vectorised numpy version: same orientation test, same clipping arithmetic, sums from the
first edge to the last. The results are bitwise equal (``tests/tracker/test_geometry.py``
checks it on random and degenerate pairs). Pairs with an edge parallel to a side of the other
polygon (about 0.1 % of the tracker's pairs) return NaN here and are recomputed by the numpy
code, which owns that special case.

Why a second implementation: the BEV IoU of candidate links is the largest share of the
tracker's time (about a quarter on the KITTI train split). On the pairs the tracker clips
(KITTI 0020) numpy's (4, 4, K) temporaries cost 0.6-1.0 us per pair against 0.3-0.4 us here,
and loading numba costs 0.9-1.3 s of CPU per process, so the kernel repays its load only
beyond 2-4 M pairs in a process (:data:`tracker.geometry.KERNEL_MIN_PAIRS`; ``python -m
benchmarks.iou`` measures it). numba is an optional dependency (the ``fast`` extra): without
it, or below that many pairs, the numpy code runs. ``cache=True`` keeps the compiled code on
disk, so only the first run on a machine compiles (about 1 s).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _edges_inside(ax, ay, bx, by):       # pragma: no cover - compiled
    """Sum of cross(start, end) over the parts of a's edges inside b (both (4,) CCW), or NaN
    when an edge of a is parallel to a side of b."""
    total = 0.0
    for i in range(4):
        i1 = (i + 1) % 4
        dx = ax[i1] - ax[i]
        dy = ay[i1] - ay[i]
        for j in range(4):
            j1 = (j + 1) % 4
            ex = bx[j1] - bx[j]
            ey = by[j1] - by[j]
            n1 = ex * dy - ey * dx
            if n1 * n1 <= 1e-24 * (dx * dx + dy * dy) * (ex * ex + ey * ey):
                return np.nan
        t_lo = 0.0
        t_hi = 1.0
        for j in range(4):
            j1 = (j + 1) % 4
            ex = bx[j1] - bx[j]
            ey = by[j1] - by[j]
            n0 = ex * (ay[i] - by[j]) - ey * (ax[i] - bx[j])
            n1 = ex * dy - ey * dx
            root = -n0 / n1
            if n1 > 0.0:
                if root > t_lo:
                    t_lo = root
            elif root < t_hi:
                t_hi = root
        if t_hi > t_lo:
            x0 = ax[i] + t_lo * dx
            y0 = ay[i] + t_lo * dy
            x1 = ax[i] + t_hi * dx
            y1 = ay[i] + t_hi * dy
            total = total + (x0 * y1 - x1 * y0)
    return total


@numba.njit(cache=True, nogil=True)
def _counter_clockwise(R, k, xs, ys):    # pragma: no cover - compiled
    """Polygon k of R (K, 4, 2) into xs, ys (4,), reversed when it runs clockwise."""
    s = 0.0
    for v in range(4):
        v1 = (v + 1) % 4
        s = s + (R[k, v, 0] * R[k, v1, 1] - R[k, v1, 0] * R[k, v, 1])
    for v in range(4):
        w = 3 - v if s < 0.0 else v
        xs[v] = R[k, w, 0]
        ys[v] = R[k, w, 1]


@numba.njit(cache=True, nogil=True)
def convex_intersection_area(P, Q):      # pragma: no cover - compiled
    """(K,) intersection areas of convex quadrilaterals P[k], Q[k] (K, 4, 2) float64; NaN for
    the pairs with parallel edges (module docstring)."""
    K = P.shape[0]
    out = np.empty(K)
    px = np.empty(4)
    py = np.empty(4)
    qx = np.empty(4)
    qy = np.empty(4)
    for k in range(K):
        _counter_clockwise(P, k, px, py)
        _counter_clockwise(Q, k, qx, qy)
        twice = _edges_inside(px, py, qx, qy) + _edges_inside(qx, qy, px, py)
        out[k] = max(0.5 * twice, 0.0) if twice == twice else np.nan
    return out
