"""Bucket neighbour search (bucket side >= search radius), two access patterns of the seed:

- **Direct**: particles are physically reordered by bucket with a counting sort; the
  seed's ``counter`` array gives bucket b the particles ``counter[b] .. counter[b+1]-1``,
  so neighbours are near in memory.
- **Indirect**: particles stay in place; a linked list (``first[b]``, ``next[i]``) threads
  the particles of each bucket (the seed's ``first_particle_in_bucket``/``particle_index``).

Both build the same compressed neighbour list (CSR: ``start[n+1]``, ``index[m]``, j != i,
|r_ij| < radius), which every operator kernel gathers over. The list radius may exceed re by
a skin so that one list serves the three passes of a step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from mps_core.jit import PAIR, PAIR_INLINE, PARALLEL, SERIAL


@dataclass
class BucketGrid:
    """Regular buckets of side ``side`` >= search radius covering a box, or a window of
    such a grid (:meth:`window`): bucket (i, j, k) has its lower corner at
    lo + (offset + (i, j, k)) side, so a window computes every coordinate as its whole grid
    does (the same floating-point operations: the same lists and keys) while its
    bucket-sized arrays cover only its own buckets."""

    lo: np.ndarray  # (d,) lower corner of the whole grid
    side: float
    shape: np.ndarray  # (3,) int64 buckets per axis (1 on the z axis in 2D)
    #: (3,) int64: the first bucket of this grid in the whole grid (zeros: the whole grid)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=np.int64))

    @classmethod
    def covering(cls, lo, hi, radius: float) -> BucketGrid:
        """Buckets of side ``radius`` (at least) covering [lo, hi] with one spare layer."""
        lo = np.asarray(lo, float)
        hi = np.asarray(hi, float)
        if radius <= 0.0:
            raise ValueError("bucket side must be positive")
        lo = lo - radius
        n = np.ones(3, dtype=np.int64)
        n[: lo.size] = np.maximum(1, np.ceil((hi + radius - lo) / radius).astype(np.int64))
        return cls(lo=lo, side=float(radius), shape=n)

    @property
    def count(self) -> int:
        return int(np.prod(self.shape))

    def window(self, first, last) -> BucketGrid:
        """The buckets ``first`` .. ``last`` (per axis, inclusive, in this grid's
        coordinates) as a grid of their own."""
        first = np.asarray(first, dtype=np.int64)
        last = np.asarray(last, dtype=np.int64)
        if np.any(first < 0) or np.any(last >= self.shape) or np.any(last < first):
            raise ValueError(f"window {first.tolist()} .. {last.tolist()} outside the "
                             f"grid of {self.shape.tolist()} buckets")
        return BucketGrid(lo=self.lo, side=self.side, shape=last - first + 1,
                          offset=np.asarray(self.offset, dtype=np.int64) + first)


@njit(**PARALLEL)
def _bucket_of_window(x, lo, side, shape, first, wshape, out, wout):
    """:func:`bucket_of` into ``out`` (unless it is empty) and the same buckets' ids in the
    window of ``wshape`` buckets from bucket ``first`` into ``wout`` (the window must hold
    them); returns the number of particles outside the grid."""
    grid_ids = out.size > 0
    n, d = x.shape
    outside = 0
    for i in prange(n):
        idx = 0
        widx = 0
        stride = 1
        wstride = 1
        off = 0
        for k in range(d):
            c = int(math.floor((x[i, k] - lo[k]) / side))
            if c < 0:
                c = 0
                off = 1
            elif c >= shape[k]:
                c = shape[k] - 1
                off = 1
            idx += c * stride
            widx += (c - first[k]) * wstride
            stride *= shape[k]
            wstride *= wshape[k]
        outside += off
        if grid_ids:
            out[i] = idx
        wout[i] = widx
    return outside


def bucket_of(x: np.ndarray, lo, side: float, shape, out: np.ndarray) -> int:
    """Bucket index of every particle into ``out``; returns the number outside the bucket
    grid (those get the nearest edge bucket): :func:`_bucket_of_window` over the whole
    grid, the one formula of a position's bucket."""
    shape = np.asarray(shape, dtype=np.int64)
    if x.shape[0] == 0:
        return 0
    return int(_bucket_of_window(np.ascontiguousarray(x, dtype=float),
                                 np.asarray(lo, dtype=float), float(side), shape,
                                 np.zeros(3, dtype=np.int64), shape,
                                 np.zeros(0, dtype=np.int64), out))


#: the ``rows`` argument of an unmasked call
_ALL_ROWS = np.ones(1, dtype=np.bool_)


@njit(**SERIAL)
def _bounds(x, low, high, rows, masked):
    """low[k], high[k] = the smallest and largest x[:, k] over ``rows`` (bool; all rows
    when not ``masked``); returns how many rows it took, -1 if a bound is not finite
    (numpy's reduction along the first axis of an (n, 3) array is strided: 15x slower)."""
    n, d = x.shape
    count = 0
    for i in range(n):
        if masked and not rows[i]:
            continue
        for k in range(d):
            if count == 0:
                low[k] = x[i, k]
                high[k] = x[i, k]
            else:
                low[k] = min(low[k], x[i, k])
                high[k] = max(high[k], x[i, k])
        count += 1
    for k in range(d):
        if count and not (math.isfinite(low[k]) and math.isfinite(high[k])):
            return -1
    return count


