"""Which rank owns a bucket, without a global array where the partition allows it.

A decomposition needs three things of its partition: the owner of given buckets (a
particle's destination, a halo bucket's source), the list of one rank's buckets (its halo
tables), and whether two partitions are the same. :class:`CutTree` answers them from the
``nranks - 1`` cuts of recursive coordinate bisection: ``O(nranks)`` numbers on every rank
instead of ``owner[nbuckets]`` (int32: 8 GB at the seed's 20 billion particles at 2.1 l0,
where a node has 32 GB). :func:`rcb_tree` builds it from the particles each rank holds,
by histograms of their weights reduced over ranks (``O(log2 nranks)`` rounds of
``Allreduce``, each of a few grid lengths per cut), and it gives the owner array of
:func:`~mps_core.parallel.partition.partition_rcb` for the same bucket weights (which is
this function on one rank with one item per bucket). :class:`SplitCurve` holds a
space-filling-curve partition as its ``nranks - 1`` split keys (:func:`sfc_splits`: a
bisection over the keys with the partial sums reduced over ranks; a rank's buckets from
the curve's cubes of its key range), the owner array of
:func:`~mps_core.parallel.partition.partition_sfc`. :class:`DenseOwner` wraps an owner
array (METIS, a partition set by hand).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL, SERIAL
from mps_core.parallel.comm import allreduce, get_comm
from mps_core.parallel.partition import (
    SECONDARY_SLACK,
    _shares,
    bucket_xyz,
    curve_bits,
    grid_shape,
    hilbert_coords,
    hilbert_index,
    morton_coords,
    morton_index,
)

_BIG = np.iinfo(np.int64).max // 4


def _box_buckets(lo: np.ndarray, hi: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """The buckets of the box ``[lo, hi)``, ascending."""
    if np.any(hi <= lo):
        return np.zeros(0, dtype=np.int64)
    x = np.arange(lo[0], hi[0], dtype=np.int64)
    y = np.arange(lo[1], hi[1], dtype=np.int64)
    z = np.arange(lo[2], hi[2], dtype=np.int64)
    nx, ny = int(shape[0]), int(shape[1])
    return ((z[:, None, None] * ny + y[None, :, None]) * nx + x[None, None, :]).reshape(-1)


def _in_mask(owner, buckets: np.ndarray, rank: int) -> np.ndarray:
    """Whether each of ``buckets`` is flagged in ``owner.local_mask(rank)``."""
    b = np.asarray(buckets, dtype=np.int64).reshape(-1)
    mask, lo, ext = owner.local_mask(int(rank), owner.shape)
    d = bucket_xyz(b, owner.shape) - lo[:, None]
    out = np.all((d >= 0) & (d < ext[:, None]), axis=0)
    idx = np.flatnonzero(out)
    out[idx] = mask[(d[2, idx] * ext[1] + d[1, idx]) * ext[0] + d[0, idx]]
    return out


@dataclass(eq=False)
class DenseOwner:
    """An owner array ``owner[nbuckets]``, the same on every rank."""

    owner: np.ndarray
    _mine: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.owner = np.ascontiguousarray(self.owner, dtype=np.int32).reshape(-1)

    @property
    def nbuckets(self) -> int:
        return int(self.owner.size)

    def owner_of(self, buckets: np.ndarray, rank: int | None = None) -> np.ndarray:
        """Rank of each of ``buckets`` (``rank``: unused, as :meth:`CutTree.owner_of`)."""
        return self.owner[np.asarray(buckets, dtype=np.int64)]

    def owned_buckets(self, rank: int) -> np.ndarray:
        """The buckets of ``rank``, ascending (kept: the map does not change)."""
        if rank not in self._mine:
            self._mine[rank] = np.flatnonzero(self.owner == rank)
        return self._mine[rank]

    def is_mine(self, buckets: np.ndarray, rank: int) -> np.ndarray:
        """Whether ``rank`` owns each of ``buckets``."""
        return self.owner[np.asarray(buckets, dtype=np.int64)] == rank

    def local_mask(self, rank: int, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flags of ``rank``'s buckets over a box (here the grid of ``shape``, x
        fastest), the box's corner and lengths (as :meth:`CutTree.local_mask`)."""
        key = ("mask", rank)
        if key not in self._mine:
            self._mine[key] = (self.owner == rank, np.zeros(3, np.int64), grid_shape(shape))
        return self._mine[key]

    def dense(self) -> np.ndarray:
        return self.owner

    def checksum(self) -> int:
        """CRC of the map (ranks compare it: every rank must use the same partition)."""
        return zlib.crc32(self.owner.tobytes())

    def __eq__(self, other) -> bool:
        return isinstance(other, DenseOwner) and np.array_equal(self.owner, other.owner)

    __hash__ = None


