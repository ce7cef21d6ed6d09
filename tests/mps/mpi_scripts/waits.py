"""Where a slow rank's delay is booked: rank 1 sleeps in its number-density pass every
step (the collision phase's, whose next synchronisation is the rebuild test's reduction
inside the neighbour phase's window); rank 0 waits for it there, and that wait must land
in its ``collectives`` timer, not in its kernel phases (which the pair-load calibration
reads as this rank's work)."""

from __future__ import annotations

import time

from _common import report, run_main, world
from _dambreak import case

from mps_core.parallel.driver import KERNEL_PHASES, ParallelSimulation

DELAY_S = 0.05
STEPS = 6


def main():
    comm, rank, size = world()
    parts, params = case("step")
    sim = ParallelSimulation(parts, params, comm=comm)
    for _ in range(3):
        sim.step()  # compiled and distributed
    sim.timers = dict.fromkeys(sim.timers, 0.0)
    if rank == 1:
        number_density = sim.scheme.number_density

        def slow(*args, **kw):
            time.sleep(DELAY_S)
            return number_density(*args, **kw)

        sim.scheme.number_density = slow
    for _ in range(STEPS):
        sim.step()
    kernels = sum(sim.timers[k] for k in KERNEL_PHASES)
    result = {"delay_s": DELAY_S * STEPS, "collectives_s": sim.timers["collectives"],
              "kernel_s": kernels, "collision": bool(params.collision)}
    out = comm.allgather(result)
    report(comm, {"ranks": out})


if __name__ == "__main__":
    run_main(main)
