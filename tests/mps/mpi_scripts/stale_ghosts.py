"""The end-of-step refresh of the ghosts' u and r left out where the next predictor reads
no neighbour (``fuse_viscosity``: the carried Laplacian): every list build that keeps the
ghosts (``Decomposition.resort``) still sees each ghost at its owner's position, and a
step without a rebuild makes one refresh of x and v (after the predictor) instead of two.

Arguments: dam-break variants (``_dambreak.VARIANTS``), ``+fused`` appended for the
variant with ``fuse_viscosity``. Reports, per variant, of a run of ``STEPS_RUN`` steps on
the ranks: whether every resort saw current ghosts, how many resorts there were, how many
deferred refreshes were made up for, and the refreshes of ("x", "v") per step in the steps
without a list rebuild."""

from __future__ import annotations

import sys

import numpy as np
from _common import all_true, report, run_main, world
from _dambreak import COST, THRESHOLD, case

from mps_core.parallel.driver import ParallelSimulation, kind_cost

STEPS_RUN = 120


def ghosts_current(sim, comm) -> bool:
    """Every ghost row holds its owner's x and v (by gid, over all ranks)."""
    pt = sim.particles
    own = sim.dec.owned
    gids = comm.allgather(pt.gid[own])
    xs = comm.allgather(pt.x[own])
    vs = comm.allgather(pt.v[own])
    n = int(sum(g.size for g in gids))
    x_of = np.full((n, pt.dim), np.nan)
    v_of = np.full((n, pt.dim), np.nan)
    for g, x, v in zip(gids, xs, vs, strict=True):
        x_of[g] = x
        v_of[g] = v
    ghost = ~own
    return bool(np.array_equal(pt.x[ghost], x_of[pt.gid[ghost]])
                and np.array_equal(pt.v[ghost], v_of[pt.gid[ghost]]))


def run(comm, variant: str) -> dict:
    name, _, fused = variant.partition("+")
    parts, params = case(name, **({"fuse_viscosity": True} if fused else {}))
    sim = ParallelSimulation(parts, params, comm=comm, method="rcb", threshold=THRESHOLD,
                             cost=kind_cost(COST))
    seen = {"resorts": 0, "current": True, "after_deferral": 0, "rebuilds": 0}
    refreshes = []
    resort, rebuild_lists, refresh = sim.dec.resort, sim._rebuild, sim._refresh
    catch_up = sim._refresh_stale_ghosts

    def checked_resort(particles):
        seen["resorts"] += 1
        seen["current"] &= ghosts_current(sim, comm)
        return resort(particles)

    def counted_rebuild(*args, **kw):
        seen["rebuilds"] += 1
        return rebuild_lists(*args, **kw)

    def counted_catch_up(particles):
        seen["after_deferral"] += bool(sim._ghosts_stale)
        return catch_up(particles)

    def counted_refresh(particles, names):
        if tuple(names) == ("x", "v"):
            refreshes[-1] += 1
        return refresh(particles, names)

    sim.dec.resort = checked_resort
    sim._rebuild = counted_rebuild
    sim._refresh = counted_refresh
    sim._refresh_stale_ghosts = counted_catch_up
    quiet = []  # refreshes of x, v in the steps without a rebuild
    for _ in range(STEPS_RUN):
        refreshes.append(0)
        before = seen["rebuilds"]
        sim.step()
        if seen["rebuilds"] == before:
            quiet.append(refreshes[-1])
    return {"current": all_true(comm, seen["current"]), "resorts": seen["resorts"],
            "after_deferral": seen["after_deferral"], "quiet_steps": len(quiet),
            "refreshes_per_quiet_step": sorted(set(quiet)),
            "fuse_viscosity": bool(params.fuse_viscosity)}


def main() -> None:
    comm, _, size = world()
    out = {variant: run(comm, variant) for variant in sys.argv[1:]}
    out["ranks"] = size
    report(comm, out)


if __name__ == "__main__":
    run_main(main)
