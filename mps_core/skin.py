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
  away from the walls) keeps its list. The test costs two passes over the particles (the
  bounds of their cells, then the ranges), d - 1 over the cells and one over the occupied
  cells; it runs only where the absolute test fails.

Each test alone proves the list valid, so ``"relative"`` rebuilds only when both fail:
it rebuilds iff B = min(2 max|Δ|, S) > s re, B bounding |Δ_i - Δ_j| for the pairs closer
than a cell side (the list radius re (1 + s)).

Carried bound: the drivers test before the pressure phase (at r*) and again at the start of
the next step, after the correction has moved every particle by at most
c = max |dt u'|. The pairs within re after it were closer than re + 2c <= re (1 + s) before
(when 2c <= s re), so B + 2c bounds them: where it is <= s re the second test keeps the list
without a pass over the particles. The carried number is part of the state (a restart makes
the same decisions), and the absolute test keeps its decisions exactly (2 max|Δ| grows by at
most 2c).

Cells are those of the run's bucket grid (side: the list radius), numbered by their
coordinates in the whole grid, over the window of the particles' cells and one cell
around it. Distributed, each rank bins the rows it owns (each particle once), sends the
ranges of its occupied cells inside every other rank's window to that rank (one
``Alltoallv``) and merges what it receives (min and max: exact in any order), so the
cells around its own particles hold every rank's particles; the largest spread over the
ranks (one ``Allreduce``) is then the serial S to the bit, on any number of ranks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mps_core.jit import SERIAL
from mps_core.neighbours import _ALL_ROWS, _bounds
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
def _cell_ranges(x, x_build, rows, masked, lo, inv_side, first, shape, lo_c, hi_c):
    """lo_c/hi_c[c, k] = min/max of Δ_k = x_k - x_build_k over the ``rows`` in cell c of
    the window of ``shape`` cells from cell ``first`` (x fastest); returns False if a
    position falls outside the window or a Δ is not finite (the bound then does not
    hold). Runs of rows in one cell (the bucket order of the last build) are reduced in
    registers."""
    n, d = x.shape
    inf = math.inf
    c_run = -1
    a0 = a1 = a2 = inf
    b0 = b1 = b2 = -inf
    for i in range(n):
        if masked and not rows[i]:
            continue
        c = 0
        stride = 1
        ok = True
        for k in range(d):  # q >= 0: the window holds the bounds of the positions
            j = int((x[i, k] - lo[k]) * inv_side) - first[k]
            ok = ok and 0 <= j < shape[k]
            c += j * stride
            stride *= shape[k]
        e0 = x[i, 0] - x_build[i, 0]
        e1 = x[i, 1] - x_build[i, 1]
        e2 = x[i, 2] - x_build[i, 2] if d == 3 else 0.0
        if not (ok and math.isfinite(e0 + e1 + e2)):
            return False
        if c != c_run:
            if c_run >= 0:
                _flush(c_run, lo_c, hi_c, a0, a1, a2, b0, b1, b2, d)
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
        _flush(c_run, lo_c, hi_c, a0, a1, a2, b0, b1, b2, d)
    return True


@njit(**SERIAL)
def _merge_ranges(cells, ranges, lo_c, hi_c):
    """lo_c/hi_c[c] = min/max with the received ``ranges[m]`` (lo then hi) of ``cells[m]``."""
    d = lo_c.shape[1]
    for m in range(cells.size):
        c = cells[m]
        for k in range(d):
            lo_c[c, k] = min(lo_c[c, k], ranges[m, k])
            hi_c[c, k] = max(hi_c[c, k], ranges[m, d + k])


@njit(inline="always", **SERIAL)
def _range_along(lo, hi, c, k, q, stride, extent):
    """(min of lo, max of hi) over cells c - stride, c, c + stride, component k, for the
    cell at position q of ``extent`` along the axis of ``stride`` (the edge cells use
    the neighbours they have)."""
    a = lo[c, k]
    b = hi[c, k]
    if q > 0:
        a = min(a, lo[c - stride, k])
        b = max(b, hi[c - stride, k])
    if q < extent - 1:
        a = min(a, lo[c + stride, k])
        b = max(b, hi[c + stride, k])
    return a, b


