"""Partition of the global bucket grid over ranks: pure, deterministic functions of the
bucket weights (usually particle counts per bucket).

Buckets are numbered x fastest, ``b = bx + nx (by + ny bz)`` (as :class:`BucketGrid`);
every function returns ``owner[nbuckets]`` (int32, rank of each bucket), the same on every
rank that calls it with the same weights.

- :func:`partition_rcb`: recursive coordinate bisection. A set of buckets with ``k`` ranks
  is ordered along its longest axis (the extent of its weighted buckets), ties broken by
  the other two axes (longer first), and cut at the weighted point ``k1/k`` of that order,
  ``k1 = k // 2``; so ``nranks`` need not be a power of two, and the cut runs through a
  bucket plane in a staircase (whole rows of the plane) rather than between planes.
- :func:`partition_sfc`: buckets ordered along a Hilbert (default) or Morton curve and cut
  into ``nranks`` contiguous chunks of equal weight (the split keys of
  :func:`~mps_core.parallel.ownermap.sfc_splits` on one rank).
- :func:`partition_metis`: METIS on the bucket graph (3^d stencil), if ``pymetis`` is
  installed (an optional extra, not a dependency).

Granularity: a bucket is never split, so balance is limited by the heaviest bucket. With
cuts placed at the nearest bucket boundary, every rank's load is within ``w_max`` of the
mean for SFC and within about ``1.13 w_max`` for RCB (errors of successive bisections add,
divided by the number of ranks below each cut): :func:`balance_bound` gives the bound
``max/mean - 1`` that a partition of these weights may be held to.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np


def grid_shape(shape) -> np.ndarray:
    """A bucket grid's shape as 3 positive int64 (a 2D shape gets nz = 1)."""
    shape = np.asarray(shape, dtype=np.int64).reshape(-1)
    if shape.size == 2:
        shape = np.append(shape, 1)
    if shape.size != 3 or np.any(shape < 1):
        raise ValueError(f"bucket grid shape must be 3 positive ints, got {shape.tolist()}")
    return shape


def _check(weights, shape, nranks) -> tuple[np.ndarray, np.ndarray]:
    shape = grid_shape(shape)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.size != int(np.prod(shape)):
        raise ValueError(f"{w.size} weights for a bucket grid of {int(np.prod(shape))}")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("bucket weights must be finite and >= 0")
    if int(nranks) < 1:
        raise ValueError(f"nranks must be >= 1, got {nranks}")
    return w, shape


