"""Dynamic load balancing: from a skewed start the repartition brings the imbalance under
the threshold (or the bucket-granularity bound), conserves the particles and puts each on
its owner; a balanced run is left alone; the Decomposition cycle keeps ghosts right while
particles drift and the load is rebalanced on the way."""

from __future__ import annotations

import numpy as np
from _common import all_true, global_set, owned_part, report, run_main, world

from mps_core.parallel import (
    Decomposition,
    allreduce_sum,
    balance_bound,
    bucket_weights,
    buckets_of,
    imbalance,
    partition,
    partition_sfc,
    rank_loads,
    rebalance,
)
from mps_core.particles import FIELDS, Particles

THRESHOLD = 0.05


def conserved(comm, p, n_global):
    gids = np.concatenate(comm.allgather(p.gid))
    return (int(allreduce_sum(np.array([p.size]), comm)[0]) == n_global
            and bool(np.array_equal(np.sort(gids), np.arange(n_global))))


def skewed_start(comm, rank, method, dim):
    x, grid = global_set(dim, n=6000, seed=4)
    size = comm.Get_size()
    # equal numbers of buckets per rank: the clump makes one rank far heavier
    start = partition_sfc(np.ones(grid.count), grid.shape, size)
    p, bucket = owned_part(x, grid, start, rank)
    bucket, bal = rebalance(p, bucket, start, grid.shape, THRESHOLD, method, comm=comm)
    weights = bucket_weights(bucket, grid.count, comm=comm)
    load = rank_loads(bucket, bal.owner, comm=comm)
    out = {
        "imbalance_before": bal.imbalance_before,
        "imbalance_after": bal.imbalance,
        "bound": max(THRESHOLD, balance_bound(weights, size, method)),
        "measured_after": float(load.max() / load.mean() - 1.0),
        "imbalance_of_owner": imbalance(weights, bal.owner.dense(), size),
        # the cut tree (split keys) built from each rank's particles equals the serial
        # RCB (SFC) of the sums
        "same_as_serial": bool(np.array_equal(
            bal.owner.dense(), partition(weights, grid.shape, size, method))),
        "owner_map": type(bal.owner).__name__,
        "repartitioned": bal.repartitioned,
        "moved": bal.moved,
        "conserved": conserved(comm, p, x.shape[0]),
        "every_particle_on_its_owner": all_true(
            comm, bool(np.all(bal.owner.owner_of(buckets_of(p.x, grid)) == rank))
            and np.array_equal(bucket, buckets_of(p.x, grid))),
    }
    # already balanced: nothing is repartitioned or moved
    _, again = rebalance(p, bucket, bal.owner, grid.shape, THRESHOLD, method, comm=comm)
    out["balanced_left_alone"] = (not again.repartitioned) and again.moved == 0
    return out


def ghosts_right(comm, p, owned):
    """Every ghost equals the owner's current row of its gid."""
    gid = np.concatenate(comm.allgather(p.gid[owned]))
    x = np.concatenate(comm.allgather(p.x[owned]))
    v = np.concatenate(comm.allgather(p.v[owned]))
    at = np.empty(gid.size, dtype=np.int64)
    at[gid] = np.arange(gid.size)
    g = at[p.gid[~owned]]
    return bool(np.array_equal(p.x[~owned], x[g]) and np.array_equal(p.v[~owned], v[g]))


def cycle(comm, rank, dim):
    """Rebuild, drift towards the clump, refresh, rebuild ... as a time loop would."""
    x, grid = global_set(dim, n=4000, seed=5)
    n = x.shape[0]
    p = Particles.from_positions(x[rank::comm.Get_size()])  # arbitrary start: round robin
    p.gid = np.arange(n)[rank::comm.Get_size()].astype(np.int64)
    p.v = np.zeros_like(p.x)
    p.extra["x_build"] = p.x.copy()
    dec = Decomposition(grid, comm, method="rcb", threshold=THRESHOLD)
    ok, imbalances = True, []
    for k in range(6):
        if k == 3:  # an inflow: rank 0 adds particles (new gids) between rebuilds
            dec.drop_ghosts(p)
            if rank == 0:
                new = Particles.from_positions(np.random.default_rng(9).uniform(
                    0.8, 1.0, (50, dim)), gid_start=n)
                new.extra["x_build"] = new.x.copy()
                joined = Particles(**{f: np.concatenate([getattr(p, f), getattr(new, f)])
                                      for f in FIELDS})
                joined.extra["x_build"] = np.concatenate([p.extra["x_build"], new.x])
                p.__dict__.update(joined.__dict__)
            n += 50
        dec.rebuild(p, sort=k % 2 == 1)  # appended ghosts, then interleaved by bucket
        own = dec.owned
        ok = ok and ghosts_right(comm, p, own) and p.size == dec.n_owned + dec.n_ghost
        ok = ok and bool(np.all(dec.owner.owner_of(dec.bucket[own]) == rank))
        for _ in range(3):  # substeps between rebuilds: owners move, ghosts refreshed
            p.v[own] = 0.5 * (0.05 - p.x[own])  # drift towards the corner: load piles up
            p.x[own] += 0.1 * p.v[own]
            dec.exchange_fields(p, ("x", "v"))
            ok = ok and ghosts_right(comm, p, own)
        if dec.balance is not None:
            imbalances.append(dec.balance.imbalance)
        ok = ok and conserved(comm, Particles(**{f: getattr(p, f)[own] for f in FIELDS}), n)
    return {"ghosts_and_owners_right": all_true(comm, ok), "imbalances": imbalances,
            "rebalances": dec.rebalances, "plan_rebuilds": dec.halo.rebuilds}


def main():
    comm, rank, _ = world()
    result = {}
    for dim in (3, 2):
        for method in ("rcb", "sfc"):
            result[f"{dim}d_{method}_skewed_start"] = skewed_start(comm, rank, method, dim)
        result[f"{dim}d_decomposition_cycle"] = cycle(comm, rank, dim)
    report(comm, result)


if __name__ == "__main__":
    run_main(main)