def bucket_window(grid: BucketGrid, x: np.ndarray, ids: np.ndarray | None = None,
                  grid_ids: bool = True) -> tuple[BucketGrid, np.ndarray | None,
                                                  np.ndarray, int]:
    """(the smallest window of ``grid`` (:meth:`BucketGrid.window`) holding the bucket of
    every position of ``x``, each position's bucket in ``grid`` (:func:`bucket_of`; None
    without ``grid_ids``), its id in the window (written into ``ids`` when given), the
    number of positions outside the grid): the bucket-sized arrays of a sort and a list
    build then cover the buckets of the particles (one rank's rows; a serial run's
    particles, whose default domain box is twice their extent on each axis), not the
    whole grid's. The window's corners are the buckets of the smallest and largest coordinate
    on each axis (the bucket of a coordinate never decreases with it). Window ids increase
    with the grid's ids (both number x fastest, then y, then z), so a sort by window id is
    the sort by bucket."""
    x = np.ascontiguousarray(x, dtype=float)
    n, d = x.shape
    shape = np.asarray(grid.shape, dtype=np.int64)
    first = np.zeros(3, dtype=np.int64)
    last = shape - 1  # the whole grid for no positions or a non-finite one
    low, high = np.empty(d), np.empty(d)
    if n and _bounds(x, low, high, _ALL_ROWS, False) > 0:
        corners = np.empty(2, dtype=np.int64)
        bucket_of(np.stack([low, high]), grid.lo, grid.side, shape, corners)
        first[:] = _decompose(corners[0], shape)
        last[:] = _decompose(corners[1], shape)
    window = grid.window(first, last)
    bucket = np.empty(n if grid_ids else 0, dtype=np.int64)
    if ids is None:
        ids = np.empty(n, dtype=np.int64)
    # every bucket lies in the window: a coordinate's bucket (the same kernel at the
    # corners) never decreases with it
    outside = _bucket_of_window(x, np.asarray(grid.lo, dtype=float), float(grid.side), shape,
                                first, np.asarray(window.shape, dtype=np.int64), bucket,
                                ids) if n else 0
    return window, bucket if grid_ids else None, ids, int(outside)


@njit(**SERIAL)
def counting_sort(bucket, nbuckets):
    """Stable counting sort by bucket: returns (order, counter) with ``counter[nbuckets+1]``
    (the seed's array) and ``order`` such that new particle k is old ``order[k]``."""
    n = bucket.size
    counter = np.zeros(nbuckets + 1, dtype=np.int64)
    for i in range(n):
        counter[bucket[i] + 1] += 1
    for b in range(nbuckets):
        counter[b + 1] += counter[b]
    order = np.empty(n, dtype=np.int64)  # intp: numpy's take would cast int32 rows
    # counter[b] serves as bucket b's fill position (no second grid-sized array) ...
    for i in range(n):
        b = bucket[i]
        order[counter[b]] = i
        counter[b] += 1
    # ... after which counter[b] is the end of bucket b: shift back to the starts
    for b in range(nbuckets, 0, -1):
        counter[b] = counter[b - 1]
    counter[0] = 0
    return order, counter


@njit(**SERIAL)
def linked_list(bucket, nbuckets):
    """Linked list of the particles of each bucket: (first[nbuckets], next[n]), -1 ends."""
    first = np.full(nbuckets, -1, dtype=np.int64)
    nxt = np.full(bucket.size, -1, dtype=np.int64)
    for i in range(bucket.size - 1, -1, -1):
        b = bucket[i]
        nxt[i] = first[b]
        first[b] = i
    return first, nxt


@njit(inline="always", **SERIAL)
def _decompose(b, shape):
    bx = b % shape[0]
    rest = b // shape[0]
    by = rest % shape[1]
    bz = rest // shape[1]
    return bx, by, bz


@njit(inline="always", **SERIAL)
def dist2_from(x, j, c0, c1, c2, d):
    """|x_j - c|² for a point c = (c0, c1, c2) (c2 unused in 2D; d = 2 or 3): the one
    pair-distance formula of the kernels. A scan that stores inside its pair loop passes
    x_i in registers, since numba cannot tell the compiler that the stores miss x, and
    x_i would be loaded again after every store (2.4x slower fill, measured)."""
    s = (x[j, 0] - c0) * (x[j, 0] - c0) + (x[j, 1] - c1) * (x[j, 1] - c1)
    if d == 3:
        s += (x[j, 2] - c2) * (x[j, 2] - c2)
    return s


@njit(inline="always", **SERIAL)
def dist2(x, i, j, d):
    """Squared distance |x_j - x_i|² (:func:`dist2_from` at x_i)."""
    return dist2_from(x, j, x[i, 0], x[i, 1], x[i, 2] if d == 3 else 0.0, d)


_BLOCK = 64  #: particles per scratch buffer of the fill pass
_SCRATCH = 1024  #: initial scratch size (candidates of one particle; grows if needed)
_FLAGS_MIN = 64  #: smallest hit-flag buffer of the branch-free fill


#: x slabs per bucket side in the within-bucket order of :func:`bucket_order`
SLABS = 4


@njit(inline="always", **SERIAL)
def x_key(v, lo, per_slab, koff, nkeys):
    """Order key along x: the x slab of width side/SLABS, floor((v - lo) SLABS / side)
    (``per_slab`` = SLABS / side) less ``koff`` (a window's offset[0] SLABS), clamped to
    the grid's ``nkeys`` = nx SLABS slabs; non-decreasing in v, and key // SLABS is the
    bucket column of :func:`bucket_of` (up to the rounding of a product against a
    quotient, which :func:`slab_counter` absorbs)."""
    return min(max(int(math.floor((v - lo) * per_slab)) - koff, 0), nkeys - 1)