@njit(**SERIAL)
def _spread_along(lo, hi, lo_out, hi_out, stride, extent):
    """lo_out/hi_out[c] = :func:`_range_along` of every cell along one axis."""
    nc, d = lo.shape
    q = 0  # the cell's position along the axis, counted without a division
    r = 0
    for c in range(nc):
        for k in range(d):
            lo_out[c, k], hi_out[c, k] = _range_along(lo, hi, c, k, q, stride, extent)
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
            a, b = _range_along(lo_r, hi_r, c, k, q, stride, extent)
            e = max(hi[c, k] - a, b - lo[c, k])
            s2 += e * e
        top = max(top, s2)
    return math.sqrt(top)


class RelativeCheck:
    """The relative test of the module docstring over the cells of a bucket grid (its
    side, the list radius, is >= re), with the cell arrays kept for a list's life. The
    decision is "rebuild iff B = min(2 max|Δ|, S) > s re" (each test alone proves the list
    valid): a function of (x, b) only, on however many ranks."""

    def __init__(self) -> None:
        self._buffers: tuple[np.ndarray, ...] = ()
        self.evaluations = 0  #: calls of :meth:`bound` that binned the particles

    def _cells(self, nc: int, d: int) -> tuple[np.ndarray, ...]:
        """Six (nc, d) cell arrays: views of buffers grown with some slack (the window
        changes from test to test as the particles move), so a list's tests allocate
        about once."""
        if not self._buffers or self._buffers[0].size < nc * d:
            self._buffers = ()
            self._buffers = tuple(np.empty(int(1.25 * nc * d)) for _ in range(6))
        return tuple(b[:nc * d].reshape(nc, d) for b in self._buffers)

    def release(self) -> None:
        """Let the cell arrays go (a rebuild: its own arrays need the memory)."""
        self._buffers = ()

    def bound(self, x: np.ndarray, x_build: np.ndarray, moving: np.ndarray, limit: float,
              grid, rows: np.ndarray | None = None, comm=None,
              displacement: float | None = None) -> float:
        """B = min(2 max|Δ|, S), a bound on |Δ_i - Δ_j| for the pairs closer than the
        cell side (S is computed only where 2 max|Δ| > ``limit``, so "rebuild iff
        B > limit" is the decision), or inf where the bound does not hold (a position not
        finite or outside the grid). ``displacement``: max|Δ| over the ``moving`` rows of
        every rank (the absolute test's number; None: computed here, serially). ``rows``
        (bool): the rows this rank owns (None: all); ``comm``: collective over its ranks
        (every rank calls)."""
        n, d = x.shape
        distributed = comm is not None and comm.Get_size() > 1
        if displacement is None:
            if distributed:
                raise ValueError("a distributed bound needs the global displacement")
            displacement = max_displacement(x, x_build, moving)
        if 2.0 * displacement <= limit:
            return 2.0 * displacement
        self.evaluations += 1
        x = np.ascontiguousarray(x, dtype=float)
        x_build = np.ascontiguousarray(x_build, dtype=float)
        masked = rows is not None
        mask = rows if masked else _ALL_ROWS
        glo = np.asarray(grid.lo, dtype=float)[:d]
        inv = 1.0 / float(grid.side)
        low, high = np.empty(d), np.empty(d)
        count = _bounds(x, low, high, mask, masked) if n else 0
        ok = count >= 0
        if count > 0:
            # the cells of the bounds (a cell coordinate never decreases with x), one more
            # on each side; every position inside the grid (the domain box)
            first = np.floor((low - glo) * inv).astype(np.int64)
            last = np.floor((high - glo) * inv).astype(np.int64)
            ok = bool(np.all(first >= 0) and np.all(last < np.asarray(grid.shape)[:d]))
            first -= 1
            last += 1
            shape = last - first + 1
        if ok and count > 0:
            lo_c, hi_c, lo_r, hi_r, lo_t, hi_t = self._cells(int(np.prod(shape)), d)
            lo_c.fill(np.inf)
            hi_c.fill(-np.inf)
            ok = _cell_ranges(x, x_build, mask, masked, glo, inv, first, shape, lo_c, hi_c)
        live = ok and count > 0
        if distributed:  # every rank exchanges; one without a bound sends nothing
            self._exchange(comm, d, first if live else None, last if live else None,
                           lo_c if live else None, hi_c if live else None)
        spread = 0.0 if ok else math.inf
        if live:
            src_lo, src_hi = lo_c, hi_c
            stride = 1
            for k in range(d - 1):
                _spread_along(src_lo, src_hi, lo_t, hi_t, stride, int(shape[k]))
                lo_r, lo_t = lo_t, lo_r
                hi_r, hi_t = hi_t, hi_r
                src_lo, src_hi = lo_r, hi_r
                stride *= int(shape[k])
            spread = float(_largest_spread(lo_c, hi_c, src_lo, src_hi, stride,
                                           int(shape[d - 1])))
        if distributed:  # and reports inf when it has none
            from mps_core.parallel.comm import allreduce_max

            spread = float(allreduce_max(np.array([spread]), comm)[0])
        elif not ok:
            return math.inf
        return min(2.0 * displacement, spread)

    @staticmethod
    def _exchange(comm, d: int, first: np.ndarray | None, last: np.ndarray | None,
                  lo_c: np.ndarray | None, hi_c: np.ndarray | None) -> None:
        """Send every other rank whose window of cells overlaps this one's the ranges of
        this rank's occupied cells inside it; merge the ranges received into
        ``lo_c``/``hi_c`` (collective; None: this rank has no cells)."""
        from mps_core.parallel.buffers import alltoall_counts, alltoallv_rows

        size, rank = comm.Get_size(), comm.Get_rank()
        box = np.zeros(2 * d + 1, dtype=np.int64)
        if first is not None:
            box[0], box[1:d + 1], box[d + 1:] = 1, first, last
        boxes = np.empty((size, 2 * d + 1), dtype=np.int64)
        comm.Allgather(box, boxes)
        width = 3 * d  # cell coordinates (whole grid), then lo and hi
        counts = np.zeros(size, dtype=np.int64)
        parts = []
        if first is not None:
            overlap = (boxes[:, 0] == 1) & np.all(boxes[:, 1:d + 1] <= last, axis=1) & \
                np.all(boxes[:, d + 1:] >= first, axis=1)
            overlap[rank] = False
            shape = last - first + 1
            if overlap.any():
                cells = np.flatnonzero(hi_c[:, 0] >= lo_c[:, 0])
                coords = np.stack(np.unravel_index(cells, tuple(shape[::-1]))[::-1], axis=1)
                coords += first
            for q in np.flatnonzero(overlap):
                inside = np.all((coords >= boxes[q, 1:d + 1]) &
                                (coords <= boxes[q, d + 1:]), axis=1)
                sel = cells[inside]
                counts[q] = sel.size
                if sel.size:
                    parts.append(np.concatenate([coords[inside].astype(float), lo_c[sel],
                                                 hi_c[sel]], axis=1))
        send = np.concatenate(parts) if parts else np.zeros((0, width))
        recv_counts = alltoall_counts(comm, counts)
        got = alltoallv_rows(comm, np.ascontiguousarray(send).view(np.uint8), counts,
                             recv_counts, width * 8).view(np.float64).reshape(-1, width)
        if first is not None and got.shape[0]:
            local = got[:, :d].astype(np.int64) - first
            flat = np.ravel_multi_index(tuple(local[:, ::-1].T), tuple(shape[::-1]))
            _merge_ranges(flat.astype(np.int64), np.ascontiguousarray(got[:, d:]), lo_c, hi_c)
