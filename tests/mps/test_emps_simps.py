"""Unit tests of the pieces of an MPS step: registries, parameters, geometry generators,
EOS, predictor, PPE, collision, time-step limits, instability checks, bucket reordering,
phase timers and the bit-for-bit restart through ``state_dict``."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mps_core import geometry
from mps_core.collision import collide
from mps_core.neighbours import NeighbourSearch
from mps_core.operators import number_density, reference_values
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import DUMMY, FLUID, WALL, Particles, is_owned
from mps_core.schemes import (
    OPERATORS,
    SCHEMES,
    Scheme,
    StepState,
    get_operator_set,
    get_scheme,
)
from mps_core.schemes import kernels as sk
from mps_core.schemes.base import FUSED_LAPLACIAN
from mps_core.simulation import PHASES, InstabilityError, Simulation
from mps_core.timestep import limits, stable_dt

G = 9.81
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


pytestmark = pytest.mark.usefixtures("one_numba_thread")


def small_dam(scheme="emps", a=0.05, res=10, **kw):
    l0 = a / res
    params = Params(l0=l0, dim=2, c=sound_speed_for_depth(2 * a), scheme=scheme, **kw)
    return geometry.dam_break(a, l0, params.re_max, tank_length=2 * a), params


# registries and parameters --------------------------------------------------------------

def test_registries_hold_the_schemes_and_operator_sets():
    assert {"emps", "simps"} <= set(SCHEMES)
    assert {"mps", "lsmps"} <= set(OPERATORS)
    for name in SCHEMES:
        scheme = get_scheme(name, Params(l0=0.01, scheme=name))
        assert isinstance(scheme, Scheme) and scheme.name == name
    assert SCHEMES["emps"].explicit and not SCHEMES["simps"].explicit
    assert SCHEMES["emps"].gradient_form == 0 and SCHEMES["simps"].gradient_form == 1


@pytest.mark.parametrize("bad", [dict(scheme="isph"), dict(gradient="fem"), dict(dim=4),
                                 dict(g=(0.0, 0.0, -9.81)), dict(smoothing=1.5),
                                 dict(rebuild="auto", skin=0.0), dict(solver="gmres"),
                                 dict(fuse_viscosity=True, laplacian="lsmps"),
                                 dict(fuse_viscosity=True, gradient="lsmps"),
                                 dict(fuse_viscosity=True, re_lap_factor=3.1),
                                 dict(fuse_viscosity=True, scheme="simps")])
def test_params_refuse_unknown_names_and_bad_values(bad):
    with pytest.raises(ValueError):
        Params(l0=0.01, **bad)


def test_params_defaults_and_round_trip():
    p = Params(l0=0.01, dim=3)
    assert p.g == (0.0, 0.0, -9.81)
    assert p.re == pytest.approx(0.021) and p.re_lap == pytest.approx(0.021)
    assert Params(l0=0.01, scheme="simps").re_lap == pytest.approx(0.031)
    assert p.list_radius == pytest.approx(0.021 * 1.1)
    assert p.diffusion_number == pytest.approx(1 / 6)
    assert Params.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError):
        Params.from_dict({"l0": 0.01, "nonsense": 1})
    assert sound_speed_for_depth(0.2) == pytest.approx(10 * np.sqrt(2 * G * 0.2))


def test_lsmps_entry_raises_not_implemented_without_its_module(monkeypatch):
    monkeypatch.setitem(sys.modules, "mps_core.lsmps", None)
    with pytest.raises(NotImplementedError, match="lsmps"):
        get_operator_set("lsmps", Params(l0=0.01))


def test_lsmps_operators_are_used_when_present():
    lsmps = pytest.importorskip("mps_core.lsmps")
    params = Params(l0=0.1, gradient="lsmps", laplacian="lsmps", re_factor=3.1)
    ops = get_scheme("emps", params).gradient_ops
    assert ops._lsmps is lsmps
    # the operator set reproduces a linear pressure's gradient on a disordered set
    rng = np.random.default_rng(0)
    x = geometry.lattice([0, 0], [1.0, 1.0], 0.1) + rng.uniform(-0.02, 0.02, (100, 2))
    pt = Particles.from_positions(x)
    nl = NeighbourSearch(x.min(0), x.max(0), params.re).update(pt)
    st = StepState.build(pt, nl.start, nl.index, get_scheme("emps", params).refs)
    grad = np.zeros((pt.size, 2))
    ops.gradient(st.ops, 3.0 * pt.x[:, 0] - 2.0 * pt.x[:, 1], np.ones(pt.size, bool), 0, grad)
    np.testing.assert_allclose(grad, np.tile([3.0, -2.0], (pt.size, 1)), atol=1e-8)


# geometry -------------------------------------------------------------------------------

def _lattice_points_within(x0, re, l0):
    k = int(np.ceil(re / l0))
    off = np.stack(np.meshgrid(*[np.arange(-k, k + 1)] * x0.size, indexing="ij"), -1)
    off = off.reshape(-1, x0.size) * l0
    r = np.linalg.norm(off, axis=1)
    return int(np.count_nonzero((r > 0) & (r < re)))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("re_factor", [2.1, 3.1])
def test_box_tank_walls_have_a_full_neighbourhood(dim, re_factor):
    """Filled with fluid, a box tank's wall particles below the top and away from the
    corners have n = n0: every lattice point within re is occupied."""
    l0 = 0.1
    re = re_factor * l0
    size = [1.0] * (dim - 1) + [0.8]
    tank = geometry.box_tank([0.0] * dim, size, l0, re)
    fluid = geometry.fluid_block([0.0] * dim, size, l0)
    pt = Particles.concatenate([fluid, tank])
    assert not np.any(np.isin(pt.kind, [FLUID]) & np.any(pt.x < 0, axis=1))
    nl = NeighbourSearch(pt.x.min(0), pt.x.max(0), re).update(pt)
    n = np.zeros(pt.size)
    number_density(pt.x, nl.start, nl.index, re, n)
    n0, _ = reference_values(l0, re, dim)
    interior = (pt.kind == WALL) & (pt.x[:, -1] < 0.8 - re)  # corners included
    assert interior.sum() > 10
    np.testing.assert_allclose(n[interior], n0, rtol=1e-12)
    # one wall layer, then dummies only as deep as re below the wall layer
    depth = np.maximum(-pt.x[:, -1], 0.0)
    assert np.all(depth[pt.kind == WALL] <= l0)
    assert depth[pt.kind == DUMMY].max() < 0.5 * l0 + re


def test_slope_walls_have_a_full_neighbourhood():
    l0, re = 0.1, 0.21
    bed = geometry.slope(0.0, 3.0, 0.0, 20.0, l0, re)
    fluid = geometry.fluid_over([0.0, -1.0], [3.0, 1.5], l0,
                                lambda x: np.tan(np.radians(20.0)) * x[:, 0] - x[:, 1])
    pt = Particles.concatenate([fluid, bed])
    dist = np.linalg.norm(pt.x[:, None, :] - pt.x[None, :, :], axis=-1)
    assert dist[np.triu_indices(pt.size, 1)].min() > 0.99 * l0  # one lattice, no overlap
    nl = NeighbourSearch(pt.x.min(0), pt.x.max(0), re).update(pt)
    counts = np.diff(nl.start)
    full = _lattice_points_within(np.zeros(2), re, l0)
    wall = (pt.kind == WALL) & (pt.x[:, 0] > 0.5) & (pt.x[:, 0] < 2.5) & (pt.x[:, 1] < 1.0)
    assert wall.sum() > 10
    assert np.all(counts[wall] == full)


def test_plane_and_dam_break_layout():
    l0, re = 0.01, 0.021
    floor = geometry.plane([0.0, 0.0, 0.0], [0.1, 0.05, 0.0], l0, re)
    assert set(np.unique(floor.kind)) == {WALL, DUMMY}
    np.testing.assert_allclose(np.unique(floor.x[floor.kind == WALL, 2]), [-0.005])
    pt = geometry.dam_break(0.1, l0, re, dim=2)
    fluid = pt.x[pt.kind == FLUID]
    assert fluid.shape[0] == 10 * 20
    np.testing.assert_allclose(fluid.min(0), [0.005, 0.005])
    np.testing.assert_allclose(fluid.max(0), [0.095, 0.195])
    assert np.array_equal(pt.gid, np.arange(pt.size))


# step pieces ----------------------------------------------------------------------------

def test_eos_pressure_is_c2_rho_relative_density_clipped_at_zero():
    n0, c2rho = 6.5, 20.0**2 * 1000.0
    nd = np.array([6.5 * 1.01, 6.5 * 0.99, 6.5 * 1.02, 7.0])
    has = np.array([True, True, True, False])
    p = np.full(4, -1.0)
    sk.eos_pressure(nd, n0, c2rho, has, p)
    np.testing.assert_allclose(p, [c2rho * 0.01, 0.0, c2rho * 0.02, 0.0], rtol=1e-12)


def test_predictor_adds_gravity_and_viscosity_to_fluid_only():
    x = np.zeros((3, 2))
    v = np.array([[1.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
    lap = np.array([[2.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    moving = np.array([True, False, True])
    sk.predictor(x, v, lap, np.array([0.0, -G]), 0.1, 0.01, moving)
    np.testing.assert_allclose(v[0], [1.0 + 0.01 * 0.1 * 2.0, -0.01 * G])
    np.testing.assert_allclose(v[1], [0.0, 0.0])
    np.testing.assert_allclose(x[0], 0.01 * v[0])
    np.testing.assert_allclose(x[1], [0.0, 0.0])


def test_pressure_gradient_step_accelerates_by_minus_grad_p_over_rho():
    """Interior fluid particles of a lattice under P = P0 + k x: u' = -dt k / ρ, for the
    E-MPS (P_i + P_j) and SI-MPS (P_j - min P) forms."""
    l0 = 0.1
    for name in ("emps", "simps"):
        params = Params(l0=l0, scheme=name, re_factor=2.1, re_lap_factor=2.1)
        scheme = get_scheme(name, params)
        pt = geometry.fluid_block([0, 0], [1.5, 1.5], l0)
        nl = NeighbourSearch(pt.x.min(0), pt.x.max(0), params.list_radius).update(pt)
        st = StepState.build(pt, nl.start, nl.index, scheme.refs)
        pt.p[:] = 100.0 + 50.0 * pt.x[:, 0]
        dt = 1e-3
        scheme.pressure_gradient(pt, st, dt)
        interior = np.all((pt.x > 0.4) & (pt.x < 1.1), axis=1)
        np.testing.assert_allclose(pt.v[interior, 0], -dt * 50.0 / params.rho, rtol=1e-9)
        np.testing.assert_allclose(pt.v[interior, 1], 0.0, atol=1e-12)


def test_simps_poisson_matrix_is_symmetric_positive_definite():
    pt, params = small_dam("simps")
    sim = Simulation(pt, params)
    sim._rebuild()
    st = sim._state
    scheme = sim.scheme
    scheme.number_density(sim.particles, st)
    rows = np.flatnonzero(st.has_pressure & (sim.particles.n >= params.beta * scheme.n0))
    unknown = np.full(sim.particles.size, -1)
    unknown[rows] = np.arange(rows.size)
    a, diag = scheme.laplacian_ops.poisson_operator(st.ops, rows, unknown, 1.0)
    dense = a.toarray()
    np.testing.assert_allclose(dense, dense.T, rtol=1e-12, atol=0)
    assert np.linalg.eigvalsh(dense).min() > 0.0
    np.testing.assert_allclose(diag, np.diag(dense))


def test_simps_reaches_hydrostatic_pressure_within_a_few_steps():
    """Incompressible projection: after 5 steps from rest the interior pressure is
    ρ g (H - z) within 3 % (an explicit scheme needs an acoustic time, ~100 steps here)."""
    l0, depth = 0.01, 0.1
    params = Params(l0=l0, scheme="simps")
    sim = Simulation(geometry.hydrostatic_tank(0.1, depth, l0, params.re_max), params)
    for _ in range(5):
        sim.step()
    p = sim.particles
    sel = (p.kind == FLUID) & (p.x[:, 1] < 0.5 * depth) & (p.x[:, 0] > 0.03) & (
        p.x[:, 0] < 0.07)
    ref = 1000.0 * G * (depth - p.x[sel, 1])
    assert np.mean(p.p[sel]) == pytest.approx(np.mean(ref), rel=0.03)
    assert sim.scheme.stats["converged"] and sim.scheme.stats["iterations"] > 0


def test_tanaka_masunaga_source_signs():
    """A compressed block at rest (n* > n0) gets P > 0 from the α term and expands; with
    α = 0 and no velocity there is nothing to project (P = 0)."""
    l0 = 0.01
    fluid = geometry.fluid_block([0, 0], [0.1, 0.1], l0)
    fluid.x = 0.05 + (fluid.x - 0.05) * 0.99
    tank = geometry.box_tank([0, 0], [0.1, 0.1], l0, 0.031, open_top=False)
    base = Particles.concatenate([fluid, tank])
    for alpha, expect in ((0.05, True), (0.0, False)):
        pt = copy.deepcopy(base)
        sim = Simulation(pt, Params(l0=l0, scheme="simps", g=(0.0, 0.0), alpha=alpha))
        sim.step()
        p = sim.particles
        f = p.kind == FLUID
        centre = f & np.all(np.abs(p.x - 0.05) < 0.02, axis=1)
        if expect:
            assert p.p[centre].min() > 0.0
            outward = np.sum(p.v[f] * (p.x[f] - 0.05), axis=1)
            assert np.mean(outward) > 0.0
        else:
            assert np.all(p.p == 0.0)


def test_collision_reverses_approach_with_restitution_and_keeps_momentum():
    x = np.array([[0.0, 0.0], [0.004, 0.0], [0.0, -0.004]])
    kind = np.array([FLUID, FLUID, WALL], dtype=np.int8)
    pt = Particles.from_positions(x, kind)
    pt.v[:] = [[1.0, -0.5], [-1.0, 0.0], [0.0, 0.0]]
    nl = NeighbourSearch([-0.01, -0.01], [0.01, 0.01], 0.021, "indirect").update(pt)
    e = 0.2
    hits = collide(pt, nl.start, nl.index, 0.005, e, 1e-3)
    assert hits == 3  # 0-1 both ways, 0-wall
    # fluid pair: relative normal speed 2 -> -2 e; wall: normal speed 0.5 -> -0.5 e
    np.testing.assert_allclose(pt.v[1], [e, 0.0], atol=1e-12)
    np.testing.assert_allclose(pt.v[0], [-e * 1.0, 0.5 * e], atol=1e-12)
    np.testing.assert_allclose(pt.v[2], [0.0, 0.0])
    # separating particles are left alone
    pt.v[:] = [[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]
    assert collide(pt, nl.start, nl.index, 0.005, e, 1e-3) == 0


def test_time_step_limits():
    p = Params(l0=0.01, c=20.0, nu=1e-6, courant=0.1, cfl_sound=0.2)
    lim = limits(p, vmax=1.0, explicit=True)
    assert lim["sound"] == pytest.approx(0.2 * 0.01 / 20.0)
    assert lim["flow"] == pytest.approx(0.1 * 0.01 / 2.0)  # max(1, c/10)
    assert lim["viscosity"] == pytest.approx(0.25 * 1e-4 / 1e-6)
    assert stable_dt(p, 1.0, True) == (pytest.approx(1e-4), "sound")
    assert stable_dt(p, 5.0, False) == (pytest.approx(2e-4), "flow")
    pt, params = small_dam(dt=1e-3)
    with pytest.raises(ValueError, match="sound"):
        Simulation(pt, params)


# driver ---------------------------------------------------------------------------------

def test_simulation_reorders_by_bucket_keeps_gids_and_times_the_seed_phases():
    pt, params = small_dam()
    sim = Simulation(pt, params)
    gids = np.sort(sim.particles.gid)
    for _ in range(5):
        sim.step()
    assert np.all(np.diff(sim.search.bucket) >= 0)
    assert np.array_equal(np.sort(sim.particles.gid), gids)
    assert tuple(sim.timers) == PHASES == ("viscosity", "collision", "pressure",
                                           "pressure_gradient", "neighbour", "other")
    assert all(v > 0.0 for v in sim.timers.values())
    s = sim.summary()
    assert s["steps"] == 5 and s["counts"]["fluid"] == 200 and s["rebuilds"] >= 5


def test_direct_and_indirect_modes_agree():
    runs = []
    for mode in ("direct", "indirect"):
        pt, params = small_dam(neighbour_mode=mode)
        sim = Simulation(pt, params)
        for _ in range(30):
            sim.step()
        o = np.argsort(sim.particles.gid)
        runs.append(sim.particles.x[o])
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-9)


def test_run_lands_on_the_end_time_and_calls_back():
    pt, params = small_dam()
    sim = Simulation(pt, params)
    seen = []
    sim.run(0.0105, callback=lambda s: seen.append(s.time), every=5)
    assert sim.time == pytest.approx(0.0105, rel=1e-12)
    assert len(seen) == sim.step_count // 5
    sim.run(0.02, callback=lambda s: True)  # a truthy callback stops the run
    assert sim.time < 0.02


def test_a_rebuild_that_changes_the_particle_counts_stops_the_step():
    """The counts by kind are checked where the particles are reordered (a rebuild): a
    reordering that loses a fluid particle stops the run at that step's check, and the
    steps without a rebuild do not count them again."""
    pt, params = small_dam()
    sim = Simulation(pt, params)
    sim.step()
    counted = sim.counts["fluid"]
    rebuild = sim._rebuild

    def losing_rebuild():
        rebuild()
        sim.particles.kind[np.flatnonzero(sim.particles.kind == FLUID)[0]] = WALL

    sim._rebuild = losing_rebuild
    sim._state = None  # the next step rebuilds
    with pytest.raises(InstabilityError) as err:
        sim.step()
    assert "particle counts changed" in str(err.value) and err.value.step == 2
    assert f"'fluid': {counted - 1}" in str(err.value)


@pytest.mark.parametrize("what", ["nan", "outside", "mach", "courant"])
def test_instability_stops_with_step_time_and_particle(what):
    pt, params = small_dam("simps", dt=1e-3) if what == "courant" else small_dam()
    sim = Simulation(pt, params)
    sim.step()
    p = sim.particles
    i = int(np.flatnonzero(p.kind == FLUID)[3])
    gid = int(p.gid[i])
    if what == "nan":
        p.v[i, 0] = np.nan
    elif what == "outside":
        p.x[i, 0] = sim.domain_hi[0] + 1.0
        p.v[i, 0] = 0.0
    elif what == "mach":
        p.v[i, 1] = 1.5 * params.c
    else:
        p.v[i, 1] = 10.0  # 10 m/s x 1 ms = 2 l0 in one step
    with pytest.raises(InstabilityError) as err:
        sim.step()
    # a NaN velocity is caught before the step that would spread it (reported after step 1)
    assert err.value.gid == gid and err.value.time == sim.time
    assert err.value.step == (1 if what == "nan" else 2) == sim.step_count
    words = {"nan": "non-finite", "outside": "domain", "mach": "sound speed",
             "courant": "Courant"}
    assert words[what] in str(err.value)


@pytest.mark.parametrize("scheme,rebuild,fuse", [("emps", "step", False),
                                                 ("emps", "auto", False),
                                                 ("emps", "auto", True),
                                                 ("simps", "step", False),
                                                 ("simps", "auto", False)])
def test_restart_from_state_dict_continues_bit_for_bit(scheme, rebuild, fuse):
    steps = 40
    pt, params = small_dam(scheme, rebuild=rebuild, skin=0.2, fuse_viscosity=fuse)
    ref = Simulation(copy.deepcopy(pt), params)
    for _ in range(steps):
        ref.step()
    first = Simulation(copy.deepcopy(pt), params)
    for _ in range(steps // 2):
        first.step()
    state = copy.deepcopy(first.state_dict())
    del first
    second = Simulation(copy.deepcopy(pt), params)
    second.load_state_dict(state)
    for _ in range(steps - steps // 2):
        second.step()
    assert second.step_count == ref.step_count and second.time == ref.time
    a, b = ref.particles, second.particles
    oa, ob = np.argsort(a.gid), np.argsort(b.gid)
    for f in ("x", "v", "p", "n", "kind"):
        assert np.array_equal(getattr(a, f)[oa], getattr(b, f)[ob]), f


def _loose_shear_layer(spacing=1.5):
    """A 2D fluid block on a lattice of ``spacing`` l0 (n* far below n0: P = 0 by the EOS
    clip, so the pressure correction u' is 0), over a row of wall particles and a row of
    dummies at the same spacing, sheared: u_x = U z / H."""
    l0 = 0.01
    s = spacing * l0
    xs = np.arange(14) * s
    fluid = np.array([(x, (k + 1) * s) for k in range(8) for x in xs])
    wall = np.array([(x, 0.0) for x in xs])
    dummy = np.array([(x, -s) for x in xs])
    pt = Particles.from_positions(np.vstack([fluid, wall, dummy]),
                                  np.repeat(np.array([FLUID, WALL, DUMMY], dtype=np.int8),
                                            [len(fluid), len(wall), len(dummy)]))
    f = pt.kind == FLUID
    pt.v[f, 0] = 0.5 * pt.x[f, 1] / (8 * s)
    return pt, l0


def test_fused_viscosity_is_the_viscosity_phase_where_no_pressure_acts():
    """With P = 0 everywhere the pressure correction is 0, so the Laplacian of u* at r* from
    the gradient pass (``fuse_viscosity``) is the next step's <lap u> at r: the fused run
    follows the seed's step to round-off, and its viscosity is real (the wall row slows the
    sheared layer well beyond round-off against an inviscid run)."""
    runs = {}
    for name, kw in (("split", {}), ("fused", dict(fuse_viscosity=True)),
                     ("inviscid", dict(nu=0.0))):
        pt, l0 = _loose_shear_layer()
        params = Params(l0=l0, dim=2, nu=kw.pop("nu", 2e-3), g=(0.0, 0.0), c=5.0,
                        collision=False, **kw)
        sim = Simulation(pt, params)
        for _ in range(60):
            sim.step()
        p = sim.particles
        assert np.all(p.p == 0.0)  # no pressure acted
        o = np.argsort(p.gid)
        runs[name] = (p.x[o], p.v[o])
    (xs, vs), (xf, vf), (_, v_inviscid) = runs["split"], runs["fused"], runs["inviscid"]
    slowed = np.abs(vs - v_inviscid).max()
    assert slowed > 1e-3  # m/s: the viscous term acted (U = 0.5 m/s)
    np.testing.assert_allclose(vf, vs, rtol=0.0, atol=1e-11 * slowed)
    np.testing.assert_allclose(xf, xs, rtol=0.0, atol=1e-12)


def test_carried_laplacian_is_reordered_in_place_by_every_rebuild():
    """The fused step's carried <lap u*> is one of the particle set's own arrays, so a
    rebuild permutes it in place through the scratch the other fields share (a copy of it
    at each rebuild cost 24 B per particle at the peak), and it stays the Laplacian of the
    particle in its row (a rebuild's reorder follows gid)."""
    pt, params = small_dam("emps", rebuild="step", fuse_viscosity=True)
    sim = Simulation(pt, params)
    sim.step()
    carried = sim.particles.extra[FUSED_LAPLACIAN]
    assert is_owned(carried)
    for _ in range(5):
        before = dict(zip(sim.particles.gid.tolist(), carried.copy(), strict=True))
        sim._rebuild()  # a reorder: every particle may take another row
        now = sim.particles.extra[FUSED_LAPLACIAN]
        assert now is carried  # permuted in place, not copied
        assert all(np.array_equal(now[k], before[g])
                   for k, g in enumerate(sim.particles.gid.tolist()))
        sim.step()
    assert sim.rebuilds >= 10 and np.abs(carried).max() > 0.0


def test_kernels_run_without_jit(tmp_path):
    """NUMBA_DISABLE_JIT=1 on a tiny case: typing bugs surface with readable tracebacks and
    the interpreted kernels give the compiled result."""
    code = textwrap.dedent("""
        import numpy as np
        from mps_core.geometry import dam_break
        from mps_core.params import Params
        from mps_core.simulation import Simulation
        out = {}
        for scheme in ("emps", "simps"):
            p = Params(l0=0.01, scheme=scheme, c=10.0)
            sim = Simulation(dam_break(0.03, 0.01, p.re_max, tank_length=0.06), p)
            for _ in range(3):
                sim.step()
            o = np.argsort(sim.particles.gid)
            out[scheme] = sim.particles.x[o]
        np.savez(OUT, **out)
    """)
    results = []
    for disable in ("1", "0"):
        path = tmp_path / f"x_{disable}.npz"
        env = dict(os.environ, NUMBA_DISABLE_JIT=disable, NUMBA_NUM_THREADS="1")
        subprocess.run([sys.executable, "-c", f"OUT = {str(path)!r}\n" + code], env=env,
                       check=True, timeout=300, cwd=ROOT)
        results.append(dict(np.load(path)))
    for scheme in ("emps", "simps"):
        np.testing.assert_allclose(results[0][scheme], results[1][scheme], rtol=0, atol=1e-12)