@njit(**PARALLEL)
def x_keys(x, lo, per_slab, koff, nkeys, out):
    """out[i] = :func:`x_key` of particle i."""
    for i in prange(x.shape[0]):
        out[i] = x_key(x[i, 0], lo, per_slab, koff, nkeys)


def grid_keys(x: np.ndarray, grid: BucketGrid, out: np.ndarray) -> None:
    """:func:`x_keys` on the grid's slabs."""
    x_keys(x, float(grid.lo[0]), SLABS / float(grid.side), int(grid.offset[0]) * SLABS,
           int(grid.shape[0]) * SLABS, out)


#: bits of the gid in :func:`order_keys` (gids from 0 to 2^40 - 1)
GID_BITS = 40


@njit(**PARALLEL)
def _order_keys(x, gid, lo, per_slab, koff, nkeys, out):
    """out[i] = x_key(x_i) 2^GID_BITS + gid_i; returns the number of gids out of range."""
    bad = 0
    for i in prange(x.shape[0]):
        g = gid[i]
        bad += (g < 0) | (g >> GID_BITS != 0)
        out[i] = (np.int64(x_key(x[i, 0], lo, per_slab, koff, nkeys)) << GID_BITS) | g
    return bad


def order_keys(x: np.ndarray, gid: np.ndarray, grid: BucketGrid) -> np.ndarray:
    """The within-bucket order of the particles as one int64 per particle: (x slab of
    :func:`x_key`, gid). Sorting each bucket by it (:func:`bucket_order`) gives the order
    the trimmed scan needs (slabs ascending) and fixes the order inside a slab by gid, so
    the order, and with it every neighbour list's order and every sum's rounding, is a
    function of the positions and gids alone: the same on one rank and on many, and after
    a restart."""
    out = np.empty(x.shape[0], dtype=np.int64)
    if x.shape[0]:
        bad = _order_keys(x, np.asarray(gid, dtype=np.int64), float(grid.lo[0]),
                          SLABS / float(grid.side), int(grid.offset[0]) * SLABS,
                          int(grid.shape[0]) * SLABS, out)
        if bad:
            raise ValueError(f"{bad} particle gids outside 0 .. 2^{GID_BITS} - 1")
    return out


@njit(**SERIAL)
def _slab_counts(bucket, keys, nx, out):
    """out[b SLABS + q + 1] += 1 for every particle in slab q of bucket b."""
    for i in range(bucket.shape[0]):
        b = bucket[i]
        # the slab within the bucket; clamped as the sort placed it should the key's column
        # ever differ from the bucket's by rounding (the same floor formula gives both)
        q = min(max(keys[i] - (b % nx) * SLABS, 0), SLABS - 1)
        out[b * SLABS + q + 1] += 1


def slab_counter(bucket: np.ndarray, keys: np.ndarray, grid: BucketGrid) -> np.ndarray:
    """The seed's ``counter`` at slab resolution: ``slabs[b SLABS + q]`` is the first row of
    slab q of bucket b in the :func:`bucket_order` order (``nbuckets SLABS + 1`` entries).
    Along a (y, z) row of buckets the slabs are numbered consecutively, slab id = row
    SLABS + :func:`x_key`, so any x range of a row is one contiguous run of particles."""
    # int32 rows, as the list's (half the memory of the grid-sized array)
    out = np.zeros(grid.count * SLABS + 1, dtype=np.int32)
    _slab_counts(bucket, keys, int(grid.shape[0]), out)
    np.cumsum(out, out=out)
    return out


#: the runs are trimmed when 3 x the mean occupancy of the non-empty buckets (a run's
#: mean length) reaches this (see build_direct)
TRIM_MIN_RUN = 30


@njit(**SERIAL)
def mean_occupancy(counter) -> float:
    """Particles per non-empty bucket of a counting sort's ``counter``."""
    filled = 0
    for b in range(counter.size - 1):
        filled += counter[b + 1] > counter[b]
    return (counter[counter.size - 1] - counter[0]) / max(filled, 1)


@njit(inline="always", **SERIAL)
def _slab_gap(v, lo, side, c):
    """Distance from coordinate v to the slab [lo + c side, lo + (c + 1) side]."""
    low = lo + c * side
    return max(low - v, 0.0, v - low - side)


