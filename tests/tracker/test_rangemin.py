"""tracker.rangemin: the leftmost minimum of each range, as a direct scan finds it."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.rangemin import BLOCK, range_argmin


@pytest.mark.parametrize("size", [1, 2, BLOCK - 1, BLOCK, BLOCK + 1, 5 * BLOCK + 3, 3000])
def test_each_range_gets_its_leftmost_minimum(size):
    rng = np.random.default_rng(size)
    values = rng.integers(0, 4, size).astype(float)        # many ties
    a = rng.integers(0, size, 2000)
    length = np.where(rng.random(2000) < 0.5, rng.integers(0, 2 * BLOCK, 2000),
                      rng.integers(0, size, 2000))
    b = np.minimum(size - 1, a + length)
    want = np.array([x + values[x:y + 1].argmin() for x, y in zip(a, b, strict=True)])
    assert np.array_equal(range_argmin(values, a, b), want)


def test_bad_ranges_and_values_are_refused():
    with pytest.raises(ValueError, match="0 <= a <= b"):
        range_argmin(np.zeros(3), np.array([2]), np.array([1]))
    with pytest.raises(ValueError, match="0 <= a <= b"):
        range_argmin(np.zeros(3), np.array([0]), np.array([3]))
    with pytest.raises(ValueError, match="finite"):
        range_argmin(np.array([0.0, np.nan]), np.array([0]), np.array([1]))
    assert len(range_argmin(np.zeros(3), np.zeros(0, int), np.zeros(0, int))) == 0
