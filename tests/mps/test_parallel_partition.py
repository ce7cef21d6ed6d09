"""Bucket partitions (serial, pure functions): balance under the 5 % threshold on skewed
weights, within the bucket-granularity bound, deterministic, every bucket owned once,
compact parts; the halo tables that a partition implies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from mps_core.parallel import HaloPlan, imbalance, partition, partition_metis
from mps_core.parallel.partition import (
    balance_bound,
    bucket_coords,
    hilbert_key,
    morton_key,
    partition_sfc,
)

RANKS = [2, 3, 4, 7]
METHODS = ["rcb", "sfc"]
SHAPES = [(40, 24, 12), (64, 40, 1)]  # a 3D run-up box and a 2D section


def skewed(shape, seed=0):
    """Particle counts per bucket of a wave piled up against one side: a dense column in
    the lower third of x, water only below mid-height, air (empty buckets) above."""
    rng = np.random.default_rng(seed)
    c = bucket_coords(shape).astype(float)
    depth = c[2] < 0.5 * shape[2] if shape[2] > 1 else c[1] < 0.5 * shape[1]
    mean = 3.0 + 40.0 * np.exp(-((c[0] - 0.2 * shape[0]) / (0.1 * shape[0])) ** 2)
    return rng.poisson(mean * depth)


def pieces(owner, shape, rank):
    """Buckets of a part outside its largest face-connected piece, and the part's size."""
    mask = (owner == rank).reshape(tuple(int(s) for s in shape[::-1]))
    labels, n = ndimage.label(mask)
    sizes = np.bincount(labels.ravel())[1:]
    return int(sizes.sum() - (sizes.max() if n else 0)), int(mask.sum())


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("nranks", RANKS)
@pytest.mark.parametrize("method", METHODS)
def test_partition_of_skewed_weights_is_balanced_within_five_percent(method, nranks, shape):
    w = skewed(shape)
    owner = partition(w, shape, nranks, method)
    assert imbalance(w, owner, nranks) < 0.05
    # and the bucket-granularity bound holds (it is far below 5 % at this size)
    assert imbalance(w, owner, nranks) <= balance_bound(w, nranks, method) + 1e-12
    assert balance_bound(w, nranks, method) < 0.05


@pytest.mark.parametrize("method", METHODS)
def test_balance_is_limited_only_by_the_heaviest_bucket(method):
    # 7 ranks on 60 buckets, one of which holds a fifth of the weight: no partition can
    # reach 5 %, and the result stays within the granularity bound
    rng = np.random.default_rng(1)
    shape = (5, 4, 3)
    w = rng.integers(1, 10, 60).astype(float)
    w[17] = 0.25 * w.sum()
    owner = partition(w, shape, 7, method)
    bound = balance_bound(w, 7, method)
    assert bound > 0.05
    assert imbalance(w, owner, 7) <= bound + 1e-12


@pytest.mark.parametrize("nranks", RANKS)
@pytest.mark.parametrize("method", METHODS)
def test_every_bucket_is_owned_by_exactly_one_valid_rank_and_every_rank_gets_work(method,
                                                                                 nranks):
    shape = SHAPES[0]
    w = skewed(shape)
    owner = partition(w, shape, nranks, method)
    assert owner.shape == (int(np.prod(shape)),) and owner.dtype == np.int32
    assert owner.min() >= 0 and owner.max() < nranks
    assert np.all(np.bincount(owner, weights=w, minlength=nranks) > 0)


@pytest.mark.parametrize("method", METHODS)
def test_partition_is_deterministic_and_ignores_the_weight_dtype(method):
    shape = SHAPES[0]
    w = skewed(shape, seed=3)
    first = partition(w, shape, 7, method)
    assert np.array_equal(first, partition(w.copy(), shape, 7, method))
    assert np.array_equal(first, partition(w.astype(np.float64), shape, 7, method))


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("nranks", RANKS)
def test_rcb_parts_are_connected_up_to_stray_staircase_buckets(nranks, shape):
    # cuts follow a staircase through one bucket plane; a step can strand a bucket or two
    w = skewed(shape) + 1  # every bucket weighted: connectivity is about the geometry
    owner = partition(w, shape, nranks, "rcb")
    stray = [pieces(owner, shape, r)[0] for r in range(nranks)]
    assert sum(stray) <= 0.001 * owner.size


@pytest.mark.parametrize("curve", ["hilbert", "morton"])
@pytest.mark.parametrize("nranks", RANKS)
def test_sfc_parts_are_contiguous_ranges_of_the_curve(curve, nranks):
    shape = SHAPES[0]
    w = skewed(shape)
    owner = partition_sfc(w, shape, nranks, curve=curve)
    key = (hilbert_key if curve == "hilbert" else morton_key)(np.asarray(shape))
    along = owner[np.argsort(key)]
    assert np.all(np.diff(along) >= 0)  # ranks 0, 1, ... follow each other along the curve


