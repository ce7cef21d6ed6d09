"""The 3D dam break on the ranks of ``mpiexec`` (the contract of ``ParallelSimulation``).
Argument: a directory holding the one-rank checkpoints ``ckpt_<variant>_1rank.h5``;
writes there, from rank 0, the final states by gid (``final_<variant>_<n>ranks.npz``,
``final_<variant>_from_1rank.npz``), the checkpoints ``ckpt_<variant>_<n>ranks.h5`` and
the snapshots ``snap/particles.xdmf``; prints the decomposition statistics."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from _common import report, run_main, world
from _dambreak import (
    CHECKPOINT_STEP,
    COST,
    HALO_LAYERS,
    SIMPS_STEPS,
    SNAPSHOT_STEPS,
    STEPS,
    THRESHOLD,
    by_gid,
    case,
    z_slabs,
)

from mps_core.checkpoint import read_checkpoint, write_checkpoint
from mps_core.io import SnapshotWriter
from mps_core.parallel.driver import ParallelSimulation, kind_cost
from mps_core.simulation import InstabilityError

METHOD = {"step": "rcb", "auto_smoothed": "sfc"}


def simulation(comm, variant, method=None):
    parts, params = case(variant)
    return ParallelSimulation(parts, params, comm=comm,
                              method=method or METHOD.get(variant, "rcb"),
                              threshold=THRESHOLD, cost=kind_cost(COST),
                              halo_layers=HALO_LAYERS.get(variant, 2))


def save(sim, path: Path) -> None:
    full = sim.gather()
    if full is not None:
        np.savez(path, **by_gid(full))


def contract(comm, out: Path, variant: str) -> dict:
    sim = simulation(comm, variant)
    return _contract(comm, out, variant, sim, variant)


def collisions_on_rcb(comm, out: Path) -> dict:
    """The collision variant on the other partition (RCB cuts along x, which the surge
    crosses): a rebuild in a step whose collisions moved a ghost's particle on its owner
    builds its list from the ghost's new position (a rebuild without decomposition keeps
    the ghosts; before the fix, the 2-rank run left the serial one at step 149)."""
    sim = simulation(comm, "auto_smoothed", method="rcb")
    return _contract(comm, out, "auto_smoothed", sim, "auto_smoothed_rcb")


def _contract(comm, out: Path, variant: str, sim, tag: str) -> dict:
    rank, size = comm.Get_rank(), comm.Get_size()
    if variant == "step":
        sim.set_partition(z_slabs(sim.grid.shape))
    writer = None
    if variant == "step" and rank == 0:
        writer = SnapshotWriter(out / "snap", float32=False)
    owned_each_step = []
    rebalanced_at, migrated_before = None, 0
    for k in range(1, STEPS[variant] + 1):
        sim.step()
        owned_each_step.append(int(np.sum(comm.allgather(sim.n_owned))))
        if sim.dec.rebalances and rebalanced_at is None:
            rebalanced_at = sim.step_count
        elif rebalanced_at is None:
            migrated_before = sim.migrated  # particles the flow carried across the cut
        if k == CHECKPOINT_STEP[variant]:
            state = sim.state_dict()
            if rank == 0:
                write_checkpoint(out / f"ckpt_{tag}_{size}ranks.h5", state)
        if variant == "step" and k in SNAPSHOT_STEPS:
            full = sim.gather()
            if writer is not None:
                writer.write(full, sim.time, sim.step_count)
    if writer is not None:
        writer.close()
    save(sim, out / f"final_{tag}_{size}ranks.npz")
    stats = sim.parallel_stats()
    stats.update(total=sim.count_by_kind()["total"], steps=sim.step_count,
                 owned_each_step=sorted(set(owned_each_step)), collisions=sim.collisions,
                 rebuilds=sim.rebuilds, decompositions=sim.decompositions,
                 rebalanced_at=rebalanced_at,
                 migrated_before_rebalance=migrated_before)
    return stats


def restart(comm, out: Path, variant: str) -> dict:
    state = read_checkpoint(out / f"ckpt_{variant}_1rank.h5")
    sim = simulation(comm, variant)
    sim.load_state_dict(state)
    while sim.step_count < STEPS[variant]:
        sim.step()
    save(sim, out / f"final_{variant}_from_1rank.npz")
    return {"steps": sim.step_count, "owned": sim.parallel_stats()["owned"]}


def unstable(comm) -> dict:
    sim = simulation(comm, "too_slow_c")
    message = None
    try:
        for _ in range(200):
            sim.step()
    except InstabilityError as exc:
        message = str(exc)
    return {"messages": comm.allgather(message)}


def simps(comm, out: Path) -> dict:
    sim = simulation(comm, "simps")
    iterations = []
    for _ in range(SIMPS_STEPS):
        sim.step()
        iterations.append(sim.scheme.stats["iterations"])
    save(sim, out / f"final_simps_{comm.Get_size()}ranks.npz")
    return {"iterations": iterations, "unknowns": sim.scheme.stats["unknowns"],
            "ghosts": sim.parallel_stats()["ghosts"]}


def main():
    comm, rank, size = world()
    out = Path(sys.argv[1])
    result = {"step": contract(comm, out, "step"),
              "auto_smoothed": contract(comm, out, "auto_smoothed"),
              "auto_smoothed_rcb": collisions_on_rcb(comm, out),
              "thrown": contract(comm, out, "thrown"),
              "thrown_relative": contract(comm, out, "thrown_relative"),
              "restart_thrown_relative": restart(comm, out, "thrown_relative"),
              "restart_step": restart(comm, out, "step"),
              "restart_auto_smoothed": restart(comm, out, "auto_smoothed"),
              "too_slow_c": unstable(comm),
              "simps": simps(comm, out)}
    report(comm, result)


if __name__ == "__main__":
    run_main(main)
