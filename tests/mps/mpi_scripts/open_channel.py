"""The open channel (inflow and level outflow strips) on the ranks of ``mpiexec``:
argument the output directory, ``--steps N``, ``--dim d``, ``--scheme s``; rank 0 writes
the final particles by gid (``open_<n>ranks.npz``) and the strips' summary."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import report, run_main, world

from mps_core.boundaries.channel import open_channel
from mps_core.parallel.driver import ParallelSimulation
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import FIELDS

L0, H, U = 0.05, 0.5, 0.5


def case(dim: int, scheme: str):
    """The channel of tests/mps/test_open_boundaries.py (2D: 2 m; 3D: 0.6 x 0.2 m)."""
    params = Params(l0=L0, dim=dim, c=sound_speed_for_depth(H), scheme=scheme,
                    rebuild="auto")
    if dim == 2:
        return open_channel(params, H, 2.0, U)
    return open_channel(params, H, 0.6, U, breadth=0.2)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--scheme", default="emps")
    args = ap.parse_args()
    comm, rank, size = world()
    particles, strips, params = case(args.dim, args.scheme)
    sim = ParallelSimulation(particles, params, comm=comm, boundaries=strips, cost=None)
    for _ in range(args.steps):
        sim.step()
    summary = sim.summary()
    full = sim.gather()
    if full is not None:
        order = np.argsort(full.gid, kind="stable")
        np.savez(args.out / f"open_{size}ranks.npz",
                 **{f: getattr(full, f)[order] for f in FIELDS})
    report(comm, {"open_boundaries": summary["open_boundaries"], "time": sim.time,
                  "steps": sim.step_count, "decompositions": sim.decompositions})


if __name__ == "__main__":
    run_main(main)
