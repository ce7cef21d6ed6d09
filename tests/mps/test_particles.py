"""Particle storage: reordering (:meth:`Particles.permute`, :func:`take_rows`)."""

from __future__ import annotations

import numpy as np
import pytest

from mps_core.particles import Particles, is_owned, take_rows


@pytest.mark.parametrize("dtype", [np.float64, np.int8, np.int32, np.int64, np.bool_])
@pytest.mark.parametrize("trail", [(), (3,), (2, 2)])
def test_take_rows_equals_numpy_fancy_indexing(dtype, trail):
    rng = np.random.default_rng(3)
    arr = (rng.random((40,) + trail) * 50).astype(dtype)
    for order in (rng.permutation(40), rng.integers(0, 40, 25).astype(np.int32),
                  np.array([-1, 0, -40]), np.zeros(0, dtype=np.int64)):
        out = take_rows(arr, order)
        assert out.dtype == arr.dtype and out.flags.c_contiguous
        assert np.array_equal(out, arr[order])
    with pytest.raises(IndexError):
        take_rows(arr, np.array([40]))


def test_permute_reorders_every_array_once_and_never_the_callers():
    rng = np.random.default_rng(5)
    x = rng.random((60, 3))
    x_given = x.copy()
    p = Particles.from_positions(x)
    p.extra["a"] = rng.random((60, 2))
    p.extra["alias"] = p.extra["a"]  # one array under two names
    p.extra["view"] = rng.random((60, 4))[:, 1:3]
    before = {k: getattr(p, k).copy() for k in ("x", "v", "p", "n", "kind", "body", "gid")}
    extras = {k: v.copy() for k, v in p.extra.items()}
    o1, o2 = rng.permutation(60), rng.permutation(60)
    p.permute(o1)
    assert np.array_equal(x, x_given)  # the array handed in is the caller's: not touched
    first = p.x
    assert is_owned(first)
    p.permute(o2)  # now the particles' own arrays: reordered in place
    assert p.x is first
    for k, v in before.items():
        assert np.array_equal(getattr(p, k), v[o1][o2]), k
    for k, v in extras.items():
        assert np.array_equal(p.extra[k], v[o1][o2]), k
    p.permute(np.array([4, 2]))  # a selection: new arrays of its length
    assert p.size == 2 and np.array_equal(p.gid, before["gid"][o1][o2][[4, 2]])
