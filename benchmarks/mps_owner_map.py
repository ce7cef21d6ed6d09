"""A decomposition's partition and halo tables against the size of the global bucket grid
(issue "Distributed-memory MPS"; DESIGN.md section 7: measured, never a timed test).

At a fixed load per rank the global grid grows with the rank count. A partition held as
an owner array ``owner[nbuckets]`` (and computed on every rank from the bucket weights
reduced over the grid) costs every rank memory and time for every bucket of the domain
at every repartition; the RCB cut tree (:mod:`mps_core.parallel.ownermap`) costs each
rank its own particles and buckets. Case: a jittered lattice block of ``--cells``³
particles (l0 = 1, list radius 2.31 l0) over the ranks of the launch, in domain boxes that
reach ``--factors`` x the block's side along x and y (the empty buckets stand for the other
ranks' parts of a larger run); per box, ``--repeats`` decompositions from scratch
(``Decomposition.rebuild`` with no partition: partition, migration, halo tables, ghosts,
sort) and full halo-plan builds, each rank's median. RCB gives the empty space beyond
the block to the last rank, so its own part stays the size of the grid; the other ranks'
parts do not. On code without the cut tree the script runs the same calls, so two trees
compare side by side.

    mpiexec -n 2 python benchmarks/mps_owner_map.py   # -> benchmarks/results/mps_owner_map.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_owner_map.json"


def _map_bytes(owner) -> int:
    """Bytes of the partition a rank holds."""
    if isinstance(owner, np.ndarray):
        return int(owner.nbytes)
    return int(sum(v.nbytes for v in vars(owner).values() if isinstance(v, np.ndarray)))


def measure(comm, cells: int, factor: float, repeats: int, method: str) -> dict:
    from mps_core.neighbours import BucketGrid
    from mps_core.parallel import Decomposition, HaloPlan
    from mps_core.particles import Particles

    rank, size = comm.Get_rank(), comm.Get_size()
    rng = np.random.default_rng(3)
    axis = np.arange(cells, dtype=float)
    x = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    x += rng.uniform(-0.1, 0.1, x.shape)
    gid = np.arange(x.shape[0], dtype=np.int64)
    mine = gid % size == rank
    p = Particles.from_positions(x[mine])
    p.gid = gid[mine]
    radius = 2.31
    hi = np.array([factor * cells, factor * cells, cells], dtype=float)
    grid = BucketGrid.covering(np.zeros(3), hi, radius)
    dec = Decomposition(grid, comm, method, layers=2)
    dec.rebuild(p, sort=True)  # the first partition and the migration
    total, phases, plans = [], [], []
    for _ in range(repeats):
        dec.owner = None
        dec.timers = dict.fromkeys(dec.timers, 0.0)
        comm.Barrier()
        t0 = time.perf_counter()
        dec.rebuild(p, sort=True)
        total.append(time.perf_counter() - t0)
        phases.append(dict(dec.timers))
        plan = dec.halo.plan
        t0 = time.perf_counter()
        HaloPlan.build(grid.shape, dec.owner, rank, size, plan.counts, 2)
        plans.append(time.perf_counter() - t0)

    def per_rank(value) -> list:
        return comm.allgather(value)

    def median_ms(values: list[float]) -> list[float]:
        return per_rank(float(np.median(values)) * 1e3)

    return {"factor": factor, "particles": int(x.shape[0]), "grid_buckets": grid.count,
            "owned_particles": per_rank(int(dec.n_owned)),
            "owned_buckets": per_rank(int(dec.halo.plan.mine.size)
                                      if hasattr(dec.halo.plan, "mine") else
                                      int(np.count_nonzero(dec.owner == rank))),
            "decomposition_ms": median_ms(total),
            "phases_ms": {k: median_ms([ph[k] for ph in phases]) for k in phases[0]},
            "halo_plan_build_ms": median_ms(plans),
            "partition_bytes": per_rank(_map_bytes(dec.owner)),
            "plan_counts_bytes": per_rank(int(dec.halo.plan.counts.nbytes)),
            "owner_map": type(dec.owner).__name__}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=34, help="lattice block side (34: 39,304)")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 4.0, 16.0, 48.0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--method", default="rcb")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    rows = [measure(comm, args.cells, f, args.repeats, args.method) for f in args.factors]
    if comm.Get_rank() != 0:
        return 0
    result = {"benchmark": "mps_owner_map",
              "started": datetime.now(UTC).isoformat(timespec="seconds"),
              "command": " ".join([f"mpiexec -n {comm.Get_size()} python",
                                   "benchmarks/mps_owner_map.py",
                                   *(argv if argv is not None else sys.argv[1:])]),
              "machine": {"node": platform.node(), "cpus": os.cpu_count(),
                          "python": platform.python_version()},
              "ranks": comm.Get_size(), "method": args.method,
              "threads": int(os.environ["NUMBA_NUM_THREADS"]), "rows": rows}
    from swe_stage.atomic import write_json_atomic

    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, result)
    for r in rows:
        def ranks(v, fmt="{:.1f}"):
            return "/".join(fmt.format(x) for x in v)
        print(f"box x{r['factor']:g}: grid {r['grid_buckets']:,} buckets, owned "
              f"{ranks(r['owned_buckets'], '{:,}')}; decomposition "
              f"{ranks(r['decomposition_ms'])} ms (partition and migration "
              f"{ranks(r['phases_ms']['balance'])}), plan build "
              f"{ranks(r['halo_plan_build_ms'])} ms; partition "
              f"{ranks(r['partition_bytes'], '{:,}')} B, plan counts "
              f"{ranks(r['plan_counts_bytes'], '{:,}')} B ({r['owner_map']}; per rank)",
              file=sys.stderr)
    print(f"mps_owner_map: -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
