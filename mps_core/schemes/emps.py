"""E-MPS: explicit, weakly compressible MPS (Shakibaeinia & Jin 2010; the seed's flow chart).

    u* = u^k + dt [ν <lap u> + g]^k,   r* = r^k + dt u*
    n*_i = Σ_j w(|r*_j - r*_i|)
    P_i = c² ρ (n*_i - n0) / n0, clipped at 0          (fluid and wall particles)
    optional smoothing P_i <- (1 - s) P_i + s Σ_j w_ij P_j / Σ_j w_ij   ("E-MPS smoothed")
    u' = -dt/ρ <grad P>  with  <grad P>_i = d/n0 Σ_j (P_j + P_i) r_ij/|r_ij|² w_ij
    u^{k+1} = u* + u',   r^{k+1} = r* + dt u'

P = dP/dρ Δρ with dP/dρ = c²: the EOS of a fluid whose density error stays ~ (u/c)².
"""

from __future__ import annotations

import numpy as np

from mps_core.schemes import kernels
from mps_core.schemes.base import Scheme, register_scheme


@register_scheme("emps")
class EMPS(Scheme):
    """Explicit MPS; ``Params.smoothing`` > 0 gives "E-MPS smoothed"."""

    explicit = True
    gradient_form = 0

    def __init__(self, params) -> None:
        super().__init__(params)
        self._tmp = np.zeros(0)

    def pressure(self, particles, st, dt):
        p = self.params
        self.number_density(particles, st)
        kernels.eos_pressure(particles.n, self.n0, p.c * p.c * p.rho, st.has_pressure,
                             particles.p)
        self.impose_prescribed(particles.p)  # open boundaries' buffer: hydrostatic P
        if p.smoothing > 0.0:
            if self._tmp.size != particles.size:
                self._tmp = np.zeros(particles.size)
            if p.dummy_pressure == "wall":  # average over the same neighbours as the gradient
                self.copy_dummy_pressure(particles, st)
                start, index = st.start, st.index
            else:
                self.refresh(particles, ("p",))  # the neighbours' raw P
                start, index = st.ops.pressure_list()
            kernels.smooth_pressure(particles.x, particles.p, start, index, p.re,
                                    p.smoothing, st.has_pressure, self._tmp)
            particles.p[:] = self._tmp
            self.impose_prescribed(particles.p)
