"""Owner maps (serial): the RCB cut tree built from histograms gives every bucket the rank
that a direct sort of the documented bisection rule gives, from particles as from bucket
sums; the SFC split keys found by bisection give the chunks of a direct sort along the
curve; each rank's bucket list is exactly its part; the maps' sizes follow the rank count,
not the grid. (The same maps from particles spread over ranks: test_parallel_mpi.)"""

from __future__ import annotations

import numpy as np
import pytest

from mps_core.parallel import HaloPlan
from mps_core.parallel.ownermap import (
    CutTree,
    DenseOwner,
    SplitCurve,
    as_owner_map,
    bucket_xyz,
    rcb_tree,
    sfc_splits,
)
from mps_core.parallel.partition import (
    SECONDARY_SLACK,
    bucket_coords,
    hilbert_coords,
    hilbert_key,
    morton_coords,
    morton_key,
)


def rcb_by_sorting(w, shape, nranks, w2=None, shares=None):
    """The bisection rule of partition_rcb done directly: order a node's buckets along its
    longest weighted extent (ties by the other axes, longer first), cut at the nearest
    bucket boundary to the share k1/k; with w2, of the three axes take the first (by
    length) whose cut splits w2 within SECONDARY_SLACK of the best. Weighted nodes only."""
    shape = np.asarray(shape)
    share = np.ones(nranks) if shares is None else np.asarray(shares, dtype=float)
    c = bucket_coords(shape)
    owner = np.zeros(w.size, dtype=np.int32)
    stack = [(np.arange(w.size), 0, nranks)]
    while stack:
        ids, r0, k = stack.pop()
        if k == 1:
            owner[ids] = r0
            continue
        ww = w[ids]
        occ = c[:, ids][:, ww > 0]
        ext = occ.max(axis=1) - occ.min(axis=1)
        k1 = k // 2
        frac = share[r0:r0 + k1].sum() / share[r0:r0 + k].sum()
        axes = sorted(range(3), key=lambda a: (-ext[a], a))
        cands = []
        for axis in axes if w2 is not None else axes[:1]:
            rest = [a for a in axes if a != axis]
            key = (c[axis, ids] * shape[rest[0]] + c[rest[0], ids]) * shape[rest[1]] \
                + c[rest[1], ids]
            order = np.argsort(key)
            cum = np.cumsum(ww[order])
            target = cum[-1] * frac
            i = int(np.searchsorted(cum, target))
            below = cum[i - 1] if i > 0 else 0.0
            cut = i if target - below <= cum[i] - target else i + 1
            miss = 0.0 if w2 is None else abs(w2[ids][order][:cut].sum()
                                              / w2[ids].sum() - frac)
            cands.append((miss, order, cut))
        best = min(m for m, _, _ in cands)
        _, order, cut = next(x for x in cands if x[0] <= best + SECONDARY_SLACK)
        stack += [(ids[order[cut:]], r0 + k1, k - k1), (ids[order[:cut]], r0, k1)]
    return owner


def weights(shape, rng, fill=0.6):
    nb = int(np.prod(shape))
    return (rng.integers(1, 9, nb) * (rng.random(nb) < fill)).astype(float)


@pytest.mark.parametrize("seed", range(40))
def test_the_cut_tree_gives_every_bucket_the_rank_of_the_bisection_rule(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in rng.integers(2, 12, 3))
    w = weights(shape, rng, fill=rng.uniform(0.05, 1.0))
    nranks = int(rng.integers(2, 10))
    w2 = rng.integers(1, 4, w.size) * (w > 0) if seed % 2 else None
    shares = rng.uniform(0.5, 2.0, nranks) if seed % 3 == 0 else None
    tree = rcb_tree(bucket_coords(shape), w, shape, nranks, secondary=w2, shares=shares)
    assert np.array_equal(tree.dense(), rcb_by_sorting(w, shape, nranks, w2, shares))


