"""Momentum balance of E-MPS: the internal forces cancel pair by pair.

With the original operators every internal force is antisymmetric in (i, j): the E-MPS
pressure gradient d/n0 (P_i + P_j) r_ij w_ij / |r_ij|², the viscous term ν 2d/(λ0 n0)
(u_j - u_i) w_ij and the fluid-fluid collision impulse -(1 + e)/2 v_n e_ij. With no walls
the total momentum therefore changes only by gravity, P(t) = P(0) + M g t, to round-off,
and the count of particles (the mass) stays fixed. A gradient that is not antisymmetric
(e.g. the SI-MPS form (P_j - min P) or a one-sided LS-MPS fit) fails this at the 1e-3
level, which is why the test is tight.
"""

from __future__ import annotations

import numpy as np
import pytest

from mps_core.geometry import fluid_block
from mps_core.params import Params
from mps_core.particles import FLUID
from mps_core.simulation import Simulation


def _blob(dim: int, fuse: bool = False) -> tuple[Simulation, Params]:
    l0 = 0.01
    hi = [0.12, 0.12] if dim == 2 else [0.08, 0.08, 0.08]
    parts = fluid_block([0.0] * dim, hi, l0)
    rng = np.random.default_rng(7)
    parts.x += rng.uniform(-0.3, 0.3, parts.x.shape) * l0  # close pairs: forces, collisions
    parts.v[:] = rng.normal(0.0, 0.05, parts.v.shape)  # and collisions happen
    params = Params(l0=l0, dim=dim, c=5.0, nu=1e-3, collision=True, fuse_viscosity=fuse,
                    domain_lo=[-1.0] * dim, domain_hi=[1.0] * dim)
    return Simulation(parts, params), params


@pytest.mark.parametrize("fuse", [False, True], ids=["split", "fused_viscosity"])
@pytest.mark.parametrize("dim", [2, 3])
def test_emps_momentum_changes_only_by_gravity(dim, fuse):
    """(With ``fuse_viscosity`` the viscous term pairs u*_j - u*_i at r*: as antisymmetric.)"""
    sim, params = _blob(dim, fuse)
    mass = params.particle_mass()
    p0 = mass * sim.particles.v.sum(axis=0)
    total_mass = mass * sim.fluid_count
    for _ in range(60):
        sim.step()
    p1 = mass * sim.particles.v[sim.particles.kind == FLUID].sum(axis=0)
    expected = p0 + total_mass * params.gravity * sim.time
    # internal forces are of order M c²/l0 x dt: a non-antisymmetric term shows at ~1e-3
    scale = total_mass * (np.abs(sim.particles.v).max() + 9.81 * sim.time)
    assert np.max(np.abs(p1 - expected)) < 1e-10 * scale
    assert sim.collisions > 0  # the collision model took part
    assert np.count_nonzero(sim.particles.p) > 0  # and so did the pressure
    assert sim.fluid_count == sim.particles.size
