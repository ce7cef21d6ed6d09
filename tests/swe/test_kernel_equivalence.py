"""The optimised stage-1 kernels give the numbers of the textbook loops, bit for bit.

The reference below is the plain loop form of the kernels (``swe_stage/kernels.py`` at
commit 468d11e, before the performance work: one face at a time, face depths recomputed
where used, ``D ** (7/3)`` for the friction), compiled serially. A nested wet/dry run
(flooding, drying, the positivity limiter, Manning friction in very shallow water,
Coriolis on a spherical grid, one- and two-way nests) is stepped once with the production
kernels and once with the reference ones swapped into the solver: every array must be
equal, not close. Thread blocks are forced to several per grid so that the blocks' halo
rows are exercised on one thread too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from swe_stage import kernels as K
from swe_stage.grid import GridSpec
from swe_stage.solver import Boundary, Options, Simulation

REF = dict(cache=True, error_model="numpy")

# --------------------------------------------------------------------------- reference
@njit(**REF)
def face_depth(eta_l: float, h_l: float, eta_r: float, h_r: float, dry_tol: float) -> float:
    d_l = eta_l + h_l
    d_r = eta_r + h_r
    wet_l = d_l > dry_tol
    wet_r = d_r > dry_tol
    if wet_l and wet_r:
        return 0.5 * (d_l + d_r)
    if wet_l:
        d = eta_l + min(h_l, h_r)  # wet level over the higher bed
        return d if d > dry_tol else 0.0
    if wet_r:
        d = eta_r + min(h_l, h_r)
        return d if d > dry_tol else 0.0
    return 0.0


@njit(**REF)
def continuity(eta, h, M, N, dt, inv_dx, inv_wdy, w_face, dry_tol, t_new,
               eta_max, depth_max, speed_max, arrival, eta_start, arrival_threshold,
               eta_limit, bad, products):
    ny, nx = eta.shape
    for j in range(ny):
        bad[j] = -1
        cx = dt * inv_dx[j]
        cy = dt * inv_wdy[j]
        ws = w_face[j]
        wn = w_face[j + 1]
        for i in range(nx):
            e = eta[j, i] - cx * (M[j, i + 1] - M[j, i]) - cy * (wn * N[j + 1, i] - ws * N[j, i])
            d = e + h[j, i]
            if d < 0.0:  # round-off below the bed
                e = -h[j, i]
                d = 0.0
            eta[j, i] = e
            if not (abs(e) < eta_limit):
                if bad[j] < 0:
                    bad[j] = i
            if products and d > dry_tol:
                if e > eta_max[j, i]:
                    eta_max[j, i] = e
                if d > depth_max[j, i]:
                    depth_max[j, i] = d
                u = 0.5 * (M[j, i] + M[j, i + 1]) / d
                v = 0.5 * (N[j, i] + N[j + 1, i]) / d
                s = math.sqrt(u * u + v * v)
                if s > speed_max[j, i]:
                    speed_max[j, i] = s
                if arrival[j, i] < 0.0:
                    if abs(e - eta_start[j, i]) > arrival_threshold:
                        arrival[j, i] = t_new


@njit(**REF)
def products_wetdry(eta, h, M, N, dry_tol, t_new, eta_max, depth_max, speed_max, arrival,
                    eta_start, arrival_threshold):
    ny, nx = eta.shape
    for j in range(ny):
        for i in range(nx):
            e = eta[j, i]
            d = e + h[j, i]
            if d <= dry_tol:
                continue
            if e > eta_max[j, i]:
                eta_max[j, i] = e
            if d > depth_max[j, i]:
                depth_max[j, i] = d
            u = 0.0
            dw = _m_face_depth(eta, h, j, i, nx, dry_tol)
            if dw > 0.0:
                u += 0.5 * M[j, i] / dw
            de = _m_face_depth(eta, h, j, i + 1, nx, dry_tol)
            if de > 0.0:
                u += 0.5 * M[j, i + 1] / de
            v = 0.0
            ds = _n_face_depth(eta, h, j, i, ny, dry_tol)
            if ds > 0.0:
                v += 0.5 * N[j, i] / ds
            dn = _n_face_depth(eta, h, j + 1, i, ny, dry_tol)
            if dn > 0.0:
                v += 0.5 * N[j + 1, i] / dn
            s = math.sqrt(u * u + v * v)
            if s > speed_max[j, i]:
                speed_max[j, i] = s
            if arrival[j, i] < 0.0:
                if abs(e - eta_start[j, i]) > arrival_threshold:
                    arrival[j, i] = t_new


@njit(**REF)
def momentum_linear(eta, h, M, N, dt, g, dx_c, dx_f, dy, f_c, f_f, i_lo, i_hi, j_lo, j_hi):
    ny, nx = eta.shape
    coriolis = f_c.size > 0
    for j in range(ny):
        c = dt * g / dx_c[j]
        for i in range(i_lo, i_hi):
            h_l = h[j, i - 1]
            h_r = h[j, i]
            if h_l > 0.0 and h_r > 0.0:
                m = M[j, i] - c * 0.5 * (h_l + h_r) * (eta[j, i] - eta[j, i - 1])
                if coriolis:
                    nbar = 0.25 * (N[j, i - 1] + N[j, i] + N[j + 1, i - 1] + N[j + 1, i])
                    m += dt * f_c[j] * nbar
                M[j, i] = m
            else:
                M[j, i] = 0.0
    cy = dt * g / dy
    for j in range(j_lo, j_hi):
        for i in range(nx):
            h_s = h[j - 1, i]
            h_n = h[j, i]
            if h_s > 0.0 and h_n > 0.0:
                n = N[j, i] - cy * 0.5 * (h_s + h_n) * (eta[j, i] - eta[j - 1, i])
                if coriolis:
                    # M̄ at the N point from the four surrounding x-faces (old values).
                    mbar = 0.25 * (M[j - 1, i] + M[j - 1, i + 1] + M[j, i] + M[j, i + 1])
                    n -= dt * f_f[j] * mbar
                N[j, i] = n
            else:
                N[j, i] = 0.0


@njit(**REF)
def _m_face_depth(eta, h, j, i, nx, dry_tol):
    if i <= 0:
        d = eta[j, 0] + h[j, 0]
    elif i >= nx:
        d = eta[j, nx - 1] + h[j, nx - 1]
    else:
        return face_depth(eta[j, i - 1], h[j, i - 1], eta[j, i], h[j, i], dry_tol)
    return d if d > dry_tol else 0.0


@njit(**REF)
def _n_face_depth(eta, h, j, i, ny, dry_tol):
    if j <= 0:
        d = eta[0, i] + h[0, i]
    elif j >= ny:
        d = eta[ny - 1, i] + h[ny - 1, i]
    else:
        return face_depth(eta[j - 1, i], h[j - 1, i], eta[j, i], h[j, i], dry_tol)
    return d if d > dry_tol else 0.0


@njit(**REF)
def momentum_nonlinear(eta, h, M, N, M_new, N_new, dt, g, manning, dx_c, dx_f, dy,
                       f_c, f_f, dry_tol, i_lo, i_hi, j_lo, j_hi):
    ny, nx = eta.shape
    coriolis = f_c.size > 0
    gn2 = g * manning * manning
    for j in range(ny):
        rdx = 1.0 / dx_c[j]
        for i in range(i_lo, i_hi):
            d = face_depth(eta[j, i - 1], h[j, i - 1], eta[j, i], h[j, i], dry_tol)
            if d <= 0.0:
                M_new[j, i] = 0.0
                continue
            m = M[j, i]
            nbar = 0.25 * (N[j, i - 1] + N[j, i] + N[j + 1, i - 1] + N[j + 1, i])
            rhs = -g * d * (eta[j, i] - eta[j, i - 1]) * rdx
            # d(M²/D)/dx, first-order upwind on the sign of M
            if m >= 0.0:
                d_up = _m_face_depth(eta, h, j, i - 1, nx, dry_tol)
                if d_up > 0.0:
                    m_up = M[j, i - 1]
                    rhs -= (m * m / d - m_up * m_up / d_up) * rdx
            else:
                d_up = _m_face_depth(eta, h, j, i + 1, nx, dry_tol)
                if d_up > 0.0:
                    m_up = M[j, i + 1]
                    rhs -= (m_up * m_up / d_up - m * m / d) * rdx
            # d(MN/D)/dy, upwind on the sign of N̄
            if nbar >= 0.0:
                if j > 0:
                    d_up = face_depth(eta[j - 1, i - 1], h[j - 1, i - 1],
                                      eta[j - 1, i], h[j - 1, i], dry_tol)
                    if d_up > 0.0:
                        nb_up = 0.25 * (N[j - 1, i - 1] + N[j - 1, i] + N[j, i - 1] + N[j, i])
                        rhs -= (m * nbar / d - M[j - 1, i] * nb_up / d_up) / dy
            else:
                if j < ny - 1:
                    d_up = face_depth(eta[j + 1, i - 1], h[j + 1, i - 1],
                                      eta[j + 1, i], h[j + 1, i], dry_tol)
                    if d_up > 0.0:
                        nb_up = 0.25 * (N[j + 1, i - 1] + N[j + 1, i]
                                        + N[j + 2, i - 1] + N[j + 2, i])
                        rhs -= (M[j + 1, i] * nb_up / d_up - m * nbar / d) / dy
            if coriolis:
                rhs += f_c[j] * nbar
            q = math.sqrt(m * m + nbar * nbar)
            fric = dt * gn2 * q / d ** (7.0 / 3.0)
            M_new[j, i] = (m + dt * rhs) / (1.0 + fric)
    for j in range(j_lo, j_hi):
        rdx = 1.0 / dx_f[j]
        for i in range(nx):
            d = face_depth(eta[j - 1, i], h[j - 1, i], eta[j, i], h[j, i], dry_tol)
            if d <= 0.0:
                N_new[j, i] = 0.0
                continue
            n = N[j, i]
            mbar = 0.25 * (M[j - 1, i] + M[j - 1, i + 1] + M[j, i] + M[j, i + 1])
            rhs = -g * d * (eta[j, i] - eta[j - 1, i]) / dy
            # d(N²/D)/dy
            if n >= 0.0:
                d_up = _n_face_depth(eta, h, j - 1, i, ny, dry_tol)
                if d_up > 0.0:
                    n_up = N[j - 1, i]
                    rhs -= (n * n / d - n_up * n_up / d_up) / dy
            else:
                d_up = _n_face_depth(eta, h, j + 1, i, ny, dry_tol)
                if d_up > 0.0:
                    n_up = N[j + 1, i]
                    rhs -= (n_up * n_up / d_up - n * n / d) / dy
            # d(MN/D)/dx
            if mbar >= 0.0:
                if i > 0:
                    d_up = face_depth(eta[j - 1, i - 1], h[j - 1, i - 1],
                                      eta[j, i - 1], h[j, i - 1], dry_tol)
                    if d_up > 0.0:
                        mb_up = 0.25 * (M[j - 1, i - 1] + M[j - 1, i] + M[j, i - 1] + M[j, i])
                        rhs -= (n * mbar / d - N[j, i - 1] * mb_up / d_up) * rdx
            else:
                if i < nx - 1:
                    d_up = face_depth(eta[j - 1, i + 1], h[j - 1, i + 1],
                                      eta[j, i + 1], h[j, i + 1], dry_tol)
                    if d_up > 0.0:
                        mb_up = 0.25 * (M[j - 1, i + 1] + M[j - 1, i + 2]
                                        + M[j, i + 1] + M[j, i + 2])
                        rhs -= (N[j, i + 1] * mb_up / d_up - n * mbar / d) * rdx
            if coriolis:
                rhs -= f_f[j] * mbar
            q = math.sqrt(n * n + mbar * mbar)
            fric = dt * gn2 * q / d ** (7.0 / 3.0)
            N_new[j, i] = (n + dt * rhs) / (1.0 + fric)


@njit(**REF)
def outflow_factor(eta, h, M, N, dt, inv_dx, inv_wdy, w_face, factor):
    ny, nx = eta.shape
    limited = np.zeros(ny, dtype=np.int64)
    for j in range(ny):
        cx = dt * inv_dx[j]
        cy = dt * inv_wdy[j]
        ws = w_face[j]
        wn = w_face[j + 1]
        for i in range(nx):
            out = (cx * (max(M[j, i + 1], 0.0) - min(M[j, i], 0.0))
                   + cy * (max(wn * N[j + 1, i], 0.0) - min(ws * N[j, i], 0.0)))
            d = eta[j, i] + h[j, i]
            if out > d:
                factor[j, i] = d / out if d > 0.0 else 0.0
                limited[j] += 1
            else:
                factor[j, i] = 1.0
    return limited.sum()


@njit(**REF)
def apply_outflow_factor(M, N, factor, i_lo, i_hi, j_lo, j_hi):
    ny, nx = factor.shape
    for j in range(ny):
        for i in range(i_lo, i_hi):
            m = M[j, i]
            if m > 0.0:
                M[j, i] = m * factor[j, i - 1]
            elif m < 0.0:
                M[j, i] = m * factor[j, i]
    for j in range(j_lo, j_hi):
        for i in range(nx):
            n = N[j, i]
            if n > 0.0:
                N[j, i] = n * factor[j - 1, i]
            elif n < 0.0:
                N[j, i] = n * factor[j, i]


def _ref_continuity_wetdry(eta, h, M, N, dt, inv_dx, inv_wdy, w_face, dry_tol, t_new,
                           eta_max, depth_max, speed_max, arrival, eta_start, thr, limit,
                           bad, blocks=0):
    continuity(eta, h, M, N, dt, inv_dx, inv_wdy, w_face, dry_tol, t_new, eta_max,
               depth_max, speed_max, arrival, eta_start, thr, limit, bad, False)
    products_wetdry(eta, h, M, N, dry_tol, t_new, eta_max, depth_max, speed_max, arrival,
                    eta_start, thr)
    return int(np.count_nonzero(bad >= 0))


def _ref_continuity(*args):
    continuity(*args)
    return int(np.count_nonzero(args[17] >= 0))


def _ref_step_linear(eta, h, M, N, dt, g, inv_dx, inv_wdy, w_face, dx_c, dy, f_c, f_f,
                     dry_tol, t_new, eta_max, depth_max, speed_max, arrival, eta_start, thr,
                     limit, bad, i_lo, i_hi, j_lo, j_hi, blocks=0):
    continuity(eta, h, M, N, dt, inv_dx, inv_wdy, w_face, dry_tol, t_new, eta_max,
               depth_max, speed_max, arrival, eta_start, thr, limit, bad, True)
    momentum_linear(eta, h, M, N, dt, g, dx_c, dx_c, dy, f_c, f_f, i_lo, i_hi, j_lo, j_hi)
    return int(np.count_nonzero(bad >= 0))


def _ref_momentum_nonlinear(eta, h, M, N, M_new, N_new, dt, g, manning, dx_c, dx_f, dy, f_c,
                            f_f, dry_tol, i_lo, i_hi, j_lo, j_hi, blocks=0, copy_edges=False):
    momentum_nonlinear(eta, h, M, N, M_new, N_new, dt, g, manning, dx_c, dx_f, dy, f_c, f_f,
                       dry_tol, i_lo, i_hi, j_lo, j_hi)
    if copy_edges:
        M_new[:, 0] = M[:, 0]
        M_new[:, -1] = M[:, -1]
        N_new[0, :] = N[0, :]
        N_new[-1, :] = N[-1, :]


def _ref_edge_inflow_rate(M, N, dy, dx_south, dx_north):
    west = float(np.sum(M[:, 0])) * dy
    east = -float(np.sum(M[:, -1])) * dy
    south = float(np.sum(N[0, :])) * dx_south
    north = -float(np.sum(N[-1, :])) * dx_north
    return west + east + south + north


REFERENCE = {"continuity_wetdry": _ref_continuity_wetdry, "continuity": _ref_continuity,
             "momentum_nonlinear": _ref_momentum_nonlinear,
             "momentum_linear": momentum_linear, "step_linear": _ref_step_linear,
             "outflow_factor": outflow_factor,
             "apply_outflow_factor": apply_outflow_factor,
             "edge_inflow_rate": _ref_edge_inflow_rate}


# --------------------------------------------------------------------------- cases
def _beach(spec, shore_x, slope, deep):
    """Depth of a plane beach rising eastwards (land beyond ``shore_x``) with ripples."""
    X, Y = np.meshgrid(spec.x_centres, spec.y_centres)
    return np.minimum(deep, (shore_x - X) * slope) + 0.3 * np.sin(Y / 700.0)


def _cartesian_nest():
    specs = [GridSpec(name="A", x0=0.0, y0=0.0, dx=300.0, nx=60, ny=45, linear=True),
             GridSpec(name="B", parent="A", x0=300.0 * 30, y0=300.0 * 9, dx=100.0, nx=72,
                      ny=75, manning=0.03),
             GridSpec(name="C", parent="B", x0=300.0 * 30 + 100.0 * 36,
                      y0=300.0 * 9 + 100.0 * 24, dx=100.0 / 3, nx=81, ny=72, manning=0.03,
                      coupling="one_way")]
    depths = [_beach(s, 14_000.0, 0.02, 60.0) for s in specs]
    sim = Simulation(specs, depths, Options(cfl=0.5), boundaries={"west": Boundary("wall")})
    sim.set_initial(eta=lambda X, Y: 4.0 * np.exp(-((X - 9_000.0) ** 2 + (Y - 6_500.0) ** 2)
                                                  / 1_500.0**2))
    return sim, 110  # the limiter first acts at step 76


def _spherical_island():
    specs = [GridSpec(name="S", x0=140.0, y0=30.0, dx=0.02, nx=70, ny=60, spherical=True,
                      manning=0.025),
             GridSpec(name="T", parent="S", x0=140.0 + 0.02 * 30, y0=30.0 + 0.02 * 24,
                      dx=0.02 / 3, nx=45, ny=42, spherical=True, manning=0.025)]
    depths = []
    for s in specs:
        X, Y = np.meshgrid(s.x_centres, s.y_centres)
        depths.append(400.0 - 420.0 * np.exp(-((X - 140.75) ** 2 + (Y - 30.6) ** 2) / 0.01))
    sim = Simulation(specs, depths, Options())
    sim.set_initial(eta=lambda X, Y: 3.0 * np.exp(-((X - 140.45) ** 2 + (Y - 30.6) ** 2)
                                                  / 0.02))
    return sim, 60


def _spherical_linear_ocean():
    spec = GridSpec(name="O", x0=150.0, y0=-10.0, dx=0.1, nx=64, ny=50, spherical=True,
                    linear=True)
    X, Y = np.meshgrid(spec.x_centres, spec.y_centres)
    depth = 4000.0 - 4100.0 * np.exp(-((X - 154.0) ** 2 + (Y + 7.0) ** 2) / 0.3)  # an island
    sim = Simulation([spec], [depth], Options())
    sim.set_initial(eta=lambda X, Y: np.exp(-((X - 152.0) ** 2 + (Y + 8.0) ** 2) / 0.5))
    return sim, 80


def _state(sim):
    out = {}
    for L in sim.levels:
        for k in ("eta", "M", "N", "eta_max", "depth_max", "speed_max", "arrival"):
            out[f"{L.name}.{k}"] = getattr(L, k).copy()
        out[f"{L.name}.inflow"] = np.array(L.inflow)
    return out


def _run(make, monkeypatch, blocks, reference):
    calls = {"limited": 0}
    with monkeypatch.context() as mp:
        mp.setattr(K, "thread_blocks", lambda: blocks)
        if reference:
            for name, fn in REFERENCE.items():
                mp.setattr(K, name, fn)
        apply = K.apply_outflow_factor

        def counted(*args):
            calls["limited"] += 1
            return apply(*args)
        mp.setattr(K, "apply_outflow_factor", counted)
        sim, steps = make()
        for _ in range(steps):
            sim.step()
    return _state(sim), calls["limited"]


@pytest.mark.parametrize("make", [_cartesian_nest, _spherical_island, _spherical_linear_ocean])
@pytest.mark.parametrize("blocks", [1, 3])
def test_optimised_kernels_reproduce_the_textbook_loops_bit_for_bit(make, blocks, monkeypatch):
    ref, ref_limited = _run(make, monkeypatch, 1, reference=True)
    new, new_limited = _run(make, monkeypatch, blocks, reference=False)
    assert new_limited == ref_limited
    if make is _cartesian_nest:
        assert ref_limited > 0, "the case must exercise the positivity limiter"
        dry = [k for k in ref if k.endswith("depth_max") and (ref[k] == 0).any()]
        assert dry, "the case must keep dry land"
    for key, value in ref.items():
        assert np.array_equal(new[key], value), (key, np.nanmax(np.abs(new[key] - value)))


def _random_wetdry_state(seed, ny=37, nx=41, shallow=False):
    rng = np.random.default_rng(seed)
    h = rng.uniform(-1.0, 3.0 if shallow else 50.0, (ny, nx))
    eta = np.where(rng.random((ny, nx)) < 0.8, rng.normal(0.0, 0.5, (ny, nx)), 0.0)
    eta = np.maximum(eta, -h)  # dry cells sit on their bed
    M = rng.normal(0.0, 2.0 if shallow else 20.0, (ny, nx + 1))
    N = rng.normal(0.0, 2.0 if shallow else 20.0, (ny + 1, nx))
    M[rng.random(M.shape) < 0.1] = 0.0  # faces at rest: |Q| = 0
    N[rng.random(N.shape) < 0.1] = 0.0
    return eta, h, M, N


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("shallow", [False, True])
@pytest.mark.parametrize("manning", [0.0, 0.03])
@pytest.mark.parametrize("coriolis", [False, True])
def test_momentum_nonlinear_matches_the_textbook_loop_on_random_wet_dry_states(
        seed, shallow, manning, coriolis):
    eta, h, M, N = _random_wetdry_state(seed, shallow=shallow)
    ny, nx = eta.shape
    dx_c = np.full(ny, 30.0) * (1.0 + 0.01 * np.arange(ny))
    dx_f = np.full(ny + 1, 30.0) * (1.0 + 0.01 * np.arange(ny + 1))
    f_c = np.full(ny, 7e-5) if coriolis else np.zeros(0)
    f_f = np.full(ny + 1, 7e-5) if coriolis else np.zeros(0)
    args = (eta, h, M, N)
    rest = (0.7, 9.81, manning, dx_c, dx_f, 25.0, f_c, f_f, 1e-3, 1, nx, 1, ny)
    M_ref, N_ref = np.full_like(M, np.nan), np.full_like(N, np.nan)
    momentum_nonlinear(*args, M_ref, N_ref, *rest)
    for blocks in (1, 2, 5):
        M_new, N_new = np.full_like(M, np.nan), np.full_like(N, np.nan)
        # copy_edges given as the solver gives it: an omitted argument types differently
        # and compiles a second specialisation (56 s in a fresh clone)
        K.momentum_nonlinear(*args, M_new, N_new, *rest, blocks, False)
        assert np.array_equal(M_new[:, 1:-1], M_ref[:, 1:-1]), blocks
        assert np.array_equal(N_new[1:-1], N_ref[1:-1]), blocks


@pytest.mark.parametrize("seed", [3, 4])
def test_fused_continuity_and_products_match_the_two_textbook_passes(seed):
    eta, h, M, N = _random_wetdry_state(seed)
    ny, nx = eta.shape
    M *= 0.02
    N *= 0.02
    metrics = (np.full(ny, 1 / 30.0), np.full(ny, 1 / 25.0), np.ones(ny + 1))
    rng = np.random.default_rng(seed)
    products = [rng.normal(0.0, 0.3, (ny, nx)), rng.uniform(0, 40, (ny, nx)),
                rng.uniform(0, 1, (ny, nx)), np.where(rng.random((ny, nx)) < 0.5, -1.0, 3.0)]
    start = eta + rng.normal(0.0, 0.05, eta.shape)
    e_ref, p_ref = eta.copy(), [a.copy() for a in products]
    bad = np.zeros(ny, np.int64)
    _ref_continuity_wetdry(e_ref, h, M, N, 0.9, *metrics, 1e-3, 5.0, *p_ref, start, 0.01,
                           1e3, bad)
    for blocks in (1, 4):
        e_new, p_new = eta.copy(), [a.copy() for a in products]
        nbad = K.continuity_wetdry(e_new, h, M, N, 0.9, *metrics, 1e-3, 5.0, *p_new, start,
                                   0.01, 1e3, bad, blocks)
        assert nbad == 0
        assert np.array_equal(e_new, e_ref)
        for a, b in zip(p_new, p_ref, strict=True):
            assert np.array_equal(a, b), blocks


def test_edge_inflow_sums_like_numpy():
    rng = np.random.default_rng(5)
    for ny, nx in ((3, 4), (130, 7), (257, 1000), (1001, 129)):
        M = rng.normal(0.0, 1.0, (ny, nx + 1)) * 10.0 ** rng.integers(-6, 6, (ny, nx + 1))
        N = rng.normal(0.0, 1.0, (ny + 1, nx)) * 10.0 ** rng.integers(-6, 6, (ny + 1, nx))
        assert K.edge_inflow_rate(M, N, 30.0, 29.0, 31.0) == \
            _ref_edge_inflow_rate(M, N, 30.0, 29.0, 31.0)


def test_fast_friction_factor_equals_the_power_law_formula():
    """The certified D^(-1/3) path gives the quotient of the direct formula bit for bit,
    over depths from 1 mm to 10 km and friction factors F from 1e-12 to 10 (where it falls
    back to the power law more and more often)."""
    rng = np.random.default_rng(6)
    n = 200_000
    dt, gn2 = 1.3, 9.81 * 0.03**2
    d = np.append(10.0 ** rng.uniform(-3.0, 4.0, n), 0.0)  # and one closed face
    target = 10.0 ** rng.uniform(-12.0, 1.0, n + 1) * d ** (7.0 / 3.0) / (dt * gn2)
    old = rng.normal(0.0, 1.0, (1, n + 1)) * target  # |Q| = sqrt(q0² + a²) ~ target
    a = np.sqrt(np.abs(target**2 - old[0] ** 2))
    rhs = rng.normal(0.0, 1.0, n + 1)
    got = np.full((1, n + 1), np.nan)
    K._friction_row(old, 0, a, d, rhs, dt, gn2, got, 0, n + 1, np.zeros(n + 1, np.int64),
                    np.zeros(n + 1, np.int64))
    assert np.array_equal(got[0], _friction_ref_row(old, a, d, rhs, dt, gn2))


@njit(**REF)
def _friction_ref_row(old, a, d, rhs, dt, gn2):
    out = np.empty(d.size)
    for i in range(d.size):
        if d[i] <= 0.0:
            out[i] = 0.0
            continue
        m = old[0, i]
        q = math.sqrt(m * m + a[i] * a[i])
        fric = dt * gn2 * q / d[i] ** (7.0 / 3.0)
        out[i] = (m + dt * rhs[i]) / (1.0 + fric)
    return out
