"""Original MPS operators (Koshizuka & Oka 1996) over a CSR neighbour list.

    w(r) = re/r - 1 for 0 < r < re, else 0
    n_i = Σ_j w(|r_ij|)                                        number density
    <∇P>_i = d/n0 Σ_j (P_j + P_i) r_ij / |r_ij|² w_ij           E-MPS form
    <∇P>_i = d/n0 Σ_j (P_j - P̂_i) r_ij / |r_ij|² w_ij           SI-MPS form, P̂_i = min_j P_j
    <∇²f>_i = 2d/(λ0 n0) Σ_j (f_j - f_i) w_ij
    λ0 = Σ_j w_ij |r_ij|² / Σ_j w_ij                             (interior lattice particle)

The E-MPS gradient and the Laplacian of the velocity at one radius can share one pass
(:func:`pressure_gradient_and_laplacian`, ``Params.fuse_viscosity``).

The seed's slides write the Laplacian with 2d/λ0 and the number density folded into λ0;
with λ0 defined as above the factor is 2d/(λ0 n0). Kernels gather: particle i writes only
its own entries; ``active[i]`` (bool) selects the particles to evaluate; ``include[j]``
(optional bool) drops neighbours j from the gradient and the Laplacian (dummy particles), so
that one CSR list serves every pass.

The pair loops are branch-free (a neighbour outside re contributes an exact zero through
the clamped r²) and compiled for the dimension and the component count, which reach them as
the length of a tuple argument (``DIMS[d]``, a compile-time constant to numba at the cost of
an ordinary call), so that they run from registers; they give the strict formulas to
round-off.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit, prange

from mps_core.jit import PAIR, PAIR_INLINE, SERIAL
from mps_core.neighbours import dist2


@njit(inline="always", **SERIAL)
def weight(r: float, re: float) -> float:
    """MPS kernel w(r) = re/r - 1 for 0 < r < re."""
    if r <= 0.0 or r >= re:
        return 0.0
    return re / r - 1.0


def reference_values(l0: float, re: float, dim: int) -> tuple[float, float]:
    """(n0, λ0) of an interior particle of the cubic (square) lattice of spacing l0."""
    k = int(math.ceil(re / l0)) + 1
    n0 = 0.0
    lam_num = 0.0
    for off in itertools.product(range(-k, k + 1), repeat=dim):
        if not any(off):
            continue
        r = l0 * math.sqrt(sum(o * o for o in off))
        if r < re:
            w = re / r - 1.0
            n0 += w
            lam_num += w * r * r
    return n0, lam_num / n0


@njit(**PAIR_INLINE)
def clamped_r2(r2: float, re2: float) -> float:
    """r² clamped to [1e-12 re², re²]: at re² the weight is exactly 0 (√(re²) = re in IEEE
    arithmetic), and two particles at one point get a large finite weight, not a division
    by zero."""
    return max(min(r2, re2), 1e-12 * re2)


@njit(**PAIR_INLINE)
def pair_weight(r2: float, re: float, re2: float) -> float:
    """w(r) = re/r - 1 for r < re, else exactly 0, without a branch (r² clamped)."""
    return re / math.sqrt(clamped_r2(r2, re2)) - 1.0


@njit(**PAIR)
def _number_density(x, start, index, re, out, rows, masked, d2contact, contact, dims):
    d = len(dims)
    n = x.shape[0]
    re2 = re * re
    flagged = 0  # a reduction: rows with a neighbour closer than the contact distance
    for i in prange(n):
        if masked and not rows[i]:
            continue
        s = 0.0
        c = 0.0  # > 0 iff some r² < d2contact (a float sum: it vectorises with s)
        for m in range(start[i], start[i + 1]):
            r2 = dist2(x, i, index[m], d)
            s += pair_weight(r2, re, re2)
            c += max(d2contact - r2, 0.0)
        out[i] = s
        if d2contact > 0.0:
            contact[i] = c > 0.0
            flagged += 1 if c > 0.0 else 0
    return flagged


def number_density(x, start, index, re, out, rows=None, contact_distance=0.0,
                   contact=None) -> int:
    """n_i = Σ_j w(|r_ij|), for the particles where ``rows[i]`` (bool; default all; the
    others keep their ``out``). With ``contact_distance`` > 0 the same pass sets
    ``contact[i]`` (bool) where a neighbour lies closer than that (or at the same point),
    the candidates of the collision model, and returns how many rows have one (else 0).
    One compiled loop serves every call, so a row gets the same n whichever the call."""
    masked = rows is not None
    d2 = 0.0
    if contact_distance > 0.0:
        if contact is None or contact.shape[0] != x.shape[0]:
            raise ValueError("contact_distance needs a bool contact array of one entry "
                             "per particle")
        # a hair wider than the collision test, whose r² may round the other way
        d2 = float(contact_distance) ** 2 * (1.0 + 1e-9)
    return int(_number_density(x, start, index, re, out, rows if masked else _NO_MASK,
                               masked, d2, contact if d2 > 0.0 else _NO_MASK,
                               DIMS[x.shape[1]]))


@njit(**PAIR)
def _neighbour_min_pressure(x, p, start, index, re, active, include, masked, out, dims):
    d = len(dims)
    re2 = re * re
    for i in prange(x.shape[0]):
        p_ref = p[i]
        if active[i]:
            for m in range(start[i], start[i + 1]):
                j = index[m]
                counted = dist2(x, i, j, d) < re2
                if masked:
                    counted = counted & include[j]
                p_ref = min(p_ref, p[j] if counted else p_ref)
        out[i] = p_ref


#: smallest det(C_i⁻¹) (1 on the full lattice) at which the gradient is corrected; a
#: sparser neighbourhood keeps the plain MPS gradient
CORRECTION_DET_MIN = 0.5


@njit(**PAIR)
def _pressure_gradient(x, p, start, index, re, n0, active, p_min, use_min, sign, out, include,
                       masked, dims, corrected, correct, viscous, f, f_include, lap_coef,
                       lap_out):
    """One source for the plain, the corrected and the fused gradient: ``corrected`` and
    ``viscous`` are () or (0,), compile-time constants, so the plain kernel compiles without
    the moment sums and without the Laplacian of ``f`` (over the neighbours where
    ``f_include``, with the same weight w: the fused kernel needs re_lap = re)."""
    d = len(dims)
    n = x.shape[0]
    coef = d / n0
    re2 = re * re
    for i in prange(n):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        b0 = 0.0
        b1 = 0.0
        b2 = 0.0
        # moment matrix Σ w r r^T / r² (symmetric: six entries), corrected kernel only
        m00 = m01 = m02 = m11 = m12 = m22 = 0.0
        if active[i]:
            shift = p_min[i] if use_min else sign * p[i]
            for m in range(start[i], start[i + 1]):
                j = index[m]
                d0 = x[j, 0] - x[i, 0]
                d1 = x[j, 1] - x[i, 1]
                r2 = d0 * d0 + d1 * d1
                if d == 3:
                    d2 = x[j, 2] - x[i, 2]
                    r2 += d2 * d2
                rs = clamped_r2(r2, re2)
                # one division: w = (re - r)/r and w/r² = w (1/r)²; exactly 0 from re on
                r = math.sqrt(rs)
                inv = 1.0 / r
                w = (re - r) * inv
                if len(viscous) > 0:
                    wl = w if f_include[j] else 0.0
                    b0 += (f[j, 0] - f[i, 0]) * wl
                    b1 += (f[j, 1] - f[i, 1]) * wl
                    if d == 3:
                        b2 += (f[j, 2] - f[i, 2]) * wl
                    if masked:  # the same mask (the driver checks): one gather of it
                        w = wl
                elif masked:
                    w = w if include[j] else 0.0
                g = (p[j] - shift) * w * (inv * inv)
                a0 += g * d0
                a1 += g * d1
                if d == 3:
                    a2 += g * d2
                if len(corrected) > 0:
                    wr = w * (inv * inv)
                    m00 += wr * d0 * d0
                    m01 += wr * d0 * d1
                    m11 += wr * d1 * d1
                    if d == 3:
                        m02 += wr * d0 * d2
                        m12 += wr * d1 * d2
                        m22 += wr * d2 * d2
            if len(corrected) > 0 and correct[i]:
                # C_i <∇P>_i^MPS = (d/n0 M)⁻¹ (d/n0 a) = M⁻¹ a, and out = coef a below:
                # a <- M⁻¹ a / coef; the threshold is on det(d/n0 M) = coef^d det M
                if d == 2:
                    det = m00 * m11 - m01 * m01
                    if det * coef * coef > CORRECTION_DET_MIN:
                        det *= coef
                        a0, a1 = (m11 * a0 - m01 * a1) / det, (m00 * a1 - m01 * a0) / det
                else:
                    c00 = m11 * m22 - m12 * m12
                    c01 = m02 * m12 - m01 * m22
                    c02 = m01 * m12 - m02 * m11
                    det = m00 * c00 + m01 * c01 + m02 * c02
                    if det * coef * coef * coef > CORRECTION_DET_MIN:
                        det *= coef
                        c11 = m00 * m22 - m02 * m02
                        c12 = m01 * m02 - m00 * m12
                        c22 = m00 * m11 - m01 * m01
                        a0, a1, a2 = ((c00 * a0 + c01 * a1 + c02 * a2) / det,
                                      (c01 * a0 + c11 * a1 + c12 * a2) / det,
                                      (c02 * a0 + c12 * a1 + c22 * a2) / det)
        out[i, 0] = coef * a0
        out[i, 1] = coef * a1
        if d == 3:
            out[i, 2] = coef * a2
        if len(viscous) > 0:
            lap_out[i, 0] = lap_coef * b0
            lap_out[i, 1] = lap_coef * b1
            if d == 3:
                lap_out[i, 2] = lap_coef * b2


def _gradient(x, p, start, index, re, n0, active, form, out, include, corrected, correct,
              laplacian=None):
    """The gradient kernels' driver; ``laplacian`` = (f, f_include, lam0, out): the fused
    kernel also writes the MPS Laplacian of f (:func:`pressure_gradient_and_laplacian`)."""
    masked = include is not None
    inc = include if masked else _NO_MASK
    dims = DIMS[x.shape[1]]
    if laplacian is None:
        viscous, f, f_inc, lap_coef, lap_out = (), _NO_VECTOR, _NO_MASK, 0.0, _NO_VECTOR
    else:
        f, f_inc, lam0, lap_out = laplacian
        if f.shape != x.shape or lap_out.shape != x.shape:
            raise ValueError(f"the fused Laplacian needs f and out of shape {x.shape}, got "
                             f"{f.shape} and {lap_out.shape}")
        viscous, lap_coef = (0,), 2.0 * x.shape[1] / (lam0 * n0)
        if f_inc is None:
            f_inc = np.ones(x.shape[0], dtype=np.bool_)
        if masked and inc is not f_inc:
            raise ValueError("the fused kernel masks the gradient and the Laplacian with "
                             "one array: include must be f_include or None")
    form = int(form)
    if form not in (0, 1, 2):
        raise ValueError(f"gradient form must be 0, 1 or 2, got {form}")
    use_min = form == 1
    if use_min:
        p_min = np.empty(x.shape[0])
        _neighbour_min_pressure(x, p, start, index, re, active, inc, masked, p_min, dims)
    else:
        p_min = _NO_PRESSURE
    _pressure_gradient(x, p, start, index, re, n0, active, p_min, use_min,
                       1.0 if form == 2 else -1.0, out, inc, masked, dims, corrected,
                       correct, viscous, f, f_inc, lap_coef, lap_out)


def pressure_gradient(x, p, start, index, re, n0, active, form, out, include=None):
    """<∇P>_i; ``form`` 0: (P_j + P_i) (E-MPS), 1: (P_j - min_j P_j) (SI-MPS), 2: (P_j - P_i).

    The SI-MPS minimum (over the neighbours within re, P_i included) is a pass of its own:
    with it inside the gradient kernel, the runtime form and mask flags together keep LLVM
    from vectorising the pair loop (3.9 against 2.4 ns per list entry, 1 thread)."""
    _gradient(x, p, start, index, re, n0, active, form, out, include, (), _NO_MASK)


def corrected_pressure_gradient(x, p, start, index, re, n0, active, form, correct, out,
                                include=None):
    """<∇P>_i with the corrective matrix (Khayyer & Gotoh 2011, Randles & Libersky 1996):

        C_i = (d/n0 Σ_j w_ij r_ij ⊗ r_ij / |r_ij|²)⁻¹,   <∇P>_i = C_i · <∇P>_i^MPS

    for the particles where ``correct[i]`` and det(C_i⁻¹) > ``CORRECTION_DET_MIN`` (the
    plain MPS gradient elsewhere); C_i = I on the full lattice. ``form`` as
    :func:`pressure_gradient`; with 2, (P_j - P_i), the correction makes the gradient of a
    linear P exact on any arrangement of a full neighbourhood (the (P_i + P_j) form adds
    2 P_i C_i <Σ_j r_ij w_ij / r_ij²>, the repulsion that keeps E-MPS particles apart).
    Not antisymmetric pair by pair: momentum is conserved to the correction's size only."""
    _gradient(x, p, start, index, re, n0, active, form, out, include, (0,), correct)


