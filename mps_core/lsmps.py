"""LS-MPS operators (Tamai & Koshizuka 2014): weighted least squares on a Taylor basis.

For particle i with neighbours j (|r_ij| < re), scaled offsets x_ij = (r_j - r_i) / r_s
(r_s = re throughout this module) and the monomials p(x) = (x^α), 1 <= |α| <= k
(k = ``order`` 1..4; 2, 5, 9, 14 terms in 2D and 3, 9, 19, 34 in 3D; for k = 2 in 3D the
seed's basis x, y, z, x², y², z², xy, xz, yz), the Taylor coefficients are

    M_i = Σ_j w_ij p(x_ij) p(x_ij)^T                          moment matrix (B x B)
    a_i = M_i^{-1} Σ_j w_ij (f_j - f_i) p(x_ij)                a_α = D^α f(r_i) r_s^|α| / α!

so ∂f/∂x_k = a_{e_k} / r_s and ∇²f = Σ_k 2 a_{2e_k} / r_s². Order k reproduces every
polynomial of degree <= k exactly; the truncation error of a derivative of order m is
O(l0^(k+1-m)) on a disordered particle set.

Weight ``w_ij = w(|r_ij|)``; ``kernel`` selects

- ``"quadratic"`` (default): w = (1 - r/re)² — the weight with which the seed's tables are
  reproduced to three digits (original MPS rows included, see docs/verification_mps.md);
  finite at r -> 0, so a close pair cannot dominate M_i;
- ``"mps"``: w = re/r - 1, the original MPS kernel (:mod:`mps_core.operators`);
- ``"quadratic_r2"``: w = (1 - r/re)² (re/r)², i.e. the quadratic weight on the residuals
  of directional derivatives (f_j - f_i)/|r_ij|; at order 1 this is the corrected MPS
  gradient, equal to the original MPS gradient on a regular lattice (the seed's "1st"
  row).

Rank-deficient neighbourhoods (too few or coplanar neighbours, a lone particle): M_i is
factorised by Cholesky; when a pivot falls below ``RCOND`` times its diagonal entry the
solve falls back to the pseudo-inverse from the eigen-decomposition of M_i (eigenvalues
below ``RCOND`` times the largest dropped), i.e. the minimum-norm least-squares
coefficients. No Tikhonov term is added, so full-rank fits are exact to round-off.

Every operator is also a weighted sum over the neighbours, ``<L f>_i = Σ_j c_ij (f_j - f_i)``
with c_ij = w_ij (M_i^{-1} s)·p(x_ij) for the functional s of the coefficients;
:func:`lsmps_coefficients` returns these CSR-aligned pair weights (gradient: d per pair,
Laplacian: 1 per pair), which make repeated application and matrix assembly cheap.
:func:`mps_coefficients` gives the original MPS operators in the same form.

Kernels gather (each particle writes only its own entries, ``prange`` over blocks of
``BLOCK`` particles); the small dense work arrays are allocated once per block, not per
particle. Arrays: ``x[n, d]``, CSR ``start[n+1]``/``index[m]`` (from
:class:`mps_core.neighbours.NeighbourSearch`; pairs with r >= re get zero weight, so a list
with a skin is fine), ``active[n]`` bool (inactive rows are zero).
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from mps_core.jit import PAIR, PAIR_INLINE, PARALLEL, SERIAL
from mps_core.neighbours import dist2

#: kernel ids (numba takes the integer)
KERNELS = {"quadratic": 0, "mps": 1, "quadratic_r2": 2}
#: relative pivot / eigenvalue threshold below which M_i counts as rank deficient
RCOND = 1e-10
#: particles per parallel work item (scratch arrays are allocated once per block)
BLOCK = 64
ORDERS = (1, 2, 3, 4)


# --------------------------------------------------------------------------- basis

@functools.cache
def basis(dim: int, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multi-indices ``exps[B, dim]`` of the basis (degree 1..order; within a degree the
    pure powers first, as in the seed), and the recursion p_b = p_parent[b] * x[axis[b]]
    (parent -1: the constant 1) used by the kernels to build the monomials."""
    if dim not in (2, 3):
        raise ValueError(f"LS-MPS is built for dim 2 or 3, got {dim}")
    if order not in ORDERS:
        raise ValueError(f"LS-MPS order must be one of {ORDERS}, got {order}")
    exps: list[tuple[int, ...]] = []
    for deg in range(1, order + 1):
        level = []
        for combo in itertools.combinations_with_replacement(range(dim), deg):
            level.append(tuple(combo.count(k) for k in range(dim)))
        level.sort(key=lambda a: (-max(a), tuple(-v for v in a)))
        exps.extend(level)
    where = {a: b for b, a in enumerate(exps)}
    parent = np.empty(len(exps), dtype=np.int64)
    axis = np.empty(len(exps), dtype=np.int64)
    for b, a in enumerate(exps):
        k = next(k for k in range(dim) if a[k] > 0)
        low = tuple(v - (1 if q == k else 0) for q, v in enumerate(a))
        parent[b] = where[low] if sum(low) > 0 else -1
        axis[b] = k
    arr = np.array(exps, dtype=np.int64)
    for a_ in (arr, parent, axis):
        a_.setflags(write=False)
    return arr, parent, axis


