"""The two rebuild tests of a kept neighbour list side by side (``Params.rebuild_check``:
``absolute``, the half-skin rule, against ``relative``, :mod:`mps_core.skin`), serially and
on R ranks, in one ``mpiexec -n R`` (DESIGN.md section 7: measured, never a timed test).

Four runs of the same case (``mps_scaling._case``, ``rebuild = "auto"``, skin 0.1 re) step
in alternating blocks of ``--block`` steps after ``--warmup`` steps each: the serial
:class:`~mps_core.simulation.Simulation` with either test on rank 0 (the other ranks idle in
a polled barrier), then the :class:`~mps_core.parallel.driver.ParallelSimulation` with
either test on all ranks, so that all four see the same moments of a drifting VM.
Reported per run: seconds per step over the blocks, steps per list rebuild, relative tests
per step, the phase timers over the blocks (the distributed ones per rank), and the time
of one relative test; the speed-up of ``relative`` over ``absolute``, serial and
distributed.

    python benchmarks/mps_rebuild_check.py --warmup 1500 --blocks 40 \\
        --out benchmarks/results/mps_rebuild_check.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_rebuild_check.json"
CHECKS = ("absolute", "relative")


def worker(args: argparse.Namespace) -> dict | None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from mps_scaling import _case
    from mps_scaling_alternate import _idle_until_all

    from mps_core.parallel.comm import get_comm
    from mps_core.parallel.driver import ParallelSimulation
    from mps_core.simulation import Simulation
    from mps_core.skin import RelativeCheck

    comm = get_comm()
    rank, size = comm.Get_rank(), comm.Get_size()
    spent = {"s": 0.0, "calls": 0}
    bound = RelativeCheck.bound

    def timed_bound(self, *a, **kw):  # the relative tests' own time, every run's
        t0 = time.perf_counter()
        try:
            return bound(self, *a, **kw)
        finally:
            spent["s"] += time.perf_counter() - t0
            spent["calls"] += 1

    RelativeCheck.bound = timed_bound

    def case(check):
        parts, params = _case(args.resolution, args.breadth_cells, args.threads, "emps",
                              "relative" if check == "relative" else "auto")
        return parts, params

    serial = {c: Simulation(*case(c)) for c in CHECKS} if rank == 0 else {}
    par = {c: ParallelSimulation(*case(c), comm=comm) for c in CHECKS}

    def serial_block(check, steps):
        t = 0.0
        if rank == 0:
            t0 = time.perf_counter()
            for _ in range(steps):
                serial[check].step()
            t = time.perf_counter() - t0
        _idle_until_all(comm)
        return t

    def parallel_block(check, steps):
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            par[check].step()
        comm.Barrier()
        return time.perf_counter() - t0

    for c in CHECKS:
        serial_block(c, args.warmup)
        parallel_block(c, args.warmup)
    mark = {}
    for c in CHECKS:
        for run, sims in (("serial", serial), ("distributed", par)):
            if c in sims:
                s = sims[c]
                mark[run, c] = (s.rebuilds, s._relative.evaluations)
                for k in s.timers:
                    s.timers[k] = 0.0
    spent.update(s=0.0, calls=0)
    times = {(run, c): 0.0 for run in ("serial", "distributed") for c in CHECKS}
    test_s = {(run, c): 0.0 for run in ("serial", "distributed") for c in CHECKS}
    test_calls = dict.fromkeys(test_s, 0)
    for _ in range(args.blocks):
        for c in CHECKS:
            for run, block in (("serial", serial_block), ("distributed", parallel_block)):
                before = (spent["s"], spent["calls"])
                times[run, c] += block(c, args.block)
                test_s[run, c] += spent["s"] - before[0]
                test_calls[run, c] += spent["calls"] - before[1]
    steps = args.blocks * args.block
    out = {}
    for run, sims in (("serial", serial), ("distributed", par)):
        for c in CHECKS:
            timers = dict(sims[c].timers) if c in sims else None
            timers = comm.gather(timers, root=0) if run == "distributed" else timers
            if rank:
                continue
            s = sims[c] if c in sims else None
            rebuilds = s.rebuilds - mark[run, c][0]
            calls = test_calls[run, c]
            out[f"{run}_{c}"] = {
                "s_per_step": times[run, c] / steps,
                "steps_per_rebuild": steps / max(rebuilds, 1),
                "relative_tests_per_step": (s._relative.evaluations - mark[run, c][1]) / steps,
                "relative_test_s": test_s[run, c] / calls if calls else 0.0,
                "timers_s_per_step": ({k: v / steps for k, v in timers.items()}
                                      if run == "serial" else
                                      [{k: v / steps for k, v in t.items()} for t in timers]),
                "time": s.time}
    if rank:
        return None
    for run in ("serial", "distributed"):
        out[f"{run}_speedup_relative_over_absolute"] = (
            out[f"{run}_absolute"]["s_per_step"] / out[f"{run}_relative"]["s_per_step"])
    n = serial["absolute"].particles.size
    return {"particles": n, "ranks": size, "warmup": args.warmup, "blocks": args.blocks,
            "block_steps": args.block, "resolution": args.resolution,
            "breadth_cells": args.breadth_cells, **out}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--resolution", type=int, default=24, help="a / l0 (24: 65k particles)")
    p.add_argument("--breadth-cells", type=int, default=16)
    p.add_argument("--threads", type=int, default=1, help="numba threads per rank")
    p.add_argument("--warmup", type=int, default=1500, help="steps before the blocks")
    p.add_argument("--blocks", type=int, default=40)
    p.add_argument("--block", type=int, default=5, help="steps per block")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    from mps_scaling_alternate import worker_or_launch

    result = worker_or_launch(worker, args, argv, Path(__file__))
    if result is None:
        return 0 if args.worker else 1
    from swe_stage.atomic import write_json_atomic

    write_json_atomic(args.out, result)
    for run in ("serial", "distributed"):
        a, r = result[f"{run}_absolute"], result[f"{run}_relative"]
        print(f"mps_rebuild_check {run}: absolute {a['s_per_step'] * 1e3:.2f} ms/step "
              f"(a rebuild every {a['steps_per_rebuild']:.2f} steps), relative "
              f"{r['s_per_step'] * 1e3:.2f} ms/step (every {r['steps_per_rebuild']:.2f}; "
              f"{r['relative_tests_per_step']:.2f} tests per step, "
              f"{r['relative_test_s'] * 1e3:.2f} ms each): x"
              f"{result[f'{run}_speedup_relative_over_absolute']:.3f}", file=sys.stderr)
    print(f"-> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
