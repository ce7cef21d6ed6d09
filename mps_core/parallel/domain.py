"""The decomposition of one run: the sequence a driver calls at each neighbour-list rebuild,
and the field refreshes between rebuilds. No physics here.

    dec = Decomposition(grid, comm)
    dec.rebuild(particles, sort=True) # ghosts dropped, migrate (+ rebalance), halo, ghosts,
                                      # local rows sorted by bucket: dec.counter, dec.bucket
    ... kernels on the rows dec.owned, reading neighbours among all local rows ...
    dec.exchange_fields(particles, ("x", "v"))   # after the predictor
    dec.exchange_fields(particles, ("p",))       # after the pressure
    dec.exchange_fields(particles, ("x", "v"))   # after the corrector
"""

from __future__ import annotations

import time

import numpy as np

from mps_core.neighbours import BucketGrid, bucket_window, order_keys, sorted_buckets
from mps_core.parallel.comm import get_comm
from mps_core.parallel.halo import HaloExchanger
from mps_core.parallel.migrate import (
    Balance,
    buckets_of,
    migrate,
    particle_weight,
    partition_owner,
    rebalance,
)
from mps_core.parallel.ownermap import OwnerMap
from mps_core.particles import Particles


class Decomposition:
    """Bucket partition, migration, balancing and halo of the particles of one run.

    ``grid`` is the global bucket grid (the same on every rank); ``method`` the partition
    (``"rcb"``, ``"sfc"``, ``"metis"``); ``threshold`` the imbalance ``max/mean - 1`` above
    which a rebuild repartitions. ``cost`` (optional) maps a :class:`Particles` to an
    integer weight per particle.
    """

    def __init__(self, grid: BucketGrid, comm=None, method: str = "rcb",
                 threshold: float = 0.05, cost=None, layers: int = 1) -> None:
        self.grid = grid
        self.comm = get_comm(comm)
        self.method = method
        self.threshold = float(threshold)
        self.cost = cost
        self.layers = int(layers)
        #: the partition (:mod:`~mps_core.parallel.ownermap`): a cut tree for RCB, which
        #: no rank holds as an array over the grid; an owner array for SFC and METIS
        self.owner: OwnerMap | None = None
        self.halo = HaloExchanger(grid.shape, self.comm, self.layers)
        self.balance: Balance | None = None
        self.rebalances = 0
        #: the seed's ``counter`` of the sorted local rows, over the buckets of
        #: :attr:`window`, and each row's bucket in that window (:meth:`resort`)
        self.counter: np.ndarray | None = None
        self.window: BucketGrid = grid
        self.window_bucket = np.zeros(0, dtype=np.int64)
        #: local rows outside the grid at the last sort (they sit in an edge bucket that
        #: does not contain them, so the neighbour scan may not trim its runs)
        self.outside = 0
        #: seconds of the rebuilds: load measure, repartition and migration ("balance"),
        #: halo tables ("tables"), ghost exchange ("ghosts"), local sort ("sort")
        self.timers = dict.fromkeys(("balance", "tables", "ghosts", "sort"), 0.0)

    @property
    def n_owned(self) -> int:
        return self.halo.n_owned

    @property
    def n_ghost(self) -> int:
        return self.halo.n_ghost

    @property
    def bucket(self) -> np.ndarray:
        """Global bucket of every local row (in the current local order)."""
        return self.halo.bucket

    @property
    def owned(self) -> np.ndarray:
        """Boolean mask of the owned local rows."""
        return self.halo.owned

    def _cost(self, particles: Particles) -> np.ndarray | None:
        return None if self.cost is None else self.cost(particles)

    def _scales(self) -> np.ndarray | None:
        """Collective: every rank's measured slowness from the cost model (its
        ``rank_scales`` method, e.g. :meth:`~mps_core.parallel.driver.PairLoad.rank_scales`),
        or None."""
        scales = getattr(self.cost, "rank_scales", None)
        return None if scales is None else scales()

    def _secondary(self, particles: Particles) -> np.ndarray | None:
        """The cost model's second constraint per particle (its ``secondary`` method, e.g.
        :meth:`~mps_core.parallel.driver.PairLoad.secondary`), or None."""
        second = getattr(self.cost, "secondary", None)
        return None if second is None else second(particles)

    def rebuild(self, particles: Particles, sort: bool = False) -> Particles:
        """Collective: drop the ghosts, send every particle to the owner of its bucket
        (repartitioning first on the first call or above the threshold), rebuild the halo
        tables if anything changed, and append fresh ghosts. Changes ``particles`` in
        place and returns it: owned rows sorted by (bucket, gid), then the ghosts; with
        ``sort`` every row sorted as :meth:`resort` sorts them (ghosts interleaved) and
        ``counter`` set."""
        # without ghosts (after drop_ghosts) the rows may have changed in order and number
        clock = time.perf_counter
        t0 = clock()
        if self.halo.has_ghosts:
            self.halo.drop_ghosts(particles)
        bucket = buckets_of(particles.x, self.grid)
        if self.owner is None:
            second = self._secondary(particles)
            self.owner = partition_owner(
                bucket, self.grid.shape, self.method,
                particle_weight(particles, self._cost(particles)), self.comm,
                None if second is None else particle_weight(particles, second))
            bucket = migrate(particles, bucket, self.owner, self.comm)
        else:
            bucket, self.balance = rebalance(particles, bucket, self.owner, self.grid.shape,
                                             self.threshold, self.method,
                                             self._cost(particles), self.comm,
                                             secondary=self._secondary(particles),
                                             scales=self._scales())
            self.rebalances += int(self.balance.repartitioned)
            self.owner = self.balance.owner
        t1 = clock()
        self.halo.update(self.owner, bucket)
        t2 = clock()
        self.halo.exchange(particles)
        t3 = clock()
        self.counter = self._sort_rows(particles) if sort else None
        t4 = clock()
        for name, dt in zip(self.timers, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            self.timers[name] += dt
        return particles

    def margin(self, radius: float) -> float:
        """How far (m) any particle may move after :meth:`rebuild` while the ghosts still
        hold every particle within ``radius`` of an owned one: the halo reaches
        ``layers`` bucket sides beyond a rank's buckets, and an owned particle and its
        neighbour may move towards each other, so (layers side - radius) / 2 (zero for
        one layer of buckets of side ``radius``)."""
        return max(0.0, 0.5 * (self.layers * float(self.grid.side) - float(radius)))

    def resort(self, particles: Particles) -> Particles:
        """Between rebuilds (no particle has moved :meth:`margin` since the last): the
        local rows sorted at the current positions, ``counter`` and :attr:`bucket` for
        them; owners, ghost set and tables unchanged (no communication). Changes
        ``particles`` in place and returns it. The order is the serial one of
        :func:`mps_core.neighbours.bucket_order`: by bucket, then x slab, then gid, so
        the lists of the trimmed scan come out in one order on any number of ranks."""
        t0 = time.perf_counter()
        self.counter = self._sort_rows(particles)
        self.timers["sort"] += time.perf_counter() - t0
        return particles

    def _sort_rows(self, particles: Particles) -> np.ndarray:
        """Sort every local row by (bucket, :func:`~mps_core.neighbours.order_keys`) where
        it is now; sets :attr:`outside`, :attr:`window` (the smallest window of the grid
        that holds the local rows: a sort, a list build and a wall scan then pass over
        this rank's buckets, not the whole grid's, whose count grows with the rank count
        at a fixed load per rank) and :attr:`window_bucket`; returns the seed's
        ``counter`` over the window."""
        self.window, bucket, ids, self.outside = bucket_window(self.grid, particles.x)
        key = order_keys(particles.x, particles.gid, self.grid)  # the whole grid's slabs
        counter = self.halo.resort(particles, bucket, key, window=(ids, self.window.count))
        sorted_buckets(counter, ids)  # the rows' window ids in their new order
        self.window_bucket = ids
        return counter

    def select_rows(self, mask: np.ndarray) -> None:
        """The local rows that refreshes with ``subset=True`` send and receive (collective:
        :meth:`HaloExchanger.select_rows`), until the next rebuild."""
        self.halo.select_rows(mask)

    def request_rows(self, needed: np.ndarray, timers: dict | None = None):
        """:meth:`HaloExchanger.request_rows` (collective): a one-float refresh of the
        ghost rows ``needed``, e.g. those a solver's matrix rows read."""
        values = self.halo.request_rows(needed)
        values.timers = timers
        return values

    def exchange_fields(self, particles: Particles, names, subset: bool = False) -> None:
        """Refresh the ghost rows of the named arrays (collective); ``subset``: only the
        rows of :meth:`select_rows`."""
        self.halo.exchange_fields(particles, names, subset)

    def drop_ghosts(self, particles: Particles) -> Particles:
        """Keep only the owned rows (in place), e.g. before writing a snapshot or before
        adding or removing particles (inflow, outflow), which the next rebuild takes."""
        return self.halo.drop_ghosts(particles)

