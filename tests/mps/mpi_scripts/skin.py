"""The relative rebuild test (:mod:`mps_core.skin`) on the ranks of ``mpiexec``: with each
rank holding a share of one global particle set, the collective bound equals the serial
bound over all particles to the bit, for owners by slab, at random (every rank's window
overlapping every other's) and with a rank that owns nothing."""

from __future__ import annotations

import numpy as np
from _common import all_true, report, run_main, world

from mps_core.neighbours import BucketGrid
from mps_core.schemes.kernels import max_displacement
from mps_core.skin import RelativeCheck


def case(dim: int, seed: int):
    rng = np.random.default_rng(seed)
    n = 4000
    b = rng.uniform(0.0, 1.0, (n, dim))
    delta = np.zeros((n, dim))
    delta[:, 0] = 0.02 * b[:, 1] + 0.01 * (b[:, -1] > 0.6)
    delta[:, -1] += 0.01 * np.sin(6.0 * b[:, 0])
    delta += 0.003 * rng.standard_normal((n, dim))
    fixed = b[:, -1] < 0.1  # walls: they never move
    delta[fixed] = 0.0
    moving = ~fixed
    grid = BucketGrid.covering(np.zeros(dim), np.ones(dim), 0.06)
    return b + delta, b, moving, grid


def main():
    comm, rank, size = world()
    result = {}
    for dim in (2, 3):
        x, b, moving, grid = case(dim, 7 + dim)
        n = x.shape[0]
        serial = RelativeCheck().bound(x, b, moving, 0.0, grid)
        top = float(max_displacement(x, b, moving))  # the drivers' absolute test
        owners = {
            "x_slabs": np.minimum((x[:, 0] * size).astype(int), size - 1),
            "random": np.random.default_rng(3).integers(0, size, n),
            "rank_0_empty": 1 + np.random.default_rng(4).integers(0, size - 1, n),
        }
        for name, owner in owners.items():
            mine = owner == rank
            # the rank's rows: its own particles and some of the others' (ghosts, whose
            # ranges their owners send)
            local = mine | (np.random.default_rng(rank).uniform(size=n) < 0.3)
            rows = mine[local]
            got = RelativeCheck().bound(x[local], b[local], moving[local], 0.0, grid,
                                        rows=rows, comm=comm, displacement=top)
            result[f"{dim}d_{name}"] = {
                "same_as_serial": all_true(comm, got == serial and serial > 0.0),
                "serial": serial,
                # the absolute test passes: no exchange, its bound 2 max|Δ| on every rank
                "absolute_passes": all_true(comm, RelativeCheck().bound(
                    x[local], b[local], moving[local], 2.0 * top, grid, rows=rows,
                    comm=comm, displacement=top) == 2.0 * top),
            }
    report(comm, result)


if __name__ == "__main__":
    run_main(main)
