"""MPS engine throughput and memory per particle (DESIGN.md section 7: measured, never a
timed test).

What it measures, by case (``--cases``):

* ``dambreak``: the E-MPS 3D dam break at re = 2.1 l0 (column a x a x 2a against the wall of
  a 2a x a tank, a = 1 m, l0 = a / ``--resolution``; 80 gives 1,024,000 fluid and 1,305,940
  particles in all), collision model on, as a production run steps it. List set-ups
  (``--setups``): ``fast`` (rebuilt when a particle has moved half the skin, skin =
  ``FAST_SKIN`` re), ``lean`` (rebuilt every step at the exact radius, no skin: least
  memory) and ``relative`` (``fast`` with ``rebuild_check = "relative"``,
  :mod:`mps_core.skin`). Reported per run: particle-steps per second per core (all
  particles, walls and dummies included, as the seed counts them), pairs within the pass
  radius per second per core (summed over the number-density, pressure-gradient and
  viscosity passes of a step; a fused pass once), the phase split, and the peak memory per
  particle (peak RSS of the worker minus its RSS after compiling the kernels on a small
  case, over the particle count). The timed steps are the first of the collapse, where the
  fast set-up does not rebuild; its ``developed_*`` figures add a rebuild (timed at the
  end) per ``rebuild_interval`` steps, measured on a coarse run of the same case. For the
  step of the developed flow itself, rebuilds included, see ``mps_developed_flow.py``.
* ``seed_table``: the seed's CPU comparison: 51^3 = 132,651 particles on the lattice of
  the unit cube, re = 4.1 l0, particle order shuffled at random, 100 E-MPS steps, the
  list rebuilt every step; "standard MPS" (original MPS operators) and "high-order MPS"
  (LS-MPS order 2 gradient and Laplacian), each with the Direct (counting-sort reorder
  by bucket) and the Indirect (linked list, particles left in the shuffled order)
  neighbour access (``--modes``). The seed: Core i7-3820 (4 cores), Direct 135.79 s /
  183.89 s, Indirect 531.18 s / 586.92 s.

Every measurement runs in its own worker process (fresh memory, its own thread count).
Timings are wall clock over the timed steps after warm-up steps that compile the kernels.
``--viscosity split,fused`` runs every dam-break measurement with the viscous term in its
own pass (the seed's step) and fused into the pressure-gradient pass
(``Params.fuse_viscosity``). ``--ab DIR`` runs every dam-break measurement also with the
``mps_core`` package found in ``DIR`` (e.g. a ``git worktree`` of an older commit), right
after this checkout's, so that both see the same machine; rows carry ``side`` A (this
checkout) or B.

How to run it (the figures of ``docs/performance.md``)::

    python benchmarks/mps_throughput.py --cases dambreak --setups lean --threads 1 \\
        --viscosity split,fused --steps 10 --out benchmarks/results/mps_throughput.json
    python benchmarks/mps_throughput.py --cases seed_table --modes direct --threads 2 \\
        --out benchmarks/results/mps_seed_table_direct.json
    python benchmarks/mps_throughput.py --cases seed_table --modes indirect --threads 2 \\
        --out benchmarks/results/mps_seed_table_indirect.json
    python benchmarks/mps_throughput.py --quick --out /tmp/mps_quick.json   # a smoke run
    git worktree add /tmp/mps_before <commit>          # side by side with an older tree
    python benchmarks/mps_throughput.py --cases dambreak --threads 1 --ab /tmp/mps_before \\
        --out /tmp/mps_ab.json

What it writes: one JSON file (``--out``; nothing is written without it) with the machine
(CPU model, load, commit), the reference figures, one row per dam-break and seed-table
run, and the measured rebuild intervals.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: list skin of the fast set-up (x re; the Params default), about the cheapest step of a
#: developed flow: timed step + rebuild / steps per rebuild, ns per particle-step at 593 k
#: particles, 1 thread: skin 0.07: 400 + 586/2.86, 0.1: 386 + 588/3.88, 0.15: 390 +
#: 599/6.02 (its list 14 % longer off the lattice), 0.2: 514 + 667/7.67
FAST_SKIN = 0.1

#: reference codes measured on this kind of machine (issue text), per core
REFERENCE = {
    "DualSPHysics 5.4 CPU 3D dam break": {"particle_steps_per_s": [0.22e6, 0.25e6],
                                          "pairs_per_s": 28e6},
    "PySPH 3D dam break": {"particle_steps_per_s": 0.23e6, "pairs_per_s": 22e6},
    "seed FX10 (per core)": {"particle_steps_per_s": 1.9e6},
    "seed Core i7-3820 (4 cores), 100 steps": {
        "standard_direct_s": 135.79, "standard_indirect_s": 531.18,
        "high_order_direct_s": 183.89, "high_order_indirect_s": 586.92},
}


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _pairs_within(x, start, index, radius, rows, include=None, chunk=200_000):
    """Σ over ``rows`` of the neighbours within ``radius`` (optionally only ``include``)."""
    total = 0
    r2max = radius * radius
    rows = np.flatnonzero(rows)
    for k in range(0, rows.size, chunk):
        sel = rows[k:k + chunk]
        lo, hi = start[sel], start[sel + 1]
        counts = hi - lo
        owner = np.repeat(sel, counts)
        first = np.cumsum(counts) - counts
        ent = np.arange(int(counts.sum())) - np.repeat(first - lo, counts)
        j = index[ent]
        r2 = np.sum((x[j] - x[owner]) ** 2, axis=1)
        ok = r2 < r2max
        if include is not None:
            ok &= include[j]
        total += int(np.count_nonzero(ok))
    return total


def dambreak_case(resolution: int, setup: str, fused: bool = False):
    """(particles, params) of the dam break at a / l0 = ``resolution`` for a list set-up
    (``fast``, ``lean``, ``relative``); ``fused``: ``Params.fuse_viscosity``."""
    from mps_core.geometry import dam_break
    from mps_core.params import Params, sound_speed_for_depth

    a = 1.0
    l0 = a / resolution
    kw = dict(rebuild="step", skin=0.0) if setup == "lean" else dict(
        rebuild="auto", skin=FAST_SKIN)
    if setup == "relative":
        kw["rebuild_check"] = "relative"
    params = Params(l0=l0, dim=3, c=sound_speed_for_depth(2 * a), re_factor=2.1,
                    fuse_viscosity=fused, **kw)
    return dam_break(a, l0, params.re_max, dim=3, tank_length=2 * a, breadth=a), params


def pass_pairs(sim) -> int:
    """Pairs within re summed over the pair passes of a step at the run's state: the
    number density over every row, the gradient over the fluid's, and the viscosity's own
    pass over the fluid's without dummies unless the gradient pass evaluates it
    (``fuse_viscosity``: one pass, its pairs counted once)."""
    from mps_core.particles import DUMMY, FLUID

    pt, st, p = sim.particles, sim._state, sim.params
    moving = pt.kind == FLUID
    pairs = _pairs_within(pt.x, st.start, st.index, p.re, np.ones(pt.size, dtype=bool)) + \
        _pairs_within(pt.x, st.start, st.index, p.re, moving)
    if not p.fuse_viscosity:
        pairs += _pairs_within(pt.x, st.start, st.index, p.re_lap, moving,
                               include=pt.kind != DUMMY)
    return pairs


def _dambreak(resolution: int, setup: str, steps: int, warmup: int, fused: bool = False):
    from mps_core.particles import FLUID
    from mps_core.simulation import Simulation

    def make(res):
        parts, params = dambreak_case(res, setup, fused)
        return Simulation(parts, params), params

    small, _ = make(12)  # compile every kernel on a small case first
    for _ in range(3):
        small.step()
    del small
    rss0 = _rss_bytes()
    sim, params = make(resolution)
    n = sim.particles.size
    for _ in range(warmup):
        sim.step()
    for k in sim.timers:
        sim.timers[k] = 0.0
    rebuilds0 = sim.rebuilds
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wall = time.perf_counter() - t0
    peak = _peak_rss_bytes()
    pt = sim.particles
    st = sim._state
    moving = pt.kind == FLUID
    pairs = pass_pairs(sim)
    rebuilds = sim.rebuilds - rebuilds0  # in the timed steps
    check_s = []
    if setup == "relative":  # the relative test at the timed state (limit 0: every pass)
        for _ in range(2):
            t1 = time.perf_counter()
            sim._relative.bound(pt.x, pt.extra["x_build"], moving, 0.0, sim.search.grid)
            check_s.append(time.perf_counter() - t1)
    rebuild_s = []
    for _ in range(2):  # a forced rebuild at the timed state, the faster of two
        t1 = time.perf_counter()
        sim._rebuild()
        rebuild_s.append(time.perf_counter() - t1)
    return dict(particles=n, fluid=int(moving.sum()), l0=params.l0, steps=steps,
                viscosity="fused" if fused else "split",
                skin=params.skin, rebuild_s=min(rebuild_s),
                relative_check_s=min(check_s) if check_s else 0.0,
                warmup_steps=warmup, wall_s=wall, s_per_step=wall / steps,
                timers_s_per_step={k: v / steps for k, v in sim.timers.items()},
                rebuilds=rebuilds, sim_time=sim.time,
                list_entries_per_particle=float(st.start[-1]) / n,
                pairs_per_step=pairs, pairs_per_particle_step=pairs / n,
                peak_rss_bytes=peak, rss_after_compile_bytes=rss0,
                bytes_per_particle=(peak - rss0) / n,
                particle_array_bytes_per_particle=pt.nbytes() / n,
                max_speed=sim.max_speed())


def _rebuild_interval(resolution: int, skin: float, t0: float, t1: float,
                      rebuild_check: str = "absolute") -> dict:
    """Steps per list rebuild of the fast set-up in the developed flow: the 3D dam break
    of :func:`_dambreak` at a coarse resolution from t0 to t1 (s). The interval does not
    depend on the resolution: the rebuild distance skin re / 2 and the step's
    displacement (dt = C l0 / c, the sound-speed limit) both scale with l0."""
    from mps_core.geometry import dam_break
    from mps_core.params import Params, sound_speed_for_depth
    from mps_core.simulation import Simulation

    l0 = 1.0 / resolution
    kw = {} if rebuild_check == "absolute" else dict(rebuild_check=rebuild_check)
    params = Params(l0=l0, dim=3, c=sound_speed_for_depth(2.0), re_factor=2.1,
                    rebuild="auto", skin=skin, **kw)
    sim = Simulation(dam_break(1.0, l0, params.re_max, dim=3, tank_length=2.0, breadth=1.0),
                     params)
    while sim.time < t0:
        sim.step()
    relative = getattr(sim, "_relative", None)
    evaluations0 = relative.evaluations if relative is not None else 0
    steps0, rebuilds0 = sim.step_count, sim.rebuilds
    while sim.time < t1:
        sim.step()
    steps, rebuilds = sim.step_count - steps0, sim.rebuilds - rebuilds0
    checks = (relative.evaluations - evaluations0) if relative is not None else 0
    return dict(resolution=resolution, skin=skin, window_s=[t0, t1], steps=steps,
                rebuilds=rebuilds, steps_per_rebuild=steps / max(rebuilds, 1),
                rebuild_check=rebuild_check, relative_checks_per_step=checks / steps,
                max_speed_end=sim.max_speed())


def _seed_table(operators: str, mode: str, steps: int, warmup: int, side: int = 51):
    from mps_core.params import Params, sound_speed_for_depth
    from mps_core.particles import Particles
    from mps_core.simulation import Simulation

    l0 = 1.0 / side
    g = (np.arange(side) + 0.5) * l0
    xx = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(2014)
    xx = xx[rng.permutation(xx.shape[0])]
    ops = dict(gradient="mps", laplacian="mps") if operators == "standard" else dict(
        gradient="lsmps", laplacian="lsmps", lsmps_gradient_order=2,
        lsmps_laplacian_order=2)
    params = Params(l0=l0, dim=3, c=sound_speed_for_depth(1.0), re_factor=4.1,
                    rebuild="step", skin=0.0, neighbour_mode=mode, collision=False,
                    nu=1e-6, domain_lo=(-1.0, -1.0, -2.0), domain_hi=(2.0, 2.0, 2.0), **ops)
    sim = Simulation(Particles.from_positions(xx), params)
    for _ in range(warmup):
        sim.step()
    for k in sim.timers:
        sim.timers[k] = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wall = time.perf_counter() - t0
    st = sim._state
    n = sim.particles.size
    return dict(particles=n, steps=steps, warmup_steps=warmup, wall_s=wall,
                timers_s={k: v for k, v in sim.timers.items()},
                list_entries_per_particle=float(st.start[-1]) / n,
                peak_rss_bytes=_peak_rss_bytes())


def _worker(spec: dict) -> dict:
    import numba

    try:  # as mps-stage does (absent from older checkouts run by --ab)
        from mps_core.runinfo import return_large_frees_to_os
    except ImportError:
        spec["mallopt"] = False
    else:
        spec["mallopt"] = return_large_frees_to_os() if spec.get("mallopt", True) else False
    numba.set_num_threads(spec["threads"])
    if spec["case"] == "rebuild_interval":
        out = _rebuild_interval(spec["resolution"], spec["skin"], *spec["window_s"],
                                **({"rebuild_check": spec["rebuild_check"]}
                                   if spec.get("rebuild_check", "absolute") != "absolute"
                                   else {}))
    elif spec["case"] == "dambreak":
        out = _dambreak(spec["resolution"], spec["setup"], spec["steps"], spec["warmup"],
                        spec.get("viscosity") == "fused")
        cores = spec["threads"]
        out["particle_steps_per_s_per_core"] = out["particles"] * out["steps"] / out[
            "wall_s"] / cores
        out["pairs_per_s_per_core"] = out["pairs_per_step"] * out["steps"] / out[
            "wall_s"] / cores
        interval = spec.get("steps_per_rebuild")
        if interval:  # the timed steps plus the rebuilds a developed flow needs
            # the timed steps without the rebuilds they had (the early ones of a coarse run)
            base = max(out["s_per_step"] - out["rebuilds"] * out["rebuild_s"] / out["steps"],
                       0.5 * out["s_per_step"])
            # and the relative test's passes (charged in full, though each replaces the
            # absolute test's pass over the particles that the timed steps include)
            s_step = base + out["rebuild_s"] / interval + out.get(
                "relative_check_s", 0.0) * spec.get("relative_checks_per_step", 0.0)
            absolute = spec.get("steps_per_rebuild_absolute")
            if absolute:  # the absolute test's figure from the same timed steps
                s_abs = base + out["rebuild_s"] / absolute
                out["developed_absolute_s_per_step"] = s_abs
                out["developed_speedup_over_absolute"] = s_abs / s_step
            out["developed_steps_per_rebuild"] = interval
            out["developed_s_per_step"] = s_step
            out["developed_particle_steps_per_s_per_core"] = out["particles"] / s_step / cores
            out["developed_pairs_per_s_per_core"] = out["pairs_per_step"] / s_step / cores
    else:
        out = _seed_table(spec["operators"], spec["mode"], spec["steps"], spec["warmup"],
                          spec.get("side", 51))
    out.update(spec)
    out["threads_in_use"] = numba.get_num_threads()
    return out


def _run_worker(spec: dict, package_dir: Path | None = None) -> dict:
    """One measurement in a fresh process; ``package_dir``: import ``mps_core`` from there
    (the B side of an A/B comparison) instead of this checkout."""
    cmd = [sys.executable, __file__, "--worker", json.dumps(spec)]
    env = dict(os.environ)
    if package_dir is not None:
        env["PYTHONPATH"] = str(package_dir)
        spec = dict(spec, side_label="B")
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=package_dir or ROOT,
                         env=env)
    if res.returncode != 0:
        raise RuntimeError(f"worker {spec} failed:\n{res.stderr[-3000:]}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = time.perf_counter() - t0
    out["side"] = "B" if package_dir is not None else "A"
    out["loadavg_after"] = os.getloadavg()
    print(json.dumps({k: out[k] for k in out if not isinstance(out[k], dict)}), flush=True)
    return out


def _machine() -> dict:
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    cpu = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=ROOT).stdout.strip()
    except OSError:
        commit = ""
    return dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(),
                loadavg_at_start=load, commit=commit,
                date=datetime.datetime.now(datetime.UTC).isoformat())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--cases", default="dambreak,seed_table")
    ap.add_argument("--modes", default="direct,indirect",
                    help="seed-table neighbour modes (Indirect takes ~10 min per case)")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--resolution", type=int, default=80, help="dam break a / l0")
    ap.add_argument("--steps", type=int, default=30, help="timed dam-break steps")
    ap.add_argument("--setups", default="fast,lean", help="dam-break list set-ups")
    ap.add_argument("--viscosity", default="split",
                    help="dam-break viscous term: split (its own pass, the seed's step), "
                         "fused (Params.fuse_viscosity), or both comma-separated "
                         "(alternated per set-up and thread count)")
    ap.add_argument("--no-mallopt", action="store_true",
                    help="leave glibc's mmap threshold dynamic (faster, more memory)")
    ap.add_argument("--ab", type=Path, help="also run every dam-break case with the "
                    "mps_core package of this directory (B), alternating with this one (A)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(json.loads(args.worker))))
        return 0
    threads = [int(t) for t in args.threads.split(",")]
    cases = args.cases.split(",")
    res = 24 if args.quick else args.resolution
    steps = 5 if args.quick else args.steps
    results = dict(machine=_machine(), reference=REFERENCE, dambreak=[], seed_table=[],
                   rebuild_interval=None)
    if "dambreak" in cases:
        intervals = {}
        for setup in ("fast", "relative"):
            if setup not in args.setups.split(","):
                continue
            row = _run_worker(dict(
                case="rebuild_interval", resolution=12, skin=FAST_SKIN,
                window_s=[0.2, 0.3] if args.quick else [0.2, 0.6],
                threads=max(threads),
                rebuild_check="relative" if setup == "relative" else "absolute"))
            results["rebuild_interval" if setup == "fast" else "rebuild_interval_relative"] \
                = row
            intervals[setup] = row
        for setup, t, visc in itertools.product(args.setups.split(","), threads,
                                                args.viscosity.split(",")):
            row = intervals.get(setup)
            spec = dict(case="dambreak", setup=setup, resolution=res, steps=steps,
                        warmup=5, threads=t, mallopt=not args.no_mallopt, viscosity=visc,
                        steps_per_rebuild=row["steps_per_rebuild"] if row else None,
                        relative_checks_per_step=row["relative_checks_per_step"]
                        if row else 0.0)
            if setup == "relative" and "fast" in intervals:
                spec["steps_per_rebuild_absolute"] = intervals["fast"]["steps_per_rebuild"]
            results["dambreak"].append(_run_worker(spec))
            if args.ab is not None:
                results["dambreak"].append(_run_worker(spec, args.ab.resolve()))
    if "seed_table" in cases:
        for ops in ("standard", "high_order"):
            for mode in args.modes.split(","):
                for t in threads:
                    results["seed_table"].append(_run_worker(dict(
                        case="seed_table", operators=ops, mode=mode, threads=t,
                        steps=5 if args.quick else 100, warmup=2,
                        side=21 if args.quick else 51)))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(results, indent=2))
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
