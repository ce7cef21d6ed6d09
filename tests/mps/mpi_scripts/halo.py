"""Halo exchange under several partitions: every ghost is the particle of a halo bucket
with its owner's fields, owned neighbourhoods are complete, field refreshes touch only the
named fields, and the tables rebuild only on a change of owner or occupancy."""

from __future__ import annotations

import numpy as np
from _common import (
    all_true,
    fields_match,
    fill,
    global_set,
    owned_part,
    report,
    run_main,
    world,
)
from scipy import ndimage
from scipy.spatial import cKDTree

from mps_core.neighbours import build_direct
from mps_core.parallel import (
    HaloExchanger,
    buckets_of,
    partition_rcb,
    partition_sfc,
    sort_by_bucket,
)
from mps_core.parallel.partition import bucket_coords


def owners(weights, shape, size):
    c = bucket_coords(shape)
    out = {"rcb": partition_rcb(weights, shape, size),
           "sfc_morton": partition_sfc(weights, shape, size, curve="morton"),
           "slab_y": (c[1] * size // shape[1]).astype(np.int32),
           "random": np.random.default_rng(7).integers(0, size, c.shape[1]).astype(np.int32)}
    # the last rank owns only the empty spare layer x < 0: no particles, but ghosts
    empty = partition_rcb(weights, shape, size - 1) if size > 1 else np.zeros(c.shape[1])
    empty = empty.astype(np.int32)
    empty[c[0] == 0] = size - 1
    out["rank_without_particles"] = empty
    # the last rank owns no bucket at all
    if size > 1:
        out["rank_without_buckets"] = partition_rcb(weights, shape, size - 1)
    return out


def expected_ghosts(bucket_g, owner, shape, rank):
    """gids of the particles in buckets of other ranks touching this rank's buckets."""
    mine = (owner == rank).reshape(tuple(int(s) for s in shape[::-1]))
    near = ndimage.binary_dilation(mine, structure=np.ones((3, 3, 3), bool))
    halo = (near & ~mine).reshape(-1)
    return np.flatnonzero(halo[bucket_g])


def neighbours_complete(p, n_owned, x_global, radius):
    """Every owned particle sees locally exactly its global neighbours (by gid)."""
    glob = cKDTree(x_global).query_ball_point(p.x[:n_owned], radius)
    loc = cKDTree(p.x).query_ball_point(p.x[:n_owned], radius)
    return all(set(g) == set(p.gid[j].tolist()) for g, j in zip(glob, loc, strict=True))


def contiguous(bucket):
    """Each bucket's rows form one run in the local bucket array."""
    starts = np.flatnonzero(np.diff(bucket, prepend=-1) != 0)
    return np.unique(bucket[starts]).size == starts.size


def serial_lists(x, grid):
    """gid sequence of each particle's neighbours in a serial run sorted by (bucket, gid)."""
    q = fill(x, np.arange(x.shape[0]))
    b = sort_by_bucket(q, buckets_of(q.x, grid))
    counter = np.zeros(grid.count + 1, dtype=np.int64)
    np.cumsum(np.bincount(b, minlength=grid.count), out=counter[1:])
    nl = build_direct(q.x, grid, grid.side, b, counter)
    return {int(q.gid[i]): q.gid[nl.index[nl.start[i]:nl.start[i + 1]]].tolist()
            for i in range(q.size)}


def sorted_layout(comm, ex, p, x, grid, serial):
    """sort_local: one ascending bucket array and counter, ghosts still refreshed right,
    and the bucket-sorted scan gives each owned particle its serial neighbour sequence."""
    counter = ex.sort_local(p)
    out = {}
    out["sorted_by_bucket_then_gid"] = all_true(
        comm, bool(np.all(np.diff(ex.bucket) >= 0))
        and np.array_equal(np.lexsort((p.gid, ex.bucket)), np.arange(p.size))
        and np.array_equal(ex.bucket, buckets_of(p.x, grid))
        and np.array_equal(np.diff(counter), np.bincount(ex.bucket, minlength=ex.nbuckets)))
    owned = ex.owned
    nl = build_direct(p.x, grid, grid.side, ex.bucket, counter)
    same = all(p.gid[nl.index[nl.start[i]:nl.start[i + 1]]].tolist() == serial[int(p.gid[i])]
               for i in np.flatnonzero(owned))
    out["neighbour_lists_in_serial_order"] = all_true(comm, same)
    g = p.gid
    # a subset refresh after the sort's permutation (rows chosen by a field the exchange
    # carried, here the even gids): the chosen ghosts get their owners' new x, the others
    # keep theirs; a choice the owners do not share is refused on every rank
    even = g % 2 == 0
    x_before = p.x.copy()
    ex.select_rows(even)
    p.x[owned] += 0.5
    ex.exchange_fields(p, ("x",), subset=True)
    ghost = ~owned
    ok = (np.array_equal(p.x[ghost & even], x_before[ghost & even] + 0.5)
          and np.array_equal(p.x[ghost & ~even], x_before[ghost & ~even]))
    p.x[:] = x_before
    if comm.allreduce(int(np.count_nonzero(ghost & even))):
        try:
            ex.select_rows(even & owned)  # the ghosts not chosen: their owners disagree
            ok = False
        except ValueError:
            pass
    out["subset_refresh_sends_the_chosen_rows"] = all_true(comm, ok)
    # rows requested by the holder alone (its ghosts with gid % 3 == 1, a choice the owners
    # cannot make themselves): each requested ghost gets its owner's value, in the order
    # of the returned ghost rows, and the owners send nothing else
    ghost_rows = np.flatnonzero(~owned)
    wanted = np.zeros(p.size, dtype=bool)
    wanted[ghost_rows[g[ghost_rows] % 3 == 1]] = True
    values = ex.request_rows(wanted)
    recv = np.full(values.ghost_rows.size, -1.0)
    values.exchange(np.ascontiguousarray(7.0 * g[values.send_rows], dtype=float), recv)
    ok = (np.array_equal(np.sort(values.ghost_rows), np.flatnonzero(wanted))
          and np.array_equal(recv, 7.0 * g[values.ghost_rows])
          and bool(np.all(owned[values.send_rows]))
          and comm.allreduce(values.send_rows.size) == comm.allreduce(values.ghost_rows.size))
    out["requested_rows_get_their_owners_values"] = all_true(comm, ok)
    p.p[owned] = 5.0 * g[owned]
    ex.exchange_fields(p, ("p",))
    ok = np.array_equal(p.p, 5.0 * g)
    ex.drop_ghosts(p)
    ok = ok and p.size == ex.n_owned and bool(np.all(np.diff(ex.bucket) >= 0))
    ex.exchange(p)  # re-exchange from the owned rows left in place
    rows = ex.ghost_rows
    ok = ok and bool(np.array_equal(p.x[rows], x[p.gid[rows]])
                     and np.array_equal(p.p[rows], 5.0 * p.gid[rows]))
    out["sorted_layout_refresh_and_drop"] = all_true(comm, ok)
    return out


def run_case(comm, rank, x, grid, owner, serial):
    shape = grid.shape
    bucket_g = buckets_of(x, grid)
    p, b = owned_part(x, grid, owner, rank)
    ex = HaloExchanger(shape, comm)
    ex.update(owner, b)
    ex.exchange(p)
    n = ex.n_owned
    out = {}
    exp = expected_ghosts(bucket_g, owner, shape, rank)
    out["ghost_set_is_the_halo_buckets"] = all_true(
        comm, np.array_equal(np.sort(p.gid[n:]), exp) and p.size == n + ex.n_ghost)
    out["ghosts_hold_owner_fields"] = all_true(comm, fields_match(p, slice(n, None), x,
                                                                  x + 0.25))
    out["owned_unchanged"] = all_true(comm, fields_match(p, slice(0, n), x, x + 0.25))
    out["local_bucket_array_right"] = all_true(
        comm, np.array_equal(ex.bucket, bucket_g[p.gid]) and contiguous(ex.bucket))
    out["neighbourhoods_complete"] = all_true(
        comm, neighbours_complete(p, n, x, grid.side * (1.0 - 1e-9)))
    out["owned_particles"] = comm.allgather(n)
    out["ghosts"] = comm.allgather(ex.n_ghost)

    # refresh p only: owners change p and v, ghosts get the new p and keep the old v
    g = p.gid
    p.p[:n] = 3.0 * g[:n] + 1.0
    v_old = p.v.copy()
    p.v[:n] = -p.v[:n]
    ex.exchange_fields(p, ("p",))
    ok = np.array_equal(p.p, 3.0 * g + 1.0) and np.array_equal(p.v[n:], v_old[n:])
    p.x[:n] += 0.001
    ex.exchange_fields(p, ("x", "v"))
    ok = ok and np.array_equal(p.x, x[g] + 0.001) and np.array_equal(p.v, -v_old)
    ok = ok and np.array_equal(p.p, 3.0 * g + 1.0)
    out["exchange_fields_refreshes_only_named"] = all_true(comm, ok)

    # same owner and occupancy: no rebuild; a change on rank 0 only: rebuild everywhere
    ex.drop_ghosts(p)
    same = not ex.update(owner, b)
    keep = np.ones(n, bool)
    removed = np.zeros(0, np.int64)
    sent = ex.plan.send_buckets[ex.plan.counts[ex.plan.send_pos] > 0]
    if rank == 0 and sent.size:
        gone = b == sent[0]
        keep &= ~gone
        removed = p.gid[gone]
    removed = np.concatenate(comm.allgather(removed))
    p.permute(np.flatnonzero(keep))
    rebuilt = ex.update(owner, b[keep])
    ex.exchange(p)
    exp2 = np.setdiff1d(exp, removed)
    out["no_rebuild_without_change"] = all_true(comm, same)
    if comm.allreduce(sent.size if rank == 0 else 0) > 0:  # rank 0 sends something
        out["occupancy_change_on_one_rank_rebuilds_all"] = all_true(
            comm, rebuilt and ex.rebuilds == 2 and removed.size > 0
            and np.array_equal(np.sort(p.gid[ex.n_owned:]), exp2))

    p, b = owned_part(x, grid, owner, rank)
    ex.update(owner, b)
    ex.exchange(p)
    out.update(sorted_layout(comm, ex, p, x, grid, serial))
    return out


def main():
    comm, rank, size = world()
    result = {}
    for dim in (3, 2):
        x, grid = global_set(dim)
        serial = serial_lists(x, grid)
        weights = np.bincount(buckets_of(x, grid), minlength=grid.count)
        for name, owner in owners(weights, grid.shape, size).items():
            result[f"{dim}d_{name}"] = run_case(comm, rank, x, grid, owner, serial)
    report(comm, result)


if __name__ == "__main__":
    run_main(main)