def basis_size(dim: int, order: int) -> int:
    """Number of basis terms, C(dim + order, order) - 1."""
    return math.comb(dim + order, order) - 1


def _index_of(exps: np.ndarray, alpha) -> int:
    hit = np.nonzero((exps == np.asarray(alpha)).all(axis=1))[0]
    return int(hit[0])


def selector(dim: int, order: int, what: str, rs: float) -> np.ndarray:
    """Rows s_t with D_t f = s_t · a (a the scaled Taylor coefficients): ``what`` is
    'gradient' (dim rows), 'laplacian' (1 row), 'gradlap' (both) or 'all' (B rows,
    D^α f in basis order)."""
    exps, _, _ = basis(dim, order)
    B = exps.shape[0]
    eye = np.eye(dim, dtype=np.int64)
    rows = []
    if what in ("gradient", "gradlap"):
        for k in range(dim):
            s = np.zeros(B)
            s[_index_of(exps, eye[k])] = 1.0 / rs
            rows.append(s)
    if what in ("laplacian", "gradlap"):
        if order < 2:
            raise ValueError("the LS-MPS Laplacian needs order >= 2")
        s = np.zeros(B)
        for k in range(dim):
            s[_index_of(exps, 2 * eye[k])] = 2.0 / rs**2
        rows.append(s)
    if what == "all":
        for b in range(B):
            s = np.zeros(B)
            fact = float(np.prod([math.factorial(int(v)) for v in exps[b]]))
            s[b] = fact / rs ** int(exps[b].sum())
            rows.append(s)
    if not rows:
        raise ValueError(f"unknown selection {what!r}")
    return np.ascontiguousarray(np.array(rows))


# --------------------------------------------------------------------------- numba pieces

@njit(inline="always", **SERIAL)
def kernel_weight(r, re, kernel):
    """w(r) for 0 < r < re (else 0): kernel 0 (1 - r/re)², 1 re/r - 1, 2 (1 - r/re)² (re/r)²."""
    if r <= 0.0 or r >= re:
        return 0.0
    if kernel == 0:
        q = 1.0 - r / re
        return q * q
    if kernel == 2:
        q = re / r - 1.0
        return q * q
    return re / r - 1.0


@njit(inline="always", **SERIAL)
def _monomials(x, i, j, rs, parent, axis, s, p):
    d = x.shape[1]
    for k in range(d):
        s[k] = (x[j, k] - x[i, k]) / rs
    for b in range(parent.shape[0]):
        v = s[axis[b]]
        if parent[b] >= 0:
            v *= p[parent[b]]
        p[b] = v


