"""Gather kernels of the step pieces (each particle writes only its own entries).

    predictor:   u* = u + dt (ν lap u + g), r* = r + dt u*            (moving particles)
    correction:  u = u* - dt/ρ grad P, r = r* - dt²/ρ grad P          (moving particles)
    EOS:         P = c² ρ max(n - n0, 0) / n0                         (pressure particles)
    smoothing:   P_i <- (1 - s) P_i + s Σ_j w_ij P_j / Σ_j w_ij      ("E-MPS smoothed")
    divergence:  <div u>_i = d/n0 Σ_j (u_j - u_i)·r_ij / |r_ij|² w_ij  (original MPS)
    PPE rows:    (-<lap>) P + ρκ/dt² P = -source, over the unknown particles (CSR)

plus the filter that drops some neighbours (dummy particles) from a CSR list, the nearest
wall particle of each dummy particle, and the largest displacement since the list was built.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL, SERIAL
from mps_core.neighbours import dist2
from mps_core.operators import weight


@njit(**PARALLEL)
def _count_kept(start, index, keep, counts):
    n = start.size - 1
    for i in prange(n):
        c = 0
        for m in range(start[i], start[i + 1]):
            if keep[index[m]]:
                c += 1
        counts[i + 1] = c


@njit(**PARALLEL)
def _fill_kept(start, index, keep, new_start, new_index):
    n = start.size - 1
    for i in prange(n):
        q = new_start[i]
        for m in range(start[i], start[i + 1]):
            j = index[m]
            if keep[j]:
                new_index[q] = j
                q += 1


def filter_neighbours(start, index, keep):
    """CSR list without the neighbours j where ``keep[j]`` is False (rows are kept)."""
    counts = np.zeros(start.size, dtype=np.int64)
    _count_kept(start, index, keep, counts)
    new_start = np.cumsum(counts)
    new_index = np.empty(int(new_start[-1]), dtype=index.dtype)
    _fill_kept(start, index, keep, new_start, new_index)
    return new_start, new_index


@njit(**PARALLEL)
def predictor(x, v, lap, g, nu, dt, moving):
    """u* = u + dt (ν lap u + g); r* = r + dt u* for the moving particles."""
    n, d = x.shape
    for i in prange(n):
        if moving[i]:
            for k in range(d):
                v[i, k] += dt * (nu * lap[i, k] + g[k])
                x[i, k] += dt * v[i, k]


@njit(**PARALLEL)
def correction(x, v, grad, coef, dt, moving):
    """u' = coef grad (coef = -dt/ρ); u = u* + u'; r = r* + dt u' for the moving particles.
    Returns max |dt u'| (the largest move; inf if one is not finite: a reduction)."""
    n, d = x.shape
    top = 0.0
    bad = 0
    for i in prange(n):
        s = 0.0
        if moving[i]:
            for k in range(d):
                du = coef * grad[i, k]
                v[i, k] += du
                x[i, k] += dt * du
                s += (dt * du) * (dt * du)
        if np.isfinite(s):
            top = max(top, s)
        else:
            bad += 1
    return math.sqrt(top) if bad == 0 else np.inf


@njit(**PARALLEL)
def eos_pressure(nd, n0, c2rho, has_pressure, p):
    """P = c² ρ (n - n0)/n0 clipped at 0 where ``has_pressure``, else 0."""
    for i in prange(nd.size):
        if has_pressure[i] and nd[i] > n0:
            p[i] = c2rho * (nd[i] - n0) / n0
        else:
            p[i] = 0.0


@njit(**PARALLEL)
def smooth_pressure(x, p, start, index, re, s, has_pressure, out):
    """out_i = (1 - s) P_i + s Σ_j w_ij P_j / Σ_j w_ij (neighbours of the given list)."""
    n, d = x.shape
    for i in prange(n):
        if not has_pressure[i]:
            out[i] = p[i]
            continue
        sw = 0.0
        swp = 0.0
        for m in range(start[i], start[i + 1]):
            j = index[m]
            r2 = dist2(x, i, j, d)
            w = weight(math.sqrt(r2), re)
            sw += w
            swp += w * p[j]
        if sw > 0.0:
            out[i] = (1.0 - s) * p[i] + s * swp / sw
        else:
            out[i] = p[i]


@njit(**PARALLEL)
def divergence(x, u, start, index, re, n0, active, out):
    """<div u>_i = d/n0 Σ_j (u_j - u_i)·r_ij / |r_ij|² w_ij."""
    n, d = x.shape
    coef = d / n0
    for i in prange(n):
        out[i] = 0.0
        if not active[i]:
            continue
        s = 0.0
        for m in range(start[i], start[i + 1]):
            j = index[m]
            r2 = 0.0
            dot = 0.0
            for k in range(d):
                dx = x[j, k] - x[i, k]
                r2 += dx * dx
                dot += (u[j, k] - u[i, k]) * dx
            w = weight(math.sqrt(r2), re)
            if w > 0.0:
                s += dot * w / r2
        out[i] = coef * s


@njit(**PARALLEL)
def _ppe_count(x, rows, unknown, start, index, re, counts):
    d = x.shape[1]
    for r in prange(rows.size):
        i = rows[r]
        c = 1  # diagonal
        for m in range(start[i], start[i + 1]):
            j = index[m]
            if unknown[j] < 0:
                continue
            r2 = dist2(x, i, j, d)
            if r2 < re * re:
                c += 1
        counts[r + 1] = c


