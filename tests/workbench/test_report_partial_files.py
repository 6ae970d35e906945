"""A partial's arrays packed into one npz buffer come back exactly as written."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.report.partial_files import pack_arrays, unpack_arrays

ARRAYS = {
    "a.float": np.array([[1.5, np.nan], [-0.0, np.inf]]),
    "a.int": np.arange(5, dtype=np.int64),
    "b.int": np.array([], dtype=np.int64),
    "b.scalar": np.array(7.25),
    "b.bool": np.array([True, False, True]),
    "c.short": np.array(["ab", "c"]),
    "c.long": np.array([["abcdefgh", ""], ["x", "yz"]]),
    "c.int32": np.array([3, -4], dtype=np.int32),
}


def _npz(tmp_path, members):
    path = tmp_path / "p.npz"
    np.savez(path, **members)
    return np.load(path, allow_pickle=False)


def _check(got, want):
    assert list(got) == list(want)
    for key, value in want.items():
        assert got[key].dtype == value.dtype and got[key].shape == value.shape, key
        assert np.array_equal(got[key], value, equal_nan=value.dtype.kind == "f"), key


def test_packed_arrays_round_trip_with_their_dtypes_and_shapes(tmp_path):
    members = pack_arrays(ARRAYS | {"d.empty_last": np.zeros((0, 3))})
    assert len(members) == 2                      # the bytes and the index
    with _npz(tmp_path, members) as z:
        _check(unpack_arrays(z), ARRAYS | {"d.empty_last": np.zeros((0, 3))})
        some = unpack_arrays(z, lambda k: k.startswith("c."))
    _check(some, {k: v for k, v in ARRAYS.items() if k.startswith("c.")})
    some["c.short"][0] = "zz"                        # a copy: the member is not shared
    with _npz(tmp_path, members) as z:
        assert unpack_arrays(z)["c.short"][0] == "ab"
    with pytest.raises(TypeError, match="pickle"):
        pack_arrays({"x": np.array([None])})


def test_a_partial_of_one_member_per_array_still_reads(tmp_path):
    with _npz(tmp_path, ARRAYS) as z:
        _check(unpack_arrays(z), ARRAYS)
        _check(unpack_arrays(z, lambda k: k == "a.int"), {"a.int": ARRAYS["a.int"]})
