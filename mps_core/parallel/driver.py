"""Distributed-memory MPS driver: the step of :class:`mps_core.simulation.Simulation` on the
particles of one rank (owned rows plus a one-bucket halo of ghosts), the same scheme objects
and kernels, and the communication that makes every rank see what a serial run sees.

One E-MPS step on each rank (``[...]`` the communication, every call collective):

    rebuild        [Decomposition.rebuild: drop ghosts, migrate to the owner of the bucket,
                    repartition when max/mean - 1 > threshold, halo tables, ghosts]; the
                    list of the local rows (ghost rows empty); at the start of a step
                    (``rebuild = "step"``, the first step, or a displacement over skin re/2
                    on any rank [Allreduce max]) and after the collisions ('auto')
    dt             [Allreduce max |u| over the owned fluid] -> mps_core.timestep.stable_dt
    viscosity      Scheme.viscosity_and_gravity on the owned rows: u*, r*    [halo x, v]
    collision      n* of the owned rows and their collision candidates in one pass, then
                   mps_core.collision.collide on the candidates [Allreduce max of the hits;
                   when any rank moved a particle: halo x, v and n* of every owned row]
    pressure       Scheme.pressure: n*, P on the owned rows [E-MPS: halo p before the
                   smoothing; SI-MPS: halo n, then the distributed CG of
                   mps_core.parallel.ppe, one halo refresh and Allreduce dots per iteration]
    gradient       Scheme.pressure_gradient: u, r       [halo p; with dummy_pressure
                   "wall" twice: the walls' P before the dummies' copy, the copies after]
    correction                                                               [halo x, v]
    checks         [allgather of one small record per rank]: non-finite values, the domain
                   box, the Courant number, |u| >= c, the particle counts: any rank fails ->
                   every rank raises the same InstabilityError (step, time, gid, position)

Ghost rows are never evaluated: the neighbour list has empty rows for them and the
``moving`` / ``has_pressure`` / ``dummy`` masks of the step are restricted to owned rows, so
a kernel writes owned rows only and reads ghosts as neighbours; the refreshes above give the
ghosts their owner's values wherever a later phase reads them. The scheme's refreshes go
through its :meth:`~mps_core.schemes.base.Scheme.refresh` hook (a no-op in a serial run).

Bitwise equality. The local rows are sorted as a serial run sorts its particles
(:func:`~mps_core.neighbours.bucket_order`: by bucket, then x slab, then gid, a function of
the positions and gids alone), and the bucket-sorted scan lists every owned particle's
neighbours in that order, on any number of ranks (trimming a run to the slabs its sphere
meets keeps the order of what is left); every kernel is a per-particle gather, dt comes
from a maximum, so N ranks give the same bits as a serial
:class:`~mps_core.simulation.Simulation` in its default 'direct' mode. Its 'indirect' mode
(the seed's linked list, no reordering) threads each bucket in array order and agrees to
round-off only.
"""

from __future__ import annotations

import copy
import os
import time as _time
from collections.abc import Callable

import numpy as np

from mps_core import jit
from mps_core.collision import mark_readers
from mps_core.neighbours import (
    BucketGrid,
    FillChoice,
    NeighbourList,
    build_direct,
    build_indirect,
    nearest_of_kind_direct,
    nearest_of_kind_indirect,
)
from mps_core.parallel.comm import allreduce, allreduce_max, allreduce_sum, any_rank, get_comm
from mps_core.parallel.domain import Decomposition
from mps_core.parallel.migrate import buckets_of, migrate
from mps_core.parallel.ownermap import DenseOwner
from mps_core.parallel.ppe import DistributedSIMPS
from mps_core.particles import BUFFER, DUMMY, FIELDS, FLUID, KIND_NAMES, WALL, Particles
from mps_core.schemes import SIMPS, Scheme, StepState, get_scheme
from mps_core.schemes import kernels as sk
from mps_core.simulation import PHASES, InstabilityError, Simulation, StepLoop
from mps_core.skin import RelativeCheck
from mps_core.timestep import check_fixed_dt

#: phases of the parallel step: those of Simulation, plus the halo refreshes between
#: rebuilds and the decomposition (migration, balancing, halo tables, full ghost exchange)
PARALLEL_PHASES = (*PHASES, "halo", "decomposition", "collectives")
#: the phases that are kernel work on this rank's particles (waits are in halo, other,
#: decomposition and collectives: the reductions that fall inside a kernel phase's window,
#: the rebuild test, the dummies' wall agreement and the CG's dot products, each with its
#: wait for the slowest rank): what PairLoad.calibrate measures
KERNEL_PHASES = ("viscosity", "collision", "pressure", "pressure_gradient", "neighbour")
#: bucket layers of the halo: one holds every particle within the list radius of an owned
#: one at the decomposition; the second lets the same ghosts serve until a particle has
#: moved half the list radius, so most list rebuilds only sort the rank's rows where they
#: are (Decomposition.resort) and skip migration, balancing and the ghost exchange
HALO_LAYERS = 2
#: extra: positions at the last decomposition (what the halo's margin is measured from)
X_DECOMPOSITION = "x_decomposition"
#: length of a rank's check report before its counts (see ParallelSimulation._check)
_REPORT = 8
COLLIDED = "collided"  # transient extra: the rows the collision model ran on (1.0)
#: the arrays that only moving particles change between decompositions (walls and dummies
#: never move): their refreshes send the ghosts that move, not the halo's walls and
#: dummies (35-40 % of the ghosts of the 65 k dam break)
MOVING_FIELDS = frozenset({"x", "v", COLLIDED})


def rows_of(particles: Particles, rows: np.ndarray | slice) -> Particles:
    """A copy of the given rows (every field and extra)."""
    out = Particles(**{f: np.array(getattr(particles, f)[rows], order="C") for f in FIELDS})
    out.extra = {k: np.array(v[rows], order="C") for k, v in particles.extra.items()}
    return out


