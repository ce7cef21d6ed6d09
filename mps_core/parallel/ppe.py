"""SI-MPS with its pressure Poisson equation solved over the ranks.

The system is the one of :meth:`mps_core.schemes.simps.SIMPS.ppe_system` (same source,
same matrix), built on the local rows: the unknowns are the owned *and* ghost pressure
particles below the surface threshold (the ghosts' n* comes from their owners), so every
row of an owned unknown holds all its columns, and the rows of this rank are those of its
owned unknowns. With the original MPS Laplacian the global matrix is symmetric positive
definite and the solver is the Jacobi-preconditioned conjugate gradient in the form of
Chronopoulos & Gear (1989, J. Comput. Appl. Math. 25, 153-168), whose iterates are those of
``scipy.sparse.linalg.cg`` in exact arithmetic but whose two dot products of an iteration
come from one reduction:

    r = b - A x0;  u = D^-1 r;  w = A u;  γ = r·u;  δ = w·u;  α = γ / δ;  p = u;  s = w
    repeat while ||r|| >= rtol ||b||:
        x += α p;  r -= α s;  u = D^-1 r;  w = A u
        γ' = r·u;  δ = w·u  (one Allreduce, with r·r)
        β = γ' / γ;  α = γ' / (δ - β γ' / α);  p = u + β p;  s = w + β s  (s = A p)

with the ghost entries of u that the owned rows read refreshed from their owners before
every product ``A u`` (one ``Alltoallv`` of one float per such ghost). An iteration
synchronises twice (the refresh and the reduction) instead of three times: the
denominator of α, p·Ap = δ - β γ' / α, is not reduced on its own. The result equals the
serial solve to the solver tolerance (iteration counts within one); the rounding differs
(rank order and the recurrence), so not to the bit.
"""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL, SERIAL
from mps_core.parallel.comm import allreduce_sum, get_comm
from mps_core.particles import DUMMY
from mps_core.schemes.simps import SIMPS