@njit(**PAIR_INLINE)
def _scan_row(x, i, bucket, counter, shape, off, lo, side, radius2, trim, slabs, fill,
              branchless, scratch, flags, d):
    """Neighbours of bucket-sorted particle i: their number and, with ``fill``, their rows
    in ``scratch[:m]`` (grown when needed; returned with the count).

    Buckets are numbered x-fastest, so the three buckets bx-1..bx+1 of a (y, z) row hold
    one contiguous run of particles ``counter[b(bx-1)] .. counter[b(bx+1) + 1]``: 3^(d-1)
    runs per particle. With ``trim`` (particles ordered by :func:`x_key`, the x slab of
    width side/SLABS, within each bucket (:func:`bucket_order`), and ``slabs`` from
    :func:`slab_counter`) a run is cut, by two lookups, to the slabs that meet
    |x_j - x_i| <= h, the half chord of the search sphere over the row's (y, z) slab,
    h² = R² - gap_y² - gap_z²: a row the sphere misses is skipped, and about 40 % of the
    candidates go (re = 2.1 l0). The count is branch-free. The fill stores the hits behind
    a branch, or with ``branchless`` writes the run's hit flags into ``flags`` (sized by
    :func:`longest_run`; a longer run goes in pieces), then stores every candidate and
    advances past the hits (the same list; see :class:`FillChoice` for which is faster
    where). ``shape`` and ``off``: the grid's (a window's buckets and its first bucket in
    the whole grid, which the slab geometry is computed in)."""
    rz = 1 if d == 3 else 0
    per_slab = SLABS / side
    nkeys = shape[0] * SLABS
    koff = off[0] * SLABS
    bx, by, bz = _decompose(bucket[i], shape)
    lo_x = max(bx - 1, 0)
    hi_x = min(bx + 1, shape[0] - 1)
    m = 0
    c0 = x[i, 0]
    c1 = x[i, 1]
    c2 = x[i, 2] if d == 3 else 0.0
    for cz in range(max(bz - rz, 0), min(bz + rz, shape[2] - 1) + 1):
        gz = _slab_gap(c2, lo[2], side, cz + off[2]) if d == 3 else 0.0
        for cy in range(max(by - 1, 0), min(by + 1, shape[1] - 1) + 1):
            row = shape[0] * (cy + shape[1] * cz)
            if trim:
                gy = _slab_gap(c1, lo[1], side, cy + off[1])
                h2 = radius2 - gy * gy - gz * gz
                if h2 <= 0.0:
                    continue
                h = math.sqrt(h2)
                k0 = x_key(c0 - h, lo[0], per_slab, koff, nkeys)
                k1 = x_key(c0 + h, lo[0], per_slab, koff, nkeys)
                a = slabs[row * SLABS + k0]
                e = slabs[row * SLABS + k1 + 1]
            else:
                a = counter[row + lo_x]
                e = counter[row + hi_x + 1]
            if fill:
                if m + e - a > scratch.size:
                    grown = np.empty(2 * (m + e - a), dtype=np.int32)
                    grown[:m] = scratch[:m]
                    scratch = grown
                if branchless:  # two loops: the flags' one runs without stores to wait on
                    for a0 in range(a, e, flags.size):  # (one piece but for a stray key)
                        e0 = min(e, a0 + flags.size)
                        for j in range(a0, e0):
                            flags[j - a0] = (dist2_from(x, j, c0, c1, c2, d) < radius2) \
                                & (j != i)
                        for j in range(a0, e0):
                            scratch[m] = j
                            m += flags[j - a0]
                else:
                    for j in range(a, e):
                        if (dist2_from(x, j, c0, c1, c2, d) < radius2) & (j != i):
                            scratch[m] = j
                            m += 1
            else:
                hits = 0
                for j in range(a, e):
                    hits += (dist2_from(x, j, c0, c1, c2, d) < radius2) & (j != i)
                m += hits
    return m, scratch


@njit(**PAIR)
def _scan_direct(x, bucket, counter, shape, off, lo, side, radius2, trim, slabs, rows,
                 branchless, run, start, index, fill, dims):
    """Count (fill=False: ``start[i + 1]``) or write (fill=True: at ``start[i]``) the
    neighbours of bucket-sorted particles (:func:`_scan_row`), in blocks of particles
    that share a scratch buffer. ``rows`` (empty: every row) masks the rows to list; the
    others stay empty; ``run``: :func:`longest_run`."""
    d = len(dims)
    n = x.shape[0]
    nblocks = (n + _BLOCK - 1) // _BLOCK
    for blk in prange(nblocks):
        scratch = np.empty(_SCRATCH if fill else 0, dtype=np.int32)
        flags = np.empty(max(run, _FLAGS_MIN) if fill and branchless else 0, dtype=np.uint8)
        for i in range(blk * _BLOCK, min(n, (blk + 1) * _BLOCK)):
            if rows.size and not rows[i]:
                continue  # start[i + 1] stays 0
            m, scratch = _scan_row(x, i, bucket, counter, shape, off, lo, side, radius2,
                                   trim, slabs, fill, branchless, scratch, flags, d)
            if fill:
                s0 = start[i]
                for q in range(m):
                    index[s0 + q] = scratch[q]
            else:
                start[i + 1] = m


@njit(**PAIR)
def _scan_chunk(x, bucket, counter, shape, off, lo, side, radius2, trim, slabs, rows,
                branchless, run, i0, i1, cap, buf, counts, dims):
    """One pass over the rows i0 .. i1 - 1: the neighbours of row i in
    ``buf[(i - i0) cap:]`` (the first ``cap`` of them) and their number in
    ``counts[i - i0]`` (a count above ``cap``: the row is written later, at its place)."""
    d = len(dims)
    nblocks = (i1 - i0 + _BLOCK - 1) // _BLOCK
    for blk in prange(nblocks):
        scratch = np.empty(_SCRATCH, dtype=np.int32)
        flags = np.empty(max(run, _FLAGS_MIN) if branchless else 0, dtype=np.uint8)
        for i in range(i0 + blk * _BLOCK, min(i1, i0 + (blk + 1) * _BLOCK)):
            if rows.size and not rows[i]:
                counts[i - i0] = 0
                continue
            m, scratch = _scan_row(x, i, bucket, counter, shape, off, lo, side, radius2,
                                   trim, slabs, True, branchless, scratch, flags, d)
            counts[i - i0] = m
            base = (i - i0) * cap
            for q in range(min(m, cap)):
                buf[base + q] = scratch[q]


def longest_run(counter: np.ndarray) -> int:
    """The candidates of the longest run of :func:`_scan_row` but for rounding: three
    buckets along x, each no fuller than the fullest bucket of ``counter`` (a key
    rounded across a bucket edge can add a slab)."""
    return 3 * int(_longest_row(counter)) if counter.size > 1 else 0


