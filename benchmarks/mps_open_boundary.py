"""The cost of the open boundaries: a 3D channel with an inflow and a level outflow strip
against a closed tank of the same particle count, stepped side by side in one process.

Case (``mps_core.boundaries.channel.open_channel``, E-MPS, re = 2.1 l0): water ``--depth``
deep over a flat floor, ``--length`` long and ``--breadth`` wide, l0 = ``--l0``; the open
run has a steady uniform inflow of ``--speed`` at X = 0 and a level outflow at the far end
(the strips' buffer particles created, converted and deleted as the flow passes); the
closed run is a box tank of the same length plus both strips, full of still water, so
that both hold about the same particles. Blocks of ``--block`` steps of each alternate
``--blocks`` times after ``--warmup`` steps (JIT, first lists), with the lists rebuilt
``--rebuild`` (``step``: every step, the open boundaries' life cycle every step too, their
dearest case; ``auto``: at the skin test). Reported: seconds per step of each run, their
ratio (open / closed), the share of the open run's step spent in the boundaries' own work
(``Simulation.boundary_s``: life cycle, prescribed pressures, the strips' motion),
particle-steps per second per core and pairs within re per second per core of the open run
(pairs counted as ``mps_throughput.pass_pairs`` does), and the open run's mass balance.

How to run it (the figure of ``docs/performance.md``)::

    python benchmarks/mps_open_boundary.py --l0 0.02 --length 6.0 --breadth 1.2 \\
        --depth 0.5 --out benchmarks/results/mps_open_boundary.json
    python benchmarks/mps_open_boundary.py --l0 0.05 --length 1.0 --breadth 0.4 \\
        --blocks 2 --block 5 --out /tmp/open.json                      # a quick look

What it writes: one JSON file (``--out``) with the figures above, every block's time, the
case and the command.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _cases(args: argparse.Namespace):
    from mps_core import geometry as G
    from mps_core.boundaries.channel import open_channel
    from mps_core.params import Params, sound_speed_for_depth
    from mps_core.particles import Particles
    from mps_core.simulation import Simulation

    params = Params(l0=args.l0, dim=3, c=sound_speed_for_depth(args.depth), scheme="emps",
                    rebuild=args.rebuild, threads=args.threads)
    pt, bnds, p_open = open_channel(params, args.depth, args.length, args.speed,
                                    breadth=args.breadth)
    open_sim = Simulation(pt, p_open, boundaries=bnds)
    D = bnds[0].depth
    lo, hi = [-D, 0.0, 0.0], [args.length + D, args.breadth, args.depth + 4 * args.l0]
    fluid = G.fluid_block(lo, [hi[0], hi[1], args.depth], args.l0)
    tank = G.box_tank(lo, hi, args.l0, params.re_max)
    closed = Particles.concatenate([fluid, tank])
    closed_sim = Simulation(closed, params.replace(domain_lo=p_open.domain_lo,
                                                   domain_hi=p_open.domain_hi))
    return open_sim, closed_sim


def measure(args: argparse.Namespace) -> dict:
    import numba
    from mps_throughput import pass_pairs

    open_sim, closed_sim = _cases(args)
    for sim in (open_sim, closed_sim):
        for _ in range(args.warmup):
            sim.step()
    times = {"open": [], "closed": []}
    boundary = []
    pairs = []
    for _ in range(args.blocks):
        for name, sim in (("open", open_sim), ("closed", closed_sim)):
            b0 = sim.boundary_s
            t0 = time.perf_counter()
            for _ in range(args.block):
                sim.step()
            times[name].append((time.perf_counter() - t0) / args.block)
            if name == "open":
                boundary.append((sim.boundary_s - b0) / args.block)
                pairs.append(pass_pairs(sim))
    threads = numba.get_num_threads()
    t_open, t_closed = float(np.sum(times["open"])), float(np.sum(times["closed"]))
    n_open = open_sim.particles.size
    summary = open_sim.summary()
    return dict(
        particles={"open": n_open, "closed": closed_sim.particles.size,
                   "open_counts": summary["counts"]},
        s_per_step={k: float(np.mean(v)) for k, v in times.items()},
        block_s_per_step=times,
        open_over_closed=t_open / t_closed,
        open_over_closed_per_particle=(t_open / n_open) / (t_closed / closed_sim.particles.size),
        boundary_share=float(np.sum(boundary) / t_open),
        particle_steps_per_s_per_core=n_open / float(np.mean(times["open"])) / threads,
        pairs_per_s_per_core=float(np.mean(pairs)) / float(np.mean(times["open"])) / threads,
        threads=threads, mass_balance=summary["open_boundaries"],
        simulated_time=open_sim.time, steps=open_sim.step_count,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--l0", type=float, default=0.02)
    p.add_argument("--length", type=float, default=4.0)
    p.add_argument("--breadth", type=float, default=1.0)
    p.add_argument("--depth", type=float, default=0.4)
    p.add_argument("--speed", type=float, default=0.5)
    p.add_argument("--rebuild", choices=("step", "auto"), default="step")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--blocks", type=int, default=4)
    p.add_argument("--block", type=int, default=5)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    result = measure(args)
    result.update(started=started, command=" ".join(sys.argv),
                  case=vars(args) | {"out": str(args.out)},
                  machine={"node": platform.node(), "cpus": os.cpu_count(),
                           "processor": platform.processor()})
    from tsunami_io.atomic import write_json_atomic

    write_json_atomic(args.out, result)
    print({k: result[k] for k in ("particles", "s_per_step", "open_over_closed",
                                  "boundary_share", "particle_steps_per_s_per_core")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