def bucket_xyz(buckets: np.ndarray, shape) -> np.ndarray:
    """Integer coordinates ``(3, m)`` of buckets numbered x fastest."""
    b = np.asarray(buckets, dtype=np.int64).reshape(-1)
    nx, ny = int(shape[0]), int(shape[1])
    return np.stack([b % nx, (b // nx) % ny, b // (nx * ny)])


def bucket_coords(shape) -> np.ndarray:
    """Integer coordinates ``(3, nbuckets)`` of every bucket (x-fastest numbering)."""
    return bucket_xyz(np.arange(int(np.prod([int(s) for s in shape])), dtype=np.int64), shape)


def _nearest_cut(cum: np.ndarray, target: float) -> int:
    """Prefix length L whose sum (0 for L = 0, else cum[L-1]) is nearest to target."""
    i = int(np.searchsorted(cum, target, side="left"))
    if i >= cum.size:
        return int(cum.size)
    below = cum[i - 1] if i > 0 else 0.0
    return i if target - below <= cum[i] - target else i + 1


#: an axis whose cut splits the secondary weight within this fraction of the best axis's
#: counts as just as good (the longest of those is taken: the smaller cut surface)
SECONDARY_SLACK = 0.02


def _shares(shares, nranks: int) -> np.ndarray:
    """Each rank's target share of the weight (``shares``: positive numbers per rank, e.g.
    the ranks' speeds; None: equal)."""
    if shares is None:
        return np.ones(int(nranks))
    out = np.asarray(shares, dtype=np.float64).reshape(-1)
    if out.size != int(nranks) or not np.all(np.isfinite(out)) or np.any(out <= 0.0):
        raise ValueError(f"shares must be {nranks} positive numbers, got {out.tolist()}")
    return out


def partition_rcb(weights, shape, nranks: int, secondary=None, shares=None) -> np.ndarray:
    """Recursive coordinate bisection of the bucket grid into ``nranks`` parts of equal
    weight, or of weights in proportion to ``shares`` (one positive number per rank: a
    cut of ranks r0 .. r0 + k - 1 at the share of its first k1); see the module
    docstring; returns ``owner[nbuckets]``.

    ``secondary`` (optional, one weight per bucket): a second load to split in the same
    proportion, e.g. the fluid particles, whose kernel phases run between halo exchanges
    and so must be balanced on their own (a two-constraint partition, as ParMETIS's
    ``ncon = 2``). Every cut still splits ``weights`` at ``k1/k``; of the three axes the
    one whose cut splits ``secondary`` nearest ``k1/k`` is taken (within
    ``SECONDARY_SLACK``, the longest). Without it the axis is the longest. The cuts come
    from :func:`~mps_core.parallel.ownermap.rcb_tree`, which a decomposition calls on the
    particles across ranks without this global array."""
    from mps_core.parallel.comm import SerialComm
    from mps_core.parallel.ownermap import rcb_tree

    w, shape = _check(weights, shape, nranks)
    w2 = None if secondary is None else _check(secondary, shape, nranks)[0]
    tree = rcb_tree(bucket_coords(shape), w, shape, nranks, SerialComm(), w2, shares)
    return tree.dense()


def _active_axes(shape) -> list[int]:
    axes = [a for a in range(3) if shape[a] > 1]
    return axes or [0]


def curve_bits(shape) -> tuple[list[int], int]:
    """The curve's axes (those longer than one) and its bits per axis: it runs over the
    smallest power-of-two box that holds the grid."""
    axes = _active_axes(shape)
    return axes, max(1, int(np.ceil(np.log2(max(int(shape[a]) for a in axes)))))


def hilbert_index(coords: np.ndarray, shape) -> np.ndarray:
    """Position along a Hilbert curve of buckets at ``coords[3, m]`` (Skilling's
    transpose algorithm, over the axes longer than one)."""
    axes, bits = curve_bits(shape)
    n = len(axes)
    x = [np.asarray(coords[a], dtype=np.int64).copy() for a in axes]
    # inverse undo excess work
    q = 1 << (bits - 1)
    while q > 1:
        p = q - 1
        for i in range(n):
            hit = (x[i] & q) != 0
            x[0] = np.where(hit, x[0] ^ p, x[0])
            t = np.where(hit, 0, (x[0] ^ x[i]) & p)
            x[0] ^= t
            x[i] ^= t
        q >>= 1
    # Gray encode
    for i in range(1, n):
        x[i] ^= x[i - 1]
    t = np.zeros_like(x[0])
    q = 1 << (bits - 1)
    while q > 1:
        t = np.where((x[n - 1] & q) != 0, t ^ (q - 1), t)
        q >>= 1
    for i in range(n):
        x[i] ^= t
    return _interleave(x, bits)


def hilbert_coords(keys: np.ndarray, shape) -> np.ndarray:
    """Bucket coordinates ``(3, m)`` of positions along the Hilbert curve of
    :func:`hilbert_index` (its inverse; Skilling's transpose-to-axes)."""
    axes, bits = curve_bits(shape)
    n = len(axes)
    x = _deinterleave(np.asarray(keys, dtype=np.int64), n, bits)
    # Gray decode
    t = x[n - 1] >> 1
    for i in range(n - 1, 0, -1):
        x[i] ^= x[i - 1]
    x[0] ^= t
    # undo excess work
    q = 2
    while q != 2 << (bits - 1):
        p = q - 1
        for i in range(n - 1, -1, -1):
            hit = (x[i] & q) != 0
            x[0] = np.where(hit, x[0] ^ p, x[0])
            t = np.where(hit, 0, (x[0] ^ x[i]) & p)
            x[0] ^= t
            x[i] ^= t
        q <<= 1
    return _place(x, axes, keys)


def morton_index(coords: np.ndarray, shape) -> np.ndarray:
    """Position along a Morton (Z-order) curve (bit interleaving) of buckets at
    ``coords[3, m]``."""
    axes, bits = curve_bits(shape)
    return _interleave([np.asarray(coords[a], dtype=np.int64) for a in axes], bits)


def morton_coords(keys: np.ndarray, shape) -> np.ndarray:
    """Bucket coordinates ``(3, m)`` of positions along the Morton curve."""
    axes, bits = curve_bits(shape)
    return _place(_deinterleave(np.asarray(keys, dtype=np.int64), len(axes), bits), axes,
                  keys)


def _place(x: list[np.ndarray], axes: list[int], keys) -> np.ndarray:
    out = np.zeros((3, np.size(keys)), dtype=np.int64)
    for i, a in enumerate(axes):
        out[a] = x[i]
    return out


def hilbert_key(shape) -> np.ndarray:
    """Position of every bucket along a Hilbert curve over the smallest power-of-two box
    holding the grid (:func:`hilbert_index` of every bucket)."""
    return hilbert_index(bucket_coords(shape), shape)


def morton_key(shape) -> np.ndarray:
    """Position of every bucket along a Morton (Z-order) curve (bit interleaving)."""
    return morton_index(bucket_coords(shape), shape)


def _interleave(x: list[np.ndarray], bits: int) -> np.ndarray:
    """Key with the bits of x[0], x[1], ... interleaved, most significant first."""
    key = np.zeros_like(x[0])
    for level in range(bits - 1, -1, -1):
        for xi in x:
            key = (key << 1) | ((xi >> level) & 1)
    return key


def _deinterleave(key: np.ndarray, n: int, bits: int) -> list[np.ndarray]:
    """The n coordinates whose bits :func:`_interleave` gave ``key``."""
    x = [np.zeros_like(key) for _ in range(n)]
    for level in range(bits):
        for i in range(n):
            x[i] |= ((key >> (level * n + n - 1 - i)) & 1) << level
    return x


CURVES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"hilbert": hilbert_key,
                                                         "morton": morton_key}


def partition_sfc(weights, shape, nranks: int, curve: str = "hilbert",
                  shares=None) -> np.ndarray:
    """Buckets along a space-filling curve (``"hilbert"`` or ``"morton"``) cut into
    ``nranks`` contiguous chunks of equal weight, or of weights in proportion to
    ``shares``, each cut at the nearest bucket boundary (a grid without weight: one per
    bucket); returns ``owner[nbuckets]``. It is
    :func:`~mps_core.parallel.ownermap.sfc_splits` on one rank, one item per bucket."""
    from mps_core.parallel.comm import SerialComm
    from mps_core.parallel.ownermap import sfc_splits

    w, shape = _check(weights, shape, nranks)
    if curve not in CURVES:
        raise ValueError(f"unknown curve {curve!r}; choose from {sorted(CURVES)}")
    return sfc_splits(bucket_coords(shape), w, shape, nranks, SerialComm(), curve,
                      shares).dense()


def bucket_graph(shape) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency (xadj, adjncy) of the buckets over the 3^d stencil."""
    shape = np.asarray(shape, dtype=np.int64)
    coords = bucket_coords(shape)
    nb = coords.shape[1]
    src, dst = [], []
    for off in stencil_offsets(shape):
        c = coords + np.asarray(off)[:, None]
        ok = np.all((c >= 0) & (c < shape[:, None]), axis=0)
        src.append(np.flatnonzero(ok))
        dst.append(c[0, ok] + shape[0] * (c[1, ok] + shape[1] * c[2, ok]))
    src, dst = np.concatenate(src), np.concatenate(dst)
    order = np.lexsort((dst, src))
    xadj = np.zeros(nb + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=nb), out=xadj[1:])
    return xadj, dst[order]


def stencil_offsets(shape, width: int = 1) -> list[tuple[int, int, int]]:
    """The (2 width + 1)^d - 1 neighbour offsets, 3^d - 1 for width 1 (axes of length one
    are not stepped along)."""
    r = [int(width) if int(s) > 1 else 0 for s in shape]
    return [(ox, oy, oz) for oz in range(-r[2], r[2] + 1) for oy in range(-r[1], r[1] + 1)
            for ox in range(-r[0], r[0] + 1) if (ox, oy, oz) != (0, 0, 0)]


def partition_metis(weights, shape, nranks: int) -> np.ndarray:
    """METIS k-way partition of the bucket graph with the weights as vertex weights
    (rounded to integers); needs the optional package ``pymetis``."""
    w, shape = _check(weights, shape, nranks)
    try:
        import pymetis
    except ImportError as err:
        raise ImportError("partition method 'metis' needs the optional package pymetis "
                          "(pip install pymetis); use 'rcb' or 'sfc' without it") from err
    if nranks == 1:
        return np.zeros(w.size, dtype=np.int32)
    vw = np.rint(w).astype(np.int64)
    if vw.sum() == 0:
        vw[:] = 1
    xadj, adjncy = bucket_graph(shape)
    _, membership = pymetis.part_graph(int(nranks), xadj=xadj, adjncy=adjncy, vweights=vw)
    return np.asarray(membership, dtype=np.int32)


METHODS: dict[str, Callable[..., np.ndarray]] = {"rcb": partition_rcb, "sfc": partition_sfc,
                                                 "metis": partition_metis}


def partition(weights, shape, nranks: int, method: str = "rcb",
              secondary=None, shares=None) -> np.ndarray:
    """``owner[nbuckets]`` by the named method (``"rcb"``, ``"sfc"`` or ``"metis"``);
    ``secondary``: the second constraint of :func:`partition_rcb` (the other methods
    balance ``weights`` only); ``shares``: each rank's target share of the weight (RCB and
    SFC; METIS gives equal parts)."""
    if method not in METHODS:
        raise ValueError(f"unknown partition method {method!r}; choose from {sorted(METHODS)}")
    if method == "rcb":
        return partition_rcb(weights, shape, nranks, secondary, shares)
    if method == "sfc":
        return partition_sfc(weights, shape, nranks, shares=shares)
    return METHODS[method](weights, shape, nranks)


def loads(weights, owner, nranks: int) -> np.ndarray:
    """Total weight owned by each rank."""
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    return np.bincount(np.asarray(owner).reshape(-1), weights=w, minlength=int(nranks))


def imbalance(weights, owner, nranks: int, shares=None) -> float:
    """Load imbalance ``max/mean - 1`` of a partition (0 for no weight at all); with
    ``shares``, of each rank's load over its share (its time, for shares that are the
    ranks' speeds)."""
    share = _shares(shares, nranks)
    load = loads(weights, owner, nranks) / (share / share.mean())
    mean = load.sum() / int(nranks)
    return float(load.max() / mean - 1.0) if mean > 0.0 else 0.0


@lru_cache(maxsize=64)
def _rcb_factor(k: int) -> float:
    """max over the leaves of sum 1/(ranks below each cut) / 2 (the RCB error build-up)."""
    if k <= 1:
        return 0.0
    k1, k2 = k // 2, k - k // 2
    return max(0.5 / k1 + _rcb_factor(k1), 0.5 / k2 + _rcb_factor(k2))


def balance_bound(weights, nranks: int, method: str = "sfc") -> float:
    """Imbalance ``max/mean - 1`` that bucket granularity may leave: ``w_max/mean`` for
    SFC (nearest-bucket cuts), times the error build-up of the bisections for RCB."""
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    mean = w.sum() / int(nranks)
    if mean <= 0.0:
        return 0.0
    factor = 1.0 if method != "rcb" else _rcb_factor(int(nranks))
    return float(factor * w.max() / mean)
