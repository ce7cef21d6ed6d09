"""E-MPS 3D dam break: the step of the developed flow, list rebuilds included, at up to
1.3 M particles on one core (DESIGN.md section 7: measured, never a timed test).

What it measures. The dam break of ``mps_throughput.dambreak_case`` (the fast set-up, a
skin of 0.1 re; ``--relative`` for the relative rebuild test) runs at ``--resolution``
(80: 1,305,940 particles) to ``--t-developed`` (the surge front on its way to the far wall,
top speed near 2 sqrt(g 2a)). Two states are kept: step ``--warmup`` (the collapse start,
where nothing has moved far enough to rebuild a list) and ``--t-developed``. Blocks of
``--block`` steps from each state then alternate, ``--blocks`` times, on one thread. A block
restores its state (the lists rebuilt at the stored build positions, as a restart does), so
every block from one state steps the same particles through the same rebuilds, which are
timed with it. The blocks do the same work, so their spread is the machine's and the
fastest block is its speed with the core to itself.

Reported per state and run: ns per particle-step in all and by phase, particle-steps and
pairs per second per core (mean and fastest block; pairs within re at each block's end,
summed over the pair passes, a fused pass counted once), rebuilds per step, list entries
per particle, and the ratio developed / collapse start.

``--viscosity split,fused`` alternates runs with the viscous term in its own pass (the
seed's step) and fused into the pressure-gradient pass (``Params.fuse_viscosity``); a
fused run starts each block from its state with the Laplacian the seed's step would
compute there as the carried one, so every timed step is a fused step. The run to the
states uses the first viscous term given. ``--fills auto,branch,branchless`` alternates
runs whose list builds use the fill choice or always one fill loop
(``mps_core.neighbours.FillChoice``). ``--states DIR`` keeps the two states as checkpoints
and reads them on later runs of the same case (the run to the developed state of 1.3 M
particles takes over an hour on one core; the timed blocks about 10 minutes).

How to run it (the figure of ``docs/performance.md``)::

    python benchmarks/mps_developed_flow.py --resolution 80 --t-developed 0.25 \\
        --blocks 5 --block 20 --relative --viscosity fused,split --states /tmp/states80 \\
        --out benchmarks/results/mps_developed_flow.json
    python benchmarks/mps_developed_flow.py --resolution 24 --blocks 2 --out /tmp/dev.json

What it writes: one JSON file (``--out``, default
``benchmarks/results/mps_developed_flow.json``) with the figures above per state and run,
every block's time, the case and the command.
"""

from __future__ import annotations

import argparse
import copy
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


