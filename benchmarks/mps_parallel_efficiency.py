"""Strong-scaling efficiency of the distributed MPS driver, measured by alternation in one
``mpiexec`` (DESIGN.md section 7: measured, never a timed test).

What it measures. On a shared VM whose speed drifts by tens of percent within a minute, a
serial run and a 2-rank run made a minute apart compare the machine's moods as much as the
code. Here one ``mpiexec -n R`` holds both: the serial
:class:`~mps_core.simulation.Simulation` on rank 0 and the
:class:`~mps_core.parallel.driver.ParallelSimulation` on all ranks, built from the same case
(``mps_scaling._case``: the 3D dam break in a channel ``--breadth-cells`` l0 wide, l0 = a /
``--resolution``), and the script alternates blocks of ``--block`` steps: the serial run on
rank 0 (the other ranks sleep in a polled ``Ibarrier``, leaving their cores idle, as in a
serial run), then the distributed run on all ranks. Both runs step through the same states
(the driver equals the serial run to the bit), so block k of either does the same work.
Reported: ``efficiency`` = sum of serial block times / (R x sum of distributed block
times), and the median and quartiles of the per-block ratios.

``--ceiling`` adds a third block type: every rank steps its own serial copy of the whole
case at once, as R independent jobs would. The block lasts as long as its slowest copy, so
``concurrency`` = sum of serial block times / sum of those slowest times is what this
machine gives R independent runs against one alone (a run that waits for its slowest rank
at every exchange does no better), and ``efficiency_vs_concurrent_serial`` = sum of
slowest-copy times / (R x sum of distributed block times) is the distributed run's own
share of the loss.

``--tied`` (with ``--ceiling``) adds a fourth: the same serial copies, but every rank enters
a ``Barrier`` after each phase of the step (viscosity, number density, pressure, gradient)
and at the step's end, where the distributed step exchanges halos or reduces.
``sync_ceiling`` = sum of slowest free copies / sum of tied blocks is what the cores'
independent fluctuations cost a code that synchronises there, whatever its communication;
``efficiency_vs_tied_copies`` = sum of tied blocks / (R x sum of distributed blocks) is the
loss that remains the code's own (halo packing, the decomposition, the reductions'
latency, imbalance). Block k of the free copies and block k of the tied ones both start
from the state the serial run had at its block k (the copy's state is kept before the free
block and loaded again before the tied one, outside the clocks; ``same_time_twin`` checks
that the copies end on the serial run's time), so every block type does the same work.

``--sites`` also times every collective of the distributed run's timed blocks by the
driver function that called it (``collective_sites_per_rank``: ms and calls per step). A
collective lasts as long as its wait for the slowest rank, so this says at which
synchronisation point the ranks lose their time. The per-rank phase timers of every run
cover the timed blocks (not the warm-up).

How to run it (the 305 k-particle case of ``docs/parallel.md``; without ``mpiexec`` the
script launches itself on ``--ranks`` ranks with the mpich wheel's ``mpiexec``)::

    python benchmarks/mps_parallel_efficiency.py --resolution 56 --ceiling --tied \\
        --rebuild auto --warmup 1500 --blocks 16 --block 10 --fuse-viscosity --sites \\
        --out benchmarks/results/mps_parallel_efficiency.json
    python benchmarks/mps_parallel_efficiency.py --blocks 20 --block 5   # a quick 65 k run

What it writes: one JSON file (``--out``, default
``benchmarks/results/mps_parallel_efficiency.json``) with the figures above, every block's
time, the phase timers per rank and the driver's ``parallel_stats()``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_parallel_efficiency.json"


def _idle_until_all(comm) -> None:
    """Enter a barrier and sleep-poll it (no busy wait) until every rank has entered."""
    req = comm.Ibarrier()
    while not req.Test():
        time.sleep(2e-4)


class TimedComm:
    """The communicator of the distributed run, timing each collective by the driver
    function that called it (``--sites``): seconds and calls per site while ``on``. A
    collective's time is mostly the wait for the slowest rank, so the table says at which
    synchronisation points a run loses its time."""

    TIMED = frozenset(("Allreduce", "Allgather", "Alltoall", "Alltoallv", "Bcast",
                       "allgather", "allreduce", "bcast"))
    #: frames of these files are helpers; the site is the first caller outside them
    HELPERS = ("comm.py", "buffers.py")

    def __init__(self, comm) -> None:
        self._comm = comm
        self.on = False
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def _site(self, name: str) -> str:
        frame = sys._getframe(2)
        while frame is not None and frame.f_code.co_filename.endswith(self.HELPERS):
            frame = frame.f_back
        where = "?" if frame is None else \
            f"{Path(frame.f_code.co_filename).stem}.{frame.f_code.co_name}"
        return f"{name} in {where}"

    def __getattr__(self, name: str):
        attr = getattr(self._comm, name)
        if name not in self.TIMED:
            return attr

        def timed(*a, **kw):
            if not self.on:
                return attr(*a, **kw)
            site = self._site(name)
            t0 = time.perf_counter()
            try:
                return attr(*a, **kw)
            finally:
                self.seconds[site] = self.seconds.get(site, 0.0) + time.perf_counter() - t0
                self.calls[site] = self.calls.get(site, 0) + 1
        return timed


def worker(args: argparse.Namespace) -> dict | None:
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from mps_scaling import _case

    from mps_core.parallel.comm import get_comm
    from mps_core.parallel.driver import ParallelSimulation
    from mps_core.simulation import Simulation

    comm = get_comm()
    rank, size = comm.Get_rank(), comm.Get_size()
    parts, params = _case(args.resolution, args.breadth_cells, args.threads, args.scheme,
                          args.rebuild, args.fuse_viscosity)
    n = parts.size
    serial = None
    if rank == 0:
        serial = Simulation(*_case(args.resolution, args.breadth_cells, args.threads,
                                   args.scheme, args.rebuild, args.fuse_viscosity))
    timed = TimedComm(comm) if args.sites else None
    par = ParallelSimulation(parts, params, comm=timed if timed is not None else comm)
    twin = None
    if args.ceiling:  # every rank's own serial copy, for the blocks of independent runs
        twin = Simulation(*_case(args.resolution, args.breadth_cells, args.threads,
                                 args.scheme, args.rebuild, args.fuse_viscosity))

    def serial_block(steps: int) -> float:
        t = 0.0
        if rank == 0:
            t0 = time.perf_counter()
            for _ in range(steps):
                serial.step()
            t = time.perf_counter() - t0
        _idle_until_all(comm)
        return t

    def ceiling_block(steps: int) -> float:
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            twin.step()
        t = time.perf_counter() - t0
        _idle_until_all(comm)
        return t

    tied = [False]
    if args.tied:
        def synced(phase):
            def at_sync_point(*a, **kw):
                out = phase(*a, **kw)
                if tied[0]:
                    comm.Barrier()
                return out
            return at_sync_point

        for name in ("viscosity_and_gravity", "number_density", "pressure",
                     "pressure_gradient"):
            setattr(twin.scheme, name, synced(getattr(twin.scheme, name)))

    def tied_block(steps: int) -> float:
        tied[0] = True
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            twin.step()
            comm.Barrier()
        t = time.perf_counter() - t0
        tied[0] = False
        return t

    def parallel_block(steps: int, timing: bool = False) -> float:
        comm.Barrier()
        if timed is not None:
            timed.on = timing
        t0 = time.perf_counter()
        for _ in range(steps):
            par.step()
        if timed is not None:
            timed.on = False
        comm.Barrier()
        return time.perf_counter() - t0

    serial_block(args.warmup)
    parallel_block(args.warmup)
    if twin is not None:
        ceiling_block(args.warmup)
    for sim in (serial, par, twin):  # the timers of the timed blocks only
        if sim is not None:
            sim.timers = dict.fromkeys(sim.timers, 0.0)
    ts, tp, tc, tt = [], [], [], []
    for _ in range(args.blocks):
        ts.append(serial_block(args.block))
        tp.append(parallel_block(args.block, timing=True))
        if twin is not None:
            start = twin.state_dict() if args.tied else None  # (arrays copied out)
            tc.append(comm.gather(ceiling_block(args.block), root=0))
        if args.tied:
            twin.load_state_dict(start)  # block k again, from the serial run's state
            tt.append(tied_block(args.block))
    summary = par.summary()  # collective
    par_timers = comm.gather(dict(par.timers), root=0)
    steps = args.blocks * args.block
    sites = comm.gather(None if timed is None else {
        site: {"ms_per_step": 1e3 * sec / steps, "calls_per_step": timed.calls[site] / steps}
        for site, sec in sorted(timed.seconds.items(), key=lambda kv: -kv[1])}, root=0)
    twin_timers = comm.gather(dict(twin.timers) if twin is not None else None, root=0)
    if rank:
        return None
    ts, tp = np.array(ts), np.array(tp)
    ratio = ts / (size * tp)
    ceiling = {}
    if twin is not None:
        tc = np.array(tc)  # blocks x ranks: each rank's own serial copy, all at once
        slowest = tc.max(axis=1)
        ceiling = {"ceiling_block_s": tc.tolist(),
                   "ceiling_s_per_step": float(slowest.sum() / (args.blocks * args.block)),
                   "concurrency": float(ts.sum() / slowest.sum()),
                   "efficiency_vs_concurrent_serial": float(slowest.sum() / (size * tp.sum())),
                   "ceiling_timers_s_per_rank": twin_timers}
        if args.tied:
            tt = np.array(tt)  # every rank leaves the block at its last Barrier together
            ceiling.update({"tied_s_per_step": float(tt.sum() / (args.blocks * args.block)),
                            "sync_ceiling": float(slowest.sum() / tt.sum()),
                            "efficiency_vs_tied_copies": float(tt.sum() / (size * tp.sum()))})
        ceiling["same_time_twin"] = bool(twin.time == par.time)
    return {"particles": n, "ranks": size, "scheme": args.scheme, "rebuild": args.rebuild,
            "fuse_viscosity": bool(args.fuse_viscosity),
            "warmup": args.warmup, "blocks": args.blocks, "block_steps": args.block,
            "serial_s_per_step": float(ts.sum() / (args.blocks * args.block)),
            "parallel_s_per_step": float(tp.sum() / (args.blocks * args.block)),
            "efficiency": float(ts.sum() / (size * tp.sum())),
            "efficiency_block_median": float(np.median(ratio)),
            "efficiency_block_quartiles": [float(np.percentile(ratio, 25)),
                                           float(np.percentile(ratio, 75))],
            "serial_block_s": ts.tolist(), "parallel_block_s": tp.tolist(),
            "same_time": bool(serial.time == par.time),
            "parallel": summary["parallel"], "serial_timers_s": dict(serial.timers),
            "parallel_timers_s_per_rank": par_timers, **ceiling,
            **({"collective_sites_per_rank": sites} if args.sites else {})}


def worker_or_launch(worker_fn, args: argparse.Namespace, argv: list[str] | None,
                     script: Path) -> dict | None:
    """In a ``--worker`` process, run ``worker_fn(args)`` and print rank 0's ``RESULT``
    line (returns None); else launch the workers (:func:`launch_workers`) and return
    their result (None if they failed)."""
    if args.worker:
        result = worker_fn(args)
        if result is not None:
            sys.stdout.write("RESULT " + json.dumps(result) + "\n")
        return None
    return launch_workers(script, argv if argv is not None else sys.argv[1:], args.ranks,
                          args.threads)


def launch_workers(script: Path, argv: list[str], ranks: int, threads: int) -> dict | None:
    """Run ``script --worker ARGV`` on ``ranks`` ranks of the mpich wheel's ``mpiexec``
    (``threads`` numba threads each) and return rank 0's ``RESULT`` line with the start
    time, the machine and the command added; None (and the output on stderr) if it
    failed."""
    mpiexec = Path(sys.executable).parent / "mpiexec"
    cmd = [str(mpiexec), "-n", str(ranks), sys.executable, str(script.resolve()),
           "--worker", *argv]
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    started = datetime.now(UTC).isoformat(timespec="seconds")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or len(lines) != 1:
        print(f"{script.stem}: {' '.join(cmd)} failed ({proc.returncode}):\n"
              f"{proc.stdout}\n{proc.stderr}", file=sys.stderr)
        return None
    result = json.loads(lines[0][len("RESULT "):])
    result.update(started=started, threads_per_rank=threads,
                  load_average_1min_after=os.getloadavg()[0],
                  machine={"node": platform.node(), "cpus": os.cpu_count(),
                           "python": platform.python_version()},
                  command=" ".join(["python", f"benchmarks/{script.name}", *argv]))
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--resolution", type=int, default=24, help="a / l0 (24: 65k particles)")
    p.add_argument("--breadth-cells", type=int, default=16)
    p.add_argument("--threads", type=int, default=1, help="numba threads per rank")
    p.add_argument("--scheme", default="emps", choices=["emps", "simps"])
    p.add_argument("--rebuild", default="step", choices=["step", "auto", "relative"])
    p.add_argument("--fuse-viscosity", action="store_true",
                   help="E-MPS with the viscous term in the gradient pass (Params.fuse_viscosity)")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--blocks", type=int, default=20)
    p.add_argument("--block", type=int, default=5, help="steps per block")
    p.add_argument("--ceiling", action="store_true",
                   help="also alternate blocks in which every rank steps its own serial copy "
                        "of the case at once (what the machine gives independent runs)")
    p.add_argument("--tied", action="store_true",
                   help="with --ceiling: also blocks of the serial copies synchronised at "
                        "the distributed step's points (the machine's ceiling for a code "
                        "that synchronises there)")
    p.add_argument("--sites", action="store_true",
                   help="time the distributed run's collectives by the driver function that "
                        "calls them (where the ranks wait for each other)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.tied and not args.ceiling:
        p.error("--tied needs --ceiling (the free copies it is compared with)")
    result = worker_or_launch(worker, args, argv, Path(__file__))
    if result is None:
        return 0 if args.worker else 1
    from tsunami_io.atomic import write_json_atomic

    write_json_atomic(args.out, result)
    q = result["efficiency_block_quartiles"]
    print(f"mps_parallel_efficiency: {result['scheme']} {result['rebuild']}, {args.ranks} ranks: "
          f"serial {result['serial_s_per_step'] * 1e3:.1f} ms/step, distributed "
          f"{result['parallel_s_per_step'] * 1e3:.1f} ms/step, efficiency "
          f"{result['efficiency']:.3f} (blocks: median {result['efficiency_block_median']:.3f},"
          f" quartiles {q[0]:.3f}-{q[1]:.3f})"
          + (f"; concurrency {result['concurrency']:.3f}, against the concurrent serial runs "
             f"{result['efficiency_vs_concurrent_serial']:.3f}" if args.ceiling else "")
          + (f"; synchronised copies {result['sync_ceiling']:.3f} of the free ones, "
             f"against them {result['efficiency_vs_tied_copies']:.3f}" if args.tied else "")
          + f" -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