def test_a_tree_from_particles_equals_the_tree_from_their_bucket_sums():
    rng = np.random.default_rng(3)
    shape = (17, 11, 6)
    nb = int(np.prod(shape))
    bucket = rng.integers(0, nb // 3, 5000) * 3  # every third bucket holds particles
    weight = rng.integers(1, 4, bucket.size)
    summed = np.bincount(bucket, weights=weight, minlength=nb)
    a = rcb_tree(bucket_xyz(bucket, shape), weight, shape, 6)
    b = rcb_tree(bucket_coords(shape), summed, shape, 6)
    assert a == b and a.checksum() == b.checksum()
    assert not a == rcb_tree(bucket_coords(shape), summed, shape, 5)


@pytest.mark.parametrize("nranks", [1, 2, 5, 8])
def test_each_ranks_bucket_list_is_exactly_its_part(nranks):
    rng = np.random.default_rng(nranks)
    shape = (23, 9, 7)
    w = weights(shape, rng, 0.3)
    tree = rcb_tree(bucket_coords(shape), w, shape, nranks)
    owner = tree.dense()
    for r in range(nranks):
        mine = tree.owned_buckets(r)
        assert np.array_equal(mine, np.flatnonzero(owner == r))
        lo, hi = tree.box_lo[r], tree.box_hi[r]  # the box holds the part
        c = bucket_xyz(mine, shape)
        assert np.all((c >= lo[:, None]) & (c < hi[:, None]))
        # the caller's own buckets first, from the mask over its box: the same owners
        assert np.array_equal(tree.owner_of(np.arange(owner.size), r), owner)
        assert np.array_equal(tree.is_mine(np.arange(owner.size), r), owner == r)
    assert np.array_equal(np.sort(np.concatenate([tree.owned_buckets(r)
                                                  for r in range(nranks)])),
                          np.arange(owner.size))


def test_the_tree_holds_numbers_per_rank_not_per_bucket():
    # 4.1e9 buckets (more than int32 can number, the seed's scale per 1000 nodes), 2000
    # particles in a corner: the tree is built and queried without an array over the grid
    shape = (1600, 1600, 1600)
    rng = np.random.default_rng(0)
    xyz = rng.integers(0, 50, (3, 2000))
    tree = rcb_tree(xyz, np.ones(2000), shape, 16)
    held = sum(a.nbytes for a in (tree.perm, tree.threshold, tree.child, tree.box_lo,
                                  tree.box_hi))
    assert held < 16 * 200
    b = xyz[0] + shape[0] * (xyz[1] + shape[1] * xyz[2])
    counts = np.bincount(tree.owner_of(b), minlength=16)
    assert counts.sum() == 2000 and counts.max() - counts.min() <= 40  # balanced
    assert tree.owner_of(np.array([int(np.prod(shape)) - 1])).size == 1


def test_a_halo_plan_is_the_same_from_the_tree_and_from_its_owner_array():
    rng = np.random.default_rng(5)
    shape = (14, 10, 6)
    w = weights(shape, rng, 0.5)
    tree = rcb_tree(bucket_coords(shape), w, shape, 4)
    dense = DenseOwner(tree.dense())
    for r in range(4):
        a = HaloPlan.build(shape, tree, r, 4, w)
        b = HaloPlan.build(shape, dense, r, 4, w)
        for name in ("mine", "counts", "send_buckets", "send_bucket_counts",
                     "ghost_buckets", "ghost_bucket_counts", "send_index", "send_counts"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (r, name)
        assert a.matches(tree, w) and not a.matches(dense, w)  # another kind of map


def test_owner_arrays_are_wrapped_and_maps_pass_through():
    owner = np.array([0, 1, 1, 0])
    m = as_owner_map(owner)
    assert isinstance(m, DenseOwner) and m.owned_buckets(1).tolist() == [1, 2]
    assert as_owner_map(m) is m
    tree = rcb_tree(bucket_coords((4, 1, 1)), np.ones(4), (4, 1, 1), 2)
    assert isinstance(as_owner_map(tree), CutTree)
    assert tree.dense().tolist() == [0, 0, 1, 1]
    with pytest.raises(ValueError, match="weights"):
        rcb_tree(bucket_coords((4, 1, 1)), np.ones(3), (4, 1, 1), 2)
    with pytest.raises(ValueError, match=">= 0"):
        rcb_tree(bucket_coords((4, 1, 1)), -np.ones(4), (4, 1, 1), 2)


def sfc_by_sorting(w, shape, nranks, curve, shares=None):
    """Chunks of the documented rule done directly: buckets sorted along the curve, each
    cut at the nearest bucket boundary to the cumulative share (no weight: one per bucket)."""
    key = (hilbert_key if curve == "hilbert" else morton_key)(np.asarray(shape))
    order = np.argsort(key)
    ws = w[order] if w.sum() > 0 else np.ones(w.size)
    cum = np.cumsum(ws)
    share = np.cumsum(np.ones(nranks) if shares is None else shares)
    cuts = []
    for r in range(1, nranks):
        target = cum[-1] * share[r - 1] / share[-1]
        i = int(np.searchsorted(cum, target))
        if i >= cum.size:
            cuts.append(cum.size)
            continue
        below = cum[i - 1] if i > 0 else 0.0
        cuts.append(i if target - below <= cum[i] - target else i + 1)
    cuts = np.maximum.accumulate(np.array(cuts, dtype=np.int64))
    owner = np.empty(w.size, dtype=np.int32)
    owner[order] = np.searchsorted(cuts, np.arange(w.size), side="right")
    return owner


@pytest.mark.parametrize("curve", ["hilbert", "morton"])
def test_curve_positions_decode_to_their_buckets(curve):
    rng = np.random.default_rng(4)
    for _ in range(10):
        shape = tuple(int(v) for v in rng.integers(1, 23, 3))
        key = (hilbert_key if curve == "hilbert" else morton_key)(np.asarray(shape))
        coords = (hilbert_coords if curve == "hilbert" else morton_coords)(key, shape)
        assert np.array_equal(coords, bucket_coords(shape))


@pytest.mark.parametrize("seed", range(30))
def test_split_keys_give_the_chunks_of_a_direct_sort_along_the_curve(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in rng.integers(1, 13, 3))
    w = weights(shape, rng, fill=rng.uniform(0.05, 1.0)) if seed % 5 else \
        np.zeros(int(np.prod(shape)))  # no weight: one per bucket
    nranks = int(rng.integers(2, 9))
    curve = "hilbert" if seed % 2 else "morton"
    shares = rng.uniform(0.5, 2.0, nranks) if seed % 3 == 0 else None
    split = sfc_splits(bucket_coords(shape), w, shape, nranks, curve=curve, shares=shares)
    owner = split.dense()
    assert np.array_equal(owner, sfc_by_sorting(w, shape, nranks, curve, shares))
    assert split.splits.size == nranks - 1  # the map: one key per cut
    for r in range(nranks):  # each rank's buckets from the curve's cubes of its keys
        assert np.array_equal(split.owned_buckets(r), np.flatnonzero(owner == r))
        assert np.array_equal(split.is_mine(np.arange(owner.size), r), owner == r)
    plan = HaloPlan.build(shape, split, 0, nranks, np.ones(owner.size, dtype=np.int64))
    dense = HaloPlan.build(shape, DenseOwner(owner), 0, nranks,
                           np.ones(owner.size, dtype=np.int64))
    assert np.array_equal(plan.send_buckets, dense.send_buckets)
    assert np.array_equal(plan.ghost_buckets, dense.ghost_buckets)
    assert isinstance(as_owner_map(split), SplitCurve)