def measure(args: argparse.Namespace) -> dict:
    import numba
    from mps_throughput import dambreak_case, pass_pairs

    from mps_core.neighbours import FillChoice
    from mps_core.schemes.base import FUSED_LAPLACIAN
    from mps_core.simulation import Simulation

    setup = "relative" if args.relative else "fast"
    # the run to the developed state on --run-threads (the kernels gather: the same
    # particles on any thread count), the timed blocks on one
    numba.set_num_threads(min(args.run_threads, numba.config.NUMBA_NUM_THREADS))
    # the run to the states with the headline's viscous term (fused: a quarter faster)
    sim = Simulation(*dambreak_case(args.resolution, setup,
                                    args.viscosity.split(",")[0] == "fused"))
    n = sim.particles.size
    t0 = time.perf_counter()
    states = _stored_states(args, sim.params) if args.states else None
    reused = states is not None
    if not reused:
        states = {}
        for _ in range(args.warmup):
            sim.step()
        states["collapse_start"] = copy.deepcopy(sim.state_dict())
        while sim.time < args.t_developed:
            sim.step()
        states["developed"] = copy.deepcopy(sim.state_dict())
        if args.states:
            _store_states(args, states)
    run_s = time.perf_counter() - t0
    developed_step = int(states["developed"]["step"])
    numba.set_num_threads(1)
    # one run per state and fill loop, each with its own search (and fill choice)
    runs = {}
    for name in states:
        for fill in args.fills.split(","):
            for visc in args.viscosity.split(","):
                run = Simulation(*dambreak_case(args.resolution, setup, visc == "fused"))
                if fill != "auto":
                    run.search.fill = FillChoice(fixed=fill == "branchless")
                state = copy.deepcopy(states[name])
                carried = state["extra"].pop(FUSED_LAPLACIAN, None)
                if visc == "fused" and carried is not None:
                    state["extra"][FUSED_LAPLACIAN] = carried  # the fused run's own
                elif visc == "fused":  # the carried Laplacian: the seed's at the state
                    run.load_state_dict(state)  # (copies the arrays in)
                    lap = np.zeros_like(run.particles.v)
                    run.scheme.velocity_laplacian(run.particles, run._state, lap)
                    run.particles.extra[FUSED_LAPLACIAN] = lap
                    state = run.state_dict()  # (copies the arrays out)
                key = name + ("" if fill == "auto" else f"_{fill}") + (
                    "" if visc == "split" else f"_{visc}")
                runs[key] = (run, state)
    del sim
    out = {name: dict(wall_s=0.0, steps=0, rebuilds=0, timers={}, entries=[], pairs=[],
                      block_s=[]) for name in runs}
    for _ in range(args.blocks):
        for name, (sim, state) in runs.items():
            sim.load_state_dict(copy.deepcopy(state))
            sim.timers = dict.fromkeys(sim.timers, 0.0)
            rebuilds0 = sim.rebuilds
            t1 = time.perf_counter()
            for _ in range(args.block):
                sim.step()
            rec = out[name]
            rec["block_s"].append(time.perf_counter() - t1)
            rec["wall_s"] += rec["block_s"][-1]
            rec["steps"] += args.block
            rec["rebuilds"] += sim.rebuilds - rebuilds0
            for k, v in sim.timers.items():
                rec["timers"][k] = rec["timers"].get(k, 0.0) + v
            rec["entries"].append(float(sim._state.start[-1]) / n)
            rec["pairs"].append(pass_pairs(sim) / n)  # (after the block's clock)
    for rec in out.values():
        steps = rec["steps"]
        rec["ns_per_particle_step"] = 1e9 * rec["wall_s"] / (steps * n)
        rec["ns_per_particle_step_by_phase"] = {k: 1e9 * v / (steps * n)
                                                for k, v in rec.pop("timers").items()}
        rec["particle_steps_per_s_per_core"] = steps * n / rec["wall_s"]
        # every block starts from the same state: the same work, so their spread is the
        # machine's, and the fastest block is its speed with the core to itself
        rec["best_block_particle_steps_per_s_per_core"] = args.block * n / min(rec["block_s"])
        rec["rebuilds_per_step"] = rec["rebuilds"] / steps
        rec["list_entries_per_particle"] = float(np.mean(rec.pop("entries")))
        pairs = float(np.mean(rec.pop("pairs")))
        rec["pairs_per_particle_step"] = pairs
        rec["pairs_per_s_per_core"] = pairs * rec["particle_steps_per_s_per_core"]
        rec["best_block_pairs_per_s_per_core"] = \
            pairs * rec["best_block_particle_steps_per_s_per_core"]
    key = _headline_key(args)
    dev, start = out["developed" + key], out["collapse_start" + key]
    return dict(particles=n, resolution=args.resolution, l0=sim.params.l0,
                rebuild_check=sim.params.rebuild_check, warmup_steps=args.warmup,
                t_developed=args.t_developed, developed_step=developed_step,
                run_to_developed_s=run_s, states_read_from=str(args.states) if reused
                else None, run_threads=args.run_threads,
                timed_threads=numba.get_num_threads(), blocks=args.blocks, block_steps=args.block,
                states=out,
                developed_over_collapse_start=dev["ns_per_particle_step"]
                / start["ns_per_particle_step"])


def _state_paths(args: argparse.Namespace) -> dict[str, Path]:
    """The checkpoint files of the two states in ``--states`` (named by the case: the
    resolution, the set-up, the warm-up steps and the developed time)."""
    setup = "relative" if args.relative else "fast"
    tag = f"a{args.resolution}_{setup}_w{args.warmup}_t{args.t_developed:g}"
    return {name: Path(args.states) / f"{name}_{tag}.h5"
            for name in ("collapse_start", "developed")}


