"""Particle collision model of MPS (Koshizuka's "collision" step, the seed's table row).

Two particles i, j closer than ``distance`` (= α_c l0, α_c ≈ 0.5) that approach,
v_n = (v_i - v_j)·e_ij > 0 with e_ij = r_ij/|r_ij| pointing from i to j, exchange normal
momentum with restitution e:

    fluid j (equal mass):      Δv_i = -(1 + e)/2 v_n e_ij
    wall/dummy j (fixed):      Δv_i = -(1 + e)   v_n e_ij

and the position follows, Δr_i = dt Δv_i. Gather form: every particle sums its own
changes from the old velocities (a Jacobi sweep), so each pair exchanges equal and
opposite momentum and the kernel has no races. Pairs that separate are untouched, so the
model removes only approach speed (energy is lost for e < 1, never gained).

Only particles with a neighbour closer than α_c l0 can collide, a few in 10^4 of a dam
break's fluid; the step finds them in its number-density pass
(:func:`mps_core.operators.number_density` with ``contact_distance``) and runs the model on
those rows only, instead of a pass of its own over every pair.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL, SERIAL
from mps_core.neighbours import dist2
from mps_core.particles import FLUID


@njit(**PARALLEL)
def collision_impulses(x, v, kind, start, index, rows, distance, restitution, dv):
    """dv[r] = Σ_j velocity change of particle ``rows[r]`` (FLUID only) from its close
    approaches; returns the number of colliding (i, j) entries."""
    d = x.shape[1]
    d2max = distance * distance
    hits = 0  # a reduction: no n-sized array per step
    for r in prange(rows.size):
        i = rows[r]
        for k in range(d):
            dv[r, k] = 0.0
        if kind[i] != FLUID:
            continue
        for m in range(start[i], start[i + 1]):
            j = index[m]
            r2 = dist2(x, i, j, d)
            if r2 >= d2max or r2 == 0.0:
                continue
            rr = math.sqrt(r2)
            vn = 0.0
            for k in range(d):
                vn += (v[i, k] - v[j, k]) * (x[j, k] - x[i, k]) / rr
            if vn <= 0.0:
                continue
            f = (1.0 + restitution) * vn
            if kind[j] == FLUID:
                f *= 0.5
            for k in range(d):
                dv[r, k] -= f * (x[j, k] - x[i, k]) / rr
            hits += 1
    return hits


@njit(**PARALLEL)
def apply_impulses(x, v, rows, dv, dt):
    """v_i += Δv_i, r_i += dt Δv_i for the particles ``rows``."""
    d = x.shape[1]
    for r in prange(rows.size):
        i = rows[r]
        for k in range(d):
            v[i, k] += dv[r, k]
            x[i, k] += dt * dv[r, k]


def collide(particles, start, index, distance: float, restitution: float, dt: float,
            rows: np.ndarray | None = None) -> int:
    """Apply the collision model in place to ``particles`` (v and x); returns the number of
    colliding pair entries. ``rows``: the particles that may collide (those with a
    neighbour closer than ``distance``, e.g. the contact rows of
    :func:`mps_core.operators.number_density`); default every fluid particle. The
    others have no close pair, so the result is the same."""
    if rows is None:
        rows = np.flatnonzero(particles.kind == FLUID)
    if rows.size == 0:
        return 0
    dv = np.empty((rows.size, particles.dim))
    hits = collision_impulses(particles.x, particles.v, particles.kind, start, index, rows,
                              float(distance), float(restitution), dv)
    if hits:
        apply_impulses(particles.x, particles.v, rows, dv, dt)
    return int(hits)


@njit(**SERIAL)
def mark_neighbourhoods(start, index, rows, out):
    """out[i] = True for every particle ``rows[r]`` and every neighbour in its row (the
    particles whose number density a move of ``rows`` can change; the list is
    symmetric between particles that have rows)."""
    for r in range(rows.size):
        i = rows[r]
        out[i] = True
        for m in range(start[i], start[i + 1]):
            out[index[m]] = True


@njit(**PARALLEL)
def mark_readers(start, index, moved, out):
    """out[i] = True for every row i with a list that holds a moved particle or whose own
    particle moved (``moved`` per local row): the rows whose number density a move can
    change, found from the readers' side (a distributed run: a ghost that its owner moved
    has no row here, so :func:`mark_neighbourhoods` cannot reach its readers)."""
    for i in prange(start.size - 1):
        if start[i + 1] == start[i]:
            continue
        hit = moved[i]
        m = start[i]
        while not hit and m < start[i + 1]:
            hit = moved[index[m]]
            m += 1
        if hit:
            out[i] = True
