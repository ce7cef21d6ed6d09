"""Bucket search (Direct and Indirect give the brute-force neighbours) and the original MPS
operators on a regular lattice (n0, exact Laplacian of x², exact gradient of a linear field)."""

from __future__ import annotations

import numpy as np
import pytest

from mps_core.neighbours import NeighbourSearch, counting_sort
from mps_core.operators import (
    corrected_pressure_gradient,
    laplacian,
    number_density,
    pressure_gradient,
    pressure_gradient_and_laplacian,
    reference_values,
)
from mps_core.particles import Particles


def _lattice(dim, n_side, l0, jitter=0.0, seed=0):
    axes = [np.arange(n_side) * l0] * dim
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    rng = np.random.default_rng(seed)
    x = x + jitter * l0 * rng.uniform(-1, 1, x.shape)
    rng.shuffle(x)  # random memory order, as in the seed's benchmark
    return x


def _brute(x, radius):
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    return [set(np.nonzero(row < radius**2)[0]) for row in d2]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mode", ["direct", "indirect"])
def test_bucket_search_finds_exactly_the_neighbours_within_the_radius(dim, mode):
    l0 = 0.1
    x = _lattice(dim, 12 if dim == 2 else 7, l0, jitter=0.3)
    p = Particles.from_positions(x)
    search = NeighbourSearch(x.min(0), x.max(0), 2.1 * l0, mode=mode)
    nl = search.update(p)
    expected = _brute(p.x, 2.1 * l0)
    for i in range(p.size):
        got = set(nl.index[nl.start[i]:nl.start[i + 1]].tolist())
        assert got == expected[i]
    if mode == "direct":  # reordered by bucket: bucket ids non-decreasing
        assert np.all(np.diff(search.bucket) >= 0)
    # gids follow the particles through the reordering
    assert sorted(p.gid.tolist()) == list(range(p.size))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("box", ["covering", "smaller"])
