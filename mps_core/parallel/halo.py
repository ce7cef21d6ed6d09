"""Halo of a rank: the particles of the buckets, owned by other ranks, that lie in the 3^d
stencil of one of its own buckets. Bucket side >= search radius, so one bucket layer holds
every neighbour of an owned particle.

Tables come from buckets, not particles. :class:`HaloPlan` is pure: from the grid shape,
the owner map (:mod:`~mps_core.parallel.ownermap`) and the occupancy of this rank's
buckets it lists the buckets each other rank needs (its buckets that touch one of theirs)
and the buckets this rank receives (the same relation seen from the other side, so no
bucket lists are exchanged), plus the owned particle rows to send.
:class:`HaloExchanger` adds what needs communication (the particle count of each
received bucket, one ``Alltoallv``) and does the exchanges:

- :meth:`HaloExchanger.exchange`: every field and extra of the halo particles, appended
  after the owned ones (ghost kind and gid kept). Local layout:
  ``[owned, sorted by (bucket, gid) | ghosts, by source rank, then bucket, then gid]``;
  each bucket's rows are contiguous, and owned and ghost buckets never overlap.
  :meth:`HaloExchanger.sort_local` interleaves the ghosts by bucket instead (one ascending
  bucket array and the seed's ``counter``, as the bucket-sorted neighbour scan needs);
  inside every bucket the order is then the gid order, as in a serial run sorted by
  (bucket, gid), so neighbour lists come out in the same order on any number of ranks.
- :meth:`HaloExchanger.exchange_fields`: only the named arrays, in place, for the same
  ghost set (``p`` after the pressure, ``x`` and ``v`` after predictor and corrector).

The plan is rebuilt by :meth:`HaloExchanger.update` only when the owner map or the
particle count of a bucket changed on some rank (a comparison over the rank's buckets
and one one-integer reduction otherwise).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from mps_core.jit import SERIAL
from mps_core.parallel.buffers import (
    Layout,
    agree_layout,
    all_names,
    alltoall_counts,
    alltoallv_rows,
    empty_like_layout,
    float_columns,
    get_array,
    layout_of,
    pack,
    row_bytes,
    scatter_rows,
    set_array,
    unpack,
)
from mps_core.parallel.comm import SerialComm, any_rank, get_comm
from mps_core.parallel.migrate import bucket_gid_sort
from mps_core.parallel.ownermap import DenseOwner, OwnerMap, as_owner_map
from mps_core.parallel.partition import stencil_offsets
from mps_core.particles import FIELDS, Particles, gather_rows, mark_owned, take_rows


def _group(keys: np.ndarray, nb: int, nranks: int) -> tuple[np.ndarray, np.ndarray]:
    """Decode sorted unique keys ``rank * nb + bucket``: (buckets, buckets per rank)."""
    keys = np.unique(keys)
    ranks = keys // nb
    return keys % nb, np.bincount(ranks, minlength=nranks).astype(np.int64)


def _ranges(start: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(start[i], start[i] + length[i])``."""
    total = int(length.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.repeat(start - np.concatenate(([0], np.cumsum(length)[:-1])), length)
    return first + np.arange(total, dtype=np.int64)


def _send_rows(counts: np.ndarray, send_pos: np.ndarray,
               send_bucket_counts: np.ndarray, nranks: int) -> tuple[np.ndarray, np.ndarray]:
    """The owned rows to send (grouped by destination) and their number per rank, for
    owned rows sorted by bucket with ``counts`` particles in each owned bucket and the
    buckets to send at ``send_pos`` among the owned ones."""
    first = np.zeros(counts.size, dtype=np.int64)  # row of the first particle of each bucket
    np.cumsum(counts[:-1], out=first[1:])
    send_index = _ranges(first[send_pos], counts[send_pos])
    dest = np.repeat(np.arange(nranks), send_bucket_counts)
    send_counts = np.bincount(dest, weights=counts[send_pos],
                              minlength=nranks).astype(np.int64)
    return send_index, send_counts


def _local_counts(counts, mine: np.ndarray, nbuckets: int) -> np.ndarray:
    """Particles per owned bucket, from counts over the grid or over the owned buckets."""
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    if counts.size == nbuckets:
        return counts[mine]
    if counts.size == mine.size:
        return counts
    raise ValueError(f"{counts.size} bucket counts for {mine.size} owned buckets of "
                     f"{nbuckets}")


@njit(**SERIAL)
def _near_foreign(shape, lo, ext, mask, reach):
    """Flags over the box ``[lo, lo + ext)`` (x fastest) of the buckets with a bucket of
    another rank within ``reach[a]`` buckets along every axis a (the stencil's cube): the
    buckets in the grid that ``mask`` does not mark (outside the box: none is marked),
    spread by a running maximum along x, then y, then z over the box grown by ``reach``."""
    r0, r1, r2 = reach[0], reach[1], reach[2]
    e0, e1, e2 = ext[0] + 2 * r0, ext[1] + 2 * r1, ext[2] + 2 * r2
    grown = np.zeros(e0 * e1 * e2, dtype=np.uint8)
    for k in range(e2):
        cz = lo[2] - r2 + k
        for j in range(e1):
            cy = lo[1] - r1 + j
            for i in range(e0):
                cx = lo[0] - r0 + i
                if cx < 0 or cx >= shape[0] or cy < 0 or cy >= shape[1] or cz < 0 \
                        or cz >= shape[2]:
                    continue
                dx, dy, dz = i - r0, j - r1, k - r2
                inside = (0 <= dx < ext[0] and 0 <= dy < ext[1] and 0 <= dz < ext[2])
                if not inside or not mask[(dz * ext[1] + dy) * ext[0] + dx]:
                    grown[(k * e1 + j) * e0 + i] = 1
    spread = np.empty_like(grown)
    for axis in range(3):
        r = reach[axis]
        if r == 0:
            continue
        n_along = e0 if axis == 0 else (e1 if axis == 1 else e2)
        step = 1 if axis == 0 else (e0 if axis == 1 else e0 * e1)
        for q in range(grown.size):
            at = (q // step) % n_along
            hit = 0
            for t in range(max(0, at - r), min(n_along, at + r + 1)):
                if grown[q + (t - at) * step]:
                    hit = 1
                    break
            spread[q] = hit
        grown, spread = spread, grown
    near = np.zeros(ext[0] * ext[1] * ext[2], dtype=np.uint8)
    for dz in range(ext[2]):
        for dy in range(ext[1]):
            for dx in range(ext[0]):
                near[(dz * ext[1] + dy) * ext[0] + dx] = \
                    grown[((dz + r2) * e1 + dy + r1) * e0 + dx + r0]
    return near


@njit(**SERIAL)
def _foreign_pairs(mine: np.ndarray, shape: np.ndarray, offsets: np.ndarray,
                   lo: np.ndarray, ext: np.ndarray, mask: np.ndarray,
                   near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owned bucket, neighbour) for every neighbour, at ``offsets`` in the grid of
    ``shape``, of the buckets ``mine`` that the flags ``mask`` over the box
    ``[lo, lo + ext)`` (x fastest) do not mark as this rank's: the buckets another rank
    owns, where the halo runs. Only the buckets that :func:`_near_foreign` flags in
    ``near`` are scanned. One pass counts, one fills."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    own = np.empty(0, dtype=np.int64)
    nbr = np.empty(0, dtype=np.int64)
    total = 0
    for fill in range(2):
        if fill == 1:
            own = np.empty(total, dtype=np.int64)
            nbr = np.empty(total, dtype=np.int64)
        k = 0
        for i in range(mine.size):
            b = mine[i]
            bx, by, bz = b % nx, (b // nx) % ny, b // (nx * ny)
            if not near[((bz - lo[2]) * ext[1] + by - lo[1]) * ext[0] + bx - lo[0]]:
                continue
            for o in range(offsets.shape[0]):
                cx, cy, cz = bx + offsets[o, 0], by + offsets[o, 1], bz + offsets[o, 2]
                if cx < 0 or cx >= nx or cy < 0 or cy >= ny or cz < 0 or cz >= nz:
                    continue
                dx, dy, dz = cx - lo[0], cy - lo[1], cz - lo[2]
                if (0 <= dx < ext[0] and 0 <= dy < ext[1] and 0 <= dz < ext[2]
                        and mask[(dz * ext[1] + dy) * ext[0] + dx]):
                    continue
                if fill == 1:
                    own[k] = b
                    nbr[k] = cx + nx * (cy + ny * cz)
                k += 1
        total = k
    return own, nbr


@dataclass
class HaloPlan:
    """Bucket tables of one rank's halo (pure; see the module docstring).

    ``owner`` is an owner map (:mod:`~mps_core.parallel.ownermap`), ``mine`` the rank's
    buckets (ascending) and ``counts`` the particles in each of them. ``send_buckets`` are
    grouped by destination rank (``send_bucket_counts[r]`` of them for rank r,
    ascending), ``ghost_buckets`` by source rank; ``send_index`` are the owned rows to
    send, grouped by destination, ``send_counts[r]`` of them for rank r.
    """

    shape: np.ndarray
    owner: OwnerMap
    rank: int
    nranks: int
    mine: np.ndarray
    counts: np.ndarray
    send_buckets: np.ndarray
    send_bucket_counts: np.ndarray
    ghost_buckets: np.ndarray
    ghost_bucket_counts: np.ndarray
    send_index: np.ndarray
    send_counts: np.ndarray
    send_pos: np.ndarray
    layers: int = 1

    @classmethod
    def build(cls, shape, owner, rank: int, nranks: int,
              counts: np.ndarray, layers: int = 1) -> HaloPlan:
        """Tables from the grid ``shape``, the owner map (or array ``owner[nbuckets]``)
        and the particle count of the buckets owned by ``rank`` (``counts`` over the grid,
        other entries ignored, or over the rank's buckets). ``layers``: the halo's depth
        in buckets (1: the buckets that touch one of this rank's; 2 adds the next layer,
        see :class:`~mps_core.parallel.domain.Decomposition`). Only the buckets next to
        this rank's need the owner map: the work and memory follow the rank's buckets,
        not the grid."""
        shape = np.asarray(shape, dtype=np.int64)
        owner = as_owner_map(owner)
        nb = int(np.prod(shape))
        if owner.nbuckets != nb:
            raise ValueError(f"owner has {owner.nbuckets} entries for {nb} buckets")
        if isinstance(owner, DenseOwner) and owner.owner.size and (
                owner.owner.min() < 0 or owner.owner.max() >= nranks):
            raise ValueError(f"owner ranks must lie in [0, {nranks})")
        mine = owner.owned_buckets(rank)
        counts = _local_counts(counts, mine, nb)
        mask, lo, ext = owner.local_mask(int(rank), shape)
        offsets = np.asarray(stencil_offsets(shape, layers), dtype=np.int64).reshape(-1, 3)
        reach = np.where(shape > 1, int(layers), 0).astype(np.int64)
        near = _near_foreign(shape, lo, ext, mask, reach)
        own, nbr = _foreign_pairs(mine, shape, offsets, lo, ext, mask, near)
        other = owner.owner_of(nbr).astype(np.int64)
        send_buckets, send_bucket_counts = _group(other * nb + own, nb, nranks)
        ghost_buckets, ghost_bucket_counts = _group(other * nb + nbr, nb, nranks)
        send_pos = np.searchsorted(mine, send_buckets)
        send_index, send_counts = _send_rows(counts, send_pos, send_bucket_counts, nranks)
        return cls(shape=shape, owner=owner, rank=int(rank), nranks=int(nranks),
                   mine=mine, counts=counts, send_buckets=send_buckets,
                   send_bucket_counts=send_bucket_counts, ghost_buckets=ghost_buckets,
                   ghost_bucket_counts=ghost_bucket_counts, send_index=send_index,
                   send_counts=send_counts, send_pos=send_pos, layers=int(layers))

    def with_counts(self, counts: np.ndarray) -> HaloPlan:
        """The plan for a new occupancy under the same owner map: the bucket tables
        depend on the owners alone, only the rows to send on the counts (a full
        :meth:`build` loops over the 26 neighbours of every owned bucket: 20 ms per
        rebuild for 65 k particles on one rank)."""
        counts = _local_counts(counts, self.mine, int(np.prod(self.shape)))
        send_index, send_counts = _send_rows(counts, self.send_pos,
                                             self.send_bucket_counts, self.nranks)
        return replace(self, counts=counts, send_index=send_index, send_counts=send_counts)

    @property
    def n_owned(self) -> int:
        return int(self.counts.sum())

    def matches(self, owner, counts: np.ndarray) -> bool:
        """True when the plan still holds for this owner map and occupancy (``counts``
        over the grid or over the rank's buckets)."""
        if owner is not self.owner and not as_owner_map(owner) == self.owner:
            return False
        local = _local_counts(counts, self.mine, int(np.prod(self.shape)))
        return bool(np.array_equal(local, self.counts))


def owner_checksum(owner) -> int:
    """CRC of an owner map or array (ranks compare it: every rank must use the same
    partition)."""
    return as_owner_map(owner).checksum()


class HaloExchanger:
    """Halo exchange of a rank's local particles over a communicator (collective calls).

    Call :meth:`update` with the owner map and the (ascending) bucket of each owned
    particle after every migration, then :meth:`exchange` once, then
    :meth:`exchange_fields` as often as the step needs. The exchanger follows the local
    rows: reorder the local array only through :meth:`permute` or :meth:`sort_local`
    (which interleaves ghosts with owned particles by bucket, for a single bucket counter),
    and the refreshes still find their rows.
    """

    def __init__(self, shape, comm=None, layers: int = 1) -> None:
        self.comm = get_comm(comm)
        self.layers = int(layers)
        self.rank = int(self.comm.Get_rank())
        self.size = int(self.comm.Get_size())
        self.shape = np.asarray(shape, dtype=np.int64)
        self.nbuckets = int(np.prod(self.shape))
        self.plan: HaloPlan | None = None
        self.recv_counts = np.zeros(self.size, dtype=np.int64)
        self.ghost_bucket_sizes = np.zeros(0, dtype=np.int64)
        self.ghost_bucket = np.zeros(0, dtype=np.int64)  # bucket of each ghost, as received
        self.rebuilds = 0
        self._layouts: dict[tuple[str, ...], Layout] = {}
        self._bucket = np.zeros(0, dtype=np.int64)  # bucket of each local row
        self._send_rows = np.zeros(0, dtype=np.int64)  # local rows to send, by destination
        self._ghost_rows: np.ndarray | None = None  # local rows of the ghosts, as received
        #: the refresh subset of :meth:`select_rows`: (send rows, send counts, ghost rows,
        #: receive counts), or None
        self._subset: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_owned(self) -> int:
        return 0 if self.plan is None else self.plan.n_owned

    @property
    def n_ghost(self) -> int:
        return int(self.recv_counts.sum())

    @property
    def has_ghosts(self) -> bool:
        """Whether the local array holds the ghosts (after :meth:`exchange`)."""
        return self._ghost_rows is not None

    @property
    def bucket(self) -> np.ndarray:
        """Global bucket of every local row, in the current local order."""
        return self._bucket

    @property
    def ghost_rows(self) -> np.ndarray:
        """Local rows of the ghosts (in the order received)."""
        return self._ghost_rows if self._ghost_rows is not None else np.zeros(0, np.int64)

    @property
    def owned(self) -> np.ndarray:
        """Boolean mask of the owned local rows."""
        mask = np.ones(self._bucket.size, dtype=bool)
        mask[self.ghost_rows] = False
        return mask

    def update(self, owner, bucket: np.ndarray) -> bool:
        """Set the local array to the owned particles, whose buckets ``bucket`` must be
        ascending, and rebuild the plan if the owner map (or array) or any rank's bucket
        occupancy changed (collective). Returns whether the plan was rebuilt."""
        owner = as_owner_map(owner)
        bucket = np.asarray(bucket, dtype=np.int64).reshape(-1)
        if owner.nbuckets != self.nbuckets:
            raise ValueError(f"owner has {owner.nbuckets} entries for {self.nbuckets} "
                             "buckets")
        if bucket.size and np.any(np.diff(bucket) < 0):
            raise ValueError("owned particles must be sorted by bucket before the halo plan")
        mine = owner.owned_buckets(self.rank)
        if bucket.size and not np.all(owner.is_mine(bucket, self.rank)):
            raise ValueError(f"rank {self.rank} holds particles of buckets it does not own: "
                             "migrate them first")
        counts = np.bincount(np.searchsorted(mine, bucket),
                             minlength=mine.size).astype(np.int64)
        changed = self.plan is None or not self.plan.matches(owner, counts)
        rebuilt = any_rank(changed, self.comm)
        if rebuilt:
            self._rebuild(owner, counts)
        self._bucket = bucket.copy()
        self._send_rows = self.plan.send_index
        self._ghost_rows = None
        self._subset = None
        return rebuilt

    def _rebuild(self, owner: OwnerMap, counts: np.ndarray) -> None:
        if self.plan is not None and owner == self.plan.owner:
            plan = self.plan.with_counts(counts)  # (every rank decides alike: any_rank)
        else:
            sums = self.comm.allgather(owner.checksum())
            if len(set(sums)) != 1:
                raise ValueError("ranks hold different owner maps (partition must be "
                                 "computed from the same weights on every rank)")
            plan = HaloPlan.build(self.shape, owner, self.rank, self.size, counts,
                                  self.layers)
        # particle count of every ghost bucket, from its owner (same bucket order both sides)
        sizes = np.ascontiguousarray(plan.counts[plan.send_pos], dtype=np.int64)
        self.ghost_bucket_sizes = alltoallv_rows(
            self.comm, sizes.view(np.uint8).reshape(-1, 8), plan.send_bucket_counts,
            plan.ghost_bucket_counts, 8).reshape(-1).view(np.int64)
        source = np.repeat(np.arange(self.size), plan.ghost_bucket_counts)
        self.recv_counts = np.bincount(source, weights=self.ghost_bucket_sizes,
                                       minlength=self.size).astype(np.int64)
        self.ghost_bucket = np.repeat(plan.ghost_buckets, self.ghost_bucket_sizes)
        self.plan = plan
        self._layouts = {}
        self.rebuilds += 1

    def _require_plan(self) -> HaloPlan:
        if self.plan is None:
            raise RuntimeError("HaloExchanger.update must run before an exchange")
        return self.plan

    def _layout(self, particles: Particles, names: tuple[str, ...]) -> Layout:
        if names not in self._layouts:
            arrays = {k: get_array(particles, k) for k in names}
            self._layouts[names] = agree_layout(self.comm, layout_of(arrays), particles.size)
        return self._layouts[names]

    def _send_recv(self, particles: Particles, layout: Layout) -> dict[str, np.ndarray]:
        plan = self._require_plan()
        arrays = {c.name: get_array(particles, c.name) for c in layout}
        send = pack(arrays, layout, self._send_rows)
        recv = alltoallv_rows(self.comm, send, plan.send_counts, self.recv_counts,
                              row_bytes(layout))
        return unpack(recv, layout)

    def _check_rows(self, particles: Particles) -> None:
        if particles.size != self._bucket.size:
            raise ValueError(f"{particles.size} local particles, the exchanger tracks "
                             f"{self._bucket.size} rows (reorder only through permute)")

    def exchange(self, particles: Particles, names: tuple[str, ...] | None = None) -> Particles:
        """Append the ghosts to ``particles`` (in place; present ghosts are dropped first):
        every field and extra unless ``names`` limits them (collective)."""
        self._require_plan()
        self._check_rows(particles)
        self.drop_ghosts(particles)
        names = tuple(names) if names is not None else all_names(particles)
        present = [k for k in names if k in FIELDS or k in particles.extra]
        arrays = {k: get_array(particles, k) for k in present}
        # agreed afresh at every full exchange: a rank without particles may lack extras
        layout = agree_layout(self.comm, layout_of(arrays), particles.size)
        if particles.size == 0 and layout != layout_of(arrays):
            for name, arr in empty_like_layout(layout).items():
                set_array(particles, name, arr)  # an empty rank takes the others' arrays
        ghosts = self._send_recv(particles, layout)
        n = particles.size
        for name in all_names(particles):
            own = get_array(particles, name)
            if name in ghosts:
                new = np.concatenate([own, ghosts[name]])
            else:  # not exchanged: ghost rows zero
                new = np.concatenate([own, np.zeros((self.n_ghost,) + own.shape[1:],
                                                    dtype=own.dtype)])
            set_array(particles, name, mark_owned(new))
        self._bucket = np.concatenate([self._bucket, self.ghost_bucket])
        self._ghost_rows = np.arange(n, n + self.n_ghost, dtype=np.int64)
        self._subset = None
        return particles

    def select_rows(self, mask: np.ndarray) -> None:
        """The rows a refresh with ``subset=True`` sends and receives: those of the local
        rows where ``mask`` is true, owned rows as sent and ghost rows as received
        (collective, after :meth:`exchange`). ``mask`` must be a function of fields that
        the exchange carried (e.g. the kind: the particles that move), so that the owner
        of a ghost selects it alike; the subset's counts are checked against the owners'
        (one ``Alltoall``). A later exchange, drop or update clears the subset."""
        plan, mask = self._row_mask(mask, "select_rows")
        send_pick = mask[self._send_rows]
        send_counts = self._picked_counts(plan.send_counts, send_pick)
        ghost_pick = mask[self._ghost_rows]
        recv_counts = self._picked_counts(self.recv_counts, ghost_pick)
        mismatch = not np.array_equal(alltoall_counts(self.comm, send_counts), recv_counts)
        if any_rank(mismatch, self.comm):
            raise ValueError("the refresh subset differs between a ghost's owner and its "
                             "holder: select rows by a field the exchange carries")
        self._subset = (self._send_rows[send_pick], send_counts,
                        self._ghost_rows[ghost_pick], recv_counts)

    def request_rows(self, needed: np.ndarray) -> GhostValues:
        """A refresh of one float per row for the ghost rows where ``needed`` (a mask of
        the local rows) is true, however the holder chose them (collective, after
        :meth:`exchange`): each holder tells the owners which of the ghosts they send it
        needs (one ``Alltoallv`` of a byte per ghost), so the owners need not know why.
        For an iterative solver that refreshes one vector on the ghosts its matrix rows
        read, many times over the same ghost set."""
        plan, needed = self._row_mask(needed, "request_rows")
        pick = needed[self._ghost_rows]
        asked = alltoallv_rows(self.comm, pick.astype(np.uint8).reshape(-1, 1),
                               self.recv_counts, plan.send_counts, 1).reshape(-1).astype(bool)
        return GhostValues(self.comm, self._send_rows[asked],
                           self._picked_counts(plan.send_counts, asked),
                           self._ghost_rows[pick], self._picked_counts(self.recv_counts, pick))

    def _row_mask(self, mask: np.ndarray, caller: str) -> tuple[HaloPlan, np.ndarray]:
        """(the plan, ``mask`` as a boolean array over the local rows), after the checks."""
        if self._ghost_rows is None:
            raise RuntimeError(f"{caller} needs the ghosts: call exchange first")
        plan = self._require_plan()
        mask = np.asarray(mask, dtype=bool).reshape(-1)
        if mask.size != self._bucket.size:
            raise ValueError(f"mask of {mask.size} rows for {self._bucket.size} local rows")
        return plan, mask

    def _picked_counts(self, counts: np.ndarray, pick: np.ndarray) -> np.ndarray:
        """Rows picked per rank, for rows grouped by rank ``counts[r]`` at a time."""
        ranks = np.repeat(np.arange(self.size), counts)
        return np.bincount(ranks[pick], minlength=self.size).astype(np.int64)

    def exchange_fields(self, particles: Particles, names, subset: bool = False) -> None:
        """Refresh the ghost rows of the named arrays in place for the current ghost set
        (collective), e.g. ``("p",)`` or ``("x", "v")``; extras may be named too. With
        ``subset`` only the rows of :meth:`select_rows` are refreshed (float64 arrays)."""
        if self._ghost_rows is None:
            raise RuntimeError("exchange_fields needs the ghosts: call exchange first")
        self._check_rows(particles)
        names = tuple(names)
        for name in names:
            if get_array(particles, name).shape[0] != particles.size:
                raise ValueError(f"{name!r} has {get_array(particles, name).shape[0]} rows "
                                 f"for {particles.size} local particles")
        columns = float_columns([get_array(particles, name) for name in names])
        if subset:
            if self._subset is None:
                raise RuntimeError("a subset refresh needs select_rows after the exchange")
            if columns is None:
                raise ValueError(f"a subset refresh takes float64 arrays, not {names}")
            self._refresh_floats(columns, *self._subset)
            return
        if columns is not None:  # the refreshes of a step: x, v, p, n (float64)
            self._refresh_floats(columns, self._send_rows, self._require_plan().send_counts,
                                 self._ghost_rows, self.recv_counts)
            return
        ghosts = self._send_recv(particles, self._layout(particles, names))
        rows = self._ghost_rows
        contiguous = rows.size and rows[-1] - rows[0] + 1 == rows.size and np.all(
            np.diff(rows) == 1)
        for name in names:
            target = get_array(particles, name)
            if contiguous:
                target[rows[0]:rows[-1] + 1] = ghosts[name]
            else:
                target[rows] = ghosts[name]

    def _refresh_floats(self, columns: list[np.ndarray], send_rows: np.ndarray,
                        send_counts: np.ndarray, ghost_rows: np.ndarray,
                        recv_counts: np.ndarray) -> None:
        """exchange_fields of float64 columns ``(n, w)``: packed by a gather kernel into
        one (rows, sum w) message, received rows scattered into the ghost rows (every
        rank takes this path for the same names: the arrays are the same on all)."""
        width = sum(c.shape[1] for c in columns)
        send = np.empty((send_rows.size, width))
        off = 0
        for c in columns:
            gather_rows(c, send_rows, send, off)
            off += c.shape[1]
        recv = alltoallv_rows(self.comm, send.view(np.uint8), send_counts, recv_counts,
                              8 * width).view(np.float64)
        off = 0
        for c in columns:
            scatter_rows(recv, off, c, ghost_rows)
            off += c.shape[1]

    def permute(self, particles: Particles, order: np.ndarray) -> None:
        """Reorder the local rows (``new[i] = old[order[i]]``), particles and tables."""
        order = np.asarray(order, dtype=np.int64)
        self._check_rows(particles)
        particles.permute(order)
        inverse = np.empty_like(order)
        inverse[order] = np.arange(order.size)
        self._send_rows = inverse[self._send_rows]
        if self._ghost_rows is not None:
            self._ghost_rows = inverse[self._ghost_rows]
        if self._subset is not None:
            send, sc, ghost, rc = self._subset
            self._subset = (inverse[send], sc, inverse[ghost], rc)
        self._bucket = self._bucket[order]

    def sort_local(self, particles: Particles) -> np.ndarray:
        """Sort the local rows by bucket, ghosts among owned (stable: inside a bucket the
        owner's (bucket, gid) order stays); returns the seed's ``counter[nbuckets + 1]``
        for the bucket-sorted neighbour search."""
        # inside a bucket the rows are already in gid order (one owner per bucket), so
        # the (bucket, gid) sort of resort is the stable sort by bucket
        return self.resort(particles, self._bucket)

    def resort(self, particles: Particles, bucket: np.ndarray,
               key: np.ndarray | None = None,
               window: tuple[np.ndarray, int] | None = None) -> np.ndarray:
        """Sort the local rows, owned and ghosts, by (bucket, ``key``) for ``bucket``, the
        bucket of every local row now (particles move between decompositions: see
        :meth:`~mps_core.parallel.domain.Decomposition.resort`), and ``key`` an int64
        order inside a bucket (default the gid: the order a fresh exchange and
        :meth:`sort_local` give); the ghost set and the tables stay, following their
        rows. Returns the seed's ``counter``: over the whole grid, or with ``window`` =
        (the rows' ids in a window of the grid, its bucket count), from
        :func:`~mps_core.neighbours.bucket_window`, over that window's buckets (the same
        order: window ids increase with bucket ids)."""
        self._check_rows(particles)
        bucket = np.asarray(bucket, dtype=np.int64)
        if bucket.shape != (particles.size,):
            raise ValueError(f"{bucket.size} buckets for {particles.size} local rows")
        ids, count = (bucket, self.nbuckets) if window is None else window
        if np.shape(ids) != bucket.shape:
            raise ValueError(f"{np.size(ids)} window ids for {bucket.size} local rows")
        order, counter = bucket_gid_sort(ids, particles.gid if key is None else key, count)
        if not np.array_equal(order, np.arange(order.size)):
            self.permute(particles, order)
        self._bucket = np.ascontiguousarray(bucket[order])
        return counter

    def drop_ghosts(self, particles: Particles) -> Particles:
        """Keep only the owned rows (in place, in their current order)."""
        self._check_rows(particles)
        if self._ghost_rows is None:
            return particles
        mask = self.owned
        keep = np.flatnonzero(mask)
        prefix = keep.size == 0 or keep[-1] == keep.size - 1  # ghosts all at the end
        for name in all_names(particles):
            arr = get_array(particles, name)
            set_array(particles, name, mark_owned(arr[:keep.size].copy()) if prefix
                      else take_rows(arr, keep))
        position = np.cumsum(mask) - 1
        self._send_rows = position[self._send_rows]
        self._bucket = self._bucket[keep]
        self._ghost_rows = None
        self._subset = None
        return particles


class GhostValues:
    """One float64 per row from the owners to a fixed set of ghost rows
    (:meth:`HaloExchanger.request_rows`): ``send_rows`` (owned local rows, grouped by
    destination rank, ``send_counts``) go to ``ghost_rows`` (local rows, grouped by source,
    ``recv_counts``), in one ``Alltoallv`` of the caller's buffers with the displacements
    computed once. The rows are fixed at the request: a reordering of the local rows
    afterwards needs a new request. ``timers``: a dict whose ``"halo"`` entry collects the
    seconds of the exchanges."""

    def __init__(self, comm, send_rows: np.ndarray, send_counts: np.ndarray,
                 ghost_rows: np.ndarray, recv_counts: np.ndarray,
                 timers: dict | None = None) -> None:
        self.comm = comm
        self.timers = timers
        self.send_rows, self.ghost_rows = send_rows, ghost_rows
        self._sc = np.ascontiguousarray(send_counts, dtype=np.int64)
        self._rc = np.ascontiguousarray(recv_counts, dtype=np.int64)
        self._sd = np.zeros_like(self._sc)
        self._rd = np.zeros_like(self._rc)
        np.cumsum(self._sc[:-1], out=self._sd[1:])
        np.cumsum(self._rc[:-1], out=self._rd[1:])
        self._type = None if isinstance(comm, SerialComm) else _mpi_double()

    def exchange(self, send: np.ndarray, recv: np.ndarray) -> None:
        """``send[k]``: the value of ``send_rows[k]``; fills ``recv[k]`` with the value of
        ``ghost_rows[k]`` (both contiguous float64, collective)."""
        if send.shape != self.send_rows.shape or recv.shape != self.ghost_rows.shape:
            raise ValueError(f"buffers of {send.shape} and {recv.shape} for "
                             f"{self.send_rows.size} and {self.ghost_rows.size} rows")
        t0 = time.perf_counter()
        if self._type is None:
            self.comm.Alltoallv([send, (self._sc, self._sd)], [recv, (self._rc, self._rd)])
        else:
            self.comm.Alltoallv([send, (self._sc, self._sd), self._type],
                                [recv, (self._rc, self._rd), self._type])
        if self.timers is not None:
            self.timers["halo"] += time.perf_counter() - t0


def _mpi_double():
    from mpi4py import MPI

    return MPI.DOUBLE
