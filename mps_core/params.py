"""Physical and numerical parameters of an MPS run (one dataclass, plain values only).

Every choice that the design calls "a choice in the config" is a string here and is looked up
in a registry: ``scheme`` in :data:`mps_core.schemes.SCHEMES` ("emps", "simps"), ``gradient``
and ``laplacian`` in :data:`mps_core.schemes.OPERATORS` ("mps", "lsmps"). Lengths in metres,
times in seconds, SI units throughout; gravity acts along the last axis by convention.

Defaults and why:

- ``re_factor = 2.1``: number density, gradient and divergence radius re = 2.1 l0 (the seed's
  production value); ``re_lap_factor`` (Laplacian: viscosity and the PPE) defaults to 3.1 for
  SI-MPS and to ``re_factor`` for E-MPS (see :meth:`Params.re_lap`).
- ``c``: E-MPS sound speed. Weak compressibility keeps density errors ~ (u/c)²; c about
  10 x the largest flow speed (for a column of depth H, sqrt(2 g H)) bounds them near 1 %.
  It is also the reference speed of SI-MPS: ``u_ref = c/10`` caps dt while the fluid is at rest.
- ``cfl_sound = 0.2``: dt <= 0.2 l0 / c (E-MPS acoustic limit; 0.25-0.4 is the usual SPH
  range, 0.2 leaves room for the collision and the (P_i + P_j) gradient's stiffness).
- ``courant = 0.1``: dt <= 0.1 l0 / max|u| (the seed's Courant number for all its cases).
- ``diffusion_number = None``: dt <= l0² / (2 d ν), the usual explicit-diffusion limit
  (0.25 in 2D, 1/6 in 3D).
- ``alpha = 0.05``, ``beta = 0.97``: Tanaka-Masunaga mixed source weight and free-surface
  threshold n* < β n0 (both from the seed and DESIGN.md).
- ``compressibility = 0.45e-9`` 1/Pa (water): the ρκ/dt² diagonal term of the PPE that keeps
  the matrix definite when a fluid region has no free surface.
- collision: particles closer than ``collision_distance`` x l0 (0.5) that approach exchange
  momentum with restitution ``restitution`` (0.2), the usual MPS values.
- ``smoothing = 0``: E-MPS pressure smoothing weight s, P <- (1 - s) P + s <P>_neighbours;
  0.5 is the tested "E-MPS smoothed"; s near 1 decouples P_i from itself (checkerboard).
- ``dummy_pressure = "wall"``: in the pressure gradient (and smoothing) each dummy particle
  carries its nearest wall particle's pressure, so a fluid particle next to a wall has a
  full neighbourhood; ``"none"`` leaves dummies out (they count in n only, always).
- ``fuse_viscosity = False``: the seed's step evaluates ν <lap u> at (r^k, u^k) in a pass of
  its own; True evaluates it in the pressure-gradient pass of the step before, at (r*, u*),
  which saves a pass (E-MPS with the MPS Laplacian at re_lap = re; they differ by
  ν <lap u'>, u' the pressure correction: ``mps_core.schemes.base``).
- ``gravity_ramp = 0``: seconds over which gravity rises smoothly from 0, to settle a fluid
  at rest without acoustic ringing (E-MPS); 0 for transient cases such as a dam break.
- ``rebuild = "step"``: neighbour list (and bucket reordering in 'direct' mode) every step;
  ``"auto"`` rebuilds when a particle moved more than skin x re / 2 since the last build
  (``rebuild_check = "absolute"``), or, with ``"relative"``, only when two
  particles within re of each other may have moved more than skin x re relative to each
  other (:mod:`mps_core.skin`; in the 3D dam break's developed flow a rebuild every 5.65
  steps instead of 3.88).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Params:
    """Parameters of :class:`mps_core.simulation.Simulation`."""

    l0: float  #: initial particle spacing (m)
    dim: int = 2  #: 2 or 3
    re_factor: float = 2.1  #: re / l0 of number density, gradient and divergence
    re_lap_factor: float | None = None  #: re / l0 of the Laplacian (None: see re_lap)
    rho: float = 1000.0  #: density (kg m⁻³)
    nu: float = 1.0e-6  #: kinematic viscosity (m² s⁻¹)
    g: tuple[float, ...] | None = None  #: gravity (m s⁻²); None: -9.81 on the last axis
    c: float = 20.0  #: sound speed (E-MPS EOS); c/10 is the reference speed of SI-MPS
    u_ref: float | None = None  #: speed that caps dt at rest (None: c/10)
    gravity_ramp: float = 0.0  #: gravity rises as (1 - cos(π t/T))/2 over T s (0: at once)

    # time step
    dt: float | None = None  #: fixed step (None: adaptive from the limits below)
    dt_max: float | None = None  #: upper bound of the adaptive step
    courant: float = 0.1  #: dt <= courant l0 / max|u|
    cfl_sound: float = 0.2  #: dt <= cfl_sound l0 / c (E-MPS)
    diffusion_number: float | None = None  #: dt <= diffusion_number l0² / ν (None: 1/(2d))
    max_courant: float = 0.5  #: a step with max|u| dt / l0 above this is an instability

    # scheme and operators (registry names)
    scheme: str = "emps"  #: "emps" or "simps"
    gradient: str = "mps"  #: pressure-gradient operator: "mps", "mps_corrected" or "lsmps"
    laplacian: str = "mps"  #: Laplacian operator (viscosity, PPE): "mps" or "lsmps"
    lsmps_gradient_order: int = 1  #: LS-MPS polynomial order of the gradient (seed: 1)
    lsmps_laplacian_order: int = 2  #: LS-MPS polynomial order of the Laplacian (seed: 2)

    # walls
    dummy_pressure: str = "wall"  #: "wall": dummies carry their wall's P in the gradient

    # E-MPS
    smoothing: float = 0.0  #: pressure smoothing weight s in [0, 1] ("E-MPS smoothed")
    #: the viscous term evaluated in the pressure-gradient pass of the step before, at
    #: (r*, u*): one pair pass fewer per step (mps_core.schemes.base)
    fuse_viscosity: bool = False

    # SI-MPS
    alpha: float = 0.05  #: Tanaka-Masunaga weight of the density-deviation source
    beta: float = 0.97  #: free surface: n* < beta n0 (Dirichlet P = 0)
    compressibility: float = 0.45e-9  #: κ (1/Pa) of the ρκ/dt² PPE diagonal term
    clip_negative: bool = True  #: clip negative PPE pressures to 0 before the gradient
    solver: str = "auto"  #: "cg", "bicgstab" or "auto" (CG if the matrix is symmetric)
    solver_rtol: float = 1.0e-9  #: relative residual of the PPE solve
    solver_maxiter: int = 5000

    # collision model
    collision: bool = True
    collision_distance: float = 0.5  #: collide below collision_distance x l0
    restitution: float = 0.2  #: coefficient of restitution e

    # neighbour search and domain
    neighbour_mode: str = "direct"  #: "direct" (reorder by bucket) or "indirect"
    skin: float = 0.1  #: list radius = max re x (1 + skin)
    rebuild: str = "step"  #: "step": every step; "auto": when displacement > skin re / 2
    #: the "auto" test (mps_core.skin): "absolute" (2 max|Δ| > skin re) or "relative"
    #: (the largest |Δ_i - Δ_j| of pairs within re, bounded over cells)
    rebuild_check: str = "absolute"
    domain_lo: tuple[float, ...] | None = None  #: box that particles may not leave
    domain_hi: tuple[float, ...] | None = None  #: (None: particle extent, padded by half)
    threads: int = 0  #: numba threads (0: all)
    extra: dict = field(default_factory=dict)  #: free-form metadata (ignored by the solver)

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {self.dim}")
        if not self.l0 > 0.0:
            raise ValueError(f"l0 must be positive, got {self.l0}")
        if self.g is None:
            self.g = (0.0,) * (self.dim - 1) + (-9.81,)
        self.g = tuple(float(v) for v in self.g)
        if len(self.g) != self.dim:
            raise ValueError(f"g has {len(self.g)} components for dim {self.dim}")
        for name in ("domain_lo", "domain_hi"):
            val = getattr(self, name)
            if val is not None:
                val = tuple(float(v) for v in val)
                if len(val) != self.dim:
                    raise ValueError(f"{name} has {len(val)} components for dim {self.dim}")
                setattr(self, name, val)
        if self.re_factor <= 1.0:
            raise ValueError("re_factor must exceed 1 (re > l0)")
        if self.re_lap_factor is not None and self.re_lap_factor <= 1.0:
            raise ValueError("re_lap_factor must exceed 1 (re > l0)")
        if not 0.0 <= self.smoothing <= 1.0:
            raise ValueError(f"smoothing must lie in [0, 1], got {self.smoothing}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1], got {self.alpha}")
        if not 0.0 < self.beta <= 1.0:
            raise ValueError(f"beta must lie in (0, 1], got {self.beta}")
        if self.solver not in ("auto", "cg", "bicgstab"):
            raise ValueError(f"solver must be 'auto', 'cg' or 'bicgstab', got {self.solver!r}")
        if self.dummy_pressure not in ("wall", "none"):
            raise ValueError(f"dummy_pressure must be 'wall' or 'none', "
                             f"got {self.dummy_pressure!r}")
        if self.rebuild not in ("step", "auto"):
            raise ValueError(f"rebuild must be 'step' or 'auto', got {self.rebuild!r}")
        if self.rebuild_check not in ("absolute", "relative"):
            raise ValueError(f"rebuild_check must be 'absolute' or 'relative', "
                             f"got {self.rebuild_check!r}")
        if self.neighbour_mode not in ("direct", "indirect"):
            raise ValueError(f"neighbour_mode must be 'direct' or 'indirect', "
                             f"got {self.neighbour_mode!r}")
        if self.skin < 0.0:
            raise ValueError("skin must be >= 0")
        if self.rebuild == "auto" and self.skin == 0.0:
            raise ValueError("rebuild='auto' needs a positive skin")
        if self.diffusion_number is None:
            self.diffusion_number = 1.0 / (2 * self.dim)
        for name in ("c", "rho", "courant", "cfl_sound", "diffusion_number", "max_courant"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive")
        if self.gravity_ramp < 0.0:
            raise ValueError("gravity_ramp must be >= 0")
        if self.nu < 0.0:
            raise ValueError("nu must be >= 0")
        if self.dt is not None and not self.dt > 0.0:
            raise ValueError("dt must be positive")
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError("restitution must lie in [0, 1]")
        # registry names are checked against the registries (import here: no cycle at load)
        from mps_core.schemes import OPERATORS, SCHEMES

        if self.scheme not in SCHEMES:
            raise ValueError(f"unknown scheme {self.scheme!r}; known: {sorted(SCHEMES)}")
        for name in ("gradient", "laplacian"):
            if getattr(self, name) not in OPERATORS:
                raise ValueError(f"unknown {name} operator {getattr(self, name)!r}; "
                                 f"known: {sorted(OPERATORS)}")
        if self.fuse_viscosity:
            if self.laplacian != "mps" or not OPERATORS[self.gradient].fuses_laplacian:
                raise ValueError(
                    "fuse_viscosity needs the MPS Laplacian and an MPS gradient that "
                    f"fuses it (laplacian 'mps'; gradient 'mps' or 'mps_corrected'), got "
                    f"laplacian {self.laplacian!r}, gradient {self.gradient!r}")
            if not math.isclose(self.re_lap, self.re, rel_tol=1e-12):
                raise ValueError(
                    f"fuse_viscosity needs the Laplacian's radius equal to re (one weight "
                    f"for both operators), got re_lap_factor {self.re_lap / self.l0:g} and "
                    f"re_factor {self.re_factor:g}")

    # derived values -----------------------------------------------------------------------
    @property
    def re(self) -> float:
        """Radius of number density, gradient and divergence."""
        return self.re_factor * self.l0

    @property
    def re_lap(self) -> float:
        """Radius of the Laplacian: ``re_lap_factor`` l0, else 3.1 l0 for SI-MPS (Koshizuka's
        usual PPE radius, never below re) and re for E-MPS."""
        if self.re_lap_factor is not None:
            return self.re_lap_factor * self.l0
        if self.scheme == "simps":
            return max(3.1, self.re_factor) * self.l0
        return self.re

    @property
    def re_max(self) -> float:
        return max(self.re, self.re_lap)

    @property
    def list_radius(self) -> float:
        """Radius of the one CSR neighbour list of a step."""
        return self.re_max * (1.0 + self.skin)

    @property
    def reference_speed(self) -> float:
        return self.u_ref if self.u_ref is not None else self.c / 10.0

    @property
    def gravity(self) -> np.ndarray:
        return np.asarray(self.g, dtype=np.float64)

    def gravity_at(self, t: float) -> np.ndarray:
        """Gravity at time t, with the optional smooth start (``gravity_ramp``), which
        settles a fluid at rest without the acoustic ringing of a sudden load."""
        if self.gravity_ramp > 0.0 and t < self.gravity_ramp:
            return self.gravity * 0.5 * (1.0 - math.cos(math.pi * t / self.gravity_ramp))
        return self.gravity

    def particle_mass(self) -> float:
        return self.rho * self.l0 ** self.dim

    def replace(self, **changes) -> Params:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Params:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown parameter(s): {sorted(unknown)}")
        return cls(**data)


def sound_speed_for_depth(depth: float, g: float = 9.81, factor: float = 10.0) -> float:
    """c = factor x sqrt(2 g H): ten times the free-fall speed over the depth H (E-MPS)."""
    return factor * math.sqrt(2.0 * g * depth)
