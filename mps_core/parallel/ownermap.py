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
this function on one rank with one item per bucket). :class:`DenseOwner` wraps an owner
array (the SFC and METIS partitions, a partition set by hand).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from mps_core.parallel.comm import allreduce, get_comm
from mps_core.parallel.partition import SECONDARY_SLACK, _shares

_BIG = np.iinfo(np.int64).max // 4


def _shape3(shape) -> np.ndarray:
    shape = np.asarray(shape, dtype=np.int64).reshape(-1)
    if shape.size == 2:
        shape = np.append(shape, 1)
    if shape.size != 3 or np.any(shape < 1):
        raise ValueError(f"bucket grid shape must be 3 positive ints, got {shape.tolist()}")
    return shape


def bucket_xyz(buckets: np.ndarray, shape) -> np.ndarray:
    """Integer coordinates ``(3, m)`` of buckets numbered x fastest."""
    b = np.asarray(buckets, dtype=np.int64).reshape(-1)
    nx, ny = int(shape[0]), int(shape[1])
    return np.stack([b % nx, (b // nx) % ny, b // (nx * ny)])


def _box_buckets(lo: np.ndarray, hi: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """The buckets of the box ``[lo, hi)``, ascending."""
    if np.any(hi <= lo):
        return np.zeros(0, dtype=np.int64)
    x = np.arange(lo[0], hi[0], dtype=np.int64)
    y = np.arange(lo[1], hi[1], dtype=np.int64)
    z = np.arange(lo[2], hi[2], dtype=np.int64)
    nx, ny = int(shape[0]), int(shape[1])
    return ((z[:, None, None] * ny + y[None, :, None]) * nx + x[None, None, :]).reshape(-1)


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

    def owner_of(self, buckets: np.ndarray) -> np.ndarray:
        """Rank of each of ``buckets``."""
        return self.owner[np.asarray(buckets, dtype=np.int64)]

    def owned_buckets(self, rank: int) -> np.ndarray:
        """The buckets of ``rank``, ascending (kept: the map does not change)."""
        if rank not in self._mine:
            self._mine[rank] = np.flatnonzero(self.owner == rank)
        return self._mine[rank]

    def dense(self) -> np.ndarray:
        return self.owner

    def checksum(self) -> int:
        """CRC of the map (ranks compare it: every rank must use the same partition)."""
        return zlib.crc32(self.owner.tobytes())

    def __eq__(self, other) -> bool:
        return isinstance(other, DenseOwner) and np.array_equal(self.owner, other.owner)

    __hash__ = None


@dataclass(eq=False)
class CutTree:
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

    @property
    def nbuckets(self) -> int:
        return int(np.prod(self.shape))

    def owner_of(self, buckets: np.ndarray) -> np.ndarray:
        """Rank of each of ``buckets``: a descent of ``ceil(log2 nranks)`` levels."""
        b = np.asarray(buckets, dtype=np.int64).reshape(-1)
        out = np.zeros(b.size, dtype=np.int32)
        if self.threshold.size == 0 or b.size == 0:
            return out
        c = bucket_xyz(b, self.shape)
        node = np.zeros(b.size, dtype=np.int64)
        live = np.arange(b.size)
        while live.size:
            nd = node[live]
            p = self.perm[nd]
            key = ((c[p[:, 0], live] * self.shape[p[:, 1]] + c[p[:, 1], live])
                   * self.shape[p[:, 2]] + c[p[:, 2], live])
            nxt = self.child[nd, (key >= self.threshold[nd]).astype(np.int64)]
            leaf = nxt < 0
            out[live[leaf]] = -1 - nxt[leaf]
            node[live[~leaf]] = nxt[~leaf]
            live = live[~leaf]
        return out

    def owned_buckets(self, rank: int) -> np.ndarray:
        """The buckets of ``rank``, ascending: those of its box that the cuts give it
        (kept: the map does not change)."""
        if rank not in self._mine:
            cand = _box_buckets(self.box_lo[rank], self.box_hi[rank], self.shape)
            self._mine[rank] = cand[self.owner_of(cand) == rank]
        return self._mine[rank]

    def dense(self) -> np.ndarray:
        """``owner[nbuckets]`` (for tests and small grids: the global array this class
        exists to avoid)."""
        return self.owner_of(np.arange(self.nbuckets, dtype=np.int64))

    def _parts(self) -> tuple[np.ndarray, ...]:
        return (self.shape, np.array([self.nranks]), self.perm, self.threshold, self.child)

    def checksum(self) -> int:
        """CRC of the cuts (ranks compare it: every rank must use the same partition)."""
        crc = 0
        for a in self._parts():
            crc = zlib.crc32(np.ascontiguousarray(a, dtype=np.int64).tobytes(), crc)
        return crc

    def __eq__(self, other) -> bool:
        return isinstance(other, CutTree) and all(
            a.shape == b.shape and np.array_equal(a, b)
            for a, b in zip(self._parts(), other._parts(), strict=True))

    __hash__ = None


OwnerMap = DenseOwner | CutTree


def as_owner_map(owner) -> OwnerMap:
    """An owner map as it is, or an owner array wrapped in :class:`DenseOwner`."""
    if isinstance(owner, (DenseOwner, CutTree)):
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


def _hist(index: np.ndarray, weights: np.ndarray, length: int, comm) -> np.ndarray:
    """Histograms ``(nw, length)`` of the items' weights at ``index``, summed over ranks."""
    # (bincount of no items gives int64 zeros: every rank must send float64)
    local = np.stack([np.bincount(index, weights=w, minlength=length).astype(np.float64)
                      for w in weights])
    return allreduce(local, "sum", comm)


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
    the plane holding the cut, then the buckets of that row: three ``Allreduce`` of a grid
    length per candidate cut, all nodes of a level at once. With integer weights (as
    particle counts or integer costs) the sums are exact and the tree is the same on any
    number of ranks. A node with no weight at all is cut geometrically, at the share of
    its box's longest side.
    """
    comm = get_comm(comm)
    shape = _shape3(shape)
    nranks = int(nranks)
    if nranks < 1:
        raise ValueError(f"nranks must be >= 1, got {nranks}")
    share = _shares(shares, nranks)
    c = np.asarray(coords, dtype=np.int64).reshape(3, -1)
    w = np.asarray(weight, dtype=np.float64).reshape(-1)
    if w.size != c.shape[1]:
        raise ValueError(f"{w.size} weights for {c.shape[1]} items")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("bucket weights must be finite and >= 0")
    weights = [w]
    if secondary is not None:
        w2 = np.asarray(secondary, dtype=np.float64).reshape(-1)
        if w2.size != w.size:
            raise ValueError(f"{w2.size} secondary weights for {w.size} items")
        weights.append(w2)
    keep = np.any(np.stack(weights) > 0, axis=0)
    c = c[:, keep]
    wts = np.stack([x[keep] for x in weights])  # (nw, m)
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
        tot = _hist(slot, wts, a_n, comm)
        pos = wts[0] > 0
        ext = np.full((2, a_n, 3), _BIG, dtype=np.int64)
        for a in range(3):
            np.minimum.at(ext[0, :, a], slot[pos], c[a, pos])
            np.minimum.at(ext[1, :, a], slot[pos], -c[a, pos])
        ext = allreduce(ext, "min", comm)
        extent = -ext[1] - ext[0]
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
        targets = np.array([tot[0, cand_node[q]] * fracs[cand_node[q]]
                            for q in range(n_cand)])
        below = np.zeros((len(weights), n_cand))  # weight before the cut's plane/row/bucket
        picked = np.zeros((3, n_cand), dtype=np.int64)  # plane, row, bucket of the cut
        all_left = np.zeros(n_cand, dtype=bool)
        at_bucket = np.zeros((len(weights), n_cand))
        for stage in range(3 if n_cand else 0):
            lengths = shape[cand_perm_a[:, stage]] if n_cand else np.zeros(0, np.int64)
            offs = np.concatenate(([0], np.cumsum(lengths)))
            idx, src = [], []
            for q in range(3):
                it = np.flatnonzero(ncand[slot] > q)
                cq = first[slot[it]] + q
                p = cand_perm_a[cq]
                inside = np.ones(it.size, dtype=bool)
                for s in range(stage):
                    inside &= c[p[:, s], it] == picked[s, cq]
                it, cq, p = it[inside], cq[inside], p[inside]
                idx.append(offs[cq] + c[p[:, stage], it])
                src.append(it)
            idx_a = np.concatenate(idx) if idx else np.zeros(0, np.int64)
            src_a = np.concatenate(src) if src else np.zeros(0, np.int64)
            hist = _hist(idx_a, wts[:, src_a], int(offs[-1]), comm)
            for q in range(n_cand):
                seg = hist[:, offs[q]:offs[q + 1]]
                cum = below[0, q] + np.cumsum(seg[0])
                i = _first_reaching(cum, targets[q])
                if stage == 0 and cum[i] < targets[q]:
                    all_left[q] = True  # round-off: the target lies past the total
                picked[stage, q] = i
                below[:, q] += seg[:, :i].sum(axis=1)
                if stage == 2:
                    at_bucket[:, q] = seg[:, i]
        # the cut of each candidate, the secondary's miss, and each node's choice
        cut_key = np.zeros(n_cand, dtype=np.int64)
        miss = np.zeros(n_cand)
        for q in range(n_cand):
            j = cand_node[q]
            a0, a1, a2 = cand_perm[q]
            if all_left[q]:
                cut_key[q], after = nb, True
            else:
                key = (picked[0, q] * shape[a1] + picked[1, q]) * shape[a2] + picked[2, q]
                lo_w, hi_w = below[0, q], below[0, q] + at_bucket[0, q]
                after = bool(targets[q] - lo_w > hi_w - targets[q])
                cut_key[q] = key + int(after)
            if len(weights) > 1 and tot[1, j] > 0:
                left2 = tot[1, j] if all_left[q] else below[1, q] + (at_bucket[1, q] if after
                                                                      else 0.0)
                miss[q] = abs(left2 / tot[1, j] - fracs[j])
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
        p = chosen_perm[slot]
        it = np.arange(slot.size)
        key = ((c[p[:, 0], it] * shape[p[:, 1]] + c[p[:, 1], it]) * shape[p[:, 2]]
               + c[p[:, 2], it])
        right = key >= chosen[slot]
        new_slot = np.where(right, np.asarray(node_of_slot_right, np.int64)[slot],
                            np.asarray(node_of_slot_left, np.int64)[slot]) if slot.size \
            else slot
        stay = new_slot >= 0
        c, wts, slot = c[:, stay], wts[:, stay], new_slot[stay]
        level = nxt_level
    return CutTree(shape, nranks, np.asarray(perm, np.int64).reshape(-1, 3),
                   np.asarray(threshold, np.int64), np.asarray(child, np.int64).reshape(-1, 2),
                   box_lo, box_hi)