def pressure_gradient_and_laplacian(x, p, f, start, index, re, n0, lam0, active, form,
                                    out, lap_out, include=None, f_include=None,
                                    correct=None) -> None:
    """<∇P>_i into ``out`` (as :func:`pressure_gradient`, or with ``correct`` as
    :func:`corrected_pressure_gradient`) and <∇²f>_i = 2d/(λ0 n0) Σ_j (f_j - f_i) w_ij into
    ``lap_out`` (as :func:`laplacian` at the same radius re, over the neighbours where
    ``f_include``) in one pass over the list: each pair's distance and weight serve both.
    A masked gradient takes the same mask (``include`` is ``f_include`` or None).
    ``f`` and ``lap_out`` are (n, d). The sums are those of the two kernels up to
    round-off (w = (re - r)/r for re/r - 1)."""
    corrected, corr = ((), _NO_MASK) if correct is None else ((0,), correct)
    _gradient(x, p, start, index, re, n0, active, form, out, include, corrected, corr,
              laplacian=(f, f_include, lam0, lap_out))


@njit(**PAIR)
def _laplacian(x, f, start, index, re, n0, lam0, active, out, include, masked, dims, comps):
    d = len(dims)
    c = len(comps)
    n = x.shape[0]
    coef = 2.0 * d / (lam0 * n0)
    re2 = re * re
    for i in prange(n):
        if c > 3:
            for q in range(c):
                out[i, q] = 0.0
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        if active[i]:
            for m in range(start[i], start[i + 1]):
                j = index[m]
                w = pair_weight(dist2(x, i, j, d), re, re2)
                if masked:
                    w = w if include[j] else 0.0
                if c > 3:
                    for q in range(c):
                        out[i, q] += (f[j, q] - f[i, q]) * w
                else:
                    a0 += (f[j, 0] - f[i, 0]) * w
                    if c > 1:
                        a1 += (f[j, 1] - f[i, 1]) * w
                    if c > 2:
                        a2 += (f[j, 2] - f[i, 2]) * w
        if c > 3:
            for q in range(c):
                out[i, q] *= coef
        else:
            out[i, 0] = coef * a0
            if c > 1:
                out[i, 1] = coef * a1
            if c > 2:
                out[i, 2] = coef * a2


def laplacian(x, f, start, index, re, n0, lam0, active, out, include=None):
    """<∇²f>_i = 2d/(λ0 n0) Σ_j (f_j - f_i) w_ij for ``f[n, c]`` (c components)."""
    masked = include is not None
    inc = include if masked else _NO_MASK
    _laplacian(x, f, start, index, re, n0, lam0, active, out, inc, masked, DIMS[x.shape[1]],
               DIMS[min(f.shape[1], 4)])


_NO_MASK = np.ones(1, dtype=np.bool_)
_NO_PRESSURE = np.zeros(1)
_NO_VECTOR = np.zeros((1, 3))
#: DIMS[d]: a tuple of length d, the argument that compiles a kernel for d dimensions
DIMS = tuple((0,) * k for k in range(5))