def share_of(particles: Particles, rank: int, size: int) -> Particles:
    """Rows ``[rank n / size, (rank + 1) n / size)`` of a particle set that every rank holds
    (a copy): the start of a run from replicated particles; the first rebuild sends every
    particle to the owner of its bucket."""
    n = particles.size
    return rows_of(particles, slice(rank * n // size, (rank + 1) * n // size))


#: cost of one list entry in the pair passes of a step, by kind id (FLUID, WALL, DUMMY,
#: RIGID, BUFFER), in ns of this machine's single core (3D dam break, re = 2.1 l0, 65k
#: particles, benchmarks/mps_scaling.py's case): a fluid row is read by the viscosity
#: (4.5), number density with the collision candidates (4.5) and pressure gradient (5)
#: passes (the collision model itself runs on a few candidate rows), a wall row by the
#: number density (a dummy has no row: no kernel reads it)
ENTRY_PASSES = np.array([14, 4, 2, 4, 4], dtype=np.int64)
#: cost of one list entry in a build (one scan of about 3 trimmed candidates per entry:
#: 589 ns per particle for 46.9 entries, 1.3 M dam break), ns
ENTRY_BUILD = 13
#: steps after a repartition in which the partition is kept whatever the imbalance
REPARTITION_COOLDOWN = 20
#: steps between two load checks that ask for a decomposition out of turn (a check that
#: finds no better partition has cost a decomposition for nothing)
FORCED_CHECK_STEPS = 80
#: per-particle work outside the pair loops (sorts, permutations, O(n) updates, checks), ns
ROW_BASE = 40
#: row length assumed before any list exists (the first partition): 3D, re = 2.1 l0
ROW_GUESS = 40


class PairLoad:
    """Load model of the partition: particle i costs ``s_r (row_i (ENTRY_PASSES[kind_i] + f
    ENTRY_BUILD) + ROW_BASE)`` on rank r, its work in a step, from its row length in the
    neighbour list of the last build; f is the share of steps that rebuild the list (1 for
    ``rebuild = "step"``); s_r, the rank's measured seconds per model unit over the mean of
    the ranks (:meth:`calibrate`, smoothed), absorbs what the constants miss (a rank whose
    cores are slower, cache effects, the O(n) work of a step). The partition gives rank r
    the share 1/s_r of the model load (:meth:`rank_scales`): the scale belongs to the rank
    that will hold the particles, not to the one that holds them now. :meth:`record` takes the
    owned rows in their order, which the next rebuild's particles keep; before the first
    list every row has ``ROW_GUESS`` entries. Balancing counts alone leaves the rank with
    the water doing most of the work (the seed balanced the work, to about 5 %).

    The partition then depends on measured times, so it differs from run to run; the
    results do not (every kernel is a per-particle gather: round-off)."""

    #: weight of a new measurement in the smoothed scale
    SMOOTHING = 0.3
    #: steps between calibrations: one step's times are too noisy (a shared machine, the
    #: order of the phases), and a scale that jumps makes the partition jump with it
    WINDOW = 20
    #: bounds of one measured scale
    CLIP = (0.5, 2.0)
    #: cap of one step's seconds in a window, in units of the window's median step
    SPIKE = 3.0
    #: the steps a window holds at most (the latest; calibrations come at rebuilds)
    KEPT_STEPS = 8 * WINDOW
    #: integer resolution of the scaled loads
    UNIT = 64

    def __init__(self, comm=None) -> None:
        self.comm = comm
        self.load: np.ndarray | None = None
        self.scale = 1.0
        self.calibrations = 0

    def record(self, kind: np.ndarray, start: np.ndarray, owned: np.ndarray,
               build_share: float = 1.0) -> None:
        """Loads of the owned rows from the list just built (CSR ``start``)."""
        rows = np.diff(start)[owned]
        kinds = kind[owned].astype(np.int64)
        per_entry = ENTRY_PASSES[kinds] + \
            int(round(min(max(build_share, 0.0), 1.0) * ENTRY_BUILD))
        self.load = rows * per_entry + ROW_BASE  # a dummy's wall is carried, not scanned

    @classmethod
    def window_seconds(cls, steps: list[float]) -> float:
        """This rank's kernel seconds over a calibration window from its steps' seconds,
        each capped at ``SPIKE`` times their median: a list rebuild (about twice a step)
        counts in full, a step that compiled a kernel (seconds, on the first steps of a
        process or the first step down a new path) or that the machine stalled does not
        swamp the window's measure."""
        t = np.maximum(np.asarray(steps, dtype=np.float64), 0.0)
        if t.size == 0:
            return 0.0
        return float(np.minimum(t, cls.SPIKE * np.median(t)).sum())

    def calibrate(self, busy_s: float) -> None:
        """Collective: the seconds this rank spent in the kernels since the last
        calibration (:meth:`window_seconds`; the driver calls it at a rebuild at least
        ``WINDOW`` steps after the last), against its model load:
        s_r <- (1 - a) s_r + a (t_r / m_r) / (sum t / sum m) with a = SMOOTHING (one
        Allreduce of two numbers)."""
        model = float(self.load.sum()) if self.load is not None else 0.0
        unknown = float(model <= 0.0 or busy_s <= 0.0)  # no list yet, or timers were reset
        total = allreduce_sum(np.array([busy_s, model, unknown]), self.comm)
        if total[2] > 0.0:  # every rank skips together
            return
        estimate = (busy_s / model) / (total[0] / total[1])
        a = self.SMOOTHING if self.calibrations else 1.0
        self.scale = (1.0 - a) * self.scale + a * float(np.clip(estimate, *self.CLIP))
        self.calibrations += 1

    def imbalance(self) -> float:
        """Collective: max/mean - 1 of the ranks' loads as measured, the model loads of
        their rows times their scales (what a repartition would balance); 0 before any
        list."""
        mine = float(self.load.sum()) * self.scale if self.load is not None else 0.0
        top = float(allreduce_max(np.array([mine]), self.comm)[0])
        total = float(allreduce_sum(np.array([mine]), self.comm)[0])
        return top / (total / get_comm(self.comm).Get_size()) - 1.0 if total > 0.0 else 0.0

    @staticmethod
    def secondary(particles: Particles) -> np.ndarray:
        """The second constraint of the partition: the fluid particles, whose phases
        (viscosity, collision, gradient) run between halo exchanges, so that a cut that
        balances the total but leaves the water on one rank is not taken."""
        return (particles.kind == FLUID).astype(np.int64)

    def rank_scales(self) -> np.ndarray:
        """Collective: s_r of every rank (one allgather), for the partition's shares
        (:func:`~mps_core.parallel.migrate.rebalance`): a model load is the same work on
        any rank, the scale is the rank's."""
        comm = get_comm(self.comm)
        out = np.empty(int(comm.Get_size()), dtype=np.float64)
        comm.Allgather(np.array([float(self.scale)]), out)
        return out

    def __call__(self, particles: Particles) -> np.ndarray:
        """Integer model loads of the rows (``UNIT`` per model unit), without the scale:
        :meth:`rank_scales` gives the ranks' scales to the partition."""
        if self.load is not None and self.load.size == particles.size:
            return np.rint(self.load * self.UNIT).astype(np.int64)
        guess = ROW_GUESS * (ENTRY_PASSES[particles.kind.astype(np.int64)] + ENTRY_BUILD) + \
            ROW_BASE
        return guess * self.UNIT


def load_model(cost: str | Callable | None,
               comm=None) -> Callable[[Particles], np.ndarray] | None:
    """The partition's load model from the ``cost`` argument of :class:`ParallelSimulation`:
    ``"pairs"`` -> a fresh :class:`PairLoad`, ``"particles"`` or None -> None (counts), a
    callable as it is."""
    if cost is None or callable(cost):
        return cost
    if cost == "pairs":
        return PairLoad(comm)
    if cost == "particles":
        return None
    raise ValueError(f"unknown load model {cost!r} (pairs, particles or a callable)")


def kind_cost(weights: dict[str, int]) -> Callable[[Particles], np.ndarray]:
    """Load model for the partition: an integer cost per particle by kind name, e.g.
    ``{"fluid": 4, "wall": 2, "dummy": 1}`` (kinds not named cost 1)."""
    ids = {name: k for k, name in KIND_NAMES.items()}
    unknown = sorted(set(weights) - set(ids))
    if unknown:
        raise ValueError(f"unknown particle kinds {unknown} in the cost (known: {sorted(ids)})")
    table = np.ones(max(KIND_NAMES) + 1, dtype=np.int64)
    for name, w in weights.items():
        if int(w) != w or w < 0:
            raise ValueError(f"cost of {name!r} must be a non-negative integer, got {w!r}")
        table[ids[name]] = int(w)

    def cost(particles: Particles) -> np.ndarray:
        return table[particles.kind.astype(np.int64)]

    return cost


class ParallelSimulation(StepLoop):
    """MPS run of ``particles`` over the ranks of ``comm`` (default ``MPI.COMM_WORLD``).

    ``particles`` is the whole particle set on every rank (``replicated=True``, e.g. a case
    built on every rank; each keeps a share until the first rebuild distributes them) or
    this rank's part of it (``replicated=False``). ``method`` (``"rcb"``, ``"sfc"``,
    ``"metis"``) and ``threshold`` (imbalance ``max/mean - 1`` that triggers a
    repartition) set the load balancing; ``cost`` is the load model: ``"pairs"`` (default,
    the pair work of each particle in the last list, :class:`PairLoad`), ``"particles"``
    (or None: particle counts), or a callable mapping the particles to an integer load per
    particle (e.g. :func:`kind_cost`). SI-MPS runs as
    :class:`~mps_core.parallel.ppe.DistributedSIMPS` (the PPE solved over the ranks).
    ``halo_layers`` (default 2): the halo's depth in buckets; with 2 a list rebuild
    decomposes afresh only once a particle has moved half the list radius since the last
    decomposition, the others sort the rank's rows where they are (1: every rebuild
    migrates, balances and exchanges ghosts).

    The interface is that of :class:`~mps_core.simulation.Simulation` (``step``, ``run``,
    ``time``, ``step_count``, ``dt``, ``timers``, ``summary``, ``state_dict``), with every
    method collective; ``particles`` is the local array (owned and ghost rows, see
    ``owned``); :meth:`gather` collects the owned rows of every rank on rank 0.
    """

    def __init__(self, particles: Particles, params, scheme: str | Scheme | None = None,
                 comm=None, *, method: str = "rcb", threshold: float = 0.05,
                 cost: str | Callable[[Particles], np.ndarray] | None = "pairs",
                 replicated: bool = True, halo_layers: int = HALO_LAYERS,
                 boundaries=()) -> None:
        if particles.dim != params.dim:
            raise ValueError(f"particles are {particles.dim}D, params.dim is {params.dim}")
        self.comm = get_comm(comm)
        self.rank = int(self.comm.Get_rank())
        self.size = int(self.comm.Get_size())
        self.params = params
        if scheme is None:
            scheme = params.scheme
        self.scheme = get_scheme(scheme, params) if isinstance(scheme, str) else scheme
        if isinstance(self.scheme, SIMPS) and not isinstance(self.scheme, DistributedSIMPS):
            self.scheme = DistributedSIMPS(params, self.comm)  # the PPE over the ranks
        elif not self.scheme.explicit and not isinstance(self.scheme, DistributedSIMPS):
            raise NotImplementedError(f"scheme {self.scheme.name!r} has no distributed "
                                      "pressure solve")
        check_fixed_dt(params, self.scheme.explicit)
        self.threads = jit.set_threads(params.threads or self._threads_per_rank())
        self.scheme.exchange = self._refresh
        self.scheme.ghost_values = self._ghost_values
        self.scheme.reduce_sum = self._allreduce_sum
        self._track_build = params.rebuild == "auto" or params.skin > 0.0
        self._relative = RelativeCheck()  # rebuild_check = "relative"
        self._relative_s = 0.0
        self._fill = FillChoice()  # the list builds' fill loop
        self._move_local = -1.0  # the correction's largest move, until _check reduces it
        #: (step, largest |u| of the owned fluid over the ranks) from the last check, which
        #: the next step's dt takes instead of a reduction of its own; a change of u between
        #: steps sets it to None (load_state_dict does)
        self._checked_speed: tuple[int, float] | None = None
        self.method, self.threshold = method, float(threshold)
        if int(halo_layers) != halo_layers or halo_layers < 1:
            raise ValueError(f"halo_layers must be a positive integer, got {halo_layers!r}")
        self.halo_layers = int(halo_layers)
        self.cost = load_model(cost, self.comm)
        self._busy_steps: list[float] = []  # kernel seconds of each step since the last
        # load calibration
        self._balance_check = False  # check the first partition on the first list's loads
        self._rebalance_now = False  # the load check asks the next rebuild to decompose
        self.decompositions = 0  # list rebuilds that decomposed afresh (the rest resort)
        self._repartitioned_at = -REPARTITION_COOLDOWN  # step of the last repartition
        self._forced_at = -FORCED_CHECK_STEPS  # step of the last out-of-turn load check
        self.particles = share_of(particles, self.rank, self.size) if replicated else particles
        if self._track_build:
            self.particles.extra.setdefault("x_build", self.particles.x.copy())
        self.domain_lo, self.domain_hi = self._domain(self.particles)
        self.grid = BucketGrid.covering(self.domain_lo, self.domain_hi, params.list_radius)
        self.dec = self._new_decomposition()
        self._start_clock(PARALLEL_PHASES)
        self.migrated = 0  # particles that changed rank, all rebuilds, all ranks
        self._collisions_local = 0
        self._distributed = False
        self._state: StepState | None = None
        self._owned_idx = np.arange(self.particles.size)
        self.counts = self._kind_counts()
        self._drift: np.ndarray | None = None  # fluid and owned buffer: the rebuild test
        self._attach_boundaries(boundaries)
        self._check(phase="initial state")

    # setup ------------------------------------------------------------------------------
    def step(self, max_dt: float | None = None) -> float:
        """Advance one step (collective); returns the dt taken. Books the step's kernel
        seconds on this rank for the next load calibration."""
        if not isinstance(self.cost, PairLoad):
            return super().step(max_dt)
        before = self._kernel_seconds()
        dt = super().step(max_dt)
        self._busy_steps.append(self._kernel_seconds() - before)
        if len(self._busy_steps) > PairLoad.KEPT_STEPS:  # no calibration for a while
            del self._busy_steps[:-PairLoad.KEPT_STEPS]  # (lists kept, or one rank)
        return dt

    def _kernel_seconds(self) -> float:
        return sum(self.timers[k] for k in KERNEL_PHASES)

    def _threads_per_rank(self) -> int:
        """``Params.threads = 0`` on several ranks: this rank's share of the cores it may
        use, split with the other ranks of its node (0, all cores, on one rank)."""
        if self.size == 1 or not hasattr(self.comm, "Split_type"):
            return 0
        from mpi4py import MPI

        node = self.comm.Split_type(MPI.COMM_TYPE_SHARED)
        local = int(node.Get_size())
        node.Free()
        usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
        return max(1, min(usable, (os.cpu_count() or 1) // local))

    def _new_decomposition(self) -> Decomposition:
        return Decomposition(self.grid, self.comm, self.method, self.threshold, self.cost,
                             layers=self.halo_layers)

    def set_partition(self, owner: np.ndarray) -> None:
        """Use ``owner[nbuckets]`` (the rank of every bucket of ``grid``, the same on every
        rank) from the next rebuild on, instead of a partition of the load; that rebuild
        keeps it unless its imbalance exceeds the threshold."""
        owner = np.asarray(owner, dtype=np.int32).reshape(-1)
        if owner.size != self.grid.count or owner.min() < 0 or owner.max() >= self.size:
            raise ValueError(f"owner needs {self.grid.count} ranks in [0, {self.size})")
        self.dec.owner = DenseOwner(owner)

    def _domain(self, particles: Particles) -> tuple[np.ndarray, np.ndarray]:
        """The box of :meth:`Simulation._domain` from the global particle extent (the same
        on every rank): configured bounds, else the extent padded by half plus a radius."""
        p = self.params
        d = p.dim
        n = int(allreduce_sum(np.array([particles.size], dtype=np.int64), self.comm)[0])
        if n == 0:
            raise ValueError("no particles")
        if particles.size:
            xmin, xmax = particles.x.min(0), particles.x.max(0)
        else:
            xmin, xmax = np.full(d, np.inf), np.full(d, -np.inf)
        xmin = allreduce(xmin, "min", self.comm)
        xmax = allreduce_max(xmax, self.comm)
        pad = 0.5 * (xmax - xmin) + p.list_radius
        lo = np.asarray(p.domain_lo, float) if p.domain_lo is not None else xmin - pad
        hi = np.asarray(p.domain_hi, float) if p.domain_hi is not None else xmax + pad
        return lo, hi

    def _kind_counts(self) -> dict[str, int]:
        counts = self._local_kind_counts()
        total = allreduce_sum(counts, self.comm)
        return {KIND_NAMES[k]: int(total[k]) for k in KIND_NAMES}

    def _local_kind_counts(self) -> np.ndarray:
        """Owned particles by kind, counted once per owned set (a rebuild or a restart
        makes a new ``_owned_idx``: only they change which particles a rank owns)."""
        cached = getattr(self, "_kind_count_cache", None)
        if cached is not None and cached[0] is self._owned_idx:
            return cached[1]
        kind = self.particles.kind[self._owned_idx].astype(np.int64)
        counts = np.bincount(kind, minlength=max(KIND_NAMES) + 1).astype(np.int64)
        self._kind_count_cache = (self._owned_idx, counts)
        return counts

    @property
    def owned(self) -> np.ndarray:
        """Boolean mask of the local rows this rank owns (the rest are ghosts)."""
        mask = np.zeros(self.particles.size, dtype=bool)
        mask[self._owned_idx] = True
        return mask

    @property
    def n_owned(self) -> int:
        return int(self._owned_idx.size)

    @property
    def is_root(self) -> bool:
        return self.rank == 0

    @property
    def fluid_count(self) -> int:
        return self.counts["fluid"]

    def fluid_mass(self) -> float:
        """Fluid mass ρ l0^d N (MPS particles carry equal, constant mass)."""
        return self.params.particle_mass() * self.counts["fluid"]

    def count_by_kind(self) -> dict[str, int]:
        """Global particle counts by kind and in total (collective)."""
        counts = self._kind_counts()
        counts["total"] = sum(counts.values())
        return counts

    # the hooks of the step (StepLoop) -----------------------------------------------------
    def _refresh(self, particles: Particles, names) -> None:
        """Halo refresh of the named arrays (the scheme's hook and the step's)."""
        t0 = _time.perf_counter()
        names = tuple(names)
        self.dec.exchange_fields(particles, names, subset=MOVING_FIELDS.issuperset(names))
        self.timers["halo"] += _time.perf_counter() - t0

    def _ghost_values(self, needed: np.ndarray):
        """The scheme's hook for a solver's vector: a one-float refresh of the ghost rows
        ``needed`` (collective; :meth:`Decomposition.request_rows`), timed as halo."""
        t0 = _time.perf_counter()
        values = self.dec.request_rows(needed, self.timers)
        self.timers["halo"] += _time.perf_counter() - t0
        return values

    def _global_max(self, value: float) -> float:
        return float(allreduce_max(np.array([value]), self.comm)[0])

    def _nested_s(self) -> float:
        return self.timers["halo"] + self.timers["decomposition"] + self.timers["collectives"]

    def _allreduce_sum(self, values: np.ndarray) -> np.ndarray:
        """The scheme's hook for the sums of its solver (collective), timed as collectives."""
        t0 = _time.perf_counter()
        out = allreduce_sum(values, self.comm)
        self.timers["collectives"] += _time.perf_counter() - t0
        return out

    def _add_collisions(self, hits: int) -> None:
        self._collisions_local += hits  # summed over the ranks by the next check

    def _number_density_after_collisions(self, particles: Particles, st, rows) -> None:
        """The ghosts refreshed, with a flag of the rows each owner's collision model ran
        on, then n* again on the rows that hold a flagged particle or read one (a ghost
        that its owner moved is in no row of this rank): the same kernel on the rows whose
        n* can have changed, so every other row keeps the very same n*."""
        moved = np.zeros(particles.size)
        moved[rows] = 1.0
        particles.extra[COLLIDED] = moved
        try:
            self._refresh(particles, ("x", "v", COLLIDED))
        finally:
            moved = particles.extra.pop(COLLIDED) != 0.0
        mask = self._contact_mask(particles.size)
        mask[:] = False
        mark_readers(st.start, st.index, moved, mask)
        self.scheme.number_density(particles, st, rows=mask)

    # open boundaries ---------------------------------------------------------------------
    def _attach_boundaries(self, boundaries) -> None:
        """As :meth:`Simulation._attach_boundaries`, the gid base over every rank."""
        Simulation._attach_boundaries(self, boundaries)

    def _owns(self, x: np.ndarray) -> np.ndarray:
        """Whether this rank owns the buckets of the points ``x``."""
        if x.shape[0] == 0 or self.dec.owner is None:
            return np.ones(x.shape[0], dtype=bool)
        return self.dec.owner.is_mine(buckets_of(x, self.grid), self.rank)

    def _owned_rows(self) -> np.ndarray | None:
        return self.dec.owned if self.dec.halo.has_ghosts else None

    def _before_topology_change(self) -> None:
        """Drop the ghosts: the next rebuild decomposes afresh (no ghosts) and sends
        every new particle to the owner of its bucket."""
        if self.dec.halo.has_ghosts:
            self.dec.drop_ghosts(self.particles)

    def _after_topology_change(self) -> None:
        self._owned_idx = np.arange(self.particles.size)
        super()._after_topology_change()

    def _boundary_states(self) -> list[dict]:
        """Collective: each strip's state with its counts summed over the ranks (one
        Allreduce; the flux is the same on every rank)."""
        local = np.array([[b.fluid_in, b.fluid_out, b.created, b.deleted]
                          for b in self.boundaries], dtype=np.int64).reshape(-1)
        total = allreduce_sum(local, self.comm).reshape(-1, 4)
        out = []
        for b, t in zip(self.boundaries, total, strict=True):
            state = b.state_dict()
            state.update(fluid_in=int(t[0]), fluid_out=int(t[1]), created=int(t[2]),
                         deleted=int(t[3]))
            out.append(state)
        return out

    # neighbour lists ----------------------------------------------------------------------
    def _rebuild(self, at_build: bool = False) -> None:
        """Collective: a decomposition (migration, balancing, halo) when one is due
        (:meth:`_decomposition_due`), else a resort of the rank's rows, and the step's
        lists at the current positions, or at the stored build positions (``at_build``: a
        restart in 'auto' mode rebuilds the list of the uninterrupted run without moving
        anyone)."""
        pt = self.particles
        self._refresh_stale_ghosts(pt)  # a resort builds the list from the ghosts as they are
        # the old list is written over by the new one (and sizes its one-pass build)
        spare = None if self._state is None else NeighbourList(
            self._state.start, self._state.index, self.params.list_radius)
        self._state = None
        self._relative.release()
        if not at_build:
            self._skin_carry = 0.0  # a list built where the particles are
        t0 = _time.perf_counter()
        x_build = None
        if at_build:
            pt.extra["x_now"] = pt.x
            pt.x = np.ascontiguousarray(pt.extra["x_build"]).copy()
        else:  # overwritten below: not worth migrating, sending to ghosts or reordering
            x_build = pt.extra.pop("x_build", None)
        if isinstance(self.cost, PairLoad) and self._distributed and \
                len(self._busy_steps) >= PairLoad.WINDOW:
            self.cost.calibrate(PairLoad.window_seconds(self._busy_steps))
            self._busy_steps = []
            # the seed's trigger on measured loads: the most loaded rank over the mean by
            # the threshold decomposes now, not when particles next move the halo's margin
            # (a rank slower than the others for as long as a run would otherwise keep its
            # share); the same decision on every rank (the conditions before the
            # collective are)
            if self.step_count - self._repartitioned_at >= REPARTITION_COOLDOWN and \
                    self.step_count - self._forced_at >= FORCED_CHECK_STEPS and \
                    self.cost.imbalance() > self.threshold:
                self._rebalance_now = True
                self._forced_at = self.step_count
        if self._decomposition_due():
            before, repartitions = self.dec.balance, self.dec.rebalances
            # no repartition within REPARTITION_COOLDOWN steps of the last: the measured
            # scale of a rank applies to the particles it held, so a partition made with
            # it shifts the loads it was made from (a partition chasing itself moves half
            # the particles each time)
            cooling = self.step_count - self._repartitioned_at < REPARTITION_COOLDOWN
            self.dec.threshold = np.inf if cooling else self.threshold
            self.dec.rebuild(pt, sort=True)
            self.dec.select_rows((pt.kind != WALL) & (pt.kind != DUMMY))  # the moving rows
            self.dec.threshold = self.threshold
            pt.extra[X_DECOMPOSITION] = pt.x.copy()  # (at_build: the build positions)
            self._rebalance_now = False
            self.decompositions += 1
            if self.dec.rebalances != repartitions:
                self._repartitioned_at = self.step_count
            if self._distributed and self.dec.balance is not before:
                self.migrated += int(self.dec.balance.moved)
            # the first rebuild distributes the starting shares, partitioned on guessed
            # loads: the next step checks the loads of the list just built (a skin may
            # keep the list, and with it that partition, for hundreds of steps)
            self._balance_check = not self._distributed and \
                isinstance(self.cost, PairLoad) and self.size > 1
            self._distributed = True
        else:
            self.dec.resort(pt)  # the same ghosts, rows sorted where they are now
        self._owned_idx = np.flatnonzero(self.dec.owned)
        t1 = _time.perf_counter()
        self.timers["decomposition"] += t1 - t0
        p = self.params
        owned = self.dec.owned
        if p.neighbour_mode == "direct":
            # rows of the owned particles but the dummies (as Simulation: their walls by a
            # scan); ghost rows stay empty; the same in the 'indirect' branch
            # over the window of the rank's buckets (Decomposition.window)
            nl = build_direct(pt.x, self.dec.window, p.list_radius, self.dec.window_bucket,
                              self.dec.counter, trim=self.dec.outside == 0,
                              rows=owned & (pt.kind != DUMMY), reuse=spare,
                              fill=self._fill)
        else:
            nl = build_indirect(pt.x, self.dec.window, p.list_radius, self.dec.window_bucket,
                                rows=owned & (pt.kind != DUMMY))
        walls, ghosts_covered, unset = self._dummy_walls(pt)
        # (any rank's ghosts decomposed before their owner chose walls, any rank lacking
        # the wall of a ghost dummy): one reduction
        t_red = _time.perf_counter()
        unset, uncovered = allreduce_max(np.array([unset, not ghosts_covered], dtype=np.int64),
                                         self.comm)
        self.timers["collectives"] += _time.perf_counter() - t_red
        if unset:
            self.dec.exchange_fields(pt, ("wall_gid",))
            walls, ghosts_covered, _ = self._dummy_walls(pt)
            uncovered = any_rank(not ghosts_covered, self.comm)
        # every rank holds the wall of each of its ghost dummies: it copies their P itself,
        # and the gradient phase needs one refresh of P instead of two
        copy_local = not uncovered
        start, index = nl.start, nl.index
        del nl, spare
        if isinstance(self.cost, PairLoad):
            share = 1.0 if self.params.rebuild == "step" else \
                (self.rebuilds + 1) / max(self.step_count + 1, 1)
            self.cost.record(pt.kind, start, owned, share)
        if at_build:
            pt.x = pt.extra.pop("x_now")
        elif self._track_build:
            self._store_build_positions(pt, x_build)  # in place after a resort
        st = StepState.build(pt, start, index, self.scheme.refs, walls)
        # kernels evaluate owned rows only (new arrays: has_pressure is also ops.include)
        st.moving = st.moving & owned
        st.has_pressure = st.has_pressure & owned
        st.dummy = st.dummy & (owned | copy_local)
        st.dummy_copy_local = copy_local
        self._state = st
        if self.boundaries:
            for b in self.boundaries:
                b.after_rebuild(pt, owned)
            self._drift = st.moving | ((pt.kind == BUFFER) & owned)
        if not at_build:
            self.rebuilds += 1

    def _wall_scan(self, pt: Particles) -> np.ndarray:
        """The nearest wall row of every local dummy, by a bucket scan (-1: none)."""
        p = self.params
        if p.neighbour_mode == "direct":
            return nearest_of_kind_direct(pt.x, pt.kind, self.dec.window,
                                          self.dec.window_bucket, self.dec.counter,
                                          p.list_radius, DUMMY, WALL)
        return nearest_of_kind_indirect(pt.x, pt.kind, self.dec.window,
                                        self.dec.window_bucket, p.list_radius, DUMMY, WALL)

    def _dummy_walls(self, pt: Particles) -> tuple[np.ndarray, bool, bool]:
        """(the wall row of every dummy, -1 elsewhere, the rows the gradient phase copies
        P from; whether every ghost dummy's wall is found here or it has none; whether
        some ghost dummy's wall is not chosen yet). Walls and dummies never move, so a
        dummy keeps the wall that the first scan chose: its gid travels with the dummy as
        ``extra["wall_gid"]`` (migrations, checkpoints, ghosts) and is looked up among
        the local walls, owned or ghost (an owned dummy's wall lies within the list
        radius, so in the halo; a ghost dummy's may lie beyond it); a scan runs only when
        an owned dummy has no wall gid yet (the first build, a checkpoint without it) or
        its wall is not found. The scan costs 230 ns per particle at every rebuild
        otherwise."""
        wall_gid = pt.extra.get("wall_gid")
        out = np.full(pt.size, -1, dtype=np.int32)
        if wall_gid is None or wall_gid.shape != (pt.size,):
            wall_gid = np.full(pt.size, -2, dtype=np.int64)  # -2: not chosen yet
            pt.extra["wall_gid"] = wall_gid
        # one gid lookup for every local dummy, owned and ghost
        rows = np.flatnonzero(pt.kind == DUMMY)
        wanted = wall_gid[rows]
        wall_rows = np.flatnonzero(pt.kind == WALL)
        wall_rows = wall_rows[np.argsort(pt.gid[wall_rows], kind="stable")]
        sorted_gid = pt.gid[wall_rows]
        found = wanted == -1  # no wall within the radius: none now either
        if sorted_gid.size and rows.size:
            loc = np.minimum(np.searchsorted(sorted_gid, wanted), sorted_gid.size - 1)
            hit = (wanted >= 0) & (sorted_gid[loc] == wanted)
            out[rows[hit]] = wall_rows[loc[hit]]
            found |= hit
        owned = self.dec.owned[rows]
        missing = rows[owned & ~found]  # owned dummies without a wall: the scan chooses
        if missing.size:
            scanned = self._wall_scan(pt)
            out[missing] = scanned[missing]
            wall_gid[missing] = np.where(scanned[missing] >= 0, pt.gid[scanned[missing]], -1)
        ghost = ~owned
        return out, bool(found[ghost].all()), bool(np.any(wanted[ghost] == -2))

    def _decomposition_due(self) -> bool:
        """Collective: whether this list rebuild must decompose afresh (migration,
        balancing, new ghosts): the first, one after a restart or asked for by the load
        check, or when some particle has moved more than the halo's margin since the last
        decomposition (:meth:`Decomposition.margin`; walls and dummies never move). With
        two layers of buckets the margin is half the list radius, about ten rebuilds of
        a skin of 0.1 re; with one it is zero, and every rebuild decomposes."""
        pt = self.particles
        x_dec = pt.extra.get(X_DECOMPOSITION)
        if not self._distributed or self._rebalance_now or x_dec is None or \
                x_dec.shape != pt.x.shape or not self.dec.halo.has_ghosts:
            return True
        margin = self.dec.margin(self.params.list_radius)
        if margin <= 0.0:
            return True
        moving = (pt.kind != WALL) & (pt.kind != DUMMY)
        disp = sk.max_displacement(pt.x, x_dec, moving)
        return float(allreduce_max(np.array([disp]), self.comm)[0]) > margin

    def _need_rebuild(self) -> bool:
        """Any rank's largest displacement since the build over skin re / 2 (collective).
        Where the bound carried across the correction keeps the list (reduced by the last
        check: the same number on every rank) and no balance check is due, every rank
        knows the answer without a reduction: no list rebuild."""
        if not self._balance_check and self._list_kept():
            return False
        return self._rebuild_due(0.0)[0]

    def _start_speed(self, particles: Particles, st) -> float:
        """The step's largest |u| over the ranks: the one the last check reduced (the
        fastest owned fluid particle of every rank, the same set and velocities: a rebuild
        and migration move rows and particles, not u), else by a reduction."""
        checked, self._checked_speed = self._checked_speed, None
        if checked is not None and checked[0] == self.step_count:
            return checked[1]
        return super()._start_speed(particles, st)

    def _rebuild_due(self, hits: float) -> tuple[bool, float]:
        """Collective: whether the list must be rebuilt (:meth:`_need_rebuild`) and the
        largest ``hits`` over the ranks (did any rank's collisions move a particle?), in
        one Allreduce."""
        t0 = _time.perf_counter()
        self._relative_s = 0.0
        try:
            return self._rebuild_decision(hits)
        finally:  # the relative test's own passes stay in the caller's neighbour phase
            self.timers["collectives"] += _time.perf_counter() - t0 - self._relative_s

    def _rebuild_decision(self, hits: float) -> tuple[bool, float]:
        forced = False
        if self._balance_check:
            self._balance_check = False
            load = np.array(self.comm.allgather(int(self.cost.load.sum())), dtype=float)
            if load.sum() > 0 and load.max() / load.mean() - 1.0 > self.threshold:
                self._rebalance_now = forced = True  # rebalance on the measured loads
        kept = self._list_kept()  # no skin, or the carried bound keeps the list
        disp = 0.0
        if not forced and not kept:
            rows = self._state.moving if self._drift is None else self._drift
            disp = sk.max_displacement(self.particles.x, self.particles.extra["x_build"],
                                       rows)
        disp, hits = allreduce_max(np.array([disp, float(hits)]), self.comm)
        if forced or kept:
            return forced, float(hits)
        # the relative test is collective over the owned rows: the serial test's number
        t0 = _time.perf_counter()
        due = self._skin_decision(float(disp), self.grid, rows=self.dec.owned,
                                  comm=self.comm)
        self._relative_s = _time.perf_counter() - t0
        return due, float(hits)

    def _carry_skin_bound(self, move: float) -> None:
        """The correction's largest move on this rank: reduced with the step's checks
        (:meth:`_check`), which then carry the bound (:meth:`StepLoop._carry_skin_bound`)."""
        self._move_local = float(move)

    # checks -----------------------------------------------------------------------------
    def _check(self, phase: str = "") -> None:
        """The checks of :meth:`Simulation._check` over the owned rows, decided globally:
        one allgather of (failure, fastest particle, counts, collisions) per rank."""
        p = self.params
        pt = self.particles
        # every local row is checked for non-finite values (a ghost holds its owner's
        # values: the owner reports the same gid), the box and speeds on the owned fluid
        st = self._state  # its moving mask is the owned fluid, in the current row order
        if st is not None and st.moving.size == pt.size:
            fluid = st.moving
        else:
            fluid = pt.kind == FLUID
            if self._owned_idx.size != pt.size:
                fluid &= self.owned
        code, i, vloc = sk.state_check(pt.x, pt.v, pt.p, fluid, self.domain_lo,
                                       self.domain_hi)
        # one Allgather of a float64 report per rank (gids, counts exact below 2^53):
        # [code, gid, x(3) | has fluid, |u| | collisions | counts by kind | move]; which
        # particle is the fastest is asked only when a limit fails
        d = pt.dim
        counts = self._local_kind_counts()
        report = np.zeros(_REPORT + counts.size + 1)
        if code:
            report[0:2] = code, pt.gid[i]
            report[2:2 + d] = pt.x[i]
        if self.step_count and fluid.any():
            report[5:7] = 1.0, vloc
        report[_REPORT - 1] = self._collisions_local
        report[_REPORT:-1] = counts
        report[-1] = self._move_local  # the correction's largest move (-1: none since)
        self._move_local = -1.0
        table = np.empty((self.size, report.size))
        self.comm.Allgather(report, table)
        reports = [(None if r[0] == 0 else (int(r[0]), int(r[1]), r[2:2 + d].tolist()),
                    None if r[5] == 0 else float(r[6]), r[_REPORT:-1], int(r[_REPORT - 1]))
                   for r in table]
        move = float(table[:, -1].max())
        if move >= 0.0:
            StepLoop._carry_skin_bound(self, move)
        self._collisions_local = 0
        self.collisions += sum(r[3] for r in reports)
        fails = sorted(r[0] for r in reports if r[0] is not None)
        if fails:
            code, gid, pos = fails[0]
            if code in (1, 2, 3):
                name = ("x", "v", "p")[code - 1]
                raise InstabilityError(f"non-finite {name}" + (f" ({phase})" if phase else ""),
                                       self.step_count, self.time, gid, pos)
            raise InstabilityError("fluid particle left the domain box "
                                   f"[{self.domain_lo.tolist()}, {self.domain_hi.tolist()}]",
                                   self.step_count, self.time, gid, pos)
        if self.step_count:
            speeds = [r[1] for r in reports if r[1] is not None]
            vmax = max(speeds) if speeds else 0.0
            # the next step's dt reads it (u does not change until then)
            self._checked_speed = (self.step_count, vmax) if speeds else None
            cn = vmax * self.dt / p.l0
            if cn > p.max_courant or (self.scheme.explicit and vmax >= p.c):
                gid, pos = self._fastest(fluid)  # (every rank sees the same table)
            if cn > p.max_courant:
                raise InstabilityError(
                    f"Courant number {cn:.3g} > max_courant {p.max_courant:g} "
                    f"(|u| = {vmax:.3g} m/s, dt = {self.dt:.3g} s)", self.step_count,
                    self.time, gid, pos)
            if self.scheme.explicit and vmax >= p.c:
                raise InstabilityError(
                    f"|u| = {vmax:.3g} m/s reached the sound speed c = {p.c:g} m/s "
                    "(weak compressibility broken: raise c)", self.step_count, self.time,
                    gid, pos)
            total = np.sum([r[2] for r in reports], axis=0)
            counts = {KIND_NAMES[k]: int(total[k]) for k in KIND_NAMES}
            if counts != self.counts:
                raise InstabilityError(f"particle counts changed: {self.counts} -> {counts}",
                                       self.step_count, self.time)

    def _fastest(self, fluid: np.ndarray) -> tuple[int, list | None]:
        """Collective: gid and position of the fastest particle among every rank's rows
        where ``fluid`` (the lowest gid among equals), for a failed check's message."""
        d = self.particles.dim
        mine = np.full(2 + d, -1.0)
        if fluid.any():
            vj, j = sk.max_speed(self.particles.v, fluid)
            mine[0:2] = vj, self.particles.gid[j]
            mine[2:] = self.particles.x[j]
        table = np.empty((self.size, mine.size))
        self.comm.Allgather(mine, table)
        best = max((r for r in table if r[1] >= 0), key=lambda r: (r[0], -r[1]), default=None)
        return (-1, None) if best is None else (int(best[1]), best[2:].tolist())

    # gathering and diagnostics --------------------------------------------------------------
    def gather(self, root_only: bool = True) -> Particles | None:
        """The owned particles of every rank, sorted by gid, on rank 0 (None elsewhere), or
        on every rank with ``root_only=False`` (collective). Every field and extra."""
        mine = rows_of(self.particles, self._owned_idx)
        owner = np.zeros(1, dtype=np.int32)
        migrate(mine, np.zeros(mine.size, dtype=np.int64), owner, self.comm)
        if not root_only:
            from mps_core.parallel.buffers import all_names, get_array, set_array

            for name in all_names(mine):
                arr = get_array(mine, name) if self.rank == 0 else None
                set_array(mine, name, self.comm.bcast(arr, root=0))
            return mine
        return mine if self.rank == 0 else None

    def max_speed(self) -> float:
        o = self._owned_idx
        pt = self.particles
        local = float(sk.max_speed(pt.v[o], pt.kind[o] == FLUID)[0])
        return float(allreduce_max(np.array([local]), self.comm)[0])

    def kinetic_energy(self) -> float:
        pt = self.particles
        o = self._owned_idx
        f = pt.kind[o] == FLUID
        local = 0.5 * self.params.particle_mass() * float(np.sum(pt.v[o][f] ** 2))
        return float(allreduce_sum(np.array([local]), self.comm)[0])

    def potential_energy(self) -> float:
        """-m Σ g·x over the fluid (zero level at the origin)."""
        pt = self.particles
        o = self._owned_idx
        f = pt.kind[o] == FLUID
        local = -self.params.particle_mass() * float(np.sum(pt.x[o][f] @ self.params.gravity))
        return float(allreduce_sum(np.array([local]), self.comm)[0])

    def parallel_stats(self) -> dict:
        """Ranks, owned and ghost rows per rank, rebalances, migrated particles, the last
        imbalance, halo-table rebuilds, the decomposition's seconds by part (largest over
        the ranks; collective)."""
        rows = self.comm.allgather((self.n_owned, self.particles.size - self.n_owned))
        bal = self.dec.balance
        return dict(ranks=self.size, threads=self.threads, method=self.method,
                    threshold=self.threshold,
                    owned=[r[0] for r in rows], ghosts=[r[1] for r in rows],
                    rebalances=int(self.dec.rebalances), migrated=int(self.migrated),
                    imbalance=None if bal is None else float(bal.imbalance),
                    halo_rebuilds=int(self.dec.halo.rebuilds),
                    decompositions=int(self.decompositions),
                    dummy_copy_local=bool(self._state is not None
                                          and self._state.dummy_copy_local),
                    decomposition_s={k: float(v) for k, v in zip(
                        self.dec.timers, allreduce_max(np.array(list(self.dec.timers.values())),
                                                       self.comm), strict=True)})

    def summary(self) -> dict:
        """As :meth:`Simulation.summary` over every rank (collective): timers are the
        largest over the ranks, throughput counts every particle once."""
        timers = {k: float(v) for k, v in zip(
            self.timers, allreduce_max(np.array(list(self.timers.values())), self.comm),
            strict=True)}
        total = sum(timers.values())
        n = sum(self.counts.values())
        memory = int(allreduce_sum(np.array([self.particles.nbytes()], dtype=np.int64),
                                   self.comm)[0])
        return dict(scheme=self.scheme.name, time=self.time, steps=self.step_count,
                    dt=self.dt, dt_limit=self.dt_limit, counts=dict(self.counts),
                    fluid_mass=self.fluid_mass(), timers=timers, total_s=total,
                    particle_steps_per_s=(n * self.step_count / total) if total else 0.0,
                    rebuilds=self.rebuilds, collisions=self.collisions,
                    solver=dict(self.scheme.stats), memory_bytes=memory,
                    parallel=self.parallel_stats(), **self._boundary_summary())

    # restart ----------------------------------------------------------------------------
    def state_dict(self) -> dict | None:
        """The state of :meth:`Simulation.state_dict` (every particle, sorted by gid) on
        rank 0, None on the other ranks (collective). Either driver continues from it on
        any number of ranks."""
        totals = self._boundary_states() if self.boundaries else []
        full = self.gather()
        if full is None:
            return None
        return dict(
            time=self.time, step=self.step_count, dt=self.dt, dt_limit=self.dt_limit,
            rng=None,
            particles={f: getattr(full, f) for f in FIELDS},
            extra={k: v for k, v in full.extra.items() if k != X_DECOMPOSITION},
            scheme_stats=copy.deepcopy(self.scheme.stats),
            counters=dict(collisions=self.collisions, rebuilds=self.rebuilds,
                          skin_bound=self._skin_carry),
            params=self.params.to_dict(), scheme=self.scheme.name,
            parallel=dict(ranks=self.size, method=self.method,
                          rebalances=int(self.dec.rebalances)),
            **({"boundaries": {b.name: t for b, t in zip(self.boundaries, totals,
                                                           strict=True)}}
               if self.boundaries else {}),
        )

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` (of either driver, any number of ranks) that every
        rank holds in full (collective): each keeps a share, the next rebuild distributes
        them on a fresh partition; in 'auto' mode the lists of the last build are rebuilt
        at once, as in :meth:`Simulation.load_state_dict`."""
        self._check_state(state)
        self._ghosts_stale = False  # a decomposition makes the ghosts anew
        self._checked_speed = None
        arrays = state["particles"]
        full = Particles(**{f: np.ascontiguousarray(arrays[f]) for f in FIELDS})
        full.extra = {k: np.ascontiguousarray(v) for k, v in state["extra"].items()
                      if k != X_DECOMPOSITION}
        if self._track_build:
            full.extra.setdefault("x_build", full.x.copy())
        self.particles = share_of(full, self.rank, self.size)
        self._owned_idx = np.arange(self.particles.size)
        if isinstance(self.cost, PairLoad):
            self.cost.load = None  # rows of the old list: the first rebuild guesses
        self._busy_steps = []
        self._repartitioned_at = -REPARTITION_COOLDOWN
        self._forced_at = -FORCED_CHECK_STEPS
        self.dec = self._new_decomposition()
        self._distributed = False
        self._restore_clock(state)
        for b in self.boundaries:  # the counts on rank 0 (summed over the ranks later)
            b.load_state_dict(state["boundaries"][b.name])
            if self.rank:
                b.fluid_in = b.fluid_out = b.created = b.deleted = 0
        self._collisions_local = 0
        self.counts = self._kind_counts()
        self._state = None
        if self.params.rebuild == "auto":
            self._rebuild(at_build=True)
