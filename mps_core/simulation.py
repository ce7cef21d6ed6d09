"""The MPS driver: time stepping, neighbour lists, phase timers, instability checks, restart.

One step (see :mod:`mps_core.schemes.base` for the physics of each phase):

    neighbour          bucket search, reorder by bucket ('direct'), one CSR list of radius
                       max(re, re_lap) (1 + skin), and the list without dummy neighbours
    viscosity          u* = u + dt (ν lap u + g), r* = r + dt u*
    collision          optional pair collisions on u*, r*
    (neighbour)        rebuilt at r* if a particle moved more than skin re / 2 since the build
    pressure           n*, then P by the scheme (E-MPS EOS or SI-MPS PPE)
    pressure_gradient  u' = -dt/ρ grad P, u = u* + u', r = r* + dt u'
    other              time step, checks, bookkeeping

The list is rebuilt every step (``Params.rebuild = "step"``, so 'direct' mode reorders by
bucket every step) or when the largest displacement since the build exceeds half the skin
(``"auto"``; ``Params.rebuild_check`` picks the test: :mod:`mps_core.skin`). Operators
evaluate w(r) with the actual distance, so the skin only costs loop iterations. A step
stops with :class:`InstabilityError` (step, time, particle gid, reason) on a non-finite
value, a fluid particle outside the domain box, a Courant number above
``Params.max_courant``, an E-MPS flow faster than c, or a change of the particle count.
"""

from __future__ import annotations

import copy
import math
import time as _time
from collections.abc import Callable

import numpy as np

from mps_core import jit
from mps_core.boundaries.buffer import carry_out
from mps_core.collision import collide, mark_neighbourhoods
from mps_core.neighbours import (
    NeighbourList,
    NeighbourSearch,
)
from mps_core.particles import BUFFER, DUMMY, FIELDS, FLUID, KIND_NAMES, WALL, Particles
from mps_core.schemes import Scheme, StepState, get_scheme
from mps_core.schemes import kernels as sk
from mps_core.skin import RelativeCheck
from mps_core.timestep import check_fixed_dt, stable_dt

_NO_ROWS = np.zeros(0, dtype=np.int64)
PHASES = ("viscosity", "collision", "pressure", "pressure_gradient", "neighbour", "other")


class InstabilityError(RuntimeError):
    """A step went unstable; ``step``, ``time``, ``gid``, ``reason``, ``position``."""

    def __init__(self, reason: str, step: int, time: float, gid: int = -1,
                 position=None) -> None:
        self.reason = reason
        self.step = step
        self.time = time
        self.gid = gid
        self.position = None if position is None else tuple(float(v) for v in position)
        where = f", particle gid {gid}" if gid >= 0 else ""
        at = f" at {self.position}" if self.position is not None else ""
        super().__init__(f"instability at step {step}, t = {time:.6g} s{where}{at}: {reason}")


