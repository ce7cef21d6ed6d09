"""The open boundary: a buffer strip of particles outside an edge of the domain, driven by
an imposed water level and velocity (Shakibaeinia & Jin 2010 for the MPS inflow; the
inlet/outlet zones of Tafuni et al. 2018 for the life cycle).

In the edge's coordinate ξ = side (X - edge) (ξ >= 0 in the domain), the buffer holds the
particles of kind BUFFER in -D <= ξ < 0, D = K l0 with K >= ceil(list radius / l0) layers,
so that every fluid particle near the edge sees a full neighbourhood. At every step each
buffer particle of row j (its lattice row along the edge) gets the imposed state of that
row at t:

    u = u_n(t, s_j) ξ̂ + u_s(t, s_j) ŝ + w ẑ,   w = (z - b_j) / (η_j - b_j) dη_j/dt
    P = ρ g (η_j - z), clipped at 0                         (hydrostatic)
    ξ <- ξ + dt u_n                                          (z and s stay on the lattice)

Its life cycle, applied before each list rebuild (the driver defers it to the rebuilds, at
most a skin's displacement later than the crossing, since creations and deletions
re-sort the arrays):

- a buffer particle that crossed the edge (ξ >= 0) becomes FLUID, and a new buffer
  particle is created D behind it (same s and z, still on the lattice);
- a fluid particle inside the strip (ξ < 0: the flow leaves the domain) becomes a buffer
  particle; buffer particles beyond the outer side (ξ < -D) are deleted;
- the top follows η: buffer particles at z >= η_j are deleted, and every empty lattice
  cell of the strip with b_j < z < η_j gets a particle (above the one below it where
  there is one, so the strip stays on its moving lattice).

The volume that crosses the edge is counted both ways: as particles (fluid made minus
fluid taken, times l0^d) and as the imposed flux ∫∫ (η - b)⁺ u_n ds dt (trapezoid rule
in time, l0 per row in 3D, per metre of width in 2D); ``run.json`` reports both (the
mass balance of ``docs/verification_mps.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mps_core.boundaries.forcing import EdgeForcing, EdgeState
from mps_core.lifecycle import append_particles, lattice_gids, remove_particles
from mps_core.particles import BUFFER, FLUID, Particles


@dataclass
class LifePlan:
    """One strip's life cycle at one rebuild, over the local rows: masks of the fluid
    particles that become buffer particles, of the buffer particles that become fluid and
    of those deleted; the new particles' positions, gids and the row of the crosser each
    was made for (-1: a filled cell)."""

    to_buffer: np.ndarray
    to_fluid: np.ndarray
    gone: np.ndarray
    new_x: np.ndarray
    new_gid: np.ndarray
    new_parent_row: np.ndarray

    @property
    def changes(self) -> bool:
        return bool(self.to_buffer.any() or self.to_fluid.any() or self.gone.any()
                    or self.new_x.shape[0])


def carry_out(particles: Particles, strips, plans, creates, t: float, g: float,
              rho: float, rows: np.ndarray | None = None) -> bool:
    """Carry out the strips' life-cycle ``plans`` (one :class:`LifePlan` each, over the
    same local rows) on ``rows`` of those rows (None: all; a distributed run passes its
    owned rows, its ghosts dropped first, so that ``particles`` holds exactly them, in
    their order): the conversions, then every deletion at once, then the new particles
    where ``creates``. Each strip counts its share; returns whether anything changed."""
    sel = (lambda m: m) if rows is None else (lambda m: m[rows])
    gone = np.zeros(particles.size, dtype=bool)
    changed = False
    for strip, plan in zip(strips, plans, strict=True):
        to_buffer, to_fluid, strip_gone = (sel(plan.to_buffer), sel(plan.to_fluid),
                                           sel(plan.gone))
        n_out, n_in = int(np.count_nonzero(to_buffer)), int(np.count_nonzero(to_fluid))
        particles.kind[to_buffer] = BUFFER
        particles.kind[to_fluid] = FLUID
        strip.fluid_out += n_out
        strip.fluid_in += n_in
        strip.deleted += int(np.count_nonzero(strip_gone))
        gone |= strip_gone
        changed |= bool(n_out or n_in)
    changed |= remove_particles(particles, gone) > 0
    for strip, plan, create in zip(strips, plans, creates, strict=True):
        new_x, new_gid = plan.new_x[create], plan.new_gid[create]
        if new_x.shape[0]:
            first = particles.size
            append_particles(particles, new_x, np.zeros_like(new_x), BUFFER, new_gid)
            strip._impose(particles, np.arange(first, particles.size),
                          strip.forcing.sample(t), g=g, rho=rho)
            strip.created += new_x.shape[0]
            changed = True
    return changed


#: smallest distance (in l0) between a new buffer particle and the strip's others
MIN_GAP = 0.8


def _spaced(candidates: np.ndarray, existing: np.ndarray, gap: float) -> np.ndarray:
    """Mask of the candidates kept: none closer than ``gap`` to an existing point or to a
    candidate kept before it (in their order)."""
    from scipy.spatial import cKDTree

    keep = np.ones(candidates.shape[0], dtype=bool)
    if existing.shape[0]:
        d, _ = cKDTree(existing).query(candidates, k=1)
        keep &= d >= gap
    idx = np.flatnonzero(keep)
    if idx.size > 1:
        pairs = cKDTree(candidates[idx]).query_pairs(gap, output_type="ndarray")
        if pairs.size:
            drop = np.zeros(idx.size, dtype=bool)
            for a, b in pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]:
                if not drop[a]:
                    drop[b] = True
            keep[idx[drop]] = False
    return keep


class OpenBoundary:
    """A buffer strip on the edge ``X = edge`` (the first axis) of a 2D or 3D domain.

    ``side`` +1: the domain is at X > edge (a seaward inflow edge); -1: at X < edge (a
    landward outflow edge). ``forcing`` gives η, u_n (into the domain), u_s, dη/dt and the
    bed per row. 3D: the rows are the lattice lines s = s_lo + (j + 1/2) l0 inside
    ``s_range``; 2D: one row at ``s_slice`` (the slice's place along the edge, for the
    forcing). ``z_origin``: the lattice's origin on the vertical axis.
    """

    def __init__(self, forcing: EdgeForcing, *, l0: float, dim: int, list_radius: float,
                 edge: float = 0.0, side: int = 1, layers: int | None = None,
                 s_range: tuple[float, float] | None = None, s_slice: float = 0.0,
                 z_origin: float = 0.0, z_top: float | None = None,
                 name: str = "inflow") -> None:
        if dim not in (2, 3):
            raise ValueError("dim must be 2 or 3")
        if side not in (1, -1):
            raise ValueError("side must be +1 or -1")
        need = math.ceil(list_radius / l0 - 1e-9)
        if layers is not None and layers < need:
            raise ValueError(f"open boundary {name!r}: {layers} layers is thinner than the "
                             f"list radius ({need} layers of l0)")
        self.name = name
        self.forcing = forcing
        self.l0 = float(l0)
        self.dim = dim
        self.edge = float(edge)
        self.side = side
        self.layers = need if layers is None else int(layers)
        self.depth = self.layers * self.l0
        self.z_origin = float(z_origin)
        if dim == 3:
            if s_range is None:
                raise ValueError("a 3D open boundary needs s_range (its extent along the edge)")
            s0, s1 = float(s_range[0]), float(s_range[1])
            nrow = int(round((s1 - s0) / l0))
            if nrow < 1 or abs(nrow * l0 - (s1 - s0)) > 1e-6 * l0:
                raise ValueError(f"open boundary {name!r}: s_range {s_range} is not a "
                                 f"whole number of l0 = {l0:g}")
            self.s_lo = s0
            self.s_rows = s0 + (np.arange(nrow) + 0.5) * l0
        else:
            self.s_lo = float(s_slice) - 0.5 * l0
            self.s_rows = np.array([float(s_slice)])
        forcing.bind(self.s_rows)
        self.z_top = z_top  # highest level the strip may hold (None: from the first state)
        self.m_lo = 0
        self.levels = 0
        # the run's bookkeeping (in the state_dict)
        self.fluid_in = 0
        self.fluid_out = 0
        self.created = 0
        self.deleted = 0
        self.flux_volume = 0.0
        # set by the driver (attach)
        self.gid_base = 0
        self.cell_offset = 0
        self.n_cells_total = 0
        self._rows_idx = np.zeros(0, np.int64)  # this strip's buffer rows in the arrays
        self._moved_idx = self._rows_idx  # those this rank moves (its own)
        self.plan_levels(forcing.time_range())

    # geometry ----------------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        """Lattice cells of the strip (rows x layers x levels): the gid cells."""
        return self.s_rows.size * self.layers * self.levels

    def xi(self, x: np.ndarray) -> np.ndarray:
        """ξ = side (X - edge): distance into the domain from the edge."""
        return self.side * (x[:, 0] - self.edge)

    def row_of(self, x: np.ndarray) -> np.ndarray:
        """The row j of points x (3D: the lattice line along the edge; 2D: 0)."""
        if self.dim == 2:
            return np.zeros(x.shape[0], np.int64)
        j = np.floor((x[:, 1] - self.s_lo) / self.l0).astype(np.int64)
        return np.clip(j, 0, self.s_rows.size - 1)

    def level_of(self, z: np.ndarray) -> np.ndarray:
        """Global lattice level m of heights z (z_m = z_origin + (m + 1/2) l0)."""
        return np.floor((z - self.z_origin) / self.l0).astype(np.int64)

    def level_z(self, m: np.ndarray) -> np.ndarray:
        return self.z_origin + (np.asarray(m) + 0.5) * self.l0

    def _cells(self, j, q, m) -> np.ndarray:
        mr = np.clip(m - self.m_lo, 0, self.levels - 1)
        return (j * self.layers + q) * self.levels + mr

    def _layer_of(self, xi: np.ndarray) -> np.ndarray:
        q = np.floor(-xi / self.l0).astype(np.int64)
        return np.clip(q, 0, self.layers - 1)

    # set-up ------------------------------------------------------------------------------
    def plan_levels(self, t_range: tuple[float, float], samples: int = 64) -> None:
        """The strip's levels: from the lowest bed to the highest η over ``t_range`` (or
        ``z_top``), for the cell numbering of the gids."""
        t0, t1 = t_range
        times = [t0] if not math.isfinite(t1) or t1 <= t0 else np.linspace(t0, t1, samples)
        eta_max, bed_min = -np.inf, np.inf
        for t in times:
            st = self.forcing.sample(float(t))
            eta_max = max(eta_max, float(np.max(st.eta)))
            bed_min = min(bed_min, float(np.min(st.bed)))
        top = eta_max if self.z_top is None else max(eta_max, float(self.z_top))
        self.m_lo = int(self.level_of(np.array([bed_min]))[0])
        m_hi = int(self.level_of(np.array([top]))[0]) + 2
        self.levels = max(1, m_hi - self.m_lo + 1)

    def initial_particles(self, t: float, g: float, rho: float) -> Particles:
        """The strip filled on its lattice from the bed up to η(t): BUFFER particles with
        the imposed velocity and pressure (gids from 0: the case's concatenation renumbers
        them)."""
        st = self.forcing.sample(t)
        pts = []
        for j, s in enumerate(self.s_rows):
            m = np.arange(self.m_lo, self.m_lo + self.levels)
            z = self.level_z(m)
            z = z[(z > st.bed[j]) & (z < st.eta[j])]
            if z.size == 0:
                continue
            xi = -(np.arange(self.layers) + 0.5) * self.l0
            X = self.edge + self.side * xi
            XX, ZZ = np.meshgrid(X, z, indexing="ij")
            if self.dim == 2:
                pts.append(np.column_stack([XX.ravel(), ZZ.ravel()]))
            else:
                pts.append(np.column_stack([XX.ravel(), np.full(XX.size, s), ZZ.ravel()]))
        x = np.concatenate(pts) if pts else np.zeros((0, self.dim))
        out = Particles.from_positions(x, BUFFER)
        self._impose(out, np.arange(out.size), st, g=g, rho=rho)
        return out

    def attach(self, gid_base: int, cell_offset: int, n_cells_total: int) -> None:
        """Numbering of the gids this strip creates (set by the driver)."""
        self.gid_base = int(gid_base)
        self.cell_offset = int(cell_offset)
        self.n_cells_total = int(n_cells_total)

    # every step ----------------------------------------------------------------------------
    def after_rebuild(self, particles: Particles, owned: np.ndarray | None = None) -> None:
        """Find this strip's buffer rows in the (re-sorted) arrays: all of them (their
        pressure: a distributed run's ghosts too) and the ``owned`` ones (their motion;
        None: every row)."""
        buf = particles.kind == BUFFER
        mask = buf & self._zone(particles.x) if buf.any() else buf
        self._rows_idx = np.flatnonzero(mask)
        self._moved_idx = self._rows_idx if owned is None else np.flatnonzero(mask & owned)

    def _impose(self, particles: Particles, rows: np.ndarray, st: EdgeState,
                g: float = 0.0, rho: float = 0.0, set_pressure: bool = True) -> None:
        """The imposed velocity (and, with ``set_pressure``, ρ g (η - z)⁺) on ``rows``."""
        if rows.size == 0:
            return
        x = particles.x[rows]
        j = self.row_of(x)
        z = x[:, -1]
        depth = st.eta[j] - st.bed[j]
        frac = np.where(depth > 0.0, (z - st.bed[j]) / np.where(depth > 0.0, depth, 1.0), 0.0)
        v = np.zeros((rows.size, self.dim))
        v[:, 0] = self.side * st.un[j]
        if self.dim == 3:
            v[:, 1] = st.us[j]
        v[:, -1] = frac * st.deta_dt[j]
        particles.v[rows] = v
        if set_pressure:
            particles.p[rows] = np.maximum(rho * g * (st.eta[j] - z), 0.0)

    def pressure(self, t: float, particles: Particles, g: float, rho: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(rows, P) of this strip's buffer particles at time t: ρ g (η - z), clipped."""
        rows = self._rows_idx
        st = self.forcing.sample(t)
        if rows.size == 0:
            return rows, np.zeros(0)
        j = self.row_of(particles.x[rows])
        return rows, np.maximum(rho * g * (st.eta[j] - particles.x[rows, -1]), 0.0)

    def _edge_flux(self, st: EdgeState) -> float:
        """Volume rate through the edge, Σ_j (η_j - b_j)⁺ u_n,j w_j (w_j = l0 in 3D, 1 in
        2D: m² s⁻¹ per metre of width)."""
        width = self.l0 if self.dim == 3 else 1.0
        return float(np.sum(np.maximum(st.eta - st.bed, 0.0) * st.un) * width)

    def advance(self, particles: Particles, t: float, dt: float) -> float:
        """Move the strip's particles by dt u_n (u_n at t + dt/2) and give them the
        velocity at t + dt; add the step's flux through the edge (trapezoid) to
        :attr:`flux_volume`. Returns the largest distance moved."""
        st0 = self.forcing.sample(t)
        st1 = self.forcing.sample(t + dt)
        self.flux_volume += 0.5 * dt * (self._edge_flux(st0) + self._edge_flux(st1))
        rows = self._moved_idx
        if rows.size == 0:
            return 0.0
        j = self.row_of(particles.x[rows])
        step = dt * 0.5 * (st0.un[j] + st1.un[j])
        particles.x[rows, 0] += self.side * step
        self._impose(particles, rows, st1, set_pressure=False)
        return float(np.max(np.abs(step)))

    # life cycle (before a rebuild) -------------------------------------------------------
    def plan(self, particles: Particles, step: int, t: float) -> LifePlan:
        """The life cycle at time t over every local row (in a distributed run, the owned
        and the ghost rows, so that each rank sees what a serial run sees within its
        halo): the conversions, the deletions and the particles to create, each new one
        with the row of the crosser it was made for (-1: a filled cell)."""
        st = self.forcing.sample(t)
        x = particles.x
        xi = self.xi(x)
        kind = particles.kind.copy()
        # fluid that entered the strip leaves the domain: it becomes a buffer particle
        to_buffer = (kind == FLUID) & (xi < 0.0)
        kind[to_buffer] = BUFFER
        mine = (kind == BUFFER) & self._zone(x, xi)
        # buffer particles that crossed the edge become fluid; new ones D behind them
        to_fluid = mine & (xi >= 0.0)
        kind[to_fluid] = FLUID
        mine &= ~to_fluid
        crossers = np.flatnonzero(to_fluid)
        spawn_x = x[crossers].copy()
        spawn_x[:, 0] -= self.side * self.depth
        js = self.row_of(spawn_x)
        ok = (spawn_x[:, -1] < st.eta[js]) & (spawn_x[:, -1] > st.bed[js])
        crossers, spawn_x = crossers[ok], spawn_x[ok]
        # deletions: beyond the outer side, above the surface
        gone = mine & ((xi < -self.depth) | (x[:, -1] >= st.eta[self.row_of(x)]))
        keep = mine & ~gone
        # what a new particle must keep clear of: the strip's particles and the fluid
        # next to the edge
        near = x[(keep | ((kind == FLUID) & (xi < self.depth)))]
        if spawn_x.shape[0]:
            ok = _spaced(spawn_x, near, MIN_GAP * self.l0)
            crossers, spawn_x = crossers[ok], spawn_x[ok]
        fill_x, fill_parent = self._fill(x[keep], particles.gid[keep], spawn_x, st, near)
        new_x = np.concatenate([spawn_x, fill_x])
        parents = np.concatenate([particles.gid[crossers], fill_parent])
        new_gid = np.zeros(0, np.int64)
        if new_x.shape[0]:
            cells = self.cell_offset + self._cells(self.row_of(new_x),
                                                   self._layer_of(self.xi(new_x)),
                                                   self.level_of(new_x[:, -1]))
            new_gid = lattice_gids(self.gid_base, step, self.n_cells_total, cells, parents)
        return LifePlan(to_buffer, to_fluid, gone, new_x, new_gid,
                        np.concatenate([crossers, np.full(fill_x.shape[0], -1, np.int64)]))

    def _zone(self, x: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        """Points that belong to this strip: outside the edge, or less than D inside it
        (a buffer particle that crossed stays the strip's until it becomes fluid)."""
        return (self.xi(x) if xi is None else xi) < self.depth

    def _fill(self, x_buf: np.ndarray, gid_buf: np.ndarray, spawned: np.ndarray,
              st: EdgeState, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (and parent gids, -1: none) of new particles for the strip's columns
        (row j, layer q) that end below η: the levels above a column's top particle, on
        its vertical (so the strip stays on its moving lattice); an empty column from its
        cell centres. A candidate closer than :data:`MIN_GAP` l0 to a particle of the strip
        or to an accepted candidate is dropped."""
        none = (np.zeros((0, self.dim)), np.zeros(0, np.int64))
        xs = np.concatenate([x_buf, spawned])
        gids = np.concatenate([gid_buf, np.full(spawned.shape[0], -1, np.int64)])
        inside = self.xi(xs) >= -self.depth
        xs, gids = xs[inside], gids[inside]
        nl, nrow = self.layers, self.s_rows.size
        m_bed = self.level_of(st.bed + 0.5 * self.l0)  # the first level above the bed
        m_top = np.ceil((st.eta - self.z_origin) / self.l0 - 0.5).astype(np.int64) - 1
        col = np.zeros(0, np.int64)
        if xs.shape[0]:
            col = self.row_of(xs) * nl + self._layer_of(self.xi(xs))
        top = np.full(nrow * nl, -1, np.int64)  # index of each column's top particle
        if xs.shape[0]:
            m = self.level_of(xs[:, -1])
            order = np.lexsort((m, col))
            last = np.r_[col[order][1:] != col[order][:-1], True]
            top[col[order][last]] = order[last]
        cj = np.repeat(np.arange(nrow), nl)
        cq = np.tile(np.arange(nl), nrow)
        has = top >= 0
        start = np.where(has, self.level_of(xs[np.maximum(top, 0), -1]) + 1
                         if xs.shape[0] else m_bed[cj], m_bed[cj])
        start = np.maximum(start, m_bed[cj])
        count = np.maximum(m_top[cj] - start + 1, 0)
        if count.sum() == 0:
            return none
        c = np.repeat(np.arange(cj.size), count)
        lev = start[c] + (np.arange(c.size) - np.repeat(np.cumsum(count) - count, count))
        xi_new = -(cq[c] + 0.5) * self.l0
        parent = np.full(c.size, -1, np.int64)
        above = has[c]
        if above.any():
            src = top[c[above]]
            xi_new[above] = self.xi(xs[src])
            parent[above] = gids[src]
        out = np.zeros((c.size, self.dim))
        out[:, 0] = self.edge + self.side * xi_new
        if self.dim == 3:
            out[:, 1] = self.s_rows[cj[c]]
        out[:, -1] = self.level_z(lev)
        keep = _spaced(out, np.concatenate([near, spawned]), MIN_GAP * self.l0)
        return out[keep], parent[keep]

    # bookkeeping ---------------------------------------------------------------------------
    def summary(self, l0_volume: float, state: dict | None = None) -> dict:
        """Counts and the volume balance through this edge (m³, or m² per metre in 2D),
        from ``state`` (:meth:`state_dict`; a distributed run passes the counts summed over
        its ranks) or this strip's own."""
        st = self.state_dict() if state is None else state
        flux = st["flux_volume"]
        particle_volume = (st["fluid_in"] - st["fluid_out"]) * l0_volume
        return dict(name=self.name, side=self.side, layers=self.layers,
                    fluid_in=st["fluid_in"], fluid_out=st["fluid_out"],
                    buffer_created=st["created"], buffer_deleted=st["deleted"],
                    particle_volume=particle_volume, flux_volume=flux,
                    relative_difference=((particle_volume - flux) / abs(flux)
                                         if flux else None))

    def state_dict(self) -> dict:
        return dict(fluid_in=self.fluid_in, fluid_out=self.fluid_out, created=self.created,
                    deleted=self.deleted, flux_volume=self.flux_volume,
                    m_lo=self.m_lo, levels=self.levels, gid_base=self.gid_base,
                    cell_offset=self.cell_offset, n_cells_total=self.n_cells_total)

    def load_state_dict(self, state: dict) -> None:
        self.fluid_in = int(state["fluid_in"])
        self.fluid_out = int(state["fluid_out"])
        self.created = int(state["created"])
        self.deleted = int(state["deleted"])
        self.flux_volume = float(state["flux_volume"])
        self.m_lo = int(state["m_lo"])
        self.levels = int(state["levels"])
        self.attach(state["gid_base"], state["cell_offset"], state["n_cells_total"])