def _stored_states(args: argparse.Namespace, params) -> dict | None:
    """The states of an earlier run with this case from ``--states``, or None where either
    file is missing; a file of another case (its parameters differ) is an error."""
    from mps_core.checkpoint import read_checkpoint

    paths = _state_paths(args)
    if not all(p.is_file() for p in paths.values()):
        return None
    states = {name: read_checkpoint(p) for name, p in paths.items()}
    def case(d: dict) -> dict:  # either viscous term runs from either state
        return {k: v for k, v in d.items() if k != "fuse_viscosity"}

    for name, state in states.items():
        if case(state["params"]) != case(params.to_dict()):
            raise SystemExit(f"--states: {paths[name]} holds another case's parameters "
                             "(remove it to run to the states again)")
    return states


def _store_states(args: argparse.Namespace, states: dict) -> None:
    """Write the two states into ``--states`` (atomic checkpoints) for later runs."""
    from mps_core.checkpoint import write_checkpoint

    paths = _state_paths(args)
    Path(args.states).mkdir(parents=True, exist_ok=True)
    for name, state in states.items():
        write_checkpoint(paths[name], state)


def _headline_key(args: argparse.Namespace) -> str:
    """Suffix of the headline runs: the first fill loop and the first viscosity given."""
    fill, visc = args.fills.split(",")[0], args.viscosity.split(",")[0]
    return ("" if fill == "auto" else f"_{fill}") + ("" if visc == "split" else f"_{visc}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolution", type=int, default=40, help="a / l0 (80: 1.3 M particles)")
    p.add_argument("--warmup", type=int, default=5, help="steps to the collapse-start state")
    p.add_argument("--t-developed", type=float, default=0.3, help="s, the developed state")
    p.add_argument("--blocks", type=int, default=10)
    p.add_argument("--block", type=int, default=20, help="steps per block")
    p.add_argument("--relative", action="store_true", help="rebuild_check = relative")
    p.add_argument("--run-threads", type=int, default=1,
                   help="numba threads of the run to the developed state (the timed blocks "
                        "use one; start with NUMBA_NUM_THREADS at least this)")
    p.add_argument("--fills", default="auto",
                   help="list fill loops to alternate: auto (the FillChoice), branch, "
                        "branchless (comma-separated; the first is the headline)")
    p.add_argument("--viscosity", default="split",
                   help="viscous term to alternate: split (its own pass), fused "
                        "(Params.fuse_viscosity); comma-separated, the first is the headline")
    p.add_argument("--states", type=Path, default=None,
                   help="folder of the two states as checkpoints: read from it when an "
                        "earlier run of this case left them there, else run to them and "
                        "write them (the run to the developed state of 1.3 M particles "
                        "takes over an hour)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results"
                   / "mps_developed_flow.json")
    args = p.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    result = measure(args)
    result.update(started=started, machine={"node": platform.node(), "cpus": os.cpu_count(),
                                            "python": platform.python_version()},
                  load_average_1min_after=os.getloadavg()[0],
                  command=" ".join(["python", "benchmarks/mps_developed_flow.py",
                                    *(argv if argv is not None else sys.argv[1:])]))
    from tsunami_io.atomic import write_json_atomic

    write_json_atomic(args.out, result)
    for name, rec in result["states"].items():
        print(f"  {name}: {rec['particle_steps_per_s_per_core'] / 1e6:.3f} M "
              f"particle-steps/s/core, {rec['rebuilds_per_step']:.3f} rebuilds per step, "
              f"{rec['pairs_per_s_per_core'] / 1e6:.1f} M pairs/s/core "
              f"({rec['pairs_per_particle_step']:.1f} per particle-step); fastest block "
              f"{rec['best_block_particle_steps_per_s_per_core'] / 1e6:.3f} M, "
              f"{rec['best_block_pairs_per_s_per_core'] / 1e6:.1f} M pairs/s/core",
              file=sys.stderr)
    key = _headline_key(args)
    s, d = result["states"]["collapse_start" + key], result["states"]["developed" + key]
    print(f"mps_developed_flow: {result['particles']} particles, collapse start "
          f"{s['particle_steps_per_s_per_core'] / 1e6:.3f} M particle-steps/s/core "
          f"({s['rebuilds_per_step']:.3f} rebuilds per step), developed "
          f"{d['particle_steps_per_s_per_core'] / 1e6:.3f} M "
          f"({d['rebuilds_per_step']:.3f}); developed / start "
          f"{result['developed_over_collapse_start']:.3f} -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