@njit(**SERIAL)
def _chunk_starts(counts, i0, i1, start):
    """start[i + 1] = start[i] + counts[i - i0] over the chunk; returns its end."""
    for i in range(i0, i1):
        start[i + 1] = start[i] + counts[i - i0]
    return start[i1]


@njit(**PARALLEL)
def _place_chunk(buf, counts, cap, i0, i1, start, index):
    """Copy the chunk's rows from ``buf`` to their place in ``index`` (rows longer than
    ``cap`` are left for :func:`_scan_direct`)."""
    for i in prange(i0, i1):
        m = counts[i - i0]
        if m <= cap:
            base = (i - i0) * cap
            s0 = start[i]
            for q in range(m):
                index[s0 + q] = buf[base + q]


@njit(inline="always", **SERIAL)
def _stencil_bucket(bx, by, bz, k, shape, rz):
    """Bucket k of the 3^d stencil around (bx, by, bz), x fastest (the order of the
    scans), or -1 outside the grid; k < 9 (2D) or 27 (3D)."""
    cx = bx + k % 3 - 1
    cy = by + (k // 3) % 3 - 1
    cz = bz + k // 9 - rz
    if cx < 0 or cx >= shape[0] or cy < 0 or cy >= shape[1] or cz < 0 or cz >= shape[2]:
        return -1
    return cx + shape[0] * (cy + shape[1] * cz)


@njit(inline="always", **SERIAL)
def _closer(x, kind, i, j, target_kind, d, best):
    """|r_ij|² if j (not i) is of ``target_kind`` and nearer than ``best``, else best."""
    if kind[j] == target_kind and j != i:
        r2 = dist2(x, i, j, d)
        if r2 < best:
            return r2
    return best


@njit(**PARALLEL)
def _nearest_scan(x, kind, bucket, counter, first, nxt, shape, radius2, source_kind,
                  target_kind, out):
    """out[i] = the nearest particle of kind ``target_kind`` within the radius of every
    particle of kind ``source_kind`` (-1: none, and for the other particles), over the
    3^d stencil in the order of the list scans (the first of equal distances: what
    :func:`mps_core.schemes.kernels.nearest_of_kind` finds in the list). A bucket's
    particles are the run ``counter[c] .. counter[c + 1]`` of bucket-sorted particles, or
    (``counter`` empty) the linked list ``first``/``nxt`` of particles in any order."""
    n, d = x.shape
    rz = 1 if d == 3 else 0
    linked = counter.size == 0
    for i in prange(n):
        out[i] = -1
        if kind[i] != source_kind:
            continue
        bx, by, bz = _decompose(bucket[i], shape)
        best = radius2
        for k in range(9 * (2 * rz + 1)):
            c = _stencil_bucket(bx, by, bz, k, shape, rz)
            if c < 0:
                continue
            if linked:
                j = first[c]
                while j >= 0:
                    r2 = _closer(x, kind, i, j, target_kind, d, best)
                    if r2 < best:
                        best = r2
                        out[i] = j
                    j = nxt[j]
            else:
                for j in range(counter[c], counter[c + 1]):
                    r2 = _closer(x, kind, i, j, target_kind, d, best)
                    if r2 < best:
                        best = r2
                        out[i] = j


def nearest_of_kind_indirect(x: np.ndarray, kind: np.ndarray, grid: BucketGrid,
                             bucket: np.ndarray, radius: float, source_kind: int,
                             target_kind: int) -> np.ndarray:
    """:func:`nearest_of_kind_direct` for particles in any order (the linked list)."""
    first, nxt = linked_list(bucket, grid.count)
    out = np.empty(x.shape[0], dtype=np.int32)
    _nearest_scan(x, kind, bucket, np.zeros(0, dtype=np.int64), first, nxt, grid.shape,
                  radius * radius, source_kind, target_kind, out)
    return out


def nearest_of_kind_direct(x: np.ndarray, kind: np.ndarray, grid: BucketGrid,
                           bucket: np.ndarray, counter: np.ndarray, radius: float,
                           source_kind: int, target_kind: int) -> np.ndarray:
    """The nearest ``target_kind`` particle within ``radius`` of every ``source_kind``
    particle of bucket-sorted particles (int32 rows, -1 for none): the dummies' wall
    particles without the dummies' rows in the list."""
    out = np.empty(x.shape[0], dtype=np.int32)
    none = np.zeros(0, dtype=np.int64)
    _nearest_scan(x, kind, bucket, counter, none, none, grid.shape, radius * radius,
                  source_kind, target_kind, out)
    return out


@njit(**PARALLEL)
def sort_within_buckets(key, order, counter):
    """Sort each bucket's slice ``order[counter[b]:counter[b+1]]`` by ``key[order]``
    (insertion sort, stable; buckets hold tens of particles)."""
    nb = counter.size - 1
    for b in prange(nb):
        a = counter[b]
        e = counter[b + 1]
        for q in range(a + 1, e):
            item = order[q]
            k = key[item]
            r = q - 1
            while r >= a and key[order[r]] > k:
                order[r + 1] = order[r]
                r -= 1
            order[r + 1] = item


def bucket_order(x: np.ndarray, bucket: np.ndarray, grid: BucketGrid, gid: np.ndarray,
                 key_grid: BucketGrid | None = None):
    """(order, counter): the counting sort by bucket, then each bucket by (x slab of width
    side/SLABS, gid) (:func:`order_keys`), the order in which :func:`build_direct` can trim
    its runs (``trim=True``) and the one the distributed driver gives its rows on any
    number of ranks. Slabs, not x itself: an exact x sort scrambles y and z and with them
    the memory locality of the lattice (it cost 28 % of the E-MPS step on 1.3 M
    particles); inside a slab of a bucket (a few particles) the gid decides. ``key_grid``:
    the whole grid of ``grid``, a window (:func:`bucket_window`), whose slabs give the keys,
    so that the order does not depend on the window (default ``grid``)."""
    order, counter = counting_sort(bucket, grid.count)
    sort_within_buckets(order_keys(x, gid, grid if key_grid is None else key_grid), order,
                        counter)
    return order, counter


@njit(**SERIAL)
def remap_rows(order, rows, out):
    """out[k] = the new row of particle ``rows[order[k]]`` after the reordering ``order``
    (new particle k is old ``order[k]``; -1 stays -1): an array of row numbers carried
    through a reordering."""
    n = order.size
    new_row = np.empty(n, dtype=np.int32)
    for k in range(n):
        new_row[order[k]] = k
    for k in range(n):
        r = rows[order[k]]
        out[k] = new_row[r] if r >= 0 else -1


@njit(**SERIAL)
def sorted_buckets(counter, out):
    """out[counter[b]:counter[b + 1]] = b: the bucket of every row after the counting sort
    (what ``bucket[order]`` gives, written into an array that is free again)."""
    for b in range(counter.size - 1):
        for q in range(counter[b], counter[b + 1]):
            out[q] = b


@njit(**PARALLEL)
def _scan_indirect(x, bucket, first, nxt, shape, radius2, rows, start, index, fill):
    """As :func:`_scan_direct`, walking the linked list of each bucket."""
    n, d = x.shape
    rz = 1 if d == 3 else 0
    for i in prange(n):
        if rows.size and not rows[i]:
            continue  # start[i + 1] stays 0
        bx, by, bz = _decompose(bucket[i], shape)
        m = start[i] if fill else 0
        c0 = x[i, 0]
        c1 = x[i, 1]
        c2 = x[i, 2] if d == 3 else 0.0
        for k in range(9 * (2 * rz + 1)):
            c = _stencil_bucket(bx, by, bz, k, shape, rz)
            if c < 0:
                continue
            j = first[c]
            while j >= 0:
                if j != i and dist2_from(x, j, c0, c1, c2, d) < radius2:
                    if fill:
                        index[m] = j
                    m += 1
                j = nxt[j]
        if not fill:
            start[i + 1] = m


@dataclass
class NeighbourList:
    """CSR neighbour list: neighbours of i are ``index[start[i]:start[i+1]]``."""

    start: np.ndarray
    index: np.ndarray
    radius: float
    storage: np.ndarray | None = None  #: the array ``index`` is a view of (reusable)
    max_row: int = -1  #: entries of the longest row (-1: found from ``start``)

    def __post_init__(self) -> None:
        if self.storage is None:
            base = self.index.base
            whole = (isinstance(base, np.ndarray) and base.ndim == 1
                     and base.dtype == self.index.dtype)
            self.storage = base if whole else self.index
        if self.max_row < 0:
            self.max_row = int(_longest_row(self.start)) if self.start.size > 1 else 0

    @property
    def pairs(self) -> int:
        return int(self.start[-1])


@njit(**SERIAL)
def _longest_row(start):
    top = 0
    for i in range(start.size - 1):
        top = max(top, start[i + 1] - start[i])
    return top


class FillChoice:
    """Which fill loop the list builds use. Storing the hits behind a branch is faster
    where the rows' hit patterns repeat from particle to particle, as on a lattice, and
    the branch predictor learns them: 1,103-1,216 against 1,541-1,788 ns per particle for
    the branch-free fill, a whole build at the collapse start of the 1.3 M dam break. In a
    developed flow the patterns are random and the branch mispredicts: 1,905-2,139 against
    1,561-1,884 at t = 0.25 s of the same run (one thread, medians of 9 builds in one
    process, session 15). Both give the same list. A
    build uses the loop that was faster per row at its last timing, and the other again
    every ``RETRY`` builds, so the choice follows the flow (results do not depend
    on it). Only one-pass builds are timed (:func:`build_direct` with a list to reuse: a
    run's rebuilds); a first build or a restart's counts and fills twice. ``fixed``
    (True: branch-free, False: the branch) takes that loop every time, still timed (for
    benchmarks and tests)."""

    #: every RETRY-th build times the other loop again
    RETRY = 8

    def __init__(self, fixed: bool | None = None) -> None:
        self.seconds_per_row: dict[bool, float | None] = {False: None, True: None}
        self.builds = 0
        self.fixed = fixed

    def pick(self) -> bool:
        """True: the branch-free fill for the next build."""
        self.builds += 1
        if self.fixed is not None:
            return bool(self.fixed)
        if self.seconds_per_row[False] is None:
            return False
        if self.seconds_per_row[True] is None:
            return True
        faster = self.seconds_per_row[True] < self.seconds_per_row[False]
        return (not faster) if self.builds % self.RETRY == 0 else faster

    def record(self, branchless: bool, seconds: float, rows: int) -> None:
        """The build with that loop took ``seconds`` for ``rows`` rows."""
        if rows > 0:
            self.seconds_per_row[bool(branchless)] = seconds / rows


#: entries of the one-pass build's chunk buffer (4 MiB of int32: it stays in cache)
CHUNK_ENTRIES = 1 << 20
#: row capacity of that buffer above the longest row of the last list
ROW_MARGIN = 16


def build_direct(x: np.ndarray, grid: BucketGrid, radius: float,
                 bucket: np.ndarray, counter: np.ndarray, trim: bool = False,
                 reuse: NeighbourList | None = None,
                 rows: np.ndarray | None = None,
                 fill: FillChoice | None = None) -> NeighbourList:
    """Neighbour list of bucket-sorted particles (``counter`` from :func:`counting_sort`;
    ``trim=True`` when the particles are also sorted by x within each bucket, as
    :func:`bucket_order` sorts them: the same list, from fewer candidates). ``reuse``: a
    list no longer needed whose arrays are written over when large enough (no fresh pages
    to fault in, no freed block left in the heap); its longest row also sizes the one-pass
    build (:func:`_build_one_pass`). ``rows`` (boolean, optional): list only these rows,
    the others are empty (a rank's owned rows among its ghosts). ``fill``: the
    :class:`FillChoice` that picks the fill loop and is told the scan's time (default:
    the branch)."""
    n = x.shape[0]
    rows = _row_mask(rows, n)
    branchless = fill.pick() if fill is not None else False
    t0 = time.perf_counter()
    nl = _build_direct(x, grid, radius, bucket, counter, trim, reuse, rows, branchless)
    if fill is not None and _one_pass(reuse, n):  # a count and a fill take about twice
        fill.record(branchless, time.perf_counter() - t0, n)  # as long: not compared
    return nl


def _one_pass(reuse: NeighbourList | None, n: int) -> bool:
    """Whether a build over n particles that reuses ``reuse`` scans once."""
    return reuse is not None and reuse.max_row > 0 and n > 0


def _build_direct(x, grid, radius, bucket, counter, trim, reuse, rows, branchless):
    n = x.shape[0]
    if reuse is not None and reuse.start.size == n + 1:
        start = reuse.start
        start[:] = 0
    else:
        start = np.zeros(n + 1, dtype=np.int64)
    d = (0,) * x.shape[1]
    lo = np.zeros(3)
    lo[: x.shape[1]] = grid.lo
    # trimmed only where the runs are long enough to pay for the chord and the slab
    # counter: buckets of side 2.1 l0 (8.4 particles per filled bucket, a list without a
    # skin) are scanned whole, 40 ns per particle slower and 40 B per particle lighter;
    # with a skin of 0.1 re (11.6) the trim is 1.2x faster (dam break, 593 k particles);
    # at re = 4.1 l0, 1.5x
    trim = bool(trim) and n > 0 and 3 * mean_occupancy(counter) >= TRIM_MIN_RUN
    slabs = np.zeros(0, dtype=np.int32)
    if trim:  # the slab of every particle, once, and the first row of every slab
        keys = np.empty(n, dtype=np.int64)
        grid_keys(x, grid, keys)
        slabs = slab_counter(bucket, keys, grid)
        del keys
    off = np.asarray(grid.offset, dtype=np.int64)
    args = (x, bucket, counter, grid.shape, off, lo, float(grid.side), radius * radius,
            trim, slabs, rows, bool(branchless), longest_run(counter))
    if _one_pass(reuse, n):
        return _build_one_pass(args, n, start, reuse, radius, d)
    _scan_direct(*args, start, np.zeros(0, dtype=np.int32), False, d)
    np.cumsum(start, out=start)
    total = int(start[-1])
    if reuse is not None and reuse.storage.size >= total:
        storage = reuse.storage
    else:
        storage = np.empty(total + total // 16, dtype=np.int32)  # room to grow
    index = storage[:total]
    _scan_direct(*args, start, index, True, d)
    return NeighbourList(start=start, index=index, radius=radius, storage=storage)


def _build_one_pass(args, n, start, reuse, radius, d) -> NeighbourList:
    """The list in one scan instead of a count and a fill: chunks of rows are scanned into
    a cache-sized buffer with ``cap`` = the last list's longest row + ``ROW_MARGIN``
    entries per row, then placed (the chunk's starts follow from its counts); a longer
    row is rescanned at its place at the end. The same list as the two scans, entry for
    entry, at about half the scanning."""
    cap = int(reuse.max_row) + ROW_MARGIN
    chunk = max(_BLOCK, CHUNK_ENTRIES // cap)
    buf = np.empty(chunk * cap, dtype=np.int32)
    counts = np.empty(chunk, dtype=np.int64)
    storage = reuse.storage
    longest, long_rows = 0, []
    start[0] = 0
    for i0 in range(0, n, chunk):
        i1 = min(n, i0 + chunk)
        _scan_chunk(*args, i0, i1, cap, buf, counts, d)
        end = int(_chunk_starts(counts, i0, i1, start))
        if end > storage.size:  # grow, keeping the rows placed so far
            grown = np.empty(end + end // 8 + 1024, dtype=np.int32)
            grown[:start[i0]] = storage[:start[i0]]
            storage = grown
        _place_chunk(buf, counts, cap, i0, i1, start, storage)
        top = int(counts[:i1 - i0].max())
        longest = max(longest, top)
        if top > cap:
            long_rows.append(i0 + np.flatnonzero(counts[:i1 - i0] > cap))
    del buf
    total = int(start[n])
    if long_rows:
        mask = np.zeros(n, dtype=np.bool_)
        mask[np.concatenate(long_rows)] = True
        _scan_direct(*args[:-3], mask, *args[-2:], start, storage, True, d)
    return NeighbourList(start=start, index=storage[:total], radius=radius, storage=storage,
                         max_row=longest)


def _row_mask(rows: np.ndarray | None, n: int) -> np.ndarray:
    """The rows argument of the scans: empty (every row) or a boolean mask of n rows."""
    if rows is None:
        return np.zeros(0, dtype=np.bool_)
    rows = np.ascontiguousarray(rows, dtype=np.bool_)
    if rows.shape != (n,):
        raise ValueError(f"rows mask of shape {rows.shape} for {n} particles")
    return rows


def build_indirect(x: np.ndarray, grid: BucketGrid, radius: float,
                   bucket: np.ndarray, rows: np.ndarray | None = None) -> NeighbourList:
    """Neighbour list through the per-bucket linked list (particles stay in place);
    ``rows`` as in :func:`build_direct`."""
    n = x.shape[0]
    rows = _row_mask(rows, n)
    first, nxt = linked_list(bucket, grid.count)
    start = np.zeros(n + 1, dtype=np.int64)
    dummy = np.zeros(0, dtype=np.int32)
    _scan_indirect(x, bucket, first, nxt, grid.shape, radius * radius, rows, start, dummy,
                   False)
    np.cumsum(start, out=start)
    index = np.empty(int(start[-1]), dtype=np.int32)
    _scan_indirect(x, bucket, first, nxt, grid.shape, radius * radius, rows, start, index,
                   True)
    return NeighbourList(start=start, index=index, radius=radius)


class NeighbourSearch:
    """Bucket search over a fixed box; ``mode`` is 'direct' (reorder) or 'indirect'."""

    def __init__(self, lo, hi, radius: float, mode: str = "direct") -> None:
        if mode not in ("direct", "indirect"):
            raise ValueError(f"neighbour mode must be 'direct' or 'indirect', got {mode!r}")
        self.grid = BucketGrid.covering(lo, hi, radius)
        if self.grid.count >= 2**31:
            raise ValueError(f"a bucket grid of {self.grid.count} buckets "
                             f"({self.grid.shape.tolist()}): set a smaller domain box")
        self.radius = float(radius)
        self.mode = mode
        self.bucket = np.zeros(0, dtype=np.int64)
        self.counter = np.zeros(0, dtype=np.int64)
        #: the buckets ``bucket`` and ``counter`` refer to: in 'direct' mode the window of
        #: :attr:`grid` that holds the particles at the last update, else the grid
        self.window = self.grid
        self.outside = 0
        self._spare: NeighbourList | None = None  # the last list, rewritten by the next
        self.carried: np.ndarray | None = None  #: the ``carry`` array of the last update
        self.fill = FillChoice()  #: the fill loop of the direct builds

    def nearest(self, particles, source_kind: int, target_kind: int) -> np.ndarray:
        """The nearest ``target_kind`` particle in the list radius of every
        ``source_kind`` particle, on the buckets of the last update (int32 rows, -1)."""
        if self.mode == "direct":
            return nearest_of_kind_direct(particles.x, particles.kind, self.window,
                                          self.bucket, self.counter, self.radius,
                                          source_kind, target_kind)
        return nearest_of_kind_indirect(particles.x, particles.kind, self.grid, self.bucket,
                                        self.radius, source_kind, target_kind)

    def release(self, nl: NeighbourList) -> None:
        """Hand back a list that nothing reads any more: the next build writes over it."""
        self._spare = nl

    def update(self, particles, skip_kind: int | None = None,
               at: str | None = None, carry: np.ndarray | None = None) -> NeighbourList:
        """Bucket the particles (reordering them in 'direct' mode) and build the list;
        the rows of particles of ``skip_kind`` stay empty (the dummies: no kernel reads
        their rows; their walls come from :meth:`nearest`). ``at``: the ``extra`` array
        of positions to bucket and list at instead of ``x`` (a restart rebuilds the list
        of the last build at the stored build positions). ``carry``: an int32 array of
        row numbers per particle (-1: none) that must follow the reordering, e.g. the
        dummies' wall particles; afterwards :attr:`carried` holds it in the new order,
        pointing at the new rows."""
        self.carried = None
        x = particles.x if at is None else particles.extra[at]
        n = x.shape[0]
        # the last update's bucket array is written over: one n-sized bucket array in all
        # (int32: a bucket grid of 2^31 buckets would not fit one rank's memory anyway)
        bucket = self.bucket if self.bucket.shape == (n,) else np.empty(n, dtype=np.int32)
        self.bucket = bucket
        if self.mode == "direct":
            # the buckets of the window that holds the particles: the counters, the slab
            # counter and the scans' lookups cover it, not the whole domain box
            self.counter = None  # the last one goes before the new one (window-sized)
            self.window, _, _, self.outside = bucket_window(self.grid, x, ids=bucket,
                                                            grid_ids=False)
            order, counter = bucket_order(x, bucket, self.window, particles.gid,
                                          key_grid=self.grid)
            particles.permute(order)
            if carry is not None:
                self.carried = np.empty(n, dtype=np.int32)
                remap_rows(order, carry, self.carried)
            del order
            x = particles.x if at is None else particles.extra[at]  # the permuted array
            sorted_buckets(counter, bucket)
            # a particle outside the grid sits in an edge bucket that does not contain it:
            # the slab geometry of the trim would not hold, so every run is scanned whole
            spare, self._spare = self._spare, None
            self.counter = counter
            rows = None if skip_kind is None else particles.kind != skip_kind  # new order
            return build_direct(x, self.window, self.radius, self.bucket, counter,
                                trim=self.outside == 0, reuse=spare, rows=rows,
                                fill=self.fill)
        self.window = self.grid
        self.outside = int(bucket_of(x, self.grid.lo, self.grid.side, self.grid.shape, bucket))
        rows = None if skip_kind is None else particles.kind != skip_kind
        self.carried = carry  # no reordering
        return build_indirect(x, self.grid, self.radius, bucket, rows=rows)
