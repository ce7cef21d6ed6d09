"""The collision model on the candidates of the number-density pass.

The step computes n* and the rows that have a neighbour closer than α_c l0 in one pass
(:func:`mps_core.operators.number_density` with ``contact_distance``), runs the collision
model on those rows only and recomputes n* of the rows around the ones that moved. That
must be the seed's order of the phases (collisions on every fluid row, then n* of every
row) bit for bit, while touching a small part of the particles.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mps_core.collision import collide, mark_neighbourhoods
from mps_core.geometry import dam_break
from mps_core.neighbours import NeighbourSearch
from mps_core.operators import number_density
from mps_core.params import Params
from mps_core.particles import DUMMY, FLUID
from mps_core.simulation import Simulation


def _state(dim: int, seed: int = 3):
    """A dam-break column whose fluid is jittered by up to 0.45 l0 and moving at random, so
    that a few per cent of the fluid rows have a close approaching neighbour; the list is
    the step's (bucket-sorted, skin 0.2 re, no dummy rows)."""
    l0 = 0.02
    params = Params(l0=l0, dim=dim, re_factor=2.1, skin=0.2, rebuild="auto")
    parts = dam_break(0.2, l0, params.re_max, dim=dim, tank_length=0.4,
                      breadth=0.12 if dim == 3 else None)
    rng = np.random.default_rng(seed)
    fluid = parts.kind == FLUID
    parts.x[fluid] += rng.uniform(-0.45, 0.45, (int(fluid.sum()), dim)) * l0
    parts.v[fluid] = rng.normal(0.0, 0.5, (int(fluid.sum()), dim))
    lo, hi = parts.x.min(0) - 0.1, parts.x.max(0) + 0.1
    nl = NeighbourSearch(lo, hi, params.list_radius, "direct").update(parts, skip_kind=DUMMY)
    return parts, nl, params


@pytest.mark.parametrize("dim", [2, 3])
def test_collisions_on_the_contact_rows_equal_collisions_on_every_fluid_row(dim):
    parts, nl, params = _state(dim)
    dist, e, dt = params.collision_distance * params.l0, params.restitution, 1e-3
    n = parts.size

    ref = copy.deepcopy(parts)
    hits_ref = collide(ref, nl.start, nl.index, dist, e, dt)  # every fluid row
    number_density(ref.x, nl.start, nl.index, params.re, ref.n)

    contact = np.zeros(n, dtype=bool)
    ncontact = number_density(parts.x, nl.start, nl.index, params.re, parts.n,
                              contact_distance=dist, contact=contact)
    rows = np.flatnonzero(contact)
    assert ncontact == rows.size
    hits = collide(parts, nl.start, nl.index, dist, e, dt, rows=rows)
    contact[:] = False
    mark_neighbourhoods(nl.start, nl.index, rows, contact)
    number_density(parts.x, nl.start, nl.index, params.re, parts.n, rows=contact)

    fluid = int(np.count_nonzero(parts.kind == FLUID))
    assert hits == hits_ref >= 10  # the model acted
    assert rows.size < 0.25 * fluid  # on a small part of the rows
    assert contact.sum() < n  # and n* was recomputed on a part of them
    for name in ("x", "v", "n"):
        assert np.array_equal(getattr(parts, name), getattr(ref, name)), name


def test_contact_rows_are_the_rows_with_a_neighbour_within_the_distance():
    parts, nl, params = _state(3)
    dist = params.collision_distance * params.l0
    contact = np.zeros(parts.size, dtype=bool)
    plain = np.zeros(parts.size)
    number_density(parts.x, nl.start, nl.index, params.re, plain)
    out = np.zeros(parts.size)
    number_density(parts.x, nl.start, nl.index, params.re, out, contact_distance=dist,
                   contact=contact)
    expect = np.zeros(parts.size, dtype=bool)
    for i in range(parts.size):
        j = nl.index[nl.start[i]:nl.start[i + 1]]
        r = np.linalg.norm(parts.x[j] - parts.x[i], axis=1)
        expect[i] = bool(np.any(r < dist))
    assert np.array_equal(contact, expect)
    assert np.array_equal(out, plain)  # the flags do not change n
    subset = np.zeros(parts.size, dtype=bool)
    subset[::5] = True
    part = np.full(parts.size, -1.0)
    number_density(parts.x, nl.start, nl.index, params.re, part, rows=subset)
    assert np.array_equal(part[subset], plain[subset])
    assert np.all(part[~subset] == -1.0)  # rows outside the mask are left alone
    with pytest.raises(ValueError, match="contact"):
        number_density(parts.x, nl.start, nl.index, params.re, out, contact_distance=dist)


def test_pressure_phase_sees_the_number_density_of_the_positions_after_the_collisions():
    """A 2D dam break run into the wall: in every step the pressure phase starts from n* of
    the positions after the collisions (a fresh full pass gives the same numbers, bit for
    bit), including the steps where collisions moved particles and only the rows around
    them were recomputed."""
    l0 = 0.02
    params = Params(l0=l0, dim=2, re_factor=2.1, skin=0.2, rebuild="auto", c=15.0,
                    domain_lo=[-1.0, -1.0], domain_hi=[2.0, 2.0])
    parts = dam_break(0.2, l0, params.re_max, dim=2, tank_length=0.4)
    sim = Simulation(parts, params)
    seen = []
    pressure = sim.scheme.pressure

    def checked_pressure(particles, st, dt):
        fresh = np.zeros(particles.size)
        number_density(particles.x, st.start, st.index, params.re, fresh)
        seen.append((st.n_ready, bool(np.array_equal(particles.n, fresh)), sim.collisions))
        return pressure(particles, st, dt)

    sim.scheme.pressure = checked_pressure
    sim.run(0.4)
    ready = [s for s in seen if s[0]]
    assert all(same for _, same, _ in ready)
    hit_steps = [k for k in range(1, len(seen)) if seen[k][0] and seen[k][2] > seen[k - 1][2]]
    assert len(hit_steps) >= 5  # steps whose collisions moved particles, n* patched
    assert len(ready) > 0.5 * len(seen)  # most steps skip the second pass
