"""SI-MPS: semi-implicit MPS (Koshizuka & Oka 1996) with the mixed source term of Tanaka &
Masunaga (2008), as on the seed's slide:

    u* = u^k + dt [ν <lap u> + g]^k,   r* = r^k + dt u*
    <lap P>_i^{k+1} - ρκ/dt² P_i = (1 - α) ρ/dt <div u*>_i + α ρ/dt² (n0 - n*_i)/n0
    P_i = 0 on the free surface (n*_i < β n0) and at dummy particles (left out)
    u' = -dt/ρ <grad P>  with  <grad P>_i = d/n0 Σ_j (P_j - P̂_i) r_ij/|r_ij|² w_ij,
         P̂_i = min(P_i, min_j P_j), negative pressures clipped to 0 first
    u^{k+1} = u* + u',   r^{k+1} = r* + dt u'

Unknowns are the fluid and wall particles below the surface threshold. With the original
MPS Laplacian the matrix -<lap> + ρκ/dt² I is symmetric positive definite (w_ij = w_ji,
the Dirichlet neighbours only add to the diagonal): preconditioned CG (Jacobi). The LS-MPS
Laplacian is not symmetric: BiCGStab. κ (``Params.compressibility``) is the small
compressibility of water; it keeps the matrix definite where fluid has no free surface.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mps_core.schemes.base import Scheme, register_scheme


@register_scheme("simps")
class SIMPS(Scheme):
    """Semi-implicit MPS with the Tanaka-Masunaga source; stats: ``iterations``,
    ``unknowns``, ``converged`` of the last PPE solve."""

    explicit = False
    gradient_form = 1

    def __init__(self, params) -> None:
        super().__init__(params)
        self._div = np.zeros(0)
        # an open boundary's Dirichlet values and their Laplacian (work arrays, kept)
        self._dirichlet = np.zeros((0, 1))
        self._dirichlet_lap = np.zeros((0, 1))
        method = params.solver
        if method == "auto":
            method = "cg" if self.laplacian_ops.symmetric_poisson else "bicgstab"
        if method == "cg" and not self.laplacian_ops.symmetric_poisson:
            raise ValueError(f"CG needs a symmetric PPE; the {params.laplacian!r} Laplacian "
                             "is not: use solver='bicgstab'")
        self.method = method
        self.stats = dict(iterations=0, unknowns=0, converged=True, total_iterations=0)

    def unknowns(self, particles, st) -> np.ndarray:
        """Mask of the PPE unknowns: pressure particles below the surface threshold,
        n* >= β n0 (the rest are Dirichlet: P = 0, or the value an open boundary
        prescribes)."""
        solve = st.has_pressure & ~(particles.n < self.params.beta * self.n0)
        if self.prescribed is not None:
            solve[self.prescribed[0]] = False
        return solve

    def ppe_system(self, particles, st, dt, solve: np.ndarray):
        """The PPE over the particles ``solve`` (n* and the velocities u* set):
        ``(rows, A, diag, b, x0)`` with rows the particle indices of the unknowns in
        order, A = -<lap> + ρκ/dt² I over them, its diagonal (None if not known), the
        right-hand side b = -source and the start x0 = max(P^k, 0)."""
        p = self.params
        n = particles.size
        rows = np.flatnonzero(solve)
        unknown = np.full(n, -1, dtype=np.int64)
        unknown[rows] = np.arange(rows.size)
        if self._div.size != n:
            self._div = np.zeros(n)
        st.ops.x = particles.x
        self.gradient_ops.divergence(st.ops, particles.v, solve, self._div)
        source = ((1.0 - p.alpha) * p.rho / dt * self._div[rows]
                  + p.alpha * p.rho / dt**2 * (self.n0 - particles.n[rows]) / self.n0)
        shift = p.rho * p.compressibility / dt**2
        if not rows.size:
            return rows, None, None, -source, np.zeros(0)
        a, diag = self.laplacian_ops.poisson_operator(st.ops, rows, unknown, shift)
        b = -source
        if self.prescribed is not None and self.prescribed[0].size:
            # non-zero Dirichlet values: with P = x + P_d (P_d zero on the unknowns),
            # A x = b + <lap P_d> on the unknowns' rows
            if self._dirichlet.shape[0] != n:
                self._dirichlet = np.zeros((n, 1))
                self._dirichlet_lap = np.zeros((n, 1))
            known, lap = self._dirichlet, self._dirichlet_lap
            known[:] = 0.0
            known[self.prescribed[0], 0] = self.prescribed[1]
            self.laplacian_ops.laplacian(st.ops, known, solve, lap)
            b = b + lap[rows, 0]
        return rows, a, diag, b, np.maximum(particles.p[rows], 0.0)

    def pressure(self, particles, st, dt):
        p = self.params
        self.number_density(particles, st)
        rows, a, diag, b, x0 = self.ppe_system(particles, st, dt,
                                               self.unknowns(particles, st))
        pressure = np.zeros(particles.size)
        if rows.size:
            m = sp.diags(1.0 / diag) if diag is not None else None
            count = [0]

            def cb(_xk):
                count[0] += 1

            solver = spla.cg if self.method == "cg" else spla.bicgstab
            sol, info = solver(a, b, x0=x0, rtol=p.solver_rtol, atol=0.0,
                               maxiter=p.solver_maxiter, M=m, callback=cb)
            if info != 0:
                warnings.warn(f"PPE {self.method} did not converge (info={info}, "
                              f"{count[0]} iterations, {rows.size} unknowns)",
                              RuntimeWarning, stacklevel=2)
            pressure[rows] = sol
            self.stats.update(iterations=count[0], unknowns=int(rows.size),
                              converged=info == 0)
            self.stats["total_iterations"] += count[0]
        self.impose_prescribed(pressure)
        if p.clip_negative:  # negative pressures clipped for the gradient
            np.maximum(pressure, 0.0, out=pressure)
        particles.p[:] = pressure