class StepLoop:
    """The phases of one step in their order (the module docstring), shared by the serial
    :class:`Simulation` and the distributed
    :class:`~mps_core.parallel.driver.ParallelSimulation`. A driver provides the state
    (``params``, ``particles``, ``scheme``, ``timers``, ``time``, ``step_count``, ``dt``,
    ``dt_limit``, ``_state``), the list rebuild (``_need_rebuild``, ``_rebuild``), the
    checks (``_check``), and the hooks below, which are no-ops in a serial run; the
    distributed driver refreshes the ghosts and decides dt and the rebuilds over the
    ranks."""

    #: the open boundaries (:class:`mps_core.boundaries.OpenBoundary`) of the run
    boundaries: tuple = ()

    def _apply_open_boundaries(self) -> None:
        """The open boundaries' life cycle (conversions, creations, deletions) before a
        rebuild, from the first step on (the initial state's strips are full; the
        distributed driver distributes the particles at the first rebuild). Every strip
        plans it over the local rows (a distributed rank: owned and ghost, so that it sees
        what a serial run sees within its halo); the rank carries out its share: the
        conversions and deletions of its owned rows, the particles made for its own
        crossers and in the empty cells of the places it owns (:meth:`_owns`). Collective
        in a distributed run."""
        if not self.boundaries or self.step_count == 0:
            return
        t0 = _time.perf_counter()
        pt = self.particles
        g = -float(self.params.gravity_at(self.time)[-1])
        owned = self._owned_rows()
        plans = [b.plan(pt, self.step_count, self.time) for b in self.boundaries]
        creates = []
        for plan in plans:
            parent = plan.new_parent_row
            by_parent = np.ones(parent.size, dtype=bool) if owned is None else \
                owned[np.maximum(parent, 0)]
            creates.append(np.where(parent >= 0, by_parent, self._owns(plan.new_x)))
        sel = slice(None) if owned is None else owned
        mine = any(bool(plan.to_buffer[sel].any() or plan.to_fluid[sel].any()
                        or plan.gone[sel].any() or c.any())
                   for plan, c in zip(plans, creates, strict=True))
        if self._global_max(float(mine)) > 0.0:
            rows = None if owned is None else np.flatnonzero(owned)
            self._before_topology_change()
            carry_out(pt, self.boundaries, plans, creates, self.time, g, self.params.rho,
                      rows=rows)
            self._after_topology_change()
        self.boundary_s += _time.perf_counter() - t0

    def _boundary_states(self) -> list[dict]:
        """Each strip's :meth:`~mps_core.boundaries.OpenBoundary.state_dict`, its counts
        those of the whole run (a distributed run sums the ranks' shares)."""
        return [b.state_dict() for b in self.boundaries]

    def _boundary_summary(self) -> dict:
        """``open_boundaries``: each edge's counts and volume balance, and
        ``open_boundary_s`` (the largest over the ranks); none: {} (collective)."""
        if not self.boundaries:
            return {}
        vol = self.params.l0 ** self.params.dim
        states = self._boundary_states()
        return dict(open_boundaries=[b.summary(vol, st) for b, st in
                                     zip(self.boundaries, states, strict=True)],
                    open_boundary_s=self._global_max(self.boundary_s))

    def _owned_rows(self) -> np.ndarray | None:
        """Mask of the rows this rank owns (serial: None, all of them)."""
        return None

    def _owns(self, x: np.ndarray) -> np.ndarray:
        """Whether this rank owns the places ``x`` (serial: all)."""
        return np.ones(x.shape[0], dtype=bool)

    def _before_topology_change(self) -> None:
        """Before particles are converted, created or deleted (distributed: drop ghosts)."""

    def _after_topology_change(self) -> None:
        """After: the step's lists and the counts the checks compare against go."""
        self._state = None
        self.counts = self._kind_counts()

    #: seconds spent in the open boundaries' work (inside the phases' own timers)
    boundary_s = 0.0

    def _prescribe_pressure(self, t: float) -> None:
        """Hand the scheme the buffer particles' hydrostatic pressure at t."""
        if not self.boundaries:
            return
        t0 = _time.perf_counter()
        g = -float(self.params.gravity_at(t)[-1])
        rows, values = [], []
        for b in self.boundaries:
            r, v = b.pressure(t, self.particles, g, self.params.rho)
            rows.append(r)
            values.append(v)
        self.scheme.prescribed = (np.concatenate(rows), np.concatenate(values))
        self.boundary_s += _time.perf_counter() - t0

    def _advance_open_boundaries(self, dt: float) -> float:
        """Move the buffer particles with the imposed velocity over the step; returns the
        largest distance one moved (0: no open boundary)."""
        if not self.boundaries:
            return 0.0
        t0 = _time.perf_counter()
        move = max(b.advance(self.particles, self.time, dt) for b in self.boundaries)
        self.boundary_s += _time.perf_counter() - t0
        return move

    def _global_max(self, value: float) -> float:
        """The largest of ``value`` over the ranks (serial: itself)."""
        return value

    def _refresh(self, particles: Particles, names) -> None:
        """Refresh the ghost rows of the named arrays (serial: no ghosts)."""

    #: the ghosts' x and v are those of r*, u* (the end-of-step refresh was left out: the
    #: next predictor reads no neighbour); refreshed before anything reads them
    _ghosts_stale = False

    def _refresh_stale_ghosts(self, particles: Particles) -> None:
        """The end-of-step refresh of the ghosts' u and r, where it was deferred."""
        if self._ghosts_stale:
            self._ghosts_stale = False
            self._refresh(particles, ("x", "v"))

    @staticmethod
    def _store_build_positions(particles: Particles, spare: np.ndarray | None) -> None:
        """``extra["x_build"]`` = the positions of the list just built, written into
        ``spare`` (the array a rebuild took out before reordering, since it is overwritten
        here) where it still has their shape, else a copy."""
        if spare is not None and spare.shape == particles.x.shape:
            spare[:] = particles.x
        else:
            spare = particles.x.copy()
        particles.extra["x_build"] = spare

    def _list_kept(self) -> bool:
        """The list stands without a test: no skin (rebuilt only when the driver says), or
        the bound carried across the correction within it (:mod:`mps_core.skin`; the same
        number on every rank of a distributed run, reduced by the check)."""
        p = self.params
        return p.skin == 0.0 or self._skin_carry <= p.skin * p.re_max

    def _start_speed(self, particles: Particles, st: StepState) -> float:
        """The largest |u| of the moving particles over the ranks, for the step's dt (inf
        where one is not finite)."""
        vloc, _ = sk.max_speed(particles.v, st.moving)
        return self._global_max(float(vloc) if np.isfinite(vloc) else np.inf)

    def _nested_s(self) -> float:
        """Seconds of the timers that run inside a phase (halo refreshes, decomposition),
        which the phase's own timer leaves out (serial: none)."""
        return 0.0

    def _add_collisions(self, hits: int) -> None:
        self.collisions += hits

    @property
    def _contact_distance(self) -> float:
        return self.params.collision_distance * self.params.l0

    def _contact_mask(self, n: int) -> np.ndarray:
        """The step's bool array of collision candidates (one per particle, kept)."""
        mask = getattr(self, "_contact", None)
        if mask is None or mask.size != n:
            mask = self._contact = np.zeros(n, dtype=np.bool_)
        return mask

    def _number_density_after_collisions(self, particles: Particles, st, rows) -> None:
        """n* again where the collisions can have changed it: the rows that collided and
        their neighbours (the same kernel, so the others keep the very same n*). A
        distributed driver refreshes the ghosts first and also takes the rows that read a
        ghost its owner's collisions moved."""
        mask = self._contact_mask(particles.size)
        mask[:] = False
        mark_neighbourhoods(st.start, st.index, rows, mask)
        self.scheme.number_density(particles, st, rows=mask)

    def _start_clock(self, phases) -> None:
        """Time, step, dt and counters at zero, a timer per phase."""
        self.time = 0.0
        self.step_count = 0
        self.dt = 0.0
        self.dt_limit = ""
        self.timers = dict.fromkeys(phases, 0.0)
        self.collisions = 0
        self.rebuilds = 0
        #: a bound on the relative displacement of close pairs since the list's build
        #: (mps_core.skin; inf: unknown, the next rebuild test runs); in the state
        self._skin_carry = math.inf

    def _skin_decision(self, displacement: float, grid, rows=None, comm=None) -> bool:
        """Whether the list must be rebuilt, from ``displacement`` = max|Δ| over every
        rank's moving particles: its bound B (2 max|Δ|; with ``rebuild_check =
        "relative"`` min(2 max|Δ|, S) over the cells of ``grid``, collective over ``comm``
        on the ``rows`` a rank owns) over the skin. B is kept as the carried bound."""
        p = self.params
        limit = p.skin * p.re_max
        bound = 2.0 * displacement
        if bound > limit and p.rebuild_check == "relative":
            pt = self.particles
            bound = self._relative.bound(pt.x, pt.extra["x_build"], self._state.moving,
                                         limit, grid, rows=rows, comm=comm,
                                         displacement=displacement)
        self._skin_carry = bound
        return bound > limit

    def _carry_skin_bound(self, move: float) -> None:
        """After the correction moved every particle by at most ``move``: the last test's
        bound grows by 2 ``move`` (:mod:`mps_core.skin`), valid while 2 ``move`` leaves
        the cells' side (the list radius) above re; else unknown (the next test runs)."""
        p = self.params
        if 2.0 * move <= p.list_radius - p.re_max:
            self._skin_carry += 2.0 * move
        else:
            self._skin_carry = math.inf

    def _check_state(self, state: dict) -> None:
        """Refuse a state_dict of another scheme or dimension."""
        if state.get("scheme", self.scheme.name) != self.scheme.name:
            raise ValueError(f"state of scheme {state['scheme']!r} loaded into "
                             f"{self.scheme.name!r}")
        if state["particles"]["x"].shape[1] != self.params.dim:
            raise ValueError("state dimension differs from params.dim")

    def _restore_clock(self, state: dict) -> None:
        """Time, step, dt, the scheme's statistics and the counters of a state_dict."""
        self.time = float(state["time"])
        self.step_count = int(state["step"])
        self.dt = float(state["dt"])
        self.dt_limit = state.get("dt_limit", "")
        self.scheme.stats.update(copy.deepcopy(state.get("scheme_stats", {})))
        counters = state.get("counters", {})
        self.collisions = int(counters.get("collisions", 0))
        self.rebuilds = int(counters.get("rebuilds", 0))
        self._skin_carry = float(counters.get("skin_bound", math.inf))

    def step(self, max_dt: float | None = None) -> float:
        """Advance one step (no longer than ``max_dt``); returns the dt taken (collective
        in a distributed run)."""
        p = self.params
        pt = self.particles
        timers = self.timers
        clock = _time.perf_counter

        t0, nested = clock(), self._nested_s()
        if self._state is None or p.rebuild == "step" or self._need_rebuild():
            self._refresh_stale_ghosts(pt)  # a list built from the ghosts' r^k
            self._apply_open_boundaries()
            self._rebuild()
        st = self._state
        t1 = clock()
        timers["neighbour"] += t1 - t0 - (self._nested_s() - nested)

        vmax = self._start_speed(pt, st)
        if not np.isfinite(vmax):
            self._check(phase="start of step")
        dt, self.dt_limit = stable_dt(p, vmax, self.scheme.explicit)
        if max_dt is not None and max_dt < 2.0 * dt:
            # land on the end time in one or two equal steps, never a sliver of a step
            # (a sliver would blow up the SI-MPS density term ρ/dt² and its velocity kick)
            parts = 1 if max_dt <= dt else 2
            dt, self.dt_limit = float(max_dt) / parts, "end time"
        t2 = clock()
        timers["other"] += t2 - t1

        if self._ghosts_stale and self.scheme.predictor_reads_neighbours(pt):
            self._refresh_stale_ghosts(pt)
            t2 = clock()
        self.scheme.viscosity_and_gravity(pt, st, dt, self.time)
        self._ghosts_stale = False  # the refresh below sends u*, r*
        self._skin_carry = math.inf  # the particles moved: the next test runs
        t3 = clock()
        timers["viscosity"] += t3 - t2
        self._refresh(pt, ("x", "v"))  # u*, r* of the ghosts
        t4 = clock()

        moved = 0.0
        if p.collision:
            # the pressure phase's n* and the collision candidates in one pass; the model
            # runs on the rows with a close pair only, so n* is stale only around them
            t_nd = clock()
            contact = self._contact_mask(pt.size)
            ncontact = self.scheme.number_density(pt, st, contact_distance=self._contact_distance,
                                                  contact=contact)
            t_nd = clock() - t_nd
            timers["pressure"] += t_nd
            rows = np.flatnonzero(contact) if ncontact else _NO_ROWS
            hits = collide(pt, st.start, st.index, self._contact_distance, p.restitution, dt,
                           rows=rows) if rows.size else 0
            self._add_collisions(hits)
            moved = float(hits)  # made global with the rebuild test below
            st.n_ready = True
            t4 += t_nd
        t5, nested = clock(), self._nested_s()
        timers["collision"] += t5 - t4

        rebuild, moved = self._rebuild_due(moved)  # and did any rank move a particle?
        if rebuild:
            if moved > 0.0:
                # distributed: the ghosts that their owners' collisions moved, before the
                # list is built from them (a rebuild without a decomposition keeps the
                # ghosts as they are)
                self._refresh(pt, ("x", "v"))
            st = None  # let the old lists go before the new ones are allocated
            self._apply_open_boundaries()
            self._rebuild()
            st = self._state  # a new list: n* from it, in its order (n_ready is False)
        t6 = clock()
        timers["neighbour"] += t6 - t5 - (self._nested_s() - nested)
        if moved > 0.0 and not rebuild:
            nested = self._nested_s()
            self._number_density_after_collisions(pt, st, rows)
            t7 = clock()
            timers["collision"] += t7 - t6 - (self._nested_s() - nested)
            t6 = t7

        nested = self._nested_s()
        self._prescribe_pressure(self.time + dt)
        self.scheme.pressure(pt, st, dt)
        st.n_ready = False  # the positions move on
        t7 = clock()
        timers["pressure"] += t7 - t6 - (self._nested_s() - nested)

        nested = self._nested_s()
        self.scheme.pressure_gradient(pt, st, dt)
        # the buffer particles move too (before the refresh below: the ghosts get it)
        strip_move = self._advance_open_boundaries(dt)
        self._carry_skin_bound(max(self.scheme.correction_move, strip_move))
        t8 = clock()
        timers["pressure_gradient"] += t8 - t7 - (self._nested_s() - nested)
        if self.scheme.predictor_reads_neighbours(pt):
            self._refresh(pt, ("x", "v"))  # u^{k+1}, r^{k+1}: the next viscosity pass reads them
        else:  # the next predictor reads no neighbour: refreshed only if a rebuild comes first
            self._ghosts_stale = True
        t9 = clock()

        self.time += dt
        self.step_count += 1
        self.dt = dt
        self._check()
        timers["other"] += clock() - t9
        return dt

    def run(self, t_end: float, callback: Callable | None = None, every: int = 1):
        """Step until ``time`` reaches ``t_end`` (the last step lands on it). ``callback``
        (called with the driver) runs every ``every`` steps; a truthy return value stops
        the run (in a distributed run it must return the same on every rank)."""
        eps = 1e-12 * max(1.0, abs(t_end))
        while self.time < t_end - eps:
            self.step(max_dt=t_end - self.time)
            if callback is not None and self.step_count % every == 0 and callback(self):
                break
        return self


