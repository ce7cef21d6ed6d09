"""Migration of particles to the rank that owns their bucket, and dynamic load balancing.

:func:`migrate` sends every particle whose bucket another rank owns to that rank (all
fields and extras, gid kept; one ``Alltoall`` of counts and one ``Alltoallv`` of packed
rows) and leaves the rank's particles sorted by (bucket, gid). The gid tie-break makes the
order inside a bucket independent of the decomposition and of the particles' history, so
neighbour sums run in the same order on any number of ranks.

:func:`rebalance` measures the load of each rank (particles, or an integer cost per
particle) with one reduction of ``nranks`` numbers; when the most loaded rank exceeds the
mean by more than ``threshold`` it repartitions (:func:`partition_owner`) and migrates.
Every rank gets the same integer sums, so every rank computes the same partition: RCB
(the default) from histograms of its particles' weights reduced over ranks, as a cut tree
(:func:`~mps_core.parallel.ownermap.rcb_tree`, no array over the grid); SFC and METIS from
the bucket weights reduced over ranks (an ``Allreduce`` of ``nbuckets`` integers) into a
global owner array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mps_core.neighbours import BucketGrid, bucket_of, counting_sort, sort_within_buckets
from mps_core.parallel.buffers import (
    agree_layout,
    all_names,
    alltoall_counts,
    alltoallv_rows,
    empty_like_layout,
    get_array,
    layout_of,
    pack,
    row_bytes,
    unpack,
)
from mps_core.parallel.comm import allreduce_sum, get_comm
from mps_core.parallel.ownermap import (
    DenseOwner,
    OwnerMap,
    as_owner_map,
    bucket_xyz,
    rcb_tree,
    sfc_splits,
)
from mps_core.parallel.partition import partition
from mps_core.particles import FIELDS, Particles, mark_owned, take_rows

_BUCKET = "__bucket__"  # the bucket id travels with the particle row


def buckets_of(x: np.ndarray, grid: BucketGrid) -> np.ndarray:
    """Global bucket of every position (:func:`mps_core.neighbours.bucket_of`: positions
    outside the grid get the nearest edge bucket)."""
    out = np.empty(x.shape[0], dtype=np.int64)
    if x.shape[0]:
        bucket_of(np.ascontiguousarray(x), grid.lo, grid.side, grid.shape, out)
    return out


def bucket_gid_order(bucket: np.ndarray, gid: np.ndarray) -> np.ndarray:
    """Order that sorts by (bucket, gid): a stable counting sort by bucket, then an
    insertion sort by gid inside each bucket (rows arrive nearly sorted from the last
    rebuild); the order of a stable sort on (bucket, gid) in O(n + buckets)."""
    if bucket.size == 0:
        return np.zeros(0, dtype=np.int64)
    bucket = np.asarray(bucket, dtype=np.int64)
    return bucket_gid_sort(bucket, gid, int(bucket.max()) + 1)[0]


def bucket_gid_sort(bucket: np.ndarray, gid: np.ndarray,
                    nbuckets: int) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`bucket_gid_order`, the seed's ``counter[nbuckets + 1]`` of the sorted
    buckets) for buckets below ``nbuckets``."""
    order, counter = counting_sort(np.asarray(bucket, dtype=np.int64), int(nbuckets))
    sort_within_buckets(np.asarray(gid, dtype=np.int64), order, counter)
    return order, counter


def sort_by_bucket(particles: Particles, bucket: np.ndarray) -> np.ndarray:
    """Reorder the particles (in place) by (bucket, gid); returns the sorted buckets."""
    bucket = np.asarray(bucket, dtype=np.int64)
    order = bucket_gid_order(bucket, particles.gid)
    if np.array_equal(order, np.arange(order.size)):
        return np.ascontiguousarray(bucket)
    particles.permute(order)
    return np.ascontiguousarray(bucket[order])