@njit(**SERIAL)
def _along(c0, c1, c2, a):
    """The coordinate along axis ``a`` of bucket (c0, c1, c2)."""
    return c0 if a == 0 else (c1 if a == 1 else c2)


@njit(**SERIAL)
def _leaf_rank(c0, c1, c2, shape, perm, threshold, child):
    """The rank of bucket (c0, c1, c2): down the cut tree from the root."""
    node = 0
    while True:
        p0, p1, p2 = perm[node, 0], perm[node, 1], perm[node, 2]
        key = ((_along(c0, c1, c2, p0) * shape[p1] + _along(c0, c1, c2, p1)) * shape[p2]
               + _along(c0, c1, c2, p2))
        nxt = child[node, 1] if key >= threshold[node] else child[node, 0]
        if nxt < 0:
            return -1 - nxt
        node = nxt


@njit(**PARALLEL)
def _tree_owner(b, shape, perm, threshold, child, out):
    """out[i] = the rank of bucket b[i]."""
    nx, ny = shape[0], shape[1]
    for i in prange(b.size):
        v = b[i]
        out[i] = _leaf_rank(v % nx, (v // nx) % ny, v // (nx * ny), shape, perm, threshold,
                            child)


@njit(**PARALLEL)
def _box_owned(lo, ext, shape, perm, threshold, child, rank, mask):
    """mask[q] = whether ``rank`` owns bucket q of the box [lo, lo + ext) (x fastest)."""
    for q in prange(mask.size):
        dx, dy, dz = q % ext[0], (q // ext[0]) % ext[1], q // (ext[0] * ext[1])
        mask[q] = _leaf_rank(lo[0] + dx, lo[1] + dy, lo[2] + dz, shape, perm, threshold,
                             child) == rank


class _ByParts:
    """What a compact owner map (``shape``, ``owner_of``) shares: the bucket count, the
    owner array for tests and small grids (the global array such a map exists to avoid),
    and checksum and equality from the arrays that define it (``_parts``): ranks compare
    the checksum, every rank must use the same partition."""

    shape: np.ndarray

    @property
    def nbuckets(self) -> int:
        return int(np.prod(self.shape))

    def owner_of(self, buckets: np.ndarray, rank: int | None = None) -> np.ndarray:
        raise NotImplementedError

    def dense(self) -> np.ndarray:
        """``owner[nbuckets]``."""
        return self.owner_of(np.arange(self.nbuckets, dtype=np.int64))

    def _parts(self) -> tuple[np.ndarray, ...]:
        raise NotImplementedError

    def checksum(self) -> int:
        crc = 0
        for a in self._parts():
            crc = zlib.crc32(np.ascontiguousarray(a, dtype=np.int64).tobytes(), crc)
        return crc

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and all(
            a.shape == b.shape and np.array_equal(a, b)
            for a, b in zip(self._parts(), other._parts(), strict=True))

    __hash__ = None


@dataclass(eq=False)
class CutTree(_ByParts):
    """The cuts of a recursive coordinate bisection of the bucket grid.

    Node ``i`` orders its buckets by ``key = (c[a0] n1 + c[a1]) n2 + c[a2]`` with
    ``(a0, a1, a2) = perm[i]`` (``n1, n2`` the grid's lengths along ``a1, a2``) and sends
    those with ``key < threshold[i]`` to ``child[i, 0]``, the others to ``child[i, 1]``; a
    negative child ``-1 - r`` is rank r. ``box_lo``/``box_hi``: a box ``[lo, hi)`` of
    buckets that holds each rank's buckets (their cuts bound it).
    """

    shape: np.ndarray
    nranks: int
    perm: np.ndarray
    threshold: np.ndarray
    child: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    _mine: dict = field(default_factory=dict, repr=False)

    def owner_of(self, buckets: np.ndarray, rank: int | None = None) -> np.ndarray:
        """Rank of each of ``buckets``: a descent of ``ceil(log2 nranks)`` levels per
        bucket (``rank``: unused, as :meth:`DenseOwner.owner_of`)."""
        b = np.asarray(buckets, dtype=np.int64).reshape(-1)
        out = np.zeros(b.size, dtype=np.int32)
        if self.threshold.size and b.size:
            _tree_owner(b, self.shape, self.perm, self.threshold, self.child, out)
        return out

    def is_mine(self, buckets: np.ndarray, rank: int) -> np.ndarray:
        """Whether ``rank`` owns each of ``buckets`` (a lookup in the mask over its box)."""
        if self.threshold.size == 0:
            return np.ones(np.size(buckets), dtype=bool)
        return _in_mask(self, buckets, rank)

    def local_mask(self, rank: int, shape=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flags over ``rank``'s box (x fastest) of the buckets it owns, the box's corner
        and lengths (kept; ``shape``: unused, as :meth:`DenseOwner.local_mask`)."""
        key = ("mask", rank)
        if key not in self._mine:
            lo = self.box_lo[rank]
            ext = np.maximum(self.box_hi[rank] - lo, 0)
            mask = np.ones(int(np.prod(ext)), dtype=bool)
            if self.threshold.size and mask.size:
                _box_owned(lo, ext, self.shape, self.perm, self.threshold, self.child,
                           int(rank), mask)
            self._mine[key] = (mask, lo, ext)
        return self._mine[key]

    def owned_buckets(self, rank: int) -> np.ndarray:
        """The buckets of ``rank``, ascending: those of its box that the cuts give it
        (kept: the map does not change)."""
        if rank not in self._mine:
            mask, lo, ext = self.local_mask(rank)
            q = np.flatnonzero(mask)
            nx, ny = int(self.shape[0]), int(self.shape[1])
            dx, dy, dz = q % ext[0], (q // ext[0]) % ext[1], q // (ext[0] * ext[1])
            self._mine[rank] = ((lo[2] + dz) * ny + lo[1] + dy) * nx + lo[0] + dx
        return self._mine[rank]

    def _parts(self) -> tuple[np.ndarray, ...]:
        return (self.shape, np.array([self.nranks]), self.perm, self.threshold, self.child)



CURVE_INDEX = {"hilbert": hilbert_index, "morton": morton_index}
CURVE_COORDS = {"hilbert": hilbert_coords, "morton": morton_coords}


def _items(coords, weight) -> tuple[np.ndarray, np.ndarray]:
    """Items' coordinates ``(3, m)`` and weights, checked (finite, >= 0, one per item)."""
    c = np.asarray(coords, dtype=np.int64).reshape(3, -1)
    w = np.asarray(weight, dtype=np.float64).reshape(-1)
    if w.size != c.shape[1]:
        raise ValueError(f"{w.size} weights for {c.shape[1]} items")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("bucket weights must be finite and >= 0")
    return c, w


def _key_blocks(a: int, b: int, n: int) -> list[tuple[int, int]]:
    """The keys ``[a, b)`` of a curve over n axes as aligned blocks (first key, level): a
    block of level j holds 2^(n j) consecutive keys, which a Hilbert or Morton curve
    spends in one cube of side 2^j."""
    out = []
    while a < b:
        j = 0
        while a % (1 << (n * (j + 1))) == 0 and a + (1 << (n * (j + 1))) <= b:
            j += 1
        out.append((a, j))
        a += 1 << (n * j)
    return out


def _block_boxes(a: int, b: int, shape: np.ndarray, curve: str) -> list[tuple]:
    """The grid's part of each cube of the keys ``[a, b)``: (lo, hi) boxes of buckets."""
    axes, _ = curve_bits(shape)
    blocks = _key_blocks(int(a), int(b), len(axes))
    if not blocks:
        return []
    first = CURVE_COORDS[curve](np.array([k for k, _ in blocks], dtype=np.int64), shape)
    boxes = []
    for q, (_, j) in enumerate(blocks):
        lo, hi = np.zeros(3, np.int64), np.ones(3, np.int64)
        for ax in axes:
            lo[ax] = (first[ax, q] >> j) << j
            hi[ax] = min(int(lo[ax]) + (1 << j), int(shape[ax]))
        if np.all(hi > lo):
            boxes.append((lo, hi))
    return boxes


def _grid_count_below(keys: np.ndarray, shape: np.ndarray, curve: str) -> np.ndarray:
    """How many buckets of the grid lie at curve positions <= each of ``keys``."""
    return np.array([sum(int(np.prod(hi - lo)) for lo, hi in
                         _block_boxes(0, int(k) + 1, shape, curve)) if k >= 0 else 0
                     for k in keys], dtype=np.float64)


@dataclass(eq=False)
class SplitCurve(_ByParts):
    """A space-filling-curve partition as its ``nranks - 1`` split keys: rank r owns the
    buckets at curve positions ``splits[r-1] <= key < splits[r]``."""

    shape: np.ndarray
    nranks: int
    curve: str
    splits: np.ndarray
    _mine: dict = field(default_factory=dict, repr=False)

    def owner_of(self, buckets: np.ndarray, rank: int | None = None) -> np.ndarray:
        """Rank of each of ``buckets`` (``rank``: unused, as :meth:`DenseOwner.owner_of`)."""
        b = np.asarray(buckets, dtype=np.int64).reshape(-1)
        keys = CURVE_INDEX[self.curve](bucket_xyz(b, self.shape), self.shape)
        return np.searchsorted(self.splits, keys, side="right").astype(np.int32)

    def owned_buckets(self, rank: int) -> np.ndarray:
        """The buckets of ``rank``, ascending: the grid's part of the cubes that its range
        of keys covers (kept)."""
        if rank not in self._mine:
            _, bits = curve_bits(self.shape)
            n = len(curve_bits(self.shape)[0])
            a = int(self.splits[rank - 1]) if rank > 0 else 0
            b = int(self.splits[rank]) if rank < self.nranks - 1 else 1 << (n * bits)
            parts = [_box_buckets(lo, hi, self.shape)
                     for lo, hi in _block_boxes(a, b, self.shape, self.curve)]
            self._mine[rank] = np.sort(np.concatenate(parts)) if parts else \
                np.zeros(0, dtype=np.int64)
        return self._mine[rank]

    def local_mask(self, rank: int, shape=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flags over the box of ``rank``'s buckets (as :meth:`CutTree.local_mask`)."""
        key = ("mask", rank)
        if key not in self._mine:
            mine = self.owned_buckets(rank)
            c = bucket_xyz(mine, self.shape)
            lo = c.min(axis=1) if mine.size else np.zeros(3, np.int64)
            ext = c.max(axis=1) + 1 - lo if mine.size else np.zeros(3, np.int64)
            mask = np.zeros(int(np.prod(ext)), dtype=bool)
            d = c - lo[:, None]
            mask[(d[2] * ext[1] + d[1]) * ext[0] + d[0]] = True
            self._mine[key] = (mask, lo, ext)
        return self._mine[key]

    def is_mine(self, buckets: np.ndarray, rank: int) -> np.ndarray:
        """Whether ``rank`` owns each of ``buckets`` (a lookup in the mask over its box)."""
        return _in_mask(self, buckets, rank)

    def _parts(self) -> tuple[np.ndarray, ...]:
        return (self.shape, np.array([self.nranks, 1 if self.curve == "hilbert" else 2]),
                self.splits)



def sfc_splits(coords: np.ndarray, weight: np.ndarray, shape, nranks: int, comm=None,
               curve: str = "hilbert", shares=None) -> SplitCurve:
    """The curve partition of :func:`~mps_core.parallel.partition.partition_sfc` from
    weighted items held across ranks (collective): each split is the smallest key whose
    weight up to it reaches the rank's cumulative share, moved past that bucket when the
    cut after it is nearer, found by bisection over the keys (one ``Allreduce`` of the
    ``nranks - 1`` partial sums per bit of the key). No weight at all: one per bucket of
    the grid, counted from the curve's cubes, as the serial partition does."""
    comm = get_comm(comm)
    shape = grid_shape(shape)
    nranks = int(nranks)
    if curve not in CURVE_INDEX:
        raise ValueError(f"unknown curve {curve!r}; choose from {sorted(CURVE_INDEX)}")
    share = np.cumsum(_shares(shares, nranks))
    c, w = _items(coords, weight)
    if nranks == 1:
        return SplitCurve(shape, 1, curve, np.zeros(0, dtype=np.int64))
    keep = w > 0
    keys = CURVE_INDEX[curve](c[:, keep], shape)
    order = np.argsort(keys, kind="stable")
    keys, cum = keys[order], np.cumsum(w[keep][order])
    axes, bits = curve_bits(shape)
    kmax = 1 << (len(axes) * bits)
    total = float(allreduce(np.array([cum[-1] if cum.size else 0.0]), "sum", comm)[0])

    def upto(k: np.ndarray) -> np.ndarray:  # weight at keys <= k, over all ranks
        i = np.searchsorted(keys, k, side="right")
        return allreduce(np.where(i > 0, cum[np.maximum(i - 1, 0)] if cum.size else 0.0,
                                  0.0).astype(np.float64), "sum", comm)

    if total <= 0.0:
        total = float(np.prod(shape))

        def upto(k: np.ndarray) -> np.ndarray:  # noqa: F811 (one per bucket of the grid)
            return _grid_count_below(k, shape, curve)

    target = total * share[:-1] / share[-1]
    lo = np.zeros(nranks - 1, dtype=np.int64)
    hi = np.full(nranks - 1, kmax - 1, dtype=np.int64)
    while np.any(lo < hi):  # the same on every rank: the sums are reduced
        mid = (lo + hi) // 2
        reach = upto(mid) >= target
        hi, lo = np.where(reach, mid, hi), np.where(reach, lo, mid + 1)
    at, below = upto(lo), upto(lo - 1)
    split = np.where(at < target, kmax, np.where(target - below <= at - target, lo, lo + 1))
    return SplitCurve(shape, nranks, curve, np.maximum.accumulate(split).astype(np.int64))


OwnerMap = DenseOwner | CutTree | SplitCurve


def as_owner_map(owner) -> OwnerMap:
    """An owner map as it is, or an owner array wrapped in :class:`DenseOwner`."""
    if isinstance(owner, (DenseOwner, CutTree, SplitCurve)):
        return owner
    return DenseOwner(np.asarray(owner))


def _first_reaching(cum: np.ndarray, target: float) -> int:
    """First index whose cumulative sum reaches ``target`` (clamped to the last)."""
    return min(int(np.searchsorted(cum, target, side="left")), cum.size - 1)


def _axis_order(extent: np.ndarray) -> list[int]:
    """Axes by decreasing extent, ties by axis."""
    return sorted(range(3), key=lambda a: (-int(extent[a]), a))


def _perm(axis: int, extent: np.ndarray) -> tuple[int, int, int]:
    rest = [a for a in _axis_order(extent) if a != axis]
    return axis, rest[0], rest[1]


@njit(**SERIAL)
def _node_sums(c, wts, slot, tot, ext):
    """Per node of a level (``slot`` of each item, -1: in a leaf): the weights' sums into
    ``tot[nw, nodes]`` and, into ``ext[4, nodes, 3]`` (preset to a large number), the
    minimum coordinate and minus the maximum of the items of positive first weight (the
    cut axis) and of all items (the histograms' span)."""
    for i in range(slot.size):
        j = slot[i]
        if j < 0:
            continue
        for k in range(wts.shape[0]):
            tot[k, j] += wts[k, i]
        weighted = wts[0, i] > 0.0
        for a in range(3):
            v = c[a, i]
            if weighted:
                ext[0, j, a] = min(ext[0, j, a], v)
                ext[1, j, a] = min(ext[1, j, a], -v)
            ext[2, j, a] = min(ext[2, j, a], v)
            ext[3, j, a] = min(ext[3, j, a], -v)


@njit(**SERIAL)
def _stage_hist(c, wts, slot, first, ncand, cand_perm, picked, stage, offs, span_lo,
                hist):
    """One stage of the cuts' histograms: every item, once per candidate cut of its node,
    adds its weights at its coordinate along the candidate's axis ``stage`` (from the
    node's span), if it lies in the plane (stage 1) or row (stage 2) already picked."""
    for i in range(slot.size):
        j = slot[i]
        if j < 0:
            continue
        for q in range(ncand[j]):
            cq = first[j] + q
            inside = True
            for s in range(stage):
                if c[cand_perm[cq, s], i] != picked[s, cq]:
                    inside = False
            if not inside:
                continue
            a = cand_perm[cq, stage]
            at = offs[cq] + c[a, i] - span_lo[j, a]
            for k in range(wts.shape[0]):
                hist[k, at] += wts[k, i]


@njit(**SERIAL)
def _descend(c, slot, perm, cut, left, right, shape):
    """Every item to its node's child: ``right[node]`` if its key along the node's
    ``perm`` reaches ``cut[node]``, else ``left[node]`` (-1: a leaf), in place."""
    for i in range(slot.size):
        j = slot[i]
        if j < 0:
            continue
        p0, p1, p2 = perm[j, 0], perm[j, 1], perm[j, 2]
        key = (c[p0, i] * shape[p1] + c[p1, i]) * shape[p2] + c[p2, i]
        slot[i] = right[j] if key >= cut[j] else left[j]


def rcb_tree(coords: np.ndarray, weight: np.ndarray, shape, nranks: int, comm=None,
             secondary: np.ndarray | None = None, shares=None) -> CutTree:
    """Recursive coordinate bisection from weighted items held across ranks (collective).

    ``coords[3, m]``: the bucket coordinates of this rank's items (particles, or one per
    bucket), ``weight[m]`` (and ``secondary[m]``) their weights. The cuts are those of
    :func:`~mps_core.parallel.partition.partition_rcb` applied to the bucket weights
    summed over all ranks' items: a node with k ranks orders its buckets along the longest
    extent of its weighted ones (ties by the other axes) and cuts at the weighted point
    ``share(k1)/share(k)``, ``k1 = k // 2``, at the nearest bucket boundary. The sums come
    from histograms reduced over ranks, plane by plane along the cut axis, then the rows of
    the plane holding the cut, then the buckets of that row: three ``Allreduce`` per level
    of the tree, each of the nodes' extents (one per candidate cut), all nodes of a level
    at once, plus one of the nodes' weights and one of their extents. With integer weights (as
    particle counts or integer costs) the sums are exact and the tree is the same on any
    number of ranks. A node with no weight at all is cut geometrically, at the share of
    its box's longest side.
    """
    comm = get_comm(comm)
    shape = grid_shape(shape)
    nranks = int(nranks)
    if nranks < 1:
        raise ValueError(f"nranks must be >= 1, got {nranks}")
    share = _shares(shares, nranks)
    c, w = _items(coords, weight)
    weights = [w]
    if secondary is not None:
        w2 = np.asarray(secondary, dtype=np.float64).reshape(-1)
        if w2.size != w.size:
            raise ValueError(f"{w2.size} secondary weights for {w.size} items")
        weights.append(w2)
    keep = np.any(np.stack(weights) > 0, axis=0)
    c = np.ascontiguousarray(c[:, keep])
    wts = np.ascontiguousarray(np.stack([x[keep] for x in weights]))  # (nw, m)
    nb = int(np.prod(shape))
    box_lo = np.zeros((nranks, 3), dtype=np.int64)
    box_hi = np.tile(shape, (nranks, 1))
    perm: list[tuple[int, int, int]] = []
    threshold: list[int] = []
    child: list[list[int]] = []
    if nranks == 1:
        return CutTree(shape, 1, np.zeros((0, 3), np.int64), np.zeros(0, np.int64),
                       np.zeros((0, 2), np.int64), box_lo, box_hi)
    # the nodes of one level: (node id, first rank, ranks, box lo, box hi)
    level = [(0, 0, nranks, np.zeros(3, np.int64), shape.copy())]
    perm.append((0, 1, 2))
    threshold.append(0)
    child.append([0, 0])
    slot = np.zeros(c.shape[1], dtype=np.int64)  # each item's node in ``level``
    while level:
        a_n = len(level)
        tot = np.zeros((wts.shape[0], a_n))
        ext = np.full((4, a_n, 3), _BIG, dtype=np.int64)
        _node_sums(c, wts, slot, tot, ext)
        tot = allreduce(tot, "sum", comm)
        # the extent of the weighted items (the cut axis) and of all items (the span
        # of the histograms: a node's, not the grid's, so a level's reductions shrink
        # with the nodes)
        ext = allreduce(ext, "min", comm)
        extent = -ext[1] - ext[0]
        span_lo, span_len = ext[2], -ext[3] - ext[2] + 1
        fracs = [float(share[r0:r0 + k // 2].sum() / share[r0:r0 + k].sum())
                 for _, r0, k, _, _ in level]
        # candidate cuts: (node slot, perm) in the order of preference
        cand_node, cand_perm = [], []
        for j in range(a_n):
            if tot[0, j] <= 0.0:
                continue
            axes = _axis_order(extent[j])
            for axis in axes if len(weights) > 1 else axes[:1]:
                cand_node.append(j)
                cand_perm.append(_perm(axis, extent[j]))
        cand_node_a = np.asarray(cand_node, dtype=np.int64)
        cand_perm_a = np.asarray(cand_perm, dtype=np.int64).reshape(-1, 3)
        first = np.full(a_n, -1, dtype=np.int64)  # each node's first candidate
        nodes_with, first_of = np.unique(cand_node_a, return_index=True)
        first[nodes_with] = first_of
        ncand = np.bincount(cand_node_a, minlength=a_n)
        n_cand = cand_node_a.size
        targets = tot[0, cand_node_a] * np.asarray(fracs)[cand_node_a] if n_cand \
            else np.zeros(0)
        below = np.zeros((len(weights), n_cand))  # weight before the cut's plane/row/bucket
        picked = np.zeros((3, n_cand), dtype=np.int64)  # plane, row, bucket of the cut
        all_left = np.zeros(n_cand, dtype=bool)
        at_bucket = np.zeros((len(weights), n_cand))
        axis_q = np.zeros(n_cand, dtype=np.int64)
        for stage in range(3 if n_cand else 0):
            axis_q = cand_perm_a[:, stage]
            lengths = span_len[cand_node_a, axis_q]
            offs = np.concatenate(([0], np.cumsum(lengths)))
            hist = np.zeros((wts.shape[0], int(offs[-1])))
            _stage_hist(c, wts, slot, first, ncand, cand_perm_a, picked, stage, offs,
                        span_lo, hist)
            hist = allreduce(hist, "sum", comm)
            # per candidate: the first position whose running sum reaches the target
            before = np.concatenate([np.zeros((hist.shape[0], 1)),
                                     np.cumsum(hist, axis=1)], axis=1)
            start, end = offs[:-1], offs[1:]
            seg = np.repeat(np.arange(n_cand), lengths)
            running = below[0, seg] + before[0, 1:] - before[0, start[seg]]
            reach = np.flatnonzero(running >= targets[seg])
            at = np.searchsorted(reach, start)
            pos = reach[np.minimum(at, max(reach.size - 1, 0))] if reach.size else end - 1
            pos = np.where((at < reach.size) & (pos < end), pos, end - 1)
            if stage == 0:  # round-off: the target lies past the node's total
                all_left = running[pos] < targets
            picked[stage] = pos - start + span_lo[cand_node_a, axis_q]
            below += before[:, pos] - before[:, start]
            if stage == 2:
                at_bucket = hist[:, pos]
        # the cut of each candidate (before or after the bucket that reaches the target),
        # the secondary's miss, and each node's choice
        cut_key = np.zeros(n_cand, dtype=np.int64)
        miss = np.zeros(n_cand)
        if n_cand:
            p1, p2 = shape[cand_perm_a[:, 1]], shape[cand_perm_a[:, 2]]
            key = (picked[0] * p1 + picked[1]) * p2 + picked[2]
            after = targets - below[0] > below[0] + at_bucket[0] - targets
            cut_key = np.where(all_left, nb, key + after)
            if len(weights) > 1:
                tot2 = tot[1, cand_node_a]
                left2 = np.where(all_left, tot2, below[1] + np.where(after, at_bucket[1], 0.0))
                frac_q = np.asarray(fracs)[cand_node_a]
                miss = np.where(tot2 > 0, np.abs(left2 / np.where(tot2 > 0, tot2, 1.0)
                                                 - frac_q), 0.0)
        nxt_level, node_of_slot_left, node_of_slot_right = [], [], []
        chosen = np.zeros(a_n, dtype=np.int64)
        chosen_perm = np.zeros((a_n, 3), dtype=np.int64)
        for j, (nid, r0, k, lo, hi) in enumerate(level):
            if ncand[j]:
                qs = range(first[j], first[j] + ncand[j])
                best = min(miss[q] for q in qs)
                q = next(q for q in qs if miss[q] <= best + SECONDARY_SLACK)
                pj, tj = cand_perm[q], int(cut_key[q])
            else:  # no weight here: cut the box at the share of its longest side
                pj = _perm(_axis_order(hi - lo)[0], hi - lo)
                length = int(hi[pj[0]] - lo[pj[0]])
                if length >= 2:
                    mid = int(lo[pj[0]]) + min(max(int(round(fracs[j] * length)), 1),
                                               length - 1)
                    tj = mid * int(shape[pj[1]] * shape[pj[2]])
                else:
                    tj = nb
            perm[nid], threshold[nid] = tuple(int(v) for v in pj), tj
            chosen[j], chosen_perm[j] = tj, pj
            n12 = int(shape[pj[1]] * shape[pj[2]])
            plane, partial = divmod(tj, n12)
            lo_l, hi_l, lo_r, hi_r = lo.copy(), hi.copy(), lo.copy(), hi.copy()
            hi_l[pj[0]] = min(int(hi[pj[0]]), plane + int(partial != 0))
            lo_r[pj[0]] = max(int(lo[pj[0]]), min(plane, int(shape[pj[0]])))
            hi_l[pj[0]] = max(hi_l[pj[0]], lo_l[pj[0]])
            lo_r[pj[0]] = min(lo_r[pj[0]], hi_r[pj[0]])
            k1 = k // 2
            for side, (rs, ks, bl, bh) in enumerate(((r0, k1, lo_l, hi_l),
                                                     (r0 + k1, k - k1, lo_r, hi_r))):
                if ks == 1:
                    child[nid][side] = -1 - rs
                    box_lo[rs], box_hi[rs] = bl, bh
                    (node_of_slot_left if side == 0 else node_of_slot_right).append(-1)
                else:
                    new = len(perm)
                    perm.append((0, 1, 2))
                    threshold.append(0)
                    child.append([0, 0])
                    child[nid][side] = new
                    (node_of_slot_left if side == 0 else node_of_slot_right).append(
                        len(nxt_level))
                    nxt_level.append((new, rs, ks, bl, bh))
        # each item goes down its node's cut
        _descend(c, slot, chosen_perm, chosen, np.asarray(node_of_slot_left, np.int64),
                 np.asarray(node_of_slot_right, np.int64), shape)
        level = nxt_level
    return CutTree(shape, nranks, np.asarray(perm, np.int64).reshape(-1, 3),
                   np.asarray(threshold, np.int64), np.asarray(child, np.int64).reshape(-1, 2),
                   box_lo, box_hi)