@pytest.mark.parametrize("shape", [(16, 16, 16), (32, 32, 1), (8, 8, 8)])
def test_hilbert_curve_steps_to_a_face_neighbour_so_its_chunks_are_connected(shape):
    key = hilbert_key(np.asarray(shape))
    assert np.unique(key).size == key.size
    c = bucket_coords(shape)[:, np.argsort(key)]
    assert np.all(np.abs(np.diff(c, axis=1)).sum(axis=0) == 1)
    owner = partition_sfc(np.ones(key.size), shape, 7)
    assert all(pieces(owner, shape, r)[0] == 0 for r in range(7))


def test_imbalance_is_max_over_mean_minus_one():
    w = np.array([1.0, 1.0, 1.0, 3.0])
    assert imbalance(w, np.array([0, 0, 0, 1]), 2) == pytest.approx(0.0)
    assert imbalance(w, np.array([0, 1, 1, 1]), 2) == pytest.approx(5.0 / 3.0 - 1.0)
    assert imbalance(np.zeros(4), np.zeros(4, dtype=int), 2) == 0.0


def test_empty_grid_and_more_ranks_than_buckets_still_give_a_valid_owner():
    for method in METHODS:
        owner = partition(np.zeros(24), (4, 3, 2), 3, method)  # no weight: split buckets
        if method == "rcb":  # geometric cuts at the share of the longest side: 1/3, 1/2
            assert np.bincount(owner, minlength=3).tolist() == [6, 12, 6]
        else:
            assert sorted(np.bincount(owner, minlength=3).tolist()) == [8, 8, 8]
        owner = partition(np.ones(3), (3, 1, 1), 5, method)
        assert owner.min() >= 0 and owner.max() < 5 and np.unique(owner).size == 3


def test_metis_without_pymetis_raises_a_clear_import_error():
    try:
        import pymetis  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pymetis"):
            partition_metis(np.ones(8), (2, 2, 2), 2)
    else:
        owner = partition_metis(skewed(SHAPES[0]), SHAPES[0], 4)
        assert owner.min() == 0 and owner.max() == 3


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="weights"):
        partition(np.ones(5), (2, 2, 2), 2)
    with pytest.raises(ValueError, match="method"):
        partition(np.ones(8), (2, 2, 2), 2, "spectral")
    with pytest.raises(ValueError, match=">= 0"):
        partition(-np.ones(8), (2, 2, 2), 2)


# halo tables (pure) -------------------------------------------------------------------
def test_halo_plan_sends_each_rank_the_buckets_that_touch_its_own():
    # 1D row of 6 buckets: rank 0 owns 0-2, rank 1 owns 3-5; counts 2,0,1 | 4,1,3
    shape = (6, 1, 1)
    owner = np.array([0, 0, 0, 1, 1, 1])
    counts = np.array([2, 0, 1, 4, 1, 3])
    p0 = HaloPlan.build(shape, owner, 0, 2, counts)
    p1 = HaloPlan.build(shape, owner, 1, 2, counts)
    assert p0.send_buckets.tolist() == [2] and p0.ghost_buckets.tolist() == [3]
    assert p1.send_buckets.tolist() == [3] and p1.ghost_buckets.tolist() == [2]
    assert p0.send_counts.tolist() == [0, 1] and p0.send_index.tolist() == [2]
    assert p1.send_counts.tolist() == [4, 0] and p1.send_index.tolist() == [0, 1, 2, 3]
    assert p0.n_owned == 3 and p1.n_owned == 8


@pytest.mark.parametrize("shape", [(9, 7, 5), (12, 9, 1)])
def test_halo_plans_of_all_ranks_agree_on_every_bucket_pair(shape):
    # what rank s sends to r is exactly what r expects from s, for a 4-rank partition
    w = skewed(shape)
    owner = partition(w, shape, 4, "rcb")
    plans = [HaloPlan.build(shape, owner, r, 4, w) for r in range(4)]
    for s in range(4):
        sent = np.split(plans[s].send_buckets, np.cumsum(plans[s].send_bucket_counts)[:-1])
        for r in range(4):
            got = np.split(plans[r].ghost_buckets,
                           np.cumsum(plans[r].ghost_bucket_counts)[:-1])[s]
            assert np.array_equal(sent[r], got)
            assert np.all(owner[got] == s)
    assert all(p.send_bucket_counts[p.rank] == 0 for p in plans)