@njit(inline="always", **SERIAL)
def _pair_weight(x, i, j, re, kernel):
    r2 = 0.0
    for k in range(x.shape[1]):
        dx = x[j, k] - x[i, k]
        r2 += dx * dx
    return kernel_weight(math.sqrt(r2), re, kernel)


@njit(**SERIAL)
def _cholesky(M, L, nb, rcond):
    """L L^T = M from the upper triangle of M; False when a pivot is below rcond * M_jj."""
    for j in range(nb):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > rcond * M[j, j]) or s <= 0.0:
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, nb):
            t = M[j, i]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / ljj
    return True


@njit(**SERIAL)
def _chol_solve(L, nb, v):
    """Overwrite v with M^{-1} v given the Cholesky factor L."""
    for i in range(nb):
        t = v[i]
        for k in range(i):
            t -= L[i, k] * v[k]
        v[i] = t / L[i, i]
    for i in range(nb - 1, -1, -1):
        t = v[i]
        for k in range(i + 1, nb):
            t -= L[k, i] * v[k]
        v[i] = t / L[i, i]


@njit(**SERIAL)
def _pinv(M, nb, rcond, P):
    """P = pseudo-inverse of the symmetric M (upper triangle given); rare fallback path,
    allocates."""
    S = np.empty((nb, nb))
    for a in range(nb):
        for b in range(a, nb):
            S[a, b] = M[a, b]
            S[b, a] = M[a, b]
    lam, V = np.linalg.eigh(S)
    top = 0.0
    for a in range(nb):
        top = max(top, abs(lam[a]))
    cut = rcond * top
    for a in range(nb):
        for b in range(nb):
            P[a, b] = 0.0
    if top <= 0.0:
        return
    for q in range(nb):
        if lam[q] > cut:
            inv = 1.0 / lam[q]
            for a in range(nb):
                va = V[a, q] * inv
                for b in range(nb):
                    P[a, b] += va * V[b, q]


@njit(**SERIAL)
def _moment(x, i, start, index, re, rs, kernel, parent, axis, s, p, M):
    nb = parent.shape[0]
    for a in range(nb):
        for b in range(a, nb):
            M[a, b] = 0.0
    for m in range(start[i], start[i + 1]):
        j = index[m]
        w = _pair_weight(x, i, j, re, kernel)
        if w == 0.0:
            continue
        _monomials(x, i, j, rs, parent, axis, s, p)
        for a in range(nb):
            wp = w * p[a]
            for b in range(a, nb):
                M[a, b] += wp * p[b]


@njit(**PAIR_INLINE)
def _dot_rows(A, a, B, b, k):
    """Σ_{m<k} A[a, m] B[b, m] in a fixed order: eight interleaved partial sums, added
    pairwise, then the tail. Strict arithmetic gives the same bits on every compilation,
    and the eight independent chains vectorise without reassociation (the plain sum does
    not: 2x slower for the LS-MPS fit)."""
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    m = 0
    while m + 8 <= k:
        s0 += A[a, m] * B[b, m]
        s1 += A[a, m + 1] * B[b, m + 1]
        s2 += A[a, m + 2] * B[b, m + 2]
        s3 += A[a, m + 3] * B[b, m + 3]
        s4 += A[a, m + 4] * B[b, m + 4]
        s5 += A[a, m + 5] * B[b, m + 5]
        s6 += A[a, m + 6] * B[b, m + 6]
        s7 += A[a, m + 7] * B[b, m + 7]
        m += 8
    acc = ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))
    while m < k:
        acc += A[a, m] * B[b, m]
        m += 1
    return acc


