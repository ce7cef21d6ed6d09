"""Strong and weak scaling of the distributed MPS driver from separate runs (DESIGN.md
section 7: measured, never a timed test). On a machine whose speed drifts, the strong
scaling of ``mps_parallel_efficiency.py`` (serial and distributed blocks alternated in one
``mpiexec``) is the sounder figure; this script also gives weak scaling and the halo's
measured costs, and its runs are the inputs of ``mps_cost_model.py``.

Case: the E-MPS 3D dam break (column a x 2a high against the left wall of a 4.5 a tank,
``--breadth`` l0 wide, l0 = a / ``--resolution``, collision model on, lists every step),
stepped by :class:`mps_core.parallel.driver.ParallelSimulation` under ``mpiexec -n R``
with ``--threads`` numba threads per rank, after ``--warmup`` steps (JIT cache loads,
the first partition):

* strong: the same case on every rank count; efficiency = T_serial / (R T_R);
* weak: the channel ``R x --breadth`` wide on R ranks (the particles per rank stay about
  the same). Its work is not exactly R times the narrow channel's (the end walls do not
  widen), so the ideal time is the wide channel's serial time over R, and efficiency =
  T_serial(wide) / (R T_R(wide));
* ceiling: R independent serial runs at the same time (``mpiexec -n R`` of the serial
  driver, no communication): what the cores give when all are busy (shared cache, memory
  bandwidth, clock), the best a decomposition could reach here.

Both schemes (``--schemes emps simps``): E-MPS, and SI-MPS with the distributed PPE.

Reported per run: seconds per step (the slowest rank), particle-steps per second, the
compute imbalance (max/mean - 1 over the ranks of the seconds in the kernels: viscosity,
collision, pressure, gradient and list build, halo refreshes excluded; the waits of the
others show in ``halo``, ``other``, ``decomposition`` and ``collectives``) and the load model's, the
phases (largest over the ranks; ``halo``: ghost refreshes between rebuilds,
``decomposition``: migration, balancing, halo tables, ghost exchange, with its parts), the
shares of communication and decomposition in the step, ghosts per rank, rebalances and
migrated particles; plus the serial :class:`~mps_core.simulation.Simulation` on one rank
(the baseline of the speedups). The 1-minute load average before and after is stored with
the results; the script refuses to start when it exceeds ``--max-load`` (default 0.5), as
other work on the cores would be measured too.

``--repeats`` rounds each run one of every configuration in turn, so the ratios can be
taken per round (``efficiency_paired``) and between the fastest runs
(``efficiency_fastest``) as well as between the medians.

How to run it (the figures of ``docs/parallel.md``)::

    python benchmarks/mps_scaling.py --max-load 9 --repeats 5 --schemes emps \\
        --out benchmarks/results/mps_scaling.json
    python benchmarks/mps_scaling.py --max-load 9 --repeats 3 --schemes simps --steps 10 \\
        --out benchmarks/results/mps_scaling_simps.json
    python benchmarks/mps_scaling.py --repeats 1 --schemes emps --out /tmp/scaling.json
    python benchmarks/mps_scaling.py --ranks 1 2 4 --resolution 32 --steps 40 --out /tmp/s.json

What it writes: one JSON file (``--out``, default ``benchmarks/results/mps_scaling.json``)
with, per scheme, the serial run, the ceiling, the strong and the weak series (seconds per
step, efficiencies, phases, ghosts, rebalances, the halo's measured refresh and reduction
costs), the load average and the command.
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
#: the phases that are kernel work (no waits): the compute imbalance is theirs
COMPUTE_PHASES = ("viscosity", "collision", "pressure", "pressure_gradient", "neighbour")
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_scaling.json"


def _case(resolution: int, breadth_cells: int, threads: int, scheme: str = "emps",
          rebuild: str = "step", fused: bool = False):
    from mps_core.geometry import dam_break
    from mps_core.params import Params, sound_speed_for_depth

    a = 0.1
    l0 = a / resolution
    skin = 0.1  # Params' default skin (in 'step' mode it only widens the list)
    # 'relative': 'auto' with the relative rebuild test (mps_core.skin)
    check = dict(rebuild_check="relative") if rebuild == "relative" else {}
    params = Params(l0=l0, dim=3, c=sound_speed_for_depth(2 * a), threads=threads,
                    scheme=scheme, rebuild="auto" if rebuild == "relative" else rebuild,
                    skin=skin, fuse_viscosity=fused, **check)
    parts = dam_break(a, l0, params.re_max, dim=3, tank_length=4.5 * a,
                      breadth=breadth_cells * l0)
    return parts, params


def worker(args: argparse.Namespace) -> None:
    """One run under mpiexec: rank 0 prints one JSON line."""
    import numpy as np

    from mps_core.parallel.comm import get_comm
    from mps_core.parallel.driver import ParallelSimulation
    from mps_core.simulation import Simulation

    comm = get_comm()
    parts, params = _case(args.resolution, args.breadth_cells, args.threads, args.scheme,
                          args.rebuild)
    n = parts.size
    if args.serial:
        sim = Simulation(parts, params)
    else:
        sim = ParallelSimulation(parts, params, comm=comm, method=args.method,
                                 threshold=args.threshold)
    for _ in range(args.warmup):
        sim.step()
    sim.timers = dict.fromkeys(sim.timers, 0.0)
    if not args.serial:
        sim.dec.timers = dict.fromkeys(sim.dec.timers, 0.0)
        comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        sim.step()
    if not args.serial:
        comm.Barrier()
    wall = time.perf_counter() - t0
    summary = sim.summary()
    halo_cost = None if args.serial or comm.Get_size() == 1 else _halo_cost(sim, comm)
    compute = sum(sim.timers[k] for k in COMPUTE_PHASES)
    computes = [compute] if args.serial else comm.allgather(compute)
    if args.serial and comm.Get_size() > 1:  # the ceiling: independent serial runs at once
        walls = comm.allgather(wall)
        if comm.Get_rank():
            return
        wall = max(walls)
    if args.serial or comm.Get_rank() == 0:
        timers = summary["timers"]
        out = {"particles": n, "fluid": summary["counts"]["fluid"], "steps": args.steps,
               "wall_s": wall, "s_per_step": wall / args.steps,
               "particle_steps_per_s": n * args.steps / wall,
               "phases_s": timers,
               "compute_s_per_rank": computes,
               "compute_imbalance": float(max(computes) / (sum(computes) / len(computes))
                                          - 1.0) if sum(computes) else 0.0}
        if not args.serial:
            par = summary["parallel"]
            comm_s = timers["halo"] + par["decomposition_s"]["ghosts"] + \
                timers.get("collectives", 0.0)
            out.update(
                ghosts_per_rank=par["ghosts"], owned_per_rank=par["owned"],
                model_imbalance=par["imbalance"],
                rebalances=par["rebalances"], migrated=par["migrated"],
                decomposition_parts_s=par["decomposition_s"],
                share={"communication": comm_s / wall,
                       "halo_refresh": timers["halo"] / wall,
                       "collectives": timers.get("collectives", 0.0) / wall,
                       "decomposition": timers["decomposition"] / wall,
                       "tables": par["decomposition_s"]["tables"] / wall,
                       "balance_and_migration": par["decomposition_s"]["balance"] / wall,
                       "ghost_exchange": par["decomposition_s"]["ghosts"] / wall,
                       "neighbour_lists": timers["neighbour"] / wall})
            out["ghost_fraction"] = float(np.sum(par["ghosts"]) / n)
            out["halo_cost"] = halo_cost
        sys.stdout.write("RESULT " + json.dumps(out) + "\n")
        sys.stdout.flush()


def _halo_cost(sim, comm, repeats: int = 50) -> dict:
    """Seconds per halo refresh of 8 bytes (p) and of 48 bytes (x, v) per ghost, the
    ranks in step (a barrier before each timing), and of a one-number Allreduce: the
    latency a and the per-byte cost of t = a + bytes / B, for the cost model."""
    import numpy as np

    from mps_core.parallel.comm import allreduce_max

    pt = sim.particles
    ghosts = int(pt.size - sim.n_owned)
    total_ghosts = int(np.sum(comm.allgather(ghosts)))
    out = {"ghosts_per_rank": comm.allgather(ghosts), "repeats": repeats}
    for key, names in (("p_s", ("p",)), ("xv_s", ("x", "v"))):
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(repeats):
            sim.dec.exchange_fields(pt, names)
        out[key] = float(allreduce_max(np.array([(time.perf_counter() - t0) / repeats]),
                                       comm)[0])
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(4 * repeats):
        allreduce_max(np.zeros(1), comm)
    out["allreduce_s"] = (time.perf_counter() - t0) / (4 * repeats)
    # t = a + bytes_per_ghost * ghosts / B over the two sizes (mean ghosts per rank)
    g = total_ghosts / comm.Get_size()
    per_byte = (out["xv_s"] - out["p_s"]) / (40.0 * g) if g else 0.0
    out["bandwidth_B_per_s"] = 1.0 / per_byte if per_byte > 0 else None
    out["latency_s"] = out["p_s"] - 8.0 * g * per_byte
    return out


def _run(nprocs: int, args: argparse.Namespace, breadth_cells: int, serial: bool,
         scheme: str) -> dict:
    mpiexec = Path(sys.executable).parent / "mpiexec"
    cmd = [str(mpiexec), "-n", str(nprocs), sys.executable, str(Path(__file__).resolve()),
           "--worker", "--resolution", str(args.resolution), "--breadth-cells",
           str(breadth_cells), "--threads", str(args.threads), "--steps", str(args.steps),
           "--warmup", str(args.warmup), "--method", args.method, "--threshold",
           str(args.threshold), "--scheme", scheme, "--rebuild", args.rebuild]
    if serial:
        cmd.append("--serial")
    env = dict(os.environ, NUMBA_NUM_THREADS=str(args.threads),
               OMP_NUM_THREADS=str(args.threads),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or len(lines) != 1:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n"
                           f"{proc.stderr}")
    return json.loads(lines[0][len("RESULT "):])


def _median(runs: list[dict]) -> dict:
    """The run of median seconds per step of the repeats of one configuration, with every
    repeat's time."""
    ranked = sorted(runs, key=lambda r: r["s_per_step"])
    out = dict(ranked[len(ranked) // 2])
    out["s_per_step_repeats"] = [r["s_per_step"] for r in ranked]
    return out


def _rounds(args: argparse.Namespace, specs: dict) -> dict:
    """Every configuration of ``specs`` (name -> arguments of :func:`_run`) run once per
    round, ``--repeats`` rounds: the repeats of one configuration are spread over the whole
    series, so a slow spell of this shared machine hits every configuration alike. Returns
    name -> the list of its runs, in round order."""
    runs = {name: [] for name in specs}
    for _ in range(args.repeats):
        for name, spec in specs.items():
            runs[name].append(_run(spec[0], args, *spec[1:]))
    return runs


def _paired(num: list[dict], den: list[dict], scale: float = 1.0) -> float:
    """Median over the rounds of scale x (num seconds per step / den seconds per step), the
    two runs of a round taken minutes apart at most."""
    ratios = sorted(scale * a["s_per_step"] / b["s_per_step"]
                    for a, b in zip(num, den, strict=True))
    return float(ratios[len(ratios) // 2])


def _fastest(num: list[dict], den: list[dict], scale: float = 1.0) -> float:
    """scale x (fastest num run / fastest den run): on a shared machine the noise only adds
    time, so the fastest run is the most repeatable estimate of each."""
    return float(scale * min(a["s_per_step"] for a in num)
                 / min(b["s_per_step"] for b in den))


def _series(args: argparse.Namespace, scheme: str) -> dict:
    """Serial baseline, ceiling, strong and weak series of one scheme: each run the median
    of ``--repeats``, the runs interleaved (:func:`_rounds`); efficiencies from the medians,
    as ``efficiency_paired`` the median of the per-round ratios and as
    ``efficiency_fastest`` from the fastest runs."""
    cells = args.breadth_cells
    specs = {"serial": (1, cells, True, scheme)}
    for r in args.ranks:
        if r > 1:
            specs[f"ceiling{r}"] = (r, cells, True, scheme)
            specs[f"wide{r}"] = (1, cells * r, True, scheme)
            specs[f"weak{r}"] = (r, cells * r, False, scheme)
        specs[f"strong{r}"] = (r, cells, False, scheme)
    runs = _rounds(args, specs)
    serial = _median(runs["serial"])
    ceiling, strong, weak = [], [], []
    for r in args.ranks:
        if r > 1:
            run = _median(runs[f"ceiling{r}"])
            run.update(ranks=r, efficiency=serial["s_per_step"] / run["s_per_step"],
                       efficiency_paired=_paired(runs["serial"], runs[f"ceiling{r}"]),
                       efficiency_fastest=_fastest(runs["serial"], runs[f"ceiling{r}"]))
            ceiling.append(run)
            print(f"{scheme} ceiling {r} independent serial runs: {run['s_per_step'] * 1e3:.1f}"
                  f" ms/step, efficiency {run['efficiency']:.2f}", file=sys.stderr)
    for r in args.ranks:
        run = _median(runs[f"strong{r}"])
        run.update(ranks=r, speedup_vs_serial=serial["s_per_step"] / run["s_per_step"],
                   efficiency=serial["s_per_step"] / run["s_per_step"] / r,
                   efficiency_paired=_paired(runs["serial"], runs[f"strong{r}"], 1.0 / r),
                   efficiency_fastest=_fastest(runs["serial"], runs[f"strong{r}"], 1.0 / r))
        strong.append(run)
        print(f"{scheme} strong {r} ranks: {run['s_per_step'] * 1e3:.1f} ms/step, speedup "
              f"{run['speedup_vs_serial']:.2f}, efficiency {run['efficiency']:.2f} "
              f"(paired {run['efficiency_paired']:.2f}, fastest "
              f"{run['efficiency_fastest']:.2f}), communication "
              f"{run['share']['communication']:.1%}, compute imbalance "
              f"{run['compute_imbalance']:.1%}", file=sys.stderr)
    for r in args.ranks:
        wide_runs = runs["serial"] if r == 1 else runs[f"wide{r}"]
        wide = _median(wide_runs)
        run = dict(serial) if r == 1 else _median(runs[f"weak{r}"])
        # the ideal time of the R-times wider channel on R ranks is its serial time / R
        # (its work is not exactly R times the narrow one's: the end walls do not widen)
        run.update(ranks=r, breadth_cells=cells * r,
                   serial_s_per_step=wide["s_per_step"],
                   work_ratio=wide["s_per_step"] / serial["s_per_step"],
                   efficiency=wide["s_per_step"] / (r * run["s_per_step"]),
                   efficiency_paired=1.0 if r == 1 else
                   _paired(wide_runs, runs[f"weak{r}"], 1.0 / r),
                   efficiency_fastest=1.0 if r == 1 else
                   _fastest(wide_runs, runs[f"weak{r}"], 1.0 / r))
        weak.append(run)
        print(f"{scheme} weak {r} ranks: {run['particles']} particles, "
              f"{run['s_per_step'] * 1e3:.1f} ms/step (serial {wide['s_per_step'] * 1e3:.1f}),"
              f" efficiency {run['efficiency']:.2f} (paired {run['efficiency_paired']:.2f}, "
              f"fastest {run['efficiency_fastest']:.2f})",
              file=sys.stderr)
    return {"serial": serial, "ceiling": ceiling, "strong": strong, "weak": weak}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--resolution", type=int, default=24, help="a / l0 (24: 65k particles)")
    p.add_argument("--breadth-cells", type=int, default=16,
                   help="channel breadth in l0 (weak scaling: times the ranks)")
    p.add_argument("--threads", type=int, default=1, help="numba threads per rank")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=5,
                   help="steps before the clock starts ('auto': take enough that the front "
                        "moves and the lists are rebuilt in the measured steps)")
    p.add_argument("--method", default="rcb", choices=["rcb", "sfc", "metis"])
    p.add_argument("--threshold", type=float, default=0.05)
    p.add_argument("--repeats", type=int, default=3,
                   help="runs of every configuration, interleaved (one of each per round); "
                        "the median is reported")
    p.add_argument("--schemes", nargs="+", default=["emps", "simps"],
                   choices=["emps", "simps"])
    p.add_argument("--scheme", default="emps", help=argparse.SUPPRESS)
    p.add_argument("--rebuild", default="step", choices=["step", "auto", "relative"],
                   help="list (and decomposition) every step, as the seed, or 'auto' with a "
                        "skin of 0.1 re (rebuilt when a particle moved 0.05 re), or "
                        "'relative' (auto with the relative rebuild test)")
    p.add_argument("--max-load", type=float, default=0.5,
                   help="refuse to start above this 1-minute load average")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--serial", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    load_before = os.getloadavg()[0]
    if load_before > args.max_load:
        print(f"mps_scaling: load average {load_before:.2f} > {args.max_load}: the machine "
              "is busy, not measuring (raise --max-load to measure anyway)", file=sys.stderr)
        return 3
    started = datetime.now(UTC).isoformat(timespec="seconds")
    schemes = {scheme: _series(args, scheme) for scheme in args.schemes}
    result = {
        "benchmark": "mps_scaling",
        "case": {"name": "dam_break_3d", "schemes": args.schemes, "a_m": 0.1,
                 "resolution": args.resolution, "breadth_cells": args.breadth_cells,
                 "rebuild": args.rebuild, "partition": args.method, "threshold": args.threshold},
        "threads_per_rank": args.threads, "steps": args.steps, "warmup": args.warmup,
        "repeats": args.repeats,
        "machine": {"node": platform.node(), "cpus": os.cpu_count(),
                    "python": platform.python_version()},
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
        "started": started,
        "command": " ".join([Path(sys.executable).name, "benchmarks/mps_scaling.py",
                             *(argv if argv is not None else sys.argv[1:])]),
        "schemes": schemes,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"mps_scaling: -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
