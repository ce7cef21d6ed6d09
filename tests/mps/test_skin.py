"""The list's rebuild tests (:mod:`mps_core.skin`): the relative test's bound S holds for
every pair within re (against a brute-force search), a rigid translation costs it nothing,
and a dam break run with it keeps every pair within re in its list at every step while it
rebuilds less often than with the absolute half-skin rule, to the same particles."""

from __future__ import annotations

import copy

import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

from mps_core.geometry import dam_break
from mps_core.neighbours import BucketGrid
from mps_core.params import Params
from mps_core.particles import DUMMY
from mps_core.simulation import Simulation
from mps_core.skin import RelativeCheck

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def _largest_relative_displacement(x, delta, re):
    """max |Δ_i - Δ_j| over the pairs within re at x (brute force through a k-d tree)."""
    pairs = cKDTree(x).query_pairs(re, output_type="ndarray")
    if pairs.size == 0:
        return 0.0
    return float(np.max(np.linalg.norm(delta[pairs[:, 0]] - delta[pairs[:, 1]], axis=1)))


def _bound(x, x_build, re, side):
    grid = BucketGrid.covering(x_build.min(0), x_build.max(0), side)
    moving = np.ones(x.shape[0], dtype=bool)
    return RelativeCheck().bound(x, x_build, moving, 0.0, grid)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_relative_bound_covers_every_pair_within_re(dim, seed):
    """Particles of a shear flow with a jump, a vortex and fixed walls (Δ = 0): S is at
    least the largest |Δ_i - Δ_j| of the pairs within re (brute force), and well below
    the absolute rule's 2 max|Δ|."""
    rng = np.random.default_rng(seed + 10 * dim)
    n = 3000 if dim == 2 else 6000
    re = 0.05 if dim == 2 else 0.12
    b = rng.uniform(0.0, 1.0, (n, dim))
    delta = np.zeros((n, dim))
    delta[:, 0] = 0.02 * b[:, 1] + 0.01 * (b[:, -1] > 0.6)  # shear, and a jump at z = 0.6
    delta[:, 1] += 0.01 * np.sin(6.0 * b[:, 0])
    fixed = b[:, -1] < 0.1  # a floor that does not move
    delta[fixed] = 0.0
    delta += 0.004 * rng.standard_normal((n, dim))  # noise: pairs that swap places
    delta[fixed] = 0.0
    x = b + delta
    side = re * (1.0 + 0.1 * seed)  # the list radius >= re
    s = _bound(x, b, re, side)
    truth = _largest_relative_displacement(x, delta, re)
    absolute = 2.0 * np.max(np.linalg.norm(delta, axis=1))
    assert truth <= s, f"bound {s:.5f} below a pair's relative displacement {truth:.5f}"
    assert s < 0.8 * absolute


def test_rigid_translation_leaves_the_relative_bound_at_zero():
    """Everything moved by one vector (no walls): no pair moved relative to another, so S
    is 0 (the absolute rule asks for a rebuild once the vector is half the skin)."""
    rng = np.random.default_rng(3)
    b = rng.uniform(0.0, 1.0, (4000, 3))
    x = b + np.array([0.03, -0.02, 0.05])
    assert _bound(x, b, 0.1, 0.11) == pytest.approx(0.0, abs=1e-15)


def test_relative_bound_follows_a_particle_far_out_and_is_infinite_for_a_nan():
    """The cells cover the particles where they are now: one thrown far from the others
    (within the bucket grid) still counts, alone in its cell; a position not finite or
    outside the grid gives no bound (a rebuild, then the step's check stops the run)."""
    rng = np.random.default_rng(4)
    b = rng.uniform(0.0, 1.0, (500, 2))
    b[0] = [6.0, 6.0]  # the grid covers [0, 6]²
    far = b.copy()
    far[7] += 5.0
    assert _bound(far, b, 0.1, 0.1) == pytest.approx(0.0, abs=1e-15)  # no pair moved
    far[:, 0] += 0.01 * b[:, 1]  # a shear besides
    assert _largest_relative_displacement(far, far - b, 0.1) <= _bound(far, b, 0.1, 0.1)
    bad = b.copy()
    bad[3, 1] = np.nan
    assert _bound(bad, b, 0.1, 0.1) == np.inf
    bad[3, 1] = 50.0  # outside the grid
    assert _bound(bad, b, 0.1, 0.1) == np.inf


def _dam(dim, check, l0=0.02):
    params = Params(l0=l0, dim=dim, re_factor=2.1, rebuild="auto", skin=0.1, c=15.0,
                    rebuild_check=check)
    parts = dam_break(0.2, l0, params.re_max, dim=dim, tank_length=0.4,
                      breadth=4 * l0 if dim == 3 else None)
    return Simulation(parts, params)