@njit(**PAIR)
def _fit_kernel(x, f, start, index, re, rs, kernel, parent, axis, sel, active, rcond, out):
    """out[i, q, t] = sel[t] · a_i(f[:, q]) for the active particles (direct path).

    The neighbours of i with w > 0 are gathered first into per-block scratch columns
    (scaled offsets ``S[c, k]``, weights ``W[k]`` (the weights of :func:`kernel_weight`,
    with multiplications by 1/re and 1/r_s for the divisions), ``WF[q, k] = w_k (f_j -
    f_i)``); the
    monomials ``PT[a, k] = p_a(x_k)`` and ``WP[a, k] = w_k p_a(x_k)`` are then built row by
    row, M_ab = Σ_k WP[a, k] PT[b, k] and the right-hand sides are dot products over
    contiguous rows: every loop over the neighbours vectorises."""
    n, d = x.shape
    nc = f.shape[1]
    nb = parent.shape[0]
    nt = sel.shape[0]
    nblk = (n + BLOCK - 1) // BLOCK
    fallback = np.zeros(nblk, dtype=np.int64)
    inv_rs = 1.0 / rs
    inv_re = 1.0 / re
    re2 = re * re
    for blk in prange(nblk):
        M = np.empty((nb, nb))
        L = np.empty((nb, nb))
        P = np.empty((nb, nb))
        rhs = np.empty((nc, nb))
        p = np.empty(nb)
        cap = 64
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            cap = max(cap, start[i + 1] - start[i])
        WP = np.empty((nb, cap))
        PT = np.empty((nb, cap))
        WF = np.empty((nc, cap))
        W = np.empty(cap)
        S = np.empty((d, cap))
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            for q in range(nc):
                for t in range(nt):
                    out[i, q, t] = 0.0
            if not active[i]:
                continue
            k = 0
            for m in range(start[i], start[i + 1]):
                j = index[m]
                r2 = 0.0
                for c in range(d):
                    dx = x[j, c] - x[i, c]
                    S[c, k] = dx * inv_rs
                    r2 += dx * dx
                if not (0.0 < r2 < re2):
                    continue
                r = math.sqrt(r2)
                if kernel == 0:
                    w = (1.0 - r * inv_re) ** 2
                elif kernel == 2:
                    w = (re / r - 1.0) ** 2
                else:
                    w = re / r - 1.0
                W[k] = w
                for q in range(nc):
                    WF[q, k] = w * (f[j, q] - f[i, q])
                k += 1
            for a in range(nb):  # monomial a = x_axis[a] * monomial parent[a], per column
                c = axis[a]
                if parent[a] >= 0:
                    for m in range(k):
                        PT[a, m] = S[c, m] * PT[parent[a], m]
                else:
                    for m in range(k):
                        PT[a, m] = S[c, m]
                for m in range(k):
                    WP[a, m] = W[m] * PT[a, m]
            for a in range(nb):
                for b in range(a, nb):
                    M[a, b] = _dot_rows(WP, a, PT, b, k)
                for q in range(nc):
                    rhs[q, a] = _dot_rows(PT, a, WF, q, k)
            if _cholesky(M, L, nb, rcond):
                for q in range(nc):
                    _chol_solve(L, nb, rhs[q])
            else:
                fallback[blk] += 1
                _pinv(M, nb, rcond, P)
                for q in range(nc):
                    for a in range(nb):
                        t_ = 0.0
                        for b in range(nb):
                            t_ += P[a, b] * rhs[q, b]
                        p[a] = t_
                    for a in range(nb):
                        rhs[q, a] = p[a]
            for q in range(nc):
                for t in range(nt):
                    acc = 0.0
                    for a in range(nb):
                        acc += sel[t, a] * rhs[q, a]
                    out[i, q, t] = acc
    return fallback.sum()


