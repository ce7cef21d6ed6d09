"""Dam break (DESIGN.md section 6): surge front vs Martin & Moyce (1952), particle count
conservation, and the energy of a closed tank.

Reference: J. C. Martin & W. J. Moyce, "An experimental study of the collapse of liquid
columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (1952) 312-324,
Fig. 3, column of width a = 2.25 in and height 2a (n² = 2), surge front Z = z/a against
T = t sqrt(2 g / a) (values as digitised in common use; the 1.125 in column agrees within
the scatter):

    T  0.832  1.219  1.997  2.547  3.345
    Z  1.217  1.474  2.292  2.995  4.134

An instantaneous release runs ahead of the experiment, whose gate took a finite time to
lift: our fronts lead M&M by a nearly constant time ΔT ≈ 0.2-0.26 (E-MPS and SI-MPS alike,
2D and 3D), i.e. by +8..18 % in Z at T = 0.8-2.5 (+6..10 % at T = 3); SPH and MPS codes
report the same lead. The test therefore fits that lag (it must lie in [0.1, 0.4]) and then
asks for the front within 5 % at every data point with T <= 3; a wrong gravity, pressure or
time step changes the front *speed*, which no lag absorbs. The unshifted front must lead
(never lag) the data and stay within 20 %.

Measured (a = 0.1 m; lag, largest shifted error, unshifted errors at T = 0.832, 1.219, 1.997,
2.547, and at T = 3 against the interpolated data):

    E-MPS  2D a/20   0.26   1.7 %   +14.4 +17.5 +14.9 +12.3 %   T=3: +9.0 %
    SI-MPS 2D a/20   0.26   2.4 %   +12.0 +18.0 +15.7 +12.5 %   T=3: +10.4 %
    E-MPS  2D a/20, fuse_viscosity
                     0.26   1.7 %   +14.4 +17.5 +14.3 +13.7 %
    E-MPS  3D a/8    0.22   4.1 %   +8.9 +16.6 +16.0 +12.7 %    T=3: +9.0 %
    SI-MPS 3D a/8    0.19   3.2 %   +8.2 +13.0 +12.5 +7.8 %     T=3: +5.6 %
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mps_core.geometry import dam_break
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import FLUID
from mps_core.simulation import Simulation

G = 9.81
#: Martin & Moyce (1952), Fig. 3, a = 2.25 in, n² = 2: (T, Z)
MARTIN_MOYCE = np.array([[0.832, 1.217], [1.219, 1.474], [1.997, 2.292], [2.547, 2.995],
                         [3.345, 4.134]])


pytestmark = pytest.mark.usefixtures("one_numba_thread")


def surge_front(dim, a, resolution, t_max=3.0, **kw):
    """Run the dam break; return (T samples, front Z(T), simulation). c = 10 sqrt(2 g 2a)."""
    l0 = a / resolution
    params = Params(l0=l0, dim=dim, c=sound_speed_for_depth(2 * a), **kw)
    parts = dam_break(a, l0, params.re_max, dim=dim, tank_length=4.5 * a,
                      breadth=4 * l0 if dim == 3 else None)
    sim = Simulation(parts, params)
    n_fluid = sim.fluid_count
    tau = math.sqrt(a / (2 * G))
    ts = np.arange(0.1, t_max + 1e-9, 0.1)
    zs = []
    for t in ts:
        sim.run(t * tau)
        p = sim.particles
        zs.append((p.x[p.kind == FLUID, 0].max() + 0.5 * l0) / a)
    assert np.count_nonzero(sim.particles.kind == FLUID) == n_fluid  # mass = particle count
    return ts, np.array(zs), sim


def lag_fit(ts, zs, t_max=3.0):
    """Best time lag ΔT (Z_sim(T - ΔT) vs M&M) and the largest relative error with it."""
    data = MARTIN_MOYCE[MARTIN_MOYCE[:, 0] <= t_max]
    best = (0.0, np.inf)
    for lag in np.arange(0.0, 0.601, 0.01):
        err = np.max(np.abs(np.interp(data[:, 0] - lag, ts, zs) / data[:, 1] - 1.0))
        if err < best[1]:
            best = (float(lag), float(err))
    return best


def check_front(ts, zs, name):
    lag, err = lag_fit(ts, zs)
    assert 0.1 <= lag <= 0.4, f"{name}: lag {lag:.2f}"
    assert err < 0.05, f"{name}: front off M&M by {err:.1%} after a lag of {lag:.2f}"
    data = MARTIN_MOYCE[MARTIN_MOYCE[:, 0] <= ts[-1]]
    rel = np.interp(data[:, 0], ts, zs) / data[:, 1] - 1.0
    assert np.all(rel > 0.0) and np.all(rel < 0.20), f"{name}: unshifted {rel}"


@pytest.mark.parametrize("scheme,kw", [("emps", {}), ("simps", {}),
                                       ("emps", dict(fuse_viscosity=True))],
                         ids=["emps", "simps", "emps_fused_viscosity"])
def test_dam_break_2d_surge_front_follows_martin_moyce(scheme, kw):
    ts, zs, sim = surge_front(2, 0.1, 20, scheme=scheme, **kw)
    check_front(ts, zs, scheme)


def test_dam_break_3d_surge_front_follows_martin_moyce():
    ts, zs, sim = surge_front(3, 0.1, 8, scheme="emps", rebuild="auto", skin=0.2)
    check_front(ts, zs, "emps 3D")
    # mirror symmetry about the channel's centre plane: no net breadth-wise flow
    p = sim.particles
    v = p.v[p.kind == FLUID]
    assert abs(v[:, 1].mean()) < 0.01 * np.sqrt(np.mean(np.sum(v**2, axis=1)))


@pytest.mark.validation
@pytest.mark.parametrize("scheme,dim,res", [("simps", 3, 10), ("emps", 2, 40),
                                            ("simps", 2, 40)])
def test_dam_break_fine_surge_front_follows_martin_moyce(scheme, dim, res):
    ts, zs, _ = surge_front(dim, 0.1, res, scheme=scheme, rebuild="auto", skin=0.2)
    check_front(ts, zs, f"{scheme} {dim}D a/{res}")


@pytest.mark.parametrize("scheme", ["emps", "simps"])
def test_closed_tank_dam_break_energy_decays_and_mass_is_kept(scheme):
    """A column a x 2a collapsing in a closed 2a x (2a + 4 l0) box, to T = 8: the mechanical
    energy (kinetic + potential) never exceeds its initial value by more than 2 % of the
    potential energy the collapse can release, most of that is dissipated by T = 8 (and the
    kinetic energy left is below 15 % of it), the
    centre of mass stays in the box and above the final level's, and no particle is lost."""
    a = 0.05
    l0 = a / 10
    params = Params(l0=l0, dim=2, c=sound_speed_for_depth(2 * a), scheme=scheme)
    sim = Simulation(dam_break(a, l0, params.re_max, tank_length=2 * a,
                               tank_height=2 * a + 4 * l0, open_top=False), params)
    counts = dict(sim.counts)
    e0 = sim.kinetic_energy() + sim.potential_energy()
    n = sim.fluid_count
    release = params.particle_mass() * G * n * 0.5 * a  # COM falls from a to a/2
    tau = math.sqrt(a / (2 * G))
    excess, com = [], []
    for t in np.arange(0.5, 8.01, 0.5):
        sim.run(t * tau)
        excess.append(sim.kinetic_energy() + sim.potential_energy() - e0)
        p = sim.particles
        com.append(p.x[p.kind == FLUID].mean(axis=0))
    com = np.array(com)
    assert max(excess) < 0.02 * release
    # the sloshing left at T = 8 depends on round-off (the flow is chaotic): 0.109 of the
    # release with particles x-sorted within buckets, below 0.1 with the bucket order
    # alone; the dissipation itself is asserted through the energy below
    assert sim.kinetic_energy() < 0.15 * release
    assert excess[-1] < -0.5 * release
    assert np.all((com[:, 0] > 0) & (com[:, 0] < 2 * a))
    assert np.all(com[:, 1] > 0.45 * a)
    assert sim.counts == counts and sim.fluid_count == n
