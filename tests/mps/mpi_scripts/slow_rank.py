"""A rank that stays slower gets less work: rank 1's kernel passes take four times their
time (each pass is followed by a sleep three times as long, so the delay scales with the
rank's share, and it stands out of a shared machine's noise), in a dam break whose
particles move too little in the run for a decomposition to come due by the halo's
margin. The measured-load check at the pair-load calibrations must ask for a
decomposition, and the repartition must move particles to rank 0."""

from __future__ import annotations

import time

from _common import report, run_main, world
from _dambreak import case

from mps_core.parallel.driver import ParallelSimulation

STEPS = 90
#: sleep after a slowed pass, in units of the pass's own time
SLOWDOWN = 3.0


def slowed(kernel):
    def slower(*args, **kw):
        t0 = time.perf_counter()
        out = kernel(*args, **kw)
        time.sleep(SLOWDOWN * (time.perf_counter() - t0))
        return out
    return slower


def main():
    comm, rank, size = world()
    parts, params = case("step")
    sim = ParallelSimulation(parts, params, comm=comm)
    sim.step()
    start = sim.summary()["parallel"]
    if rank == 1:
        for name in ("viscosity_and_gravity", "number_density", "pressure_gradient"):
            setattr(sim.scheme, name, slowed(getattr(sim.scheme, name)))
    for _ in range(STEPS):
        sim.step()
    info = sim.summary()["parallel"]
    report(comm, {"start": start, "end": info, "scales": sim.cost.rank_scales().tolist(),
                  "calibrations": sim.cost.calibrations})


if __name__ == "__main__":
    run_main(main)