@njit(**PARALLEL)
def _coef_kernel(x, start, index, re, rs, kernel, parent, axis, sel, active, rcond, out):
    """out[m, t] = c_ij for pair m = (i, j): <D_t f>_i = Σ_j c_ij (f_j - f_i)."""
    n, d = x.shape
    nb = parent.shape[0]
    nt = sel.shape[0]
    nblk = (n + BLOCK - 1) // BLOCK
    fallback = np.zeros(nblk, dtype=np.int64)
    for blk in prange(nblk):
        M = np.empty((nb, nb))
        L = np.empty((nb, nb))
        P = np.empty((nb, nb))
        Z = np.empty((nt, nb))
        s = np.empty(d)
        p = np.empty(nb)
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            for m in range(start[i], start[i + 1]):
                for t in range(nt):
                    out[m, t] = 0.0
            if not active[i] or start[i + 1] == start[i]:
                continue
            _moment(x, i, start, index, re, rs, kernel, parent, axis, s, p, M)
            if _cholesky(M, L, nb, rcond):
                for t in range(nt):
                    for a in range(nb):
                        Z[t, a] = sel[t, a]
                    _chol_solve(L, nb, Z[t])
            else:
                fallback[blk] += 1
                _pinv(M, nb, rcond, P)
                for t in range(nt):
                    for a in range(nb):
                        acc = 0.0
                        for b in range(nb):
                            acc += P[a, b] * sel[t, b]
                        Z[t, a] = acc
            for m in range(start[i], start[i + 1]):
                j = index[m]
                w = _pair_weight(x, i, j, re, kernel)
                if w == 0.0:
                    continue
                _monomials(x, i, j, rs, parent, axis, s, p)
                for t in range(nt):
                    acc = 0.0
                    for a in range(nb):
                        acc += Z[t, a] * p[a]
                    out[m, t] = w * acc
    return fallback.sum()


@njit(**PARALLEL)
def _apply_kernel(f, start, index, coef, active, out):
    """out[i, q, t] = Σ_j coef[m, t] (f[j, q] - f[i, q]) over the pairs m of i."""
    n = start.shape[0] - 1
    nc = f.shape[1]
    nt = coef.shape[1]
    for i in prange(n):
        for q in range(nc):
            for t in range(nt):
                out[i, q, t] = 0.0
        if not active[i]:
            continue
        for m in range(start[i], start[i + 1]):
            j = index[m]
            for q in range(nc):
                df = f[j, q] - f[i, q]
                for t in range(nt):
                    out[i, q, t] += coef[m, t] * df


@njit(**PARALLEL)
def _mps_direct_kernel(x, f, start, index, re, kernel, cg, cl, active, grad, lap):
    """Original MPS gradient (difference form) and Laplacian of a scalar f, gathered."""
    n, d = x.shape
    for i in prange(n):
        for k in range(d):
            grad[i, k] = 0.0
        lap[i] = 0.0
        if not active[i]:
            continue
        for m in range(start[i], start[i + 1]):
            j = index[m]
            r2 = dist2(x, i, j, d)
            w = kernel_weight(math.sqrt(r2), re, kernel)
            if w == 0.0:
                continue
            df = f[j] - f[i]
            for k in range(d):
                grad[i, k] += cg * w * df * (x[j, k] - x[i, k]) / r2
            lap[i] += cl * w * df


@njit(**PARALLEL)
def _mps_coef_kernel(x, start, index, re, kernel, cg, cl, active, out):
    """Original MPS pair weights: gradient cg w r_ij / |r_ij|², Laplacian cl w."""
    n, d = x.shape
    for i in prange(n):
        for m in range(start[i], start[i + 1]):
            for t in range(d + 1):
                out[m, t] = 0.0
            if not active[i]:
                continue
            j = index[m]
            r2 = dist2(x, i, j, d)
            w = kernel_weight(math.sqrt(r2), re, kernel)
            if w == 0.0:
                continue
            for k in range(d):
                out[m, k] = cg * w * (x[j, k] - x[i, k]) / r2
            out[m, d] = cl * w


# --------------------------------------------------------------------------- public API

def _kernel_id(kernel: str) -> int:
    try:
        return KERNELS[kernel]
    except KeyError:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {kernel!r}") from None


def _active(active, n: int) -> np.ndarray:
    if active is None:
        return np.ones(n, dtype=np.bool_)
    a = np.ascontiguousarray(active, dtype=np.bool_)
    if a.shape != (n,):
        raise ValueError(f"active must have shape ({n},), got {a.shape}")
    return a