class DistributedSIMPS(SIMPS):
    """SI-MPS (:class:`~mps_core.schemes.simps.SIMPS`) with the distributed CG above; the
    driver sets :attr:`exchange` (the halo refresh) and :attr:`ghost_values` (a one-float
    refresh of chosen ghost rows: the driver's ``_ghost_values``). Needs the symmetric MPS
    Laplacian."""

    def __init__(self, params, comm=None) -> None:
        super().__init__(params)
        if self.method != "cg":
            raise NotImplementedError(
                f"SI-MPS with the {params.laplacian!r} Laplacian ({self.method}) does not run "
                "distributed: the distributed PPE solver is CG, for the symmetric 'mps' "
                "Laplacian")
        self.comm = get_comm(comm)
        self.ghost_values = None  # set by the driver
        self.reduce_sum = None  # the driver's timed Allreduce sum (else allreduce_sum)

    def _sum(self, *values: float) -> np.ndarray:
        values = np.array(values, dtype=np.float64)
        if self.reduce_sum is not None:
            return self.reduce_sum(values)
        return allreduce_sum(values, self.comm)

    def pressure(self, particles, st, dt):
        p = self.params
        self.number_density(particles, st)
        self.refresh(particles, ("n",))  # which ghosts are unknowns
        solve = (particles.kind != DUMMY) & ~(particles.n < p.beta * self.n0)
        if self.prescribed is not None:  # an open boundary's buffer: Dirichlet values
            solve[self.prescribed[0]] = False
        rows, a, diag, b, x0 = self.ppe_system(particles, st, dt, solve)
        owned = st.has_pressure[rows]  # the driver restricts has_pressure to owned rows
        pressure = np.zeros(particles.size)
        n_global = int(self._sum(float(np.count_nonzero(owned)))[0])
        if n_global:
            sol, iterations, converged = self._cg(particles, rows, owned, a, diag, b, x0)
            pressure[rows[owned]] = sol
            if not converged:
                warnings.warn(f"PPE cg did not converge ({iterations} iterations, "
                              f"{n_global} unknowns)", RuntimeWarning, stacklevel=2)
            self.stats.update(iterations=iterations, unknowns=n_global, converged=converged)
            self.stats["total_iterations"] += iterations
        self.impose_prescribed(pressure)
        if p.clip_negative:
            np.maximum(pressure, 0.0, out=pressure)
        particles.p[:] = pressure

    def _cg(self, particles, rows, owned, a, diag, b, x0) -> tuple[np.ndarray, int, bool]:
        """Solve the owned rows of ``a`` (columns: every local unknown) for the owned
        unknowns; returns (solution, iterations, converged).

        The product runs over every local row of ``a`` (a ghost unknown's row is its
        diagonal alone: its list is empty) on a vector over the local unknowns that holds
        u at the owned ones, the owners' u at the ghosts the owned rows read (refreshed by
        :class:`~mps_core.parallel.halo.GhostValues`: one float per such ghost, about half
        of the two-layer ghosts) and 0 elsewhere; every iteration (the module docstring) is
        one fused update of x, r and u with r·r and r·u, the product, w·u, one fused update
        of both directions, and one ``Allreduce`` of the three sums. A breakdown
        (p·Ap <= 0, which a positive definite A never gives) ends the solve unconverged,
        on every rank alike (the sums are global)."""
        p = self.params
        mine = np.flatnonzero(owned)
        x = x0[mine].copy()
        b_own = np.ascontiguousarray(b[mine])
        inv_diag = 1.0 / diag[mine] if diag is not None else np.zeros(0)
        # the non-owned unknowns the owned rows read, as local rows: the ghosts to refresh
        read = np.zeros(rows.size, dtype=bool)
        if a is not None:
            mark_columns(a.indptr, a.indices, mine, read)
        read[mine] = False
        needed = np.zeros(particles.size, dtype=bool)
        needed[rows[read]] = True
        halo = self.ghost_values(needed)
        # the entry of ``full`` of every local row: its unknown, or rows.size (stays 0)
        entry = np.full(particles.size, rows.size, dtype=np.int64)
        entry[rows] = np.arange(rows.size)
        ghost_at = entry[halo.ghost_rows]
        entry[rows[~owned]] = rows.size  # only the owned unknowns' d is sent
        send_at = entry[halo.send_rows]
        full = np.zeros(rows.size + 1)
        send = np.empty(send_at.size)
        recv = np.empty(ghost_at.size)

        def product(v: np.ndarray) -> np.ndarray:
            """A v over the owned rows (the ghosts of v refreshed first; a rank without
            unknowns still takes part in the exchange)."""
            full[mine] = v
            np.take(full, send_at, out=send)
            halo.exchange(send, recv)
            full[ghost_at] = recv
            return (a @ full[:-1])[mine] if a is not None else np.zeros(0)

        bnorm = float(np.sqrt(self._sum(float(b_own @ b_own))[0]))
        if bnorm == 0.0:
            return b_own.copy(), 0, True
        atol = p.solver_rtol * bnorm
        r = b_own.copy()
        if self._sum(float(np.abs(x).sum()))[0]:
            r -= product(x)
        u = inv_diag * r
        w = product(u)
        gamma, delta, rr = self._sum(float(r @ u), float(w @ u), float(r @ r))
        direction, s = u.copy(), w.copy()  # p and A p
        alpha, gamma_prev = 0.0, gamma
        for iteration in range(p.solver_maxiter):
            if np.sqrt(rr) < atol:
                return x, iteration, True
            if iteration:
                beta = gamma / gamma_prev
                curvature = delta - beta * gamma / alpha  # p·Ap of the new direction
                if not curvature > 0.0:
                    return x, iteration, False
                alpha = gamma / curvature
                directions(direction, s, u, w, beta)
            else:
                if not delta > 0.0:
                    return x, iteration, False
                alpha = gamma / delta
            rr_local, ru_local = cg_update(x, r, u, direction, s, inv_diag, alpha)
            w = product(u)
            gamma_prev = gamma
            gamma, delta, rr = self._sum(ru_local, float(w @ u), rr_local)
        return x, p.solver_maxiter, bool(np.sqrt(rr) < atol)


@njit(**SERIAL)
def mark_columns(indptr, cols, rows, out):
    """out[c] = True for every column c of the CSR rows ``rows``."""
    for k in range(rows.size):
        for e in range(indptr[rows[k]], indptr[rows[k] + 1]):
            out[cols[e]] = True


@njit(**PARALLEL)
def directions(d, s, u, w, beta):
    """d = u + beta d and s = w + beta s (the CG direction and its product A d)."""
    for k in prange(d.size):
        d[k] = u[k] + beta * d[k]
        s[k] = w[k] + beta * s[k]


@njit(**PARALLEL)
def cg_update(x, r, u, d, s, inv_diag, alpha):
    """x += alpha d, r -= alpha s (s = A d), u = D^-1 r; returns (r·r, r·u) for the next
    iteration."""
    rr = 0.0
    ru = 0.0
    for k in prange(x.size):
        x[k] += alpha * d[k]
        rk = r[k] - alpha * s[k]
        r[k] = rk
        uk = inv_diag[k] * rk
        u[k] = uk
        rr += rk * rk
        ru += rk * uk
    return rr, ru