def migrate(particles: Particles, bucket: np.ndarray, owner,
            comm=None) -> np.ndarray:
    """Send each particle to the owner of its bucket under ``owner`` (an owner map or an
    array ``owner[nbuckets]``; collective; ``particles`` holds owned rows
    only, no ghosts, and is changed in place). Returns the bucket of each particle now
    held, which are sorted by (bucket, gid)."""
    comm = get_comm(comm)
    rank, size = int(comm.Get_rank()), int(comm.Get_size())
    bucket = np.asarray(bucket, dtype=np.int64).reshape(-1)
    if bucket.size != particles.size:
        raise ValueError(f"{bucket.size} buckets for {particles.size} particles")
    names = all_names(particles)
    arrays = {k: get_array(particles, k) for k in names}
    arrays[_BUCKET] = bucket
    layout = agree_layout(comm, layout_of(arrays), particles.size)
    if particles.size == 0 and layout_of(arrays) != layout:
        arrays = empty_like_layout(layout)  # an empty rank takes the others' arrays
    dest = as_owner_map(owner).owner_of(bucket, rank).astype(np.int64)
    move = np.flatnonzero(dest != rank)
    move = move[np.argsort(dest[move], kind="stable")]
    keep = np.flatnonzero(dest == rank)
    send_counts = np.bincount(dest[move], minlength=size).astype(np.int64)
    recv_counts = alltoall_counts(comm, send_counts)
    recv = alltoallv_rows(comm, pack(arrays, layout, move), send_counts, recv_counts,
                          row_bytes(layout))
    got = unpack(recv, layout)
    if move.size == 0 and recv.shape[0] == 0 and particles.size > 0:
        return sort_by_bucket(particles, bucket)  # nothing left or came: arrays stay
    joined = {c.name: mark_owned(np.concatenate([take_rows(arrays[c.name], keep),
                                                 got[c.name]])) for c in layout}
    for name in FIELDS:
        setattr(particles, name, joined[name])
    particles.extra = {c.name: joined[c.name] for c in layout
                       if c.name not in FIELDS and c.name != _BUCKET}
    return sort_by_bucket(particles, joined[_BUCKET])


def particle_weight(particles: Particles, cost: np.ndarray | None = None) -> np.ndarray:
    """Integer load of each particle: 1, or ``cost`` (integers, e.g. by kind)."""
    if cost is None:
        return np.ones(particles.size, dtype=np.int64)
    cost = np.asarray(cost)
    if cost.shape != (particles.size,) or np.any(cost != np.rint(cost)) or np.any(cost < 0):
        raise ValueError("cost must be one non-negative integer per particle")
    return cost.astype(np.int64)


def bucket_weights(bucket: np.ndarray, nbuckets: int, weight: np.ndarray | None = None,
                   comm=None) -> np.ndarray:
    """Global weight of every bucket (int64, the same on every rank): the local particle
    weights summed per bucket, then over ranks (one ``Allreduce``)."""
    local = np.bincount(np.asarray(bucket, dtype=np.int64), weights=weight,
                        minlength=int(nbuckets))
    return allreduce_sum(np.rint(local).astype(np.int64), comm)


def rank_loads(bucket: np.ndarray, owner, weight: np.ndarray | None = None,
               comm=None) -> np.ndarray:
    """Load of each rank under ``owner`` (an owner map or array; int64, one ``Allreduce``
    of ``nranks`` numbers)."""
    comm = get_comm(comm)
    dest = as_owner_map(owner).owner_of(np.asarray(bucket, dtype=np.int64),
                                        int(comm.Get_rank()))
    local = np.bincount(dest, weights=weight, minlength=int(comm.Get_size()))
    return allreduce_sum(np.rint(local).astype(np.int64), comm)