def test_halo_plan_matches_until_owner_or_occupancy_changes():
    shape = (9, 7, 5)
    w = skewed(shape)
    owner = partition(w, shape, 3, "sfc")
    plan = HaloPlan.build(shape, owner, 1, 3, w)
    assert plan.matches(owner, w)
    other = w.copy()
    other[owner != 1] += 1  # other ranks' occupancy is not this plan's
    assert plan.matches(owner, other)
    mine = w.copy()
    mine[np.flatnonzero(owner == 1)[0]] += 1
    assert not plan.matches(owner, mine)
    assert not plan.matches(partition(w, shape, 3, "rcb"), w)


def water_and_walls(shape):
    """Bucket weights of a dam break: a water column in the lowest x quarter (heavy
    buckets, every one fluid) inside a tank whose walls and dummies line every face
    (lighter buckets, no fluid); returns (total load, fluid count) per bucket."""
    c = bucket_coords(shape)
    water = (c[0] < shape[0] // 4) & (c[2] < shape[2] // 2)
    wall = ((c[0] < 2) | (c[0] >= shape[0] - 2) | (c[1] < 2) | (c[1] >= shape[1] - 2)
            | (c[2] < 2))
    fluid = np.where(water & ~wall, 12, 0)
    load = fluid * 40 + np.where(wall, 12 * 25, 0)
    return load, fluid


@pytest.mark.parametrize("nranks,water_imbalance", [(2, 0.05), (4, 0.3)])
def test_two_constraint_rcb_splits_the_water_as_well_as_the_total_load(nranks,
                                                                       water_imbalance):
    """2 ranks: the cut along y halves both. 4 ranks: inside a half no single plane halves
    both (the heavy side walls pull the y cut off centre, a z cut leaves 5/8 of the water
    below it), so the water is split 5:3 in each half, where the plain cuts give one rank
    2.3x its share."""
    shape = (48, 16, 20)
    load, fluid = water_and_walls(shape)
    plain = partition(load, shape, nranks, "rcb")
    both = partition(load, shape, nranks, "rcb", secondary=fluid)
    bound = balance_bound(load, nranks, "rcb")
    # the longest-axis cut leaves all the water on the ranks of the low-x side
    assert imbalance(fluid, plain, nranks) > 0.95
    assert imbalance(fluid, both, nranks) < water_imbalance
    assert imbalance(load, both, nranks) <= max(0.05, bound)
    assert np.array_equal(both, partition(load, shape, nranks, "rcb", secondary=fluid))


def test_secondary_weight_of_zero_keeps_the_plain_rcb_cut():
    shape = (40, 24, 12)
    w = skewed(shape)
    assert np.array_equal(partition(w, shape, 3, "rcb"),
                          partition(w, shape, 3, "rcb", secondary=np.zeros_like(w)))


def test_halo_plan_for_a_new_occupancy_is_the_plan_built_afresh():
    """HaloPlan.with_counts (same owner array, new bucket counts) keeps the bucket tables
    and recomputes the rows to send: every table equals a fresh build's."""
    shape = (9, 7, 5)
    w = skewed(shape)
    owner = partition(w, shape, 3, "rcb")
    rng = np.random.default_rng(3)
    for rank in range(3):
        plan = HaloPlan.build(shape, owner, rank, 3, w)
        counts = rng.integers(0, 9, w.size)
        fresh = HaloPlan.build(shape, owner, rank, 3, counts)
        moved = plan.with_counts(counts)
        for name in ("counts", "send_buckets", "send_bucket_counts", "ghost_buckets",
                     "ghost_bucket_counts", "send_index", "send_counts", "owner"):
            assert np.array_equal(getattr(moved, name), getattr(fresh, name)), name
        assert moved.matches(owner, counts) and not plan.matches(owner, counts)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("nranks", [2, 3, 4])
def test_ranks_shares_of_the_weight_follow_their_target_shares(method, nranks):
    """A rank twice as fast gets twice the weight: with ``shares`` (the ranks' speeds,
    1/s_r of the measured slowness) each rank's load over its share is balanced within
    the granularity bound, and equal shares give the plain partition."""
    shape = SHAPES[0]
    w = skewed(shape)
    shares = np.arange(1, nranks + 1, dtype=float)[::-1]  # rank 0 the fastest
    owner = partition(w, shape, nranks, method, shares=shares)
    load = np.bincount(owner, weights=w, minlength=nranks)
    frac = load / load.sum()
    assert np.allclose(frac, shares / shares.sum(), atol=0.01)
    assert imbalance(w, owner, nranks, shares) <= balance_bound(w, nranks, method) + 1e-9
    assert imbalance(w, owner, nranks) > 0.2  # unequal parts by the equal measure
    assert np.array_equal(partition(w, shape, nranks, method, shares=np.full(nranks, 2.0)),
                          partition(w, shape, nranks, method))
    with pytest.raises(ValueError, match="shares"):
        partition(w, shape, nranks, method, shares=np.zeros(nranks))