def _missing_pairs(sim) -> int:
    """Pairs within re_max at the current positions that a row's list lacks (dummies have
    no rows)."""
    pt, st = sim.particles, sim._state
    n = pt.size
    pairs = cKDTree(pt.x).query_pairs(sim.params.re_max, output_type="ndarray")
    pairs = np.concatenate([pairs, pairs[:, ::-1]])
    pairs = pairs[pt.kind[pairs[:, 0]] != DUMMY]
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(st.start))
    listed = rows * n + st.index.astype(np.int64)
    return int(np.count_nonzero(~np.isin(pairs[:, 0] * n + pairs[:, 1], listed)))


@pytest.fixture(scope="module")
def dam_runs():
    """2D and 3D dam breaks (0.2 m column, l0 = 0.02 m) for 250 steps with each test;
    after every step the list that the next step keeps is checked against a brute-force
    search."""
    numba.set_num_threads(1)
    out = {}
    for dim in (2, 3):
        for check in ("absolute", "relative"):
            sim = _dam(dim, check)
            missing = 0
            kept = 0
            for _ in range(250):
                sim.step()
                if not sim._need_rebuild():  # the next step keeps this list
                    missing += _missing_pairs(sim)
                    kept += 1
            out[dim, check] = dict(sim=sim, missing=missing, kept=kept)
    return out


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("check", ["absolute", "relative"])
def test_a_kept_list_holds_every_pair_within_re(dam_runs, dim, check):
    """After every step the list that the next step keeps (the carried bound or a test
    said so) lacks no pair within re (brute force)."""
    run = dam_runs[dim, check]
    assert run["kept"] > 200 and run["missing"] == 0


def _uncarried(sim):
    """The driver without the bound carried across the correction: every check tests."""
    sim._carry_skin_bound = lambda move: setattr(sim, "_skin_carry", float("inf"))
    return sim


def test_the_carried_bound_changes_no_decision_of_the_absolute_test():
    """2 max|Δ| grows by at most 2 max|dt u'| across the correction, so skipping the test
    while the carried bound holds rebuilds at the very same steps: the same particles to
    the bit."""
    a, b = _dam(2, "absolute"), _uncarried(_dam(2, "absolute"))
    for _ in range(150):
        a.step()
        b.step()
    assert a.rebuilds == b.rebuilds > 5
    for f in ("x", "v", "p"):
        assert np.array_equal(getattr(a.particles, f), getattr(b.particles, f)), f


def test_the_carried_bound_halves_the_relative_tests():
    """Measured (2D dam break, 250 steps): 0.39 relative tests per step with the bound
    carried, 0.73 without; 12 rebuilds either way."""
    a, b = _dam(2, "relative"), _uncarried(_dam(2, "relative"))
    for _ in range(250):
        a.step()
        b.step()
    assert a._relative.evaluations < 0.7 * b._relative.evaluations
    assert a.rebuilds <= b.rebuilds


@pytest.mark.parametrize("dim", [2, 3])
def test_relative_check_rebuilds_less_often_to_the_same_particles(dam_runs, dim):
    """Measured: 50 -> 30 (2D) and 52 -> 31 (3D) rebuilds over 400 steps; the particles
    agree to 2e-15 m (sums in other orders after other reorderings)."""
    a, r = dam_runs[dim, "absolute"]["sim"], dam_runs[dim, "relative"]["sim"]
    assert r.rebuilds < 0.8 * a.rebuilds
    assert a.time == r.time
    oa, orel = np.argsort(a.particles.gid), np.argsort(r.particles.gid)
    assert np.max(np.abs(a.particles.x[oa] - r.particles.x[orel])) < 1e-12
    assert np.max(np.abs(a.particles.v[oa] - r.particles.v[orel])) < 1e-9


def test_relative_check_restarts_bit_for_bit():
    """The decision is a function of the positions and the build positions, both in the
    state: a restart from the middle of a list's life continues as the run did."""
    ref = _dam(2, "relative")
    for _ in range(60):
        ref.step()
    first = _dam(2, "relative")
    for _ in range(33):
        first.step()
    state = copy.deepcopy(first.state_dict())
    second = _dam(2, "relative")
    second.load_state_dict(state)
    for _ in range(27):
        second.step()
    assert second.rebuilds == ref.rebuilds
    oa, ob = np.argsort(ref.particles.gid), np.argsort(second.particles.gid)
    for f in ("x", "v", "p"):
        assert np.array_equal(getattr(ref.particles, f)[oa],
                              getattr(second.particles, f)[ob]), f


def test_rebuild_check_is_validated():
    with pytest.raises(ValueError, match="rebuild_check"):
        Params(l0=0.01, rebuild_check="sometimes")