@njit(**PARALLEL)
def _ppe_fill(x, rows, unknown, start, index, re, coef, shift, indptr, cols, vals):
    d = x.shape[1]
    for r in prange(rows.size):
        i = rows[r]
        q = indptr[r] + 1
        diag = shift
        for m in range(start[i], start[i + 1]):
            j = index[m]
            r2 = dist2(x, i, j, d)
            w = weight(math.sqrt(r2), re)
            if w == 0.0:
                continue
            diag += coef * w
            if unknown[j] >= 0:
                cols[q] = unknown[j]
                vals[q] = -coef * w
                q += 1
        cols[indptr[r]] = r
        vals[indptr[r]] = diag


def mps_poisson_csr(x, rows, unknown, start, index, re, coef, shift):
    """CSR (indptr, cols, vals) of A = -<lap> + shift I over the unknown particles ``rows``
    (``unknown[i]`` = row of particle i or -1 for Dirichlet/absent). Symmetric: w_ij = w_ji."""
    counts = np.zeros(rows.size + 1, dtype=np.int64)
    _ppe_count(x, rows, unknown, start, index, re, counts)
    indptr = np.cumsum(counts)
    cols = np.empty(int(indptr[-1]), dtype=np.int32)
    vals = np.empty(int(indptr[-1]), dtype=np.float64)
    _ppe_fill(x, rows, unknown, start, index, re, coef, shift, indptr, cols, vals)
    return indptr, cols, vals


@njit(**PARALLEL)
def max_displacement(x, x_ref, moving):
    """Largest |x - x_ref| over the moving particles (a reduction: no n-sized temporary)."""
    n, d = x.shape
    top = 0.0
    bad = 0
    for i in prange(n):
        s = 0.0
        if moving[i]:
            for k in range(d):
                dx = x[i, k] - x_ref[i, k]
                s += dx * dx
        if np.isfinite(s):
            top = max(top, s)
        else:
            bad += 1
    return math.sqrt(top) if bad == 0 else np.inf  # a non-finite x: rebuild, then stop


@njit(**PARALLEL)
def _max_speed2(v, moving):
    """max |v|² over the moving particles; NaN if one of them is not finite (max() of a
    reduction would drop a NaN)."""
    n, d = v.shape
    top = 0.0
    bad = 0
    for i in prange(n):
        s = 0.0
        if moving[i]:
            for k in range(d):
                s += v[i, k] * v[i, k]
        if np.isfinite(s):
            top = max(top, s)
        else:
            bad += 1
    return top if bad == 0 else np.nan


@njit(**SERIAL)
def _first_with_speed2(v, moving, s2):
    n, d = v.shape
    for i in range(n):
        if moving[i]:
            s = 0.0
            for k in range(d):
                s += v[i, k] * v[i, k]
            if s == s2:
                return i
    return -1


def max_speed(v, moving):
    """Largest |v| over the moving particles and the (first) particle that has it; a
    reduction, then a search for the index (no n-sized temporary)."""
    if v.shape[0] == 0:
        return 0.0, -1
    s2 = _max_speed2(v, moving)
    if not np.isfinite(s2):
        bad = ~np.isfinite(v).all(axis=1) & moving
        return float(s2), int(np.flatnonzero(bad)[0]) if bad.any() else -1
    return math.sqrt(s2), int(_first_with_speed2(v, moving, s2))


@njit(**PARALLEL)
def nearest_of_kind(x, kind, start, index, source_kind, target_kind, out):
    """out[i] = the nearest neighbour of kind ``target_kind`` of every particle of kind
    ``source_kind`` (-1 if it has none, and for the other particles)."""
    n, d = x.shape
    for i in prange(n):
        out[i] = -1
        if kind[i] != source_kind:
            continue
        best = np.inf
        for m in range(start[i], start[i + 1]):
            j = index[m]
            if kind[j] != target_kind:
                continue
            r2 = dist2(x, i, j, d)
            if r2 < best:
                best = r2
                out[i] = j


@njit(**PARALLEL)
def copy_pressure(p, source, out_mask):
    """p[i] = p[source[i]] where source[i] >= 0, else 0, for the particles in ``out_mask``."""
    for i in prange(p.size):
        if out_mask[i]:
            p[i] = p[source[i]] if source[i] >= 0 else 0.0


@njit(**PARALLEL)
def _state_scan(x, v, p, moving, lo, hi):
    """(smallest code * n + i over the bad particles, or -1; max |v|² of the moving ones),
    as two reductions (no n-sized temporary)."""
    n, d = x.shape
    first = 5 * n
    top = 0.0
    for i in prange(n):
        code = 0
        sv = 0.0
        for k in range(d):
            sv += v[i, k] * v[i, k]
        if not np.isfinite(p[i]):
            code = 3
        if not np.isfinite(sv):
            code = 2
        for k in range(d):
            if not np.isfinite(x[i, k]):
                code = 1
        if code == 0 and moving[i]:
            for k in range(d):
                if x[i, k] < lo[k] or x[i, k] > hi[k]:
                    code = 4
            top = max(top, sv)
        if code > 0:
            first = min(first, code * n + i)
    return first, top


def state_check(x, v, p, moving, lo, hi):
    """One pass over the particles: (code, i, max |v| of the moving particles); code 0 ok,
    1/2/3 non-finite x/v/p at particle i (the first such), 4 moving particle i outside the
    box [lo, hi]."""
    n = x.shape[0]
    if n == 0:
        return 0, -1, 0.0
    first, top = _state_scan(x, v, p, moving, np.asarray(lo, float), np.asarray(hi, float))
    vmax = math.sqrt(top)
    if first >= 5 * n:
        return 0, -1, vmax
    return int(first // n), int(first % n), vmax