def partition_owner(bucket: np.ndarray, shape, method: str = "rcb",
                    weight: np.ndarray | None = None, comm=None,
                    secondary: np.ndarray | None = None, shares=None) -> OwnerMap:
    """A partition of the bucket grid from the particles every rank holds (collective):
    ``bucket`` and integer ``weight`` per local particle (None: 1 each), ``secondary`` a
    second integer load per particle (RCB), ``shares`` each rank's target share. RCB gives
    a :class:`~mps_core.parallel.ownermap.CutTree` built from histograms reduced over
    ranks, SFC a :class:`~mps_core.parallel.ownermap.SplitCurve` (the curve's split keys,
    by bisection over the keys); METIS reduces the bucket weights over the grid and gives
    a :class:`~mps_core.parallel.ownermap.DenseOwner`. Each equals
    :func:`~mps_core.parallel.partition.partition` of the summed bucket weights."""
    comm = get_comm(comm)
    size = int(comm.Get_size())
    bucket = np.asarray(bucket, dtype=np.int64).reshape(-1)
    shape = np.asarray(shape, dtype=np.int64)
    if method in ("rcb", "sfc"):  # one item per occupied bucket: from the bucket sums
        occupied, inverse = np.unique(bucket, return_inverse=True)
        w = np.bincount(inverse, weights=weight, minlength=occupied.size)
        xyz = bucket_xyz(occupied, shape)
        if method == "sfc":
            return sfc_splits(xyz, w, shape, size, comm, shares=shares)
        w2 = None if secondary is None else np.bincount(inverse, weights=secondary,
                                                        minlength=occupied.size)
        return rcb_tree(xyz, w, shape, size, comm, w2, shares)
    nb = int(np.prod(shape))
    weights = bucket_weights(bucket, nb, weight, comm)
    second = None if secondary is None else bucket_weights(bucket, nb, secondary, comm)
    return DenseOwner(partition(weights, shape, size, method, second, shares))


def _imbalance(load: np.ndarray) -> float:
    return float(load.max() / load.mean() - 1.0) if load.sum() > 0 else 0.0


@dataclass
class Balance:
    """Outcome of :func:`rebalance`: the owner map in force and what happened."""

    owner: OwnerMap
    imbalance_before: float
    imbalance: float
    repartitioned: bool
    moved: int  # particles that changed rank (all ranks)


def rebalance(particles: Particles, bucket: np.ndarray, owner, shape,
              threshold: float = 0.05, method: str = "rcb", cost: np.ndarray | None = None,
              comm=None, force: bool = False, secondary: np.ndarray | None = None,
              scales: np.ndarray | None = None) -> tuple[np.ndarray, Balance]:
    """Repartition when ``max/mean - 1`` of the rank loads exceeds ``threshold`` (or
    ``force``), keeping the old partition unless the new one is better by a quarter of
    the threshold at least (measured loads are noisy: no repartition for nothing); then
    migrate (collective, ``particles`` changed in place). ``secondary``: an integer second
    load per particle for :func:`~mps_core.parallel.partition.partition`. ``scales``: each
    rank's measured seconds per unit of ``cost`` over the ranks' mean (its slowness, as
    :class:`~mps_core.parallel.driver.PairLoad` measures it; None: all 1); the loads
    compared are then the ranks' times, load x scale, and the new partition gives rank r
    the share 1/scale_r of the weight, which balances them wherever its particles come
    from. ``owner``: the owner map (or array) in force. Returns the sorted buckets of the
    particles now held and a :class:`Balance` with the owner map to use from now on."""
    comm = get_comm(comm)
    size = int(comm.Get_size())
    bucket = np.asarray(bucket, dtype=np.int64).reshape(-1)
    weight = particle_weight(particles, cost)
    owner = as_owner_map(owner)
    scale = np.ones(size) if scales is None else np.asarray(scales, dtype=np.float64)
    shares = None if scales is None else 1.0 / scale
    before = _imbalance(rank_loads(bucket, owner, weight, comm).astype(np.float64) * scale)
    new_owner, after, changed = owner, before, False
    if before > threshold or force:
        second = None if secondary is None else particle_weight(particles, secondary)
        candidate = partition_owner(bucket, shape, method, weight, comm, second, shares)
        # each rank's load over its share: its time when the shares are its speeds
        load = rank_loads(bucket, candidate, weight, comm).astype(np.float64)
        cand_imb = _imbalance(load * scale)
        gain = before - cand_imb
        if (gain > 0.25 * threshold or (force and gain > 0)) and not candidate == new_owner:
            new_owner, after, changed = candidate, cand_imb, True
    leaving = np.count_nonzero(new_owner.owner_of(bucket, int(comm.Get_rank()))
                               != comm.Get_rank())
    moved = int(allreduce_sum(np.array([leaving], dtype=np.int64), comm)[0])
    sorted_bucket = migrate(particles, bucket, new_owner, comm)
    return sorted_bucket, Balance(owner=new_owner, imbalance_before=before, imbalance=after,
                                  repartitioned=changed, moved=moved)