class Simulation(StepLoop):
    """MPS run of ``particles`` with ``params``; ``scheme`` (name or :class:`Scheme`)
    defaults to ``params.scheme``.

    Attributes: ``time``, ``step_count``, ``dt`` (last step), ``dt_limit`` (name of the limit
    that set it), ``timers`` (seconds per phase), ``particles`` (reordered in place).
    """

    def __init__(self, particles: Particles, params, scheme: str | Scheme | None = None,
                 boundaries=()):
        if particles.dim != params.dim:
            raise ValueError(f"particles are {particles.dim}D, params.dim is {params.dim}")
        self.params = params
        if scheme is None:
            scheme = params.scheme
        self.scheme = get_scheme(scheme, params) if isinstance(scheme, str) else scheme
        check_fixed_dt(params, self.scheme.explicit)
        jit.set_threads(params.threads)
        self.particles = particles
        # positions at the last list build: needed to decide a rebuild (a skin) and to
        # rebuild the same list on a restart ('auto'); a per-step exact list needs neither
        self._track_build = params.rebuild == "auto" or params.skin > 0.0
        if self._track_build:
            particles.extra.setdefault("x_build", particles.x.copy())
        lo, hi = self._domain(particles)
        self.domain_lo, self.domain_hi = lo, hi
        self.search = NeighbourSearch(lo, hi, params.list_radius, params.neighbour_mode)
        self._start_clock(PHASES)
        self.counts = self._kind_counts()
        self._counted_at = 0  # rebuilds at the last count by kind (_check)
        self._state: StepState | None = None
        # each dummy's wall row, carried through the rebuilds' reordering; whatever adds,
        # removes or replaces particles (inflow, outflow) must set it to None (a scan)
        self._walls: np.ndarray | None = None
        self._relative = RelativeCheck()  # rebuild_check = "relative"
        self._drift: np.ndarray | None = None  # fluid and buffer: the rebuild test's rows
        self._attach_boundaries(boundaries)
        self._check(phase="initial state")

    # setup ------------------------------------------------------------------------------
    def _domain(self, particles):
        p = self.params
        if particles.size == 0:
            raise ValueError("no particles")
        xmin, xmax = particles.x.min(0), particles.x.max(0)
        pad = 0.5 * (xmax - xmin) + p.list_radius
        lo = np.asarray(p.domain_lo, float) if p.domain_lo is not None else xmin - pad
        hi = np.asarray(p.domain_hi, float) if p.domain_hi is not None else xmax + pad
        return lo, hi

    def _kind_counts(self) -> dict[str, int]:
        counts = np.bincount(self.particles.kind.astype(np.int64), minlength=len(KIND_NAMES))
        return {KIND_NAMES[k]: int(counts[k]) for k in KIND_NAMES}

    @property
    def fluid_count(self) -> int:
        return self.counts["fluid"]

    def fluid_mass(self) -> float:
        """Fluid mass ρ l0^d N (MPS particles carry equal, constant mass)."""
        return self.params.particle_mass() * int(np.count_nonzero(self.particles.kind == FLUID))

    # open boundaries -------------------------------------------------------------------
    def _attach_boundaries(self, boundaries) -> None:
        """Number the gids each open boundary creates: above every gid of the initial
        state, in cells of their own (:mod:`mps_core.lifecycle`)."""
        self.boundaries = tuple(boundaries)
        if not self.boundaries:
            return
        local = float(self.particles.gid.max()) if self.particles.size else -1.0
        base = int(self._global_max(local)) + 1  # over the ranks of a distributed run
        total = sum(b.n_cells for b in self.boundaries)
        offset = 0
        for b in self.boundaries:
            b.attach(base, offset, total)
            offset += b.n_cells

    def _after_topology_change(self) -> None:
        """The carried dummy-wall rows go with the lists and the counts."""
        self._walls = None
        super()._after_topology_change()

    # neighbour lists ----------------------------------------------------------------------
    def _rebuild(self) -> None:
        """Bucket (and in 'direct' mode reorder) the particles and build the step's lists."""
        pt = self.particles
        if self._state is not None:  # its list is rewritten by the new one
            self.search.release(NeighbourList(self._state.start, self._state.index,
                                              self.search.radius))
        self._state = None
        self._relative.release()
        self._skin_carry = 0.0  # a list built where the particles are
        x_build = pt.extra.pop("x_build", None)  # not worth reordering: overwritten below
        # no rows for the dummies (no kernel reads them), their walls by a scan at the
        # first build; walls and dummies never move and the sorts are stable, so later
        # builds carry each dummy's wall through the reordering (the scan's choice, ties
        # included: the first in the stencil order, which the walls keep)
        walls, self._walls = self._walls, None
        nl = self.search.update(pt, skip_kind=DUMMY,
                                carry=walls if walls is not None and walls.size == pt.size
                                else None)
        del walls
        if self._track_build:
            self._store_build_positions(pt, x_build)
        walls = self.search.carried
        self.search.carried = None
        if walls is None:
            walls = self.search.nearest(pt, DUMMY, WALL)
        self._walls = walls
        self._state = StepState.build(pt, nl.start, nl.index, self.scheme.refs, walls)
        self._after_lists()
        self.rebuilds += 1

    def _after_lists(self) -> None:
        """The open boundaries find their buffer rows; the rebuild test's rows get the
        buffer particles, which move too."""
        for b in self.boundaries:
            b.after_rebuild(self.particles)
        self._drift = (self._state.moving | (self.particles.kind == BUFFER)
                       if self.boundaries else None)

    def _restore_lists(self) -> None:
        """Rebuild the lists at the stored build positions (restart in 'auto' mode: the
        same list as the uninterrupted run); the positions themselves stay (walls and
        dummies never move, so the dummies' walls are found at either)."""
        pt = self.particles
        nl = self.search.update(pt, skip_kind=DUMMY, at="x_build")
        walls = self._walls = self.search.nearest(pt, DUMMY, WALL)
        self._state = StepState.build(pt, nl.start, nl.index, self.scheme.refs, walls)
        self._after_lists()

    def _rebuild_due(self, hits: float) -> tuple[bool, float]:
        """(:meth:`_need_rebuild`, ``hits``): a distributed driver decides both over the
        ranks in one reduction."""
        return self._need_rebuild(), hits

    def _need_rebuild(self) -> bool:
        if self._list_kept():
            return False
        rows = self._state.moving if self._drift is None else self._drift
        disp = sk.max_displacement(self.particles.x, self.particles.extra["x_build"], rows)
        return self._skin_decision(disp, self.search.grid)

    # checks -----------------------------------------------------------------------------
    def _fail(self, reason: str, i: int = -1):
        pt = self.particles
        gid = int(pt.gid[i]) if i >= 0 else -1
        pos = pt.x[i] if i >= 0 else None
        raise InstabilityError(reason, self.step_count, self.time, gid, pos)

    def _check(self, phase: str = "") -> None:
        p = self.params
        pt = self.particles
        st = self._state  # its mask matches the particle order until the next rebuild
        moving = st.moving if st is not None and st.moving.size == pt.size else \
            pt.kind == FLUID
        code, i, vmax = sk.state_check(pt.x, pt.v, pt.p, moving, self.domain_lo,
                                       self.domain_hi)
        if code in (1, 2, 3):
            name = ("x", "v", "p")[code - 1]
            self._fail(f"non-finite {name}" + (f" ({phase})" if phase else ""), int(i))
        if code == 4:
            self._fail("fluid particle left the domain box "
                       f"[{self.domain_lo.tolist()}, {self.domain_hi.tolist()}]", int(i))
        if self.step_count:
            cn = vmax * self.dt / p.l0
            _, i = sk.max_speed(pt.v, moving) if cn > p.max_courant or (
                self.scheme.explicit and vmax >= p.c) else (0.0, -1)
            if cn > p.max_courant:
                self._fail(f"Courant number {cn:.3g} > max_courant {p.max_courant:g} "
                           f"(|u| = {vmax:.3g} m/s, dt = {self.dt:.3g} s)", int(i))
            if self.scheme.explicit and vmax >= p.c:
                self._fail(f"|u| = {vmax:.3g} m/s reached the sound speed c = {p.c:g} m/s "
                           "(weak compressibility broken: raise c)", int(i))
            if self.rebuilds != self._counted_at:  # only a rebuild reorders the particles
                self._counted_at = self.rebuilds
                counts = self._kind_counts()
                if counts != self.counts:
                    raise InstabilityError(
                        f"particle counts changed: {self.counts} -> {counts}",
                        self.step_count, self.time)

    # diagnostics ------------------------------------------------------------------------
    def max_speed(self) -> float:
        return float(sk.max_speed(self.particles.v, self.particles.kind == FLUID)[0])

    def kinetic_energy(self) -> float:
        pt = self.particles
        f = pt.kind == FLUID
        return 0.5 * self.params.particle_mass() * float(np.sum(pt.v[f] ** 2))

    def potential_energy(self) -> float:
        """-m Σ g·x over the fluid (zero level at the origin)."""
        pt = self.particles
        f = pt.kind == FLUID
        return -self.params.particle_mass() * float(np.sum(pt.x[f] @ self.params.gravity))

    def summary(self) -> dict:
        """Counts, time, steps, timers per phase and throughput (for ``run.json``)."""
        total = sum(self.timers.values())
        n = self.particles.size
        return dict(scheme=self.scheme.name, time=self.time, steps=self.step_count,
                    dt=self.dt, dt_limit=self.dt_limit, counts=dict(self.counts),
                    fluid_mass=self.fluid_mass(), timers=dict(self.timers), total_s=total,
                    particle_steps_per_s=(n * self.step_count / total) if total else 0.0,
                    rebuilds=self.rebuilds, collisions=self.collisions,
                    solver=dict(self.scheme.stats), memory_bytes=self.particles.nbytes(),
                    **self._boundary_summary())

    # restart ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything a restart needs to continue bit for bit (arrays copied)."""
        pt = self.particles
        return dict(
            time=self.time, step=self.step_count, dt=self.dt, dt_limit=self.dt_limit,
            rng=None,  # the schemes draw no random numbers
            particles={f: getattr(pt, f).copy() for f in FIELDS},
            extra={k: v.copy() for k, v in pt.extra.items()},
            scheme_stats=copy.deepcopy(self.scheme.stats),
            counters=dict(collisions=self.collisions, rebuilds=self.rebuilds,
                          skin_bound=self._skin_carry),
            params=self.params.to_dict(), scheme=self.scheme.name,
            **({"boundaries": {b.name: b.state_dict() for b in self.boundaries}}
               if self.boundaries else {}),
        )

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output (arrays copied in)."""
        self._check_state(state)
        self._ghosts_stale = False
        arrays = state["particles"]
        pt = self.particles
        for f in FIELDS:
            setattr(pt, f, np.ascontiguousarray(arrays[f]).copy())
        pt.extra = {k: np.ascontiguousarray(v).copy() for k, v in state["extra"].items()}
        if self._track_build:
            pt.extra.setdefault("x_build", pt.x.copy())
        self._restore_clock(state)
        for b in self.boundaries:
            b.load_state_dict(state["boundaries"][b.name])
        self.counts = self._kind_counts()
        self._counted_at = self.rebuilds
        self._state = None
        self._walls = None  # other particles: found again by a scan
        if self.params.rebuild == "auto":
            self._restore_lists()
