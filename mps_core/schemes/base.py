"""Scheme registry and the pieces every MPS step shares.

A step (driven by :class:`mps_core.simulation.Simulation`) is, in the seed's phases:

1. *viscosity*: u* = u + dt (ν <lap u> + g), r* = r + dt u*        (fluid particles)
2. *collision*: optional pair collisions on (u*, r*)                  (:mod:`mps_core.collision`)
3. *pressure*: n* from r*, then P by the scheme (EOS or PPE)       (:meth:`Scheme.pressure`)
4. *pressure gradient*: u' = -dt/ρ <grad P>, u = u* + u', r = r* + dt u'

With ``Params.fuse_viscosity`` the pass of phase 4 also evaluates <lap u*> at r* (the same
pairs and weights, :func:`mps_core.operators.pressure_gradient_and_laplacian`), and phase 1
of the next step uses it instead of <lap u^{k+1}> at r^{k+1}: one pair pass fewer per
step. The two differ by ν <lap u'> (u' the pressure correction, O(dt)) and by the positions'
dt u' (O(dt²)); where no pressure acts (u' = 0) they are the same term.

A scheme subclasses :class:`Scheme`, fills in :meth:`Scheme.pressure` and the gradient form,
and registers itself with ``@register_scheme("name")``. Particle roles: FLUID moves;
FLUID, WALL, RIGID and BUFFER carry pressure; DUMMY counts in the number density and has
no pressure of its own: it is left out of the Laplacian (viscosity, PPE) and the
divergence through the neighbour mask ``OperatorContext.include`` (the original MPS kernels
skip masked neighbours in their pair loops; LS-MPS and the PPE use the list without them). In the
pressure gradient, ``Params.dummy_pressure = "wall"`` (default) lets each dummy carry the
pressure of its nearest wall particle, so that a fluid particle next to a wall sees a full
neighbourhood (without it the (P_i + P_j) gradient of E-MPS pushes the first fluid layer
into the wall by ~15 % of g and over-compresses it); ``"none"`` leaves dummies out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mps_core.operators import number_density, reference_values
from mps_core.particles import DUMMY, FLUID, WALL, mark_owned
from mps_core.schemes import kernels
from mps_core.schemes.operator_sets import OperatorContext, get_operator_set

SCHEMES: dict[str, type[Scheme]] = {}
#: ``Particles.extra`` key of <lap u> at (r*, u*) from the last pressure-gradient pass, the
#: next step's viscous term with ``Params.fuse_viscosity`` (follows the particles through
#: reordering, migration and checkpoints like every extra)
FUSED_LAPLACIAN = "laplacian_u_star"


def register_scheme(name: str):
    """Class decorator: make a :class:`Scheme` selectable as ``Params.scheme = name``."""
    def deco(cls):
        if name in SCHEMES:
            raise ValueError(f"scheme {name!r} registered twice")
        cls.name = name
        SCHEMES[name] = cls
        return cls
    return deco


def get_scheme(name: str, params) -> Scheme:
    """Instantiate the registered scheme ``name`` for ``params``."""
    try:
        cls = SCHEMES[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; known: {sorted(SCHEMES)}") from None
    return cls(params)


@dataclass
class StepState:
    """Arrays of one step, rebuilt whenever the particles are reordered."""

    moving: np.ndarray  #: bool, particles that move (FLUID)
    has_pressure: np.ndarray  #: bool, particles that carry pressure (not DUMMY)
    start: np.ndarray  #: full CSR list (number density, collision)
    index: np.ndarray
    ops: OperatorContext  #: the list, the mask of non-dummy neighbours, reference values
    dummy: np.ndarray  #: bool, DUMMY particles
    dummy_wall: np.ndarray  #: nearest WALL particle of each dummy (-1: none / not a dummy)
    #: ``particles.n`` already holds n* at the current positions (the collision phase's
    #: pass computed it): the pressure phase does not compute it again
    n_ready: bool = False
    #: distributed: ``dummy`` holds the ghost dummies too, each rank copying their walls'
    #: P itself, so the copies need no second refresh
    dummy_copy_local: bool = False

    @classmethod
    def build(cls, particles, start, index, refs,
              dummy_wall: np.ndarray | None = None) -> StepState:
        """The step's arrays; ``dummy_wall`` (the nearest wall particle of every dummy)
        is found in the list unless given (a list without the dummies' rows)."""
        keep = particles.kind != DUMMY
        ops = OperatorContext(x=particles.x, start=start, index=index, kind=particles.kind,
                              include=keep, **refs)
        if dummy_wall is None:
            dummy_wall = np.empty(particles.size, dtype=np.int32)  # int32 rows, as the list
            kernels.nearest_of_kind(particles.x, particles.kind, start, index, DUMMY, WALL,
                                    dummy_wall)
        return cls(moving=particles.kind == FLUID, has_pressure=keep, start=start,
                   index=index, ops=ops, dummy=~keep, dummy_wall=dummy_wall)


class Scheme:
    """Base class: shared predictor and correction, scheme-specific pressure."""

    name = ""
    explicit = True  #: E-MPS-like: dt bounded by the sound speed
    gradient_form = 0  #: 0: (P_i + P_j) E-MPS, 1: (P_j - min P) SI-MPS

    def __init__(self, params) -> None:
        self.params = params
        d = params.dim
        n0, _ = reference_values(params.l0, params.re, d)
        n0_lap, lam0 = reference_values(params.l0, params.re_lap, d)
        self.refs = dict(re=params.re, re_lap=params.re_lap, n0=n0, n0_lap=n0_lap, lam0=lam0)
        self.n0 = n0
        self.gradient_ops = get_operator_set(params.gradient, params)
        self.laplacian_ops = (self.gradient_ops if params.laplacian == params.gradient
                              else get_operator_set(params.laplacian, params))
        self._work = np.zeros((0, d))  # the Laplacian of u, later the gradient of P
        self.correction_move = 0.0
        self.stats: dict = {}
        #: (rows, values): pressures imposed by an open boundary for this step's pressure
        #: phase (its buffer particles' hydrostatic P), None where there is none
        self.prescribed: tuple[np.ndarray, np.ndarray] | None = None
        #: halo hook of a distributed run, ``exchange(particles, names)``: refreshes the
        #: ghost rows of the named arrays from their owners (None: serial, nothing to do)
        self.exchange = None

    def refresh(self, particles, names: tuple[str, ...]) -> None:
        """Ghost rows of ``names`` from their owners, where a phase reads values that
        another phase of this rank just wrote (no-op in a serial run)."""
        if self.exchange is not None:
            self.exchange(particles, names)

    def copy_dummy_pressure(self, particles, st: StepState) -> None:
        """P of every dummy particle = P of its nearest wall particle. Distributed, the
        walls' P comes first (a dummy's wall may be another rank's), the dummies' copies
        after (a neighbour's dummy may be another rank's), unless every rank copies its
        ghost dummies' P itself (``st.dummy_copy_local``: it holds all their walls)."""
        self.refresh(particles, ("p",))
        kernels.copy_pressure(particles.p, st.dummy_wall, st.dummy)
        if not st.dummy_copy_local:
            self.refresh(particles, ("p",))

    def mark_full(self, particles, st: StepState) -> None:
        """``st.ops.full`` = n >= β n0 (the full neighbourhoods, from the present n), for
        the operators that read it (``OperatorSet.*_needs_full``)."""
        st.ops.full = particles.n >= self.params.beta * self.n0

    def _vector_work(self, n: int, d: int) -> np.ndarray:
        """One (n, d) work array, shared by the viscosity and the pressure-gradient phases
        (each consumes it before the other fills it)."""
        if self._work.shape != (n, d):
            self._work = np.zeros((n, d))
        return self._work

    # pieces ---------------------------------------------------------------------------
    def viscosity_and_gravity(self, particles, st: StepState, dt: float,
                              time: float = 0.0) -> None:
        """u* = u + dt (ν lap u + g); r* = r + dt u* (viscosity phase). With
        ``Params.fuse_viscosity`` the Laplacian is the one the last pressure-gradient pass
        left in ``particles.extra`` (:data:`FUSED_LAPLACIAN`), and is computed here only
        when there is none (the first step, a state without it)."""
        p = self.params
        lap = self._vector_work(particles.size, particles.dim)
        fused = self.carried_laplacian(particles)
        if p.nu > 0.0 and fused is not None:
            lap = fused
        elif p.nu > 0.0:
            self.velocity_laplacian(particles, st, lap)
        else:
            lap[:] = 0.0
        kernels.predictor(particles.x, particles.v, lap, p.gravity_at(time), p.nu, dt, st.moving)

    def carried_laplacian(self, particles) -> np.ndarray | None:
        """The <lap u*> the last pressure-gradient pass left for this step's predictor
        (``fuse_viscosity``), or None where the predictor computes its own."""
        if not self.params.fuse_viscosity:
            return None
        lap = particles.extra.get(FUSED_LAPLACIAN)
        return lap if lap is not None and lap.shape == particles.v.shape else None

    def predictor_reads_neighbours(self, particles) -> bool:
        """Whether the viscosity phase reads other particles (their u and r: the Laplacian
        of u by its own pass). Not with ν = 0 nor with a carried Laplacian: the predictor
        then moves each particle by its own values, and a distributed step need not
        refresh the ghosts' u and r before it."""
        return self.params.nu > 0.0 and self.carried_laplacian(particles) is None

    def velocity_laplacian(self, particles, st: StepState, out: np.ndarray) -> None:
        """out = <lap u> of the moving particles at the present positions (the viscosity
        phase's own pass; with ``fuse_viscosity`` only where no carried one exists)."""
        st.ops.x = particles.x
        if self.laplacian_ops.laplacian_needs_full:
            self.mark_full(particles, st)  # n of the last pressure phase
        self.laplacian_ops.laplacian(st.ops, particles.v, st.moving, out)

    def number_density(self, particles, st: StepState, rows: np.ndarray | None = None,
                       contact_distance: float = 0.0,
                       contact: np.ndarray | None = None) -> int:
        """n* at r* over every neighbour (dummies included), unless the step already has
        it (``st.n_ready``); ``rows``, ``contact_distance``, ``contact``: as
        :func:`mps_core.operators.number_density` (returns its count of contact rows)."""
        if st.n_ready and rows is None and contact is None:
            return 0
        return number_density(particles.x, st.start, st.index, self.params.re, particles.n,
                              rows=rows, contact_distance=contact_distance,
                              contact=contact)

    def pressure(self, particles, st: StepState, dt: float) -> None:
        """Set ``particles.p`` (and ``particles.n``) at r* (pressure phase)."""
        raise NotImplementedError

    def impose_prescribed(self, p: np.ndarray) -> None:
        """p[rows] = the values an open boundary prescribes (:attr:`prescribed`)."""
        if self.prescribed is not None and self.prescribed[0].size:
            rows, values = self.prescribed
            p[rows] = values

    def pressure_gradient(self, particles, st: StepState, dt: float) -> None:
        """u' = -dt/ρ <grad P>; u = u* + u'; r = r* + dt u' (pressure-gradient phase)."""
        grad = self._vector_work(particles.size, particles.dim)
        ops = st.ops
        ops.x = particles.x
        if self.gradient_ops.gradient_needs_full:
            self.mark_full(particles, st)  # n* of this step
        if self.params.dummy_pressure == "wall":
            self.copy_dummy_pressure(particles, st)
            ops = replace(ops, include=None)
        else:
            self.refresh(particles, ("p",))  # the neighbours' P
        if self.params.fuse_viscosity and self.params.nu > 0.0:
            # the next step's <lap u> at (r*, u*) in the same pass (u* of the ghosts: the
            # refresh after the predictor, or after the collisions)
            lap = self.carried_laplacian(particles)
            if lap is None:
                # the particle set's own array: a rebuild reorders it in place, through
                # the scratch the other fields share (a copy: +24 B per particle at peak)
                lap = particles.extra[FUSED_LAPLACIAN] = mark_owned(np.zeros_like(grad))
            self.gradient_ops.gradient_and_laplacian(ops, particles.p, st.moving,
                                                     self.gradient_form, grad, particles.v,
                                                     st.ops.include, lap)
        else:
            self.gradient_ops.gradient(ops, particles.p, st.moving, self.gradient_form, grad)
        #: max |dt u'| of the owned particles: how far the correction moved them (the
        #: driver carries its list's rebuild bound across it, :mod:`mps_core.skin`)
        self.correction_move = kernels.correction(particles.x, particles.v, grad,
                                                  -dt / self.params.rho, dt, st.moving)