def _fields(f: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    f = np.ascontiguousarray(f, dtype=np.float64)
    if f.shape[0] != n or f.ndim not in (1, 2):
        raise ValueError(f"field must have shape ({n},) or ({n}, c), got {f.shape}")
    return (f[:, None], True) if f.ndim == 1 else (f, False)


def _fit(x, f, start, index, re, order, active, what, kernel) -> tuple[np.ndarray, bool]:
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, d = x.shape
    exps, parent, axis = basis(d, order)
    f2, scalar = _fields(f, n)
    sel = selector(d, order, what, re)
    res = np.empty((n, f2.shape[1], sel.shape[0]))
    _fit_kernel(x, f2, start, index, float(re), float(re), _kernel_id(kernel), parent, axis,
                sel, _active(active, n), RCOND, res)
    return res, scalar


def lsmps_gradient(x, f, start, index, re, order, active, out=None, *, kernel="quadratic"):
    """LS-MPS gradient: f[n] -> out[n, d]; f[n, c] -> out[n, c, d] (component q's gradient
    in ``out[:, q, :]``). Inactive rows are zero. Returns ``out``."""
    res, scalar = _fit(x, f, start, index, re, order, active, "gradient", kernel)
    val = res[:, 0, :] if scalar else res
    if out is None:
        return val
    out[...] = val
    return out


def lsmps_laplacian(x, f, start, index, re, order, active, out=None, *, kernel="quadratic"):
    """LS-MPS Laplacian (order >= 2): f[n] -> out[n]; f[n, c] -> out[n, c]."""
    res, scalar = _fit(x, f, start, index, re, order, active, "laplacian", kernel)
    val = res[:, 0, 0] if scalar else res[:, :, 0]
    if out is None:
        return val
    out[...] = val
    return out


def lsmps_derivatives(x, f, start, index, re, order, active, out=None, *, kernel="quadratic"):
    """All derivatives D^α f, α in :func:`basis` order: f[n] -> out[n, B];
    f[n, c] -> out[n, c, B]. ``basis(d, order)[0]`` lists the multi-indices α."""
    res, scalar = _fit(x, f, start, index, re, order, active, "all", kernel)
    val = res[:, 0, :] if scalar else res
    if out is None:
        return val
    out[...] = val
    return out


def lsmps_gradient_laplacian(x, f, start, index, re, order, active, *, kernel="quadratic"):
    """Gradient and Laplacian (order >= 2) from one fit: f[n] -> (grad[n, d], lap[n]);
    f[n, c] -> (grad[n, c, d], lap[n, c])."""
    res, scalar = _fit(x, f, start, index, re, order, active, "gradlap", kernel)
    d = res.shape[2] - 1
    grad, lap = res[:, :, :d], res[:, :, d]
    return (grad[:, 0], lap[:, 0]) if scalar else (grad, lap)


class PairCoefficients(NamedTuple):
    """CSR-aligned pair weights: ``<∇f>_i = Σ_m grad[m] (f_index[m] - f_i)`` and
    ``<∇²f>_i = Σ_m lap[m] (f_index[m] - f_i)`` over m in start[i]..start[i+1]-1.
    ``lap`` is None for order 1; ``fallbacks`` counts pseudo-inverse solves."""

    grad: np.ndarray  # (m, d)
    lap: np.ndarray | None  # (m,)
    fallbacks: int = 0


def lsmps_coefficients(x, start, index, re, order, active, *, kernel="quadratic",
                       laplacian: bool | None = None) -> PairCoefficients:
    """Pair weights of the LS-MPS gradient and (order >= 2, or ``laplacian=False`` to
    skip it) Laplacian, aligned with the CSR ``index``."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, d = x.shape
    exps, parent, axis = basis(d, order)
    with_lap = order >= 2 if laplacian is None else bool(laplacian)
    sel = selector(d, order, "gradlap" if with_lap else "gradient", re)
    out = np.empty((int(start[-1]), sel.shape[0]))
    nfb = _coef_kernel(x, start, index, float(re), float(re), _kernel_id(kernel), parent, axis,
                       sel, _active(active, n), RCOND, out)
    grad = np.ascontiguousarray(out[:, :d])
    lap = np.ascontiguousarray(out[:, d]) if with_lap else None
    return PairCoefficients(grad=grad, lap=lap, fallbacks=int(nfb))


def apply_pairs(coef, f, start, index, active, out=None):
    """Σ_j c_ij (f_j - f_i) with pair weights ``coef[m]`` or ``coef[m, t]``: f[n] ->
    out[n] (or [n, t]); f[n, c] -> out[n, c] (or [n, c, t])."""
    n = start.shape[0] - 1
    f2, scalar = _fields(f, n)
    c2 = np.ascontiguousarray(coef, dtype=np.float64)
    vec = c2.ndim == 2
    if not vec:
        c2 = c2[:, None]
    res = np.empty((n, f2.shape[1], c2.shape[1]))
    _apply_kernel(f2, start, index, c2, _active(active, n), res)
    if scalar:
        res = res[:, 0]
    if not vec:
        res = res[..., 0]
    if out is None:
        return res
    out[...] = res
    return out


def apply_gradient(coef_grad, f, start, index, active, out=None):
    """Gradient from :attr:`PairCoefficients.grad`: f[n] -> [n, d]; f[n, c] -> [n, c, d]."""
    return apply_pairs(coef_grad, f, start, index, active, out)


def apply_laplacian(coef_lap, f, start, index, active, out=None):
    """Laplacian from :attr:`PairCoefficients.lap`: f[n] -> [n]; f[n, c] -> [n, c]."""
    return apply_pairs(coef_lap, f, start, index, active, out)


# --------------------------------------------------------------------------- original MPS

def reference_values(l0: float, re: float, dim: int, kernel: str = "mps") -> tuple[float, float]:
    """(n0, λ0) of an interior particle of the square/cubic lattice of spacing l0 for the
    given kernel (``"mps"`` equals :func:`mps_core.operators.reference_values`)."""
    kid = _kernel_id(kernel)
    k = int(math.ceil(re / l0)) + 1
    n0 = 0.0
    lam = 0.0
    for off in itertools.product(range(-k, k + 1), repeat=dim):
        if not any(off):
            continue
        r = l0 * math.sqrt(sum(o * o for o in off))
        if r < re:
            w = (1.0 - r / re) ** 2 if kid == 0 else (re / r - 1.0) ** (2 if kid == 2 else 1)
            n0 += w
            lam += w * r * r
    return n0, lam / n0


def mps_coefficients(x, start, index, re, n0, lam0, active, *,
                     kernel: str = "mps") -> PairCoefficients:
    """Original MPS operators as pair weights (difference form):
    <∇f>_i = d/n0 Σ_j (f_j - f_i) r_ij/|r_ij|² w_ij, <∇²f>_i = 2d/(λ0 n0) Σ_j (f_j - f_i) w_ij.
    With ``kernel="mps"`` these are :func:`mps_core.operators.laplacian` and the
    gradient of :func:`mps_core.operators.pressure_gradient` with P̂_i = P_i."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, d = x.shape
    out = np.empty((int(start[-1]), d + 1))
    _mps_coef_kernel(x, start, index, float(re), _kernel_id(kernel), d / n0,
                     2.0 * d / (lam0 * n0), _active(active, n), out)
    return PairCoefficients(grad=np.ascontiguousarray(out[:, :d]),
                            lap=np.ascontiguousarray(out[:, d]))


def mps_gradient_laplacian(x, f, start, index, re, n0, lam0, active, *, kernel="mps"):
    """Original MPS gradient (difference form, as :func:`mps_coefficients`) and Laplacian
    of a scalar f[n], without storing pair weights: returns (grad[n, d], lap[n])."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, d = x.shape
    grad = np.empty((n, d))
    lap = np.empty(n)
    _mps_direct_kernel(x, np.ascontiguousarray(f, dtype=np.float64), start, index, float(re),
                       _kernel_id(kernel), d / n0, 2.0 * d / (lam0 * n0), _active(active, n),
                       grad, lap)
    return grad, lap