def test_trimmed_direct_scan_finds_exactly_the_neighbours(dim, box):
    """Random positions, dense enough that the row runs (~150-190 candidates) are cut to
    the search sphere's chord (particles x-slab ordered within buckets); with a box smaller
    than the particles, the ones outside sit in edge buckets and the scan falls back to
    whole runs: the same list as a k-d tree."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(11 + dim)
    x = rng.uniform(0.0, 1.0, (6000 if dim == 2 else 8000, dim))
    radius = 0.09 if dim == 2 else 0.2
    p = Particles.from_positions(x)
    lo, hi = (x.min(0), x.max(0)) if box == "covering" else (x.min(0) + 0.3, x.max(0) - 0.3)
    search = NeighbourSearch(lo, hi, radius)
    nl = search.update(p)
    assert (search.outside > 0) == (box == "smaller")
    tree = cKDTree(p.x)
    for i, near in enumerate(tree.query_ball_point(p.x, radius)):
        assert set(nl.index[nl.start[i]:nl.start[i + 1]].tolist()) == set(near) - {i}


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("longest", [None, 4])
def test_one_pass_build_gives_the_two_pass_list_entry_for_entry(dim, longest):
    """A rebuild that reuses the last list scans once into chunks of rows sized by that
    list's longest row, instead of counting and then filling: the same start and index
    arrays, also when rows outgrow the chunk capacity (rescanned at their place), across
    several chunks, with masked rows and with a storage that must grow."""
    import mps_core.neighbours as nb

    rng = np.random.default_rng(5 + dim)
    x = rng.uniform(0.0, 1.0, (5000 if dim == 2 else 6000, dim))
    radius = 0.05 if dim == 2 else 0.12
    p = Particles.from_positions(x)
    search = NeighbourSearch(x.min(0), x.max(0), radius)
    search.update(p)
    rows = rng.uniform(size=p.size) < 0.8
    args = (p.x, search.window, radius, search.bucket, search.counter)
    two = nb.build_direct(*args, trim=True, rows=rows)
    assert two.pairs > 0
    old = nb.NeighbourList(two.start.copy(), two.index[: two.pairs // 2].copy(), radius,
                           max_row=-1 if longest is None else longest)
    chunk = nb.CHUNK_ENTRIES
    try:
        nb.CHUNK_ENTRIES = 64 * 40  # several chunks of rows
        one = nb.build_direct(*args, trim=True, rows=rows, reuse=old)
    finally:
        nb.CHUNK_ENTRIES = chunk
    assert np.array_equal(one.start, two.start)
    assert np.array_equal(one.index, two.index)
    assert one.max_row == int(np.diff(two.start).max())
    assert np.all(np.diff(two.start)[~rows] == 0)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("trim", [True, False])
@pytest.mark.parametrize("longest", [None, 4])
def test_branch_free_fill_gives_the_branch_fills_list_entry_for_entry(dim, trim, longest):
    """The fill that stores every candidate and advances past the hits lists what the
    fill behind a branch lists, in the same order: two-pass and one-pass builds (rows
    outgrowing the chunk's capacity included), masked rows, trimmed and whole runs, on
    a jittered lattice and on random points."""
    import mps_core.neighbours as nb

    rng = np.random.default_rng(11 + dim)
    for x in (_lattice(dim, 60 if dim == 2 else 16, 0.01, jitter=0.3, seed=dim),
              rng.uniform(0.0, 0.6 if dim == 2 else 0.16, (3600 if dim == 2 else 4096, dim))):
        p = Particles.from_positions(x)
        radius = 0.0231
        search = NeighbourSearch(x.min(0), x.max(0), radius)
        search.update(p)
        rows = rng.uniform(size=p.size) < 0.9
        args = (p.x, search.window, radius, search.bucket, search.counter)
        lists = {}
        for branchless in (False, True):
            choice = nb.FillChoice(fixed=branchless)
            two = nb.build_direct(*args, trim=trim, rows=rows, fill=choice)
            # a count and a fill: not timed against a scan
            assert choice.seconds_per_row == {False: None, True: None}
            old = nb.NeighbourList(two.start.copy(), two.index.copy(), radius,
                                   max_row=-1 if longest is None else longest)
            one = nb.build_direct(*args, trim=trim, rows=rows, reuse=old, fill=choice)
            assert choice.seconds_per_row[branchless] is not None
            assert choice.seconds_per_row[not branchless] is None
            lists[branchless] = (two, one)
        for a, b in zip(lists[False], lists[True], strict=True):
            assert a.pairs > 0
            assert np.array_equal(a.start, b.start) and np.array_equal(a.index, b.index)


def test_branch_free_fill_lists_a_run_longer_than_its_flag_buffer_in_pieces(monkeypatch):
    """The branch-free fill writes a run's hit flags into a buffer sized by the fullest
    bucket (``longest_run``); a longer run (a key rounded across a bucket edge) goes in
    pieces. With the buffer held at its floor of 64 flags and runs of about 400
    candidates (re = 5 l0), the list is the branch fill's, entry for entry."""
    import mps_core.neighbours as nb

    x = _lattice(3, 14, 0.01, jitter=0.3, seed=5)
    p = Particles.from_positions(x)
    radius = 0.05
    search = NeighbourSearch(x.min(0), x.max(0), radius)
    search.update(p)
    assert nb.longest_run(search.counter) > 4 * 64
    args = (p.x, search.window, radius, search.bucket, search.counter)
    branch = nb.build_direct(*args, trim=True, fill=nb.FillChoice(fixed=False))
    monkeypatch.setattr(nb, "longest_run", lambda counter: 1)
    pieces = nb.build_direct(*args, trim=True, fill=nb.FillChoice(fixed=True))
    reused = nb.build_direct(*args, trim=True, fill=nb.FillChoice(fixed=True),
                             reuse=nb.NeighbourList(branch.start.copy(), branch.index.copy(),
                                                    radius))
    assert branch.pairs > 100 * p.size
    for b in (pieces, reused):
        assert np.array_equal(b.start, branch.start) and np.array_equal(b.index, branch.index)


def test_fill_choice_keeps_the_faster_loop_and_times_the_other_every_retry_builds():
    from mps_core.neighbours import FillChoice

    choice = FillChoice()
    picks = []
    for _ in range(3 * FillChoice.RETRY):
        branchless = choice.pick()
        picks.append(branchless)
        # the branch-free loop is the faster here: 5 against 8 s per 10 rows
        choice.record(branchless, 5.0 if branchless else 8.0, 10)
    assert picks[0] is False and picks[1] is True  # each loop timed once first
    retries = [k for k in range(2, len(picks)) if not picks[k]]
    assert retries == [k - 1 for k in range(FillChoice.RETRY, len(picks) + 1,
                                            FillChoice.RETRY)]
    assert choice.seconds_per_row == {False: 0.8, True: 0.5}
    choice.record(True, 9.0, 10)  # the flow changed: the branch is faster now
    assert choice.pick() is False
    choice.record(True, 1.0, 0)  # an empty build tells nothing
    assert choice.seconds_per_row[True] == 0.9


def test_counting_sort_gives_the_seed_counter_array():
    # the seed's example: buckets 0..3 holding 2, 1, 0, 3 particles
    bucket = np.array([3, 0, 1, 3, 0, 3])
    order, counter = counting_sort(bucket, 4)
    assert counter.tolist() == [0, 2, 3, 3, 6]
    assert bucket[order].tolist() == [0, 0, 1, 3, 3, 3]


@pytest.mark.parametrize("dim", [2, 3])
def test_number_density_of_an_interior_lattice_particle_is_n0(dim):
    l0, re = 0.1, 3.1 * 0.1
    x = _lattice(dim, 15 if dim == 2 else 9, l0)
    p = Particles.from_positions(x)
    nl = NeighbourSearch(x.min(0), x.max(0), re, "direct").update(p)
    n = np.zeros(p.size)
    number_density(p.x, nl.start, nl.index, re, n)
    n0, _ = reference_values(l0, re, dim)
    centre = np.argmin(((p.x - p.x.mean(0)) ** 2).sum(1))
    assert n[centre] == pytest.approx(n0, rel=1e-12)
    assert n.max() == pytest.approx(n0, rel=1e-12)  # nobody has more than a full shell


@pytest.mark.parametrize("dim", [2, 3])
def test_original_operators_are_exact_on_the_regular_lattice_for_low_order_fields(dim):
    l0, re = 0.1, 3.1 * 0.1
    x = _lattice(dim, 15 if dim == 2 else 9, l0)
    p = Particles.from_positions(x)
    nl = NeighbourSearch(x.min(0), x.max(0), re, "direct").update(p)
    n0, lam0 = reference_values(l0, re, dim)
    interior = np.all((p.x > p.x.min(0) + re) & (p.x < p.x.max(0) - re), axis=1)
    active = np.ones(p.size, dtype=np.bool_)
    lap = np.zeros((p.size, 1))
    laplacian(p.x, (p.x[:, :1] ** 2).copy(), nl.start, nl.index, re, n0, lam0, active, lap)
    np.testing.assert_allclose(lap[interior, 0], 2.0, rtol=1e-10)
    grad = np.zeros((p.size, dim))
    pressure_gradient(p.x, 3.0 * p.x[:, 0].copy() + 1.0, nl.start, nl.index, re, n0, active, 1,
                      grad)
    np.testing.assert_allclose(grad[interior, 0], 3.0, rtol=1e-10)
    np.testing.assert_allclose(grad[interior, 1:], 0.0, atol=1e-9)


@pytest.mark.parametrize("rebuild", ["step", "auto"])
def test_dummies_walls_carried_through_rebuilds_are_the_scans_choice(rebuild):
    """The dummies' wall particles are found by a bucket scan at the first build and then
    carried through every reordering (walls and dummies never move and the sorts are
    stable): after a 2D dam break has rebuilt its list many times and reordered its
    particles, they are the walls a fresh scan picks, ties included."""
    from mps_core.geometry import dam_break
    from mps_core.params import Params
    from mps_core.particles import DUMMY, WALL
    from mps_core.simulation import Simulation

    l0 = 0.02
    params = Params(l0=l0, dim=2, re_factor=2.1, rebuild=rebuild,
                    skin=0.2 if rebuild == "auto" else 0.0, c=15.0)
    sim = Simulation(dam_break(0.2, l0, params.re_max, dim=2, tank_length=0.4), params)
    sim.run(0.15)
    assert sim.rebuilds > 5
    pt = sim.particles
    fresh = sim.search.nearest(pt, DUMMY, WALL)
    carried = sim._state.dummy_wall
    assert np.array_equal(carried, fresh)
    dummies = pt.kind == DUMMY
    wall = carried[dummies]
    assert np.mean(wall >= 0) > 0.9  # (outer corner dummies have none within the radius)
    assert np.all(pt.kind[wall[wall >= 0]] == WALL)
    assert np.all(carried[~dummies] == -1)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("trim", [True, False])
def test_a_list_over_the_window_of_the_particles_buckets_equals_the_whole_grids(dim, trim):
    """A rank's rows fill a corner of the domain's bucket grid: its sort, list build and
    wall scan run over the window of its buckets (``bucket_window``), whose counters have
    the window's size, and give the whole grid's list entry for entry (the slab geometry
    is computed in the whole grid) and the same nearest particles."""
    from mps_core.neighbours import (
        BucketGrid,
        bucket_of,
        bucket_order,
        bucket_window,
        build_direct,
        build_indirect,
        nearest_of_kind_direct,
    )

    rng = np.random.default_rng(11 + dim)
    n = 4000 if dim == 2 else 6000
    x = 0.2 + 0.3 * rng.uniform(0.0, 1.0, (n, dim))  # a corner of the unit box
    radius = 0.02 if dim == 2 else 0.05
    grid = BucketGrid.covering(np.zeros(dim), np.ones(dim), radius)
    p = Particles.from_positions(x)
    p.gid = rng.permutation(n).astype(np.int64)
    p.kind[rng.uniform(size=n) < 0.2] = 1
    bucket = np.empty(n, dtype=np.int64)
    assert bucket_of(p.x, grid.lo, grid.side, grid.shape, bucket) == 0
    order, counter = bucket_order(p.x, bucket, grid, p.gid)
    p.permute(order)
    bucket = bucket[order]
    window, same, ids, outside = bucket_window(grid, p.x)
    assert np.array_equal(same, bucket) and outside == 0
    assert window.count < grid.count / 8 and np.all(np.diff(ids) >= 0)
    _, wcounter = counting_sort(ids, window.count)
    assert wcounter.size == window.count + 1
    whole = build_direct(p.x, grid, radius, bucket, counter, trim=trim)
    part = build_direct(p.x, window, radius, ids, wcounter, trim=trim)
    assert whole.pairs > 10 * n
    assert np.array_equal(part.start, whole.start) and np.array_equal(part.index, whole.index)
    linked = build_indirect(p.x, window, radius, ids)
    assert np.array_equal(linked.start, whole.start)
    near = nearest_of_kind_direct(p.x, p.kind, grid, bucket, counter, radius, 0, 1)
    assert np.array_equal(nearest_of_kind_direct(p.x, p.kind, window, ids, wcounter, radius,
                                                 0, 1), near)
    with pytest.raises(ValueError, match="outside the grid"):
        grid.window(np.zeros(3, dtype=np.int64), grid.shape)
    # a serial search in 'direct' mode sorts and lists over its particles' window too
    search = NeighbourSearch(np.zeros(dim), np.ones(dim), radius)
    q = Particles.from_positions(p.x.copy())  # already in order: the sort keeps it
    q.gid = p.gid.copy()
    nl = search.update(q)
    assert search.window.count == window.count and search.counter.size == window.count + 1
    assert np.array_equal(q.gid, p.gid)  # the order of bucket_order over the whole grid
    assert np.array_equal(nl.start, whole.start) and np.array_equal(nl.index, whole.index)


def _gradient_case(dim, jitter, seed=1):
    l0, re = 0.1, 2.1 * 0.1
    x = _lattice(dim, 14 if dim == 2 else 8, l0, jitter=jitter, seed=seed)
    p = Particles.from_positions(x)
    nl = NeighbourSearch(x.min(0) - l0, x.max(0) + l0, re, "direct").update(p)
    n0, _ = reference_values(l0, re, dim)
    interior = np.all((p.x > x.min(0) + re + l0) & (p.x < x.max(0) - re - l0), axis=1)
    return p, nl, re, n0, interior


@pytest.mark.parametrize("dim", [2, 3])
def test_corrected_gradient_is_exact_for_a_linear_field_on_a_perturbed_lattice(dim):
    """C_i <∇P>_i^MPS with the (P_j - P_i) form: the gradient of P = 1 + b·x to round-off at
    every interior particle of a lattice jittered by up to 0.3 l0, where the plain MPS
    gradient is off by several per cent."""
    p, nl, re, n0, interior = _gradient_case(dim, 0.3)
    b = np.array([3.0, -2.0, 0.5][:dim])
    pres = 1.0 + p.x @ b
    active = np.ones(p.size, dtype=np.bool_)
    out = np.zeros((p.size, dim))
    corrected_pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, 2, active, out)
    np.testing.assert_allclose(out[interior], np.broadcast_to(b, out[interior].shape),
                               rtol=1e-10, atol=1e-10)
    plain = np.zeros((p.size, dim))
    corrected_pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, 2,
                                np.zeros(p.size, dtype=np.bool_), plain)
    err = np.abs(plain[interior] - b).max() / np.abs(b).max()
    assert err > 0.05, f"the plain gradient is already exact ({err:.3g}): a weak test"


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("form", [0, 1])
def test_corrected_gradient_is_the_mps_gradient_on_the_lattice_and_where_not_corrected(dim,
                                                                                    form):
    """C_i = I on the regular lattice (the corrected gradient equals the MPS one there, both
    forms); with ``correct`` False, and at a row whose neighbourhood is too sparse for a
    well-conditioned C_i, the kernel gives the MPS gradient on any arrangement."""
    rng = np.random.default_rng(5)
    for jitter, correct_all in ((0.0, True), (0.3, False)):
        p, nl, re, n0, interior = _gradient_case(dim, jitter)
        pres = rng.uniform(0.0, 1.0, p.size)
        active = np.ones(p.size, dtype=np.bool_)
        ref = np.zeros((p.size, dim))
        pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form, ref)
        out = np.zeros((p.size, dim))
        correct = np.full(p.size, correct_all)
        corrected_pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form,
                                    correct, out)
        rows = interior if correct_all else slice(None)
        np.testing.assert_allclose(out[rows], ref[rows], rtol=1e-9,
                                   atol=1e-12 * np.abs(ref).max())
    # a corner particle (a quarter or an eighth of a neighbourhood): det(C⁻¹) < 1/2, kept
    p, nl, re, n0, _ = _gradient_case(dim, 0.0)
    corner = np.argmin(p.x.sum(1))
    pres = rng.uniform(0.0, 1.0, p.size)
    active = np.ones(p.size, dtype=np.bool_)
    ref = np.zeros((p.size, dim))
    out = np.zeros((p.size, dim))
    pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form, ref)
    corrected_pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form, active,
                                out)
    np.testing.assert_allclose(out[corner], ref[corner], rtol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("form", [0, 1, 2])
def test_fused_gradient_and_laplacian_are_the_two_passes(dim, form):
    """One pass for <∇P> (plain, masked, corrected) and the MPS Laplacian of a vector field
    at re gives what the two kernels give apart, to round-off, on a jittered lattice with
    dummy-like neighbours masked out of the Laplacian and inactive rows."""
    rng = np.random.default_rng(7)
    p, nl, re, n0, _ = _gradient_case(dim, 0.3)
    _, lam0 = reference_values(0.1, re, dim)
    n = p.size
    pres = rng.uniform(0.0, 1.0e3, n)
    u = rng.normal(size=(n, dim))
    include = rng.uniform(size=n) > 0.1
    active = rng.uniform(size=n) > 0.1
    lap_ref = np.zeros((n, dim))
    laplacian(p.x, u, nl.start, nl.index, re, n0, lam0, active, lap_ref, include=include)
    assert np.abs(lap_ref).max() > 1.0  # a real Laplacian to compare
    for grad_mask, correct in ((None, None), (include, None), (None, active)):
        ref = np.zeros((n, dim))
        if correct is None:
            pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form, ref,
                              include=grad_mask)
        else:
            corrected_pressure_gradient(p.x, pres, nl.start, nl.index, re, n0, active, form,
                                        correct, ref, include=grad_mask)
        grad = np.full((n, dim), np.nan)
        lap = np.full((n, dim), np.nan)
        pressure_gradient_and_laplacian(p.x, pres, u, nl.start, nl.index, re, n0, lam0,
                                        active, form, grad, lap, include=grad_mask,
                                        f_include=include, correct=correct)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(grad, ref, rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(lap, lap_ref, rtol=1e-10,
                                   atol=1e-12 * np.abs(lap_ref).max())
    with pytest.raises(ValueError, match="one array"):  # two masks: not one pass's gather
        pressure_gradient_and_laplacian(p.x, pres, u, nl.start, nl.index, re, n0, lam0,
                                        active, form, grad, lap, include=include.copy(),
                                        f_include=include)
