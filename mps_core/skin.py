"""When a neighbour list with a skin must be rebuilt (``Params.rebuild = "auto"``).

A list of radius re (1 + s) built at positions b holds every pair that is within re at the
positions x as long as

    |Δ_i - Δ_j| <= s re   for every pair (i, j) now within re,   Δ = x - b,

since a pair missing from the list was farther apart than re (1 + s) at the build. Two
tests of that condition (``Params.rebuild_check``):

- ``"absolute"``: 2 max_i |Δ_i| <= s re, the usual half-skin rule (Verlet 1967; LAMMPS'
  ``neigh_modify check yes``). It charges every pair the two largest displacements.
- ``"relative"``: the particles are binned by their positions x into cells of side
  h >= re, so every pair within re lies in one cell or in two neighbouring ones; with
  lo_c, hi_c the componentwise smallest and largest Δ over cell c and lo_R, hi_R the same
  over the 3^d cells around it,

      S = max_c || max(hi_c - lo_R(c), hi_R(c) - lo_c) ||  >=  |Δ_i - Δ_j|

  for each such pair. Walls and dummies (Δ = 0) take part, so a fluid particle next to a
  wall is charged its own displacement, once; fluid that moves together (a falling column
  away from the walls) keeps its list. The test costs one pass over the particles (which
  also gives max|Δ|), d - 1 over the cells and one over the occupied cells; it runs only
  once the absolute test has failed since the build.

Each test alone proves the list valid, so ``"relative"`` rebuilds only when both fail.
Both are functions of (x, b) only: a restart makes the same decisions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mps_core.jit import SERIAL
from mps_core.schemes.kernels import max_displacement


@njit(**SERIAL)
def _flush(c, lo, hi, a0, a1, a2, b0, b1, b2, d):
    lo[c, 0] = min(lo[c, 0], a0)
    hi[c, 0] = max(hi[c, 0], b0)
    lo[c, 1] = min(lo[c, 1], a1)
    hi[c, 1] = max(hi[c, 1], b1)
    if d == 3:
        lo[c, 2] = min(lo[c, 2], a2)
        hi[c, 2] = max(hi[c, 2], b2)


@njit(**SERIAL)
def _cell_ranges(x, x_build, moving, origin, inv_side, shape, lo, hi):
    """lo/hi[c, k] = min/max of Δ_k = x_k - x_build_k over the particles of cell c (cells
    of side 1/``inv_side`` from ``origin``, x fastest); returns (False, inf) if a particle
    lies outside the cells or a Δ is not finite (the bound then does not hold), else
    (True, max |Δ| over the ``moving`` particles): the absolute test's number from the
    same pass. Runs of particles in one cell (the bucket order of the last build) are
    reduced in registers."""
    n, d = x.shape
    inf = math.inf
    top = 0.0
    c_run = -1
    a0 = a1 = a2 = inf
    b0 = b1 = b2 = -inf
    for i in range(n):
        q0 = (x[i, 0] - origin[0]) * inv_side
        q1 = (x[i, 1] - origin[1]) * inv_side
        ok = q0 >= 0.0 and q0 < shape[0] and q1 >= 0.0 and q1 < shape[1]  # NaN fails
        c = int(q0) + shape[0] * int(q1) if ok else 0
        e0 = x[i, 0] - x_build[i, 0]
        e1 = x[i, 1] - x_build[i, 1]
        e2 = 0.0
        if d == 3:
            q2 = (x[i, 2] - origin[2]) * inv_side
            ok = ok and q2 >= 0.0 and q2 < shape[2]
            c += shape[0] * shape[1] * int(q2) if ok else 0
            e2 = x[i, 2] - x_build[i, 2]
        r2 = e0 * e0 + e1 * e1 + e2 * e2
        if not (ok and math.isfinite(r2)):
            return False, inf
        if moving[i]:
            top = max(top, r2)
        if c != c_run:
            if c_run >= 0:
                _flush(c_run, lo, hi, a0, a1, a2, b0, b1, b2, d)
            c_run = c
            a0 = a1 = a2 = inf
            b0 = b1 = b2 = -inf
        a0 = min(a0, e0)
        b0 = max(b0, e0)
        a1 = min(a1, e1)
        b1 = max(b1, e1)
        a2 = min(a2, e2)
        b2 = max(b2, e2)
    if c_run >= 0:
        _flush(c_run, lo, hi, a0, a1, a2, b0, b1, b2, d)
    return True, math.sqrt(top)


@njit(**SERIAL)
def _spread_along(lo, hi, lo_out, hi_out, stride, extent):
    """lo_out/hi_out[c] = min/max of lo/hi over cells c - stride, c, c + stride along one
    axis of ``extent`` cells of ``stride`` (the edge cells use the neighbours they have)."""
    nc, d = lo.shape
    q = 0  # the cell's position along the axis, counted without a division
    r = 0
    for c in range(nc):
        for k in range(d):
            a = lo[c, k]
            b = hi[c, k]
            if q > 0:
                a = min(a, lo[c - stride, k])
                b = max(b, hi[c - stride, k])
            if q < extent - 1:
                a = min(a, lo[c + stride, k])
                b = max(b, hi[c + stride, k])
            lo_out[c, k] = a
            hi_out[c, k] = b
        r += 1
        if r == stride:
            r = 0
            q += 1
            if q == extent:
                q = 0


@njit(**SERIAL)
def _largest_spread(lo, hi, lo_r, hi_r, stride, extent):
    """max over occupied cells c of || max(hi_c - lo_R, hi_R - lo_c) ||, where lo_r/hi_r
    already hold the ranges over the region's other axes and the last one (of ``stride``
    and ``extent`` cells) is taken here, at the occupied cells only."""
    nc, d = lo.shape
    top = 0.0
    for c in range(nc):
        if hi[c, 0] < lo[c, 0]:  # empty cell
            continue
        q = c // stride
        s2 = 0.0
        for k in range(d):
            a = lo_r[c, k]
            b = hi_r[c, k]
            if q > 0:
                a = min(a, lo_r[c - stride, k])
                b = max(b, hi_r[c - stride, k])
            if q < extent - 1:
                a = min(a, lo_r[c + stride, k])
                b = max(b, hi_r[c + stride, k])
            e = max(hi[c, k] - a, b - lo[c, k])
            s2 += e * e
        top = max(top, s2)
    return math.sqrt(top)


class RelativeCheck:
    """The relative test of the module docstring over cells of a bucket grid (its buckets'
    side, the list radius, is >= re), with the cell arrays kept between calls. The decision
    is "rebuild iff 2 max|Δ| > s re and S > s re" (each test alone proves the list valid):
    a function of (x, b) only, whichever kernels computed it."""

    #: cells added around the last build's window on each side: a particle farther out
    #: than this fails the test (a rebuild), which the relative test never passes anyway
    PAD = 2

    def __init__(self) -> None:
        self._arrays: tuple[np.ndarray, ...] = ()
        self.evaluations = 0  #: calls of :meth:`bound` (each a pass over the particles)
        #: the absolute test failed since the last build: the next tests take max|Δ| from
        #: the cell pass (one read of x and b instead of two)
        self.armed = False

    def _cells(self, nc: int, d: int) -> tuple[np.ndarray, ...]:
        if not self._arrays or self._arrays[0].shape != (nc, d):
            self._arrays = ()
            self._arrays = tuple(np.empty((nc, d)) for _ in range(6))
        return self._arrays

    def release(self) -> None:
        """Let the cell arrays go (a rebuild: the window changes)."""
        self._arrays = ()
        self.armed = False

    def due(self, x: np.ndarray, x_build: np.ndarray, moving: np.ndarray, limit: float,
            grid, window) -> bool:
        """Whether the list built at ``x_build`` must be rebuilt at ``x`` (skin distance
        ``limit`` = s re), over the cells of ``grid`` in ``window``
        (:class:`mps_core.neighbours.BucketGrid`) grown by :attr:`PAD`."""
        if not self.armed:
            if max_displacement(x, x_build, moving) <= 0.5 * limit:
                return False
            self.armed = True
        return self.bound(x, x_build, moving, limit, grid, window) > limit

    def bound(self, x: np.ndarray, x_build: np.ndarray, moving: np.ndarray, limit: float,
              grid, window) -> float:
        """S, or 0 where the absolute test passes (2 max|Δ| <= ``limit``), or inf where
        the bound does not hold (a particle outside the cells, a non-finite Δ)."""
        d = x.shape[1]
        if x.shape[0] == 0:
            return 0.0
        self.evaluations += 1
        shape = np.asarray(window.shape, dtype=np.int64)[:d] + 2 * self.PAD
        origin = grid.lo[:d] + (np.asarray(window.offset)[:d] - self.PAD) * grid.side
        nc = int(np.prod(shape))
        lo, hi, lo_r, hi_r, lo_t, hi_t = self._cells(nc, d)
        lo.fill(np.inf)
        hi.fill(-np.inf)
        ok, top = _cell_ranges(np.ascontiguousarray(x, dtype=float),
                               np.ascontiguousarray(x_build, dtype=float), moving, origin,
                               1.0 / float(grid.side), shape, lo, hi)
        if not ok:
            return math.inf
        if 2.0 * top <= limit:
            return 0.0
        src_lo, src_hi = lo, hi
        stride = 1
        for k in range(d - 1):
            _spread_along(src_lo, src_hi, lo_t, hi_t, stride, int(shape[k]))
            lo_r, lo_t = lo_t, lo_r
            hi_r, hi_t = hi_t, hi_r
            src_lo, src_hi = lo_r, hi_r
            stride *= int(shape[k])
        return float(_largest_spread(lo, hi, src_lo, src_hi, stride, int(shape[d - 1])))
