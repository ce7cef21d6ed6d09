"""Stage-1 throughput: cell updates per second per core, linear and nonlinear, with the
products bookkeeping on (maxima, arrival), as a real run does.

Cases (DESIGN.md section 7; the JAGURS reference case is a 1000 x 1000 grid, 4000 m deep,
dx = 1 km, a Gaussian initial hump and open boundaries):

* ``jagurs_linear`` / ``jagurs_nonlinear``: that case, linear and nonlinear (Manning
  0.025, all wet);
* ``beach_nonlinear``: the same grid with a continental slope rising to a coastal plain
  in the east (about 15 % of the cells dry) and the hump over the slope, so that the
  shoreline moves while it is timed;
* ``large_linear`` / ``large_nonlinear``: 2000 x 2000 (4 M cells), all wet;
* ``nested_demo``: ``configs/demo.yaml`` (five nested grids, linear root, wet/dry nests,
  Okada source, gauges and handoff sampling) through ``swe_stage.config.build`` and
  ``swe_stage.runner.execute``, shortened.

Each grid case is timed through :class:`swe_stage.solver.Simulation` (``step``: the
driver, boundaries, products, instability check) after a warm-up that compiles the
kernels and develops the wave, and separately as the kernels alone on the same state.
Every case runs with 1 numba thread and with 2 (``--threads``). Timings are the best and
the median of ``--repeats`` blocks of ``--steps`` steps. Per core = per thread.

``--ab DIR`` alternates every case between this checkout (A) and the ``swe_stage``
package under ``DIR`` (B, e.g. a ``git worktree`` of an older commit), ``--ab-rounds``
runs of each side, one subprocess per run, and keeps the best of each, so both sides see
the same machine.

How to run it::

    python benchmarks/swe_throughput.py --out benchmarks/results/swe_throughput.json
    python benchmarks/swe_throughput.py --quick --out /tmp/swe_quick.json      # a smoke run
    git worktree add /tmp/swe_before <commit>           # side by side with an older tree
    python benchmarks/swe_throughput.py --ab /tmp/swe_before --ab-rounds 3 --threads 1,2 \\
        --ab-label "what B is" --out benchmarks/results/swe_throughput.json

What it writes: one JSON file (``--out``; nothing is written without it) with the machine
(CPU, numpy and numba versions, commit), the JAGURS reference and the targets, and per case
and thread count the cell updates per second per core (best and median block), the same
for the kernels alone, and the cell updates per CPU-second; with ``--ab`` both sides and
their ratio.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from swe_stage import kernels as K
from swe_stage.grid import GridSpec
from swe_stage.jit import set_threads
from swe_stage.solver import Options, Simulation

ROOT = Path(__file__).resolve().parents[1]

#: JAGURS (Fortran, OpenMP) on this kind of machine, per core, 1000 x 1000, 4000 m, 1 km
REFERENCE = {
    "code": "JAGURS",
    "case": "1000 x 1000 grid, 4000 m deep, dx = 1 km, Gaussian hump, open boundaries",
    "nonlinear_with_bookkeeping": 8.6e6,
    "linear_with_bookkeeping": 40.0e6,
    "nonlinear_kernels_alone": 11.0e6,
    "linear_kernels_alone": 156.0e6,
    "unit": "cell updates / s / core",
}
TARGET = {"nonlinear": 20.0e6, "linear": 100.0e6, "unit": "cell updates / s / core",
          "source": "DESIGN.md section 7: at least 2x JAGURS"}


# ----------------------------------------------------------------------------- cases
def _hump(x0: float, y0: float, sigma: float, amplitude: float):
    def eta(X, Y):
        return amplitude * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2.0 * sigma * sigma))
    return eta


def grid_case(name: str, n: int, linear: bool, beach: bool) -> Simulation:
    """An n x n grid, dx = 1 km, 4000 m deep (or with the beach), hump, open edges.

    The hump's width scales with the grid (100 km at n = 1000) so that its tail stays a
    normal double everywhere: far tails that underflow to subnormal numbers would time
    the CPU's slow subnormal path, not the solver.
    """
    dx = 1000.0
    length = n * dx
    spec = GridSpec(name=name, x0=0.0, y0=0.0, dx=dx, nx=n, ny=n, linear=linear,
                    manning=0.0 if linear else 0.025)
    x = (np.arange(n) + 0.5) * dx
    if beach:
        # abyssal plain, a continental slope from x = 0.6 L up to the shoreline at 0.85 L,
        # then a coastal plain rising 0.5 m/km (dry); a 5 m hump 10 km off the shore (160 m
        # deep) floods the plain at once and runs up and down it while it is timed
        shore = 0.85 * length
        prof = np.where(x < 0.6 * length, 4000.0,
                        np.where(x < shore, 4000.0 * (shore - x) / (0.25 * length),
                                 -0.0005 * (x - shore)))
        h = np.repeat(prof[None, :], n, axis=0)
        eta = _hump(0.84 * length, 0.5 * length, 0.05 * length, 5.0)
    else:
        h = np.full((n, n), 4000.0)
        eta = _hump(0.5 * length, 0.5 * length, 0.1 * length, 1.0)
    sim = Simulation([spec], [h], Options())
    sim.set_initial(eta=eta)
    sim.start()
    return sim


def _kernel_calls(sim: Simulation):
    """The kernels one step of the root level calls, on its current state, without
    changing it (continuity with dt = 0; momentum into scratch or with dt = 0)."""
    L = sim.root
    m = L.m
    o = sim.opts
    s = L.spec
    dt = L.dt
    blocks = numba.get_num_threads()
    scratch = [L.eta_max.copy(), L.depth_max.copy(), L.speed_max.copy(), L.arrival.copy()]
    if not L.nonlinear and hasattr(K, "step_linear"):  # fused (a grid without nests)
        def step():
            K.step_linear(L.eta, L.h, L.M, L.N, 0.0, o.g, m.inv_dx, m.inv_wdy, m.w_face,
                          m.dx_c, m.dy, m.f_c, m.f_f, o.dry_tolerance, 1.0, *scratch,
                          L.eta_start, o.arrival_threshold, o.eta_limit, L.bad, 1, s.nx, 1,
                          s.ny, blocks)
        return step
    if not L.nonlinear:
        def step():
            K.continuity(L.eta, L.h, L.M, L.N, 0.0, m.inv_dx, m.inv_wdy, m.w_face,
                         o.dry_tolerance, 1.0, *scratch, L.eta_start, o.arrival_threshold,
                         o.eta_limit, L.bad, True)
            K.momentum_linear(L.eta, L.h, L.M, L.N, 0.0, o.g, m.dx_c, m.dx_f, m.dy, m.f_c,
                              m.f_f, 1, s.nx, 1, s.ny)
        return step
    M2, N2, factor = L.M2.copy(), L.N2.copy(), L.factor.copy()
    fused = hasattr(K, "continuity_wetdry")

    def step():
        if fused:
            K.continuity_wetdry(L.eta, L.h, L.M, L.N, 0.0, m.inv_dx, m.inv_wdy, m.w_face,
                                o.dry_tolerance, 1.0, *scratch, L.eta_start,
                                o.arrival_threshold, o.eta_limit, L.bad, blocks)
        else:  # before the fused kernel: continuity, then the wet/dry products
            K.continuity(L.eta, L.h, L.M, L.N, 0.0, m.inv_dx, m.inv_wdy, m.w_face,
                         o.dry_tolerance, 1.0, *scratch, L.eta_start, o.arrival_threshold,
                         o.eta_limit, L.bad, False)
            K.products_wetdry(L.eta, L.h, L.M, L.N, o.dry_tolerance, 1.0, *scratch,
                              L.eta_start, o.arrival_threshold)
        args = (L.eta, L.h, L.M, L.N, M2, N2, dt, o.g, s.manning, m.dx_c, m.dx_f, m.dy,
                m.f_c, m.f_f, o.dry_tolerance, 1, s.nx, 1, s.ny)
        if fused:
            K.momentum_nonlinear(*args, blocks)
        else:
            K.momentum_nonlinear(*args)
        if K.outflow_factor(L.eta, L.h, M2, N2, dt, m.inv_dx, m.inv_wdy, m.w_face, factor):
            K.apply_outflow_factor(M2, N2, factor, 1, s.nx, 1, s.ny)
    return step


def _time_blocks(fn, steps: int, repeats: int) -> tuple[list[float], list[float]]:
    """Wall and process-CPU seconds per call of ``fn`` for each of ``repeats`` blocks of
    ``steps`` calls (with one thread, CPU time leaves out the time the process waited
    for a core on a shared machine)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            fn()
        wall.append((time.perf_counter() - t0) / steps)
        cpu.append((time.process_time() - c0) / steps)
    return wall, cpu


def _rate(cells: int, seconds: float, threads: int) -> float:
    return cells / seconds / threads


def run_grid_case(name, n, linear, beach, threads, steps, repeats, warmup):
    set_threads(threads)
    sim = grid_case(name, n, linear, beach)
    for _ in range(warmup):  # compile (or load) the kernels and develop the wave
        sim.step()
    cells = n * n
    L = sim.root
    wet0 = int(np.count_nonzero(L.eta + L.h > sim.opts.dry_tolerance))
    load0 = os.getloadavg()[0]
    driver, driver_cpu = _time_blocks(sim.step, steps, repeats)
    wet1 = int(np.count_nonzero(L.eta + L.h > sim.opts.dry_tolerance))
    kern = _kernel_calls(sim)
    kern()
    kernels, kernels_cpu = _time_blocks(kern, steps, repeats)
    best, med = min(driver), statistics.median(driver)
    kbest, kmed = min(kernels), statistics.median(kernels)
    return {
        "case": name, "nx": n, "ny": n, "cells": cells, "dx_m": 1000.0,
        "equations": "linear" if linear else "nonlinear",
        "wet_cells": [wet0, wet1], "threads": threads, "steps_timed": steps * repeats,
        "root_dt_s": L.dt,
        "step_s_best": best, "step_s_median": med,
        "cell_updates_per_s_per_core": _rate(cells, best, threads),
        "cell_updates_per_s_per_core_median": _rate(cells, med, threads),
        "kernels_alone_step_s_best": kbest,
        "kernels_alone_cell_updates_per_s_per_core": _rate(cells, kbest, threads),
        "kernels_alone_cell_updates_per_s_per_core_median": _rate(cells, kmed, threads),
        "cpu_s_per_step_best": min(driver_cpu), "kernels_alone_cpu_s_best": min(kernels_cpu),
        # per CPU-second (= per core busy): robust to waiting for a core on a shared
        # machine; with 2 threads it also counts the threads' spin-waits as busy
        "cell_updates_per_cpu_s": cells / min(driver_cpu),
        "kernels_alone_cell_updates_per_cpu_s": cells / min(kernels_cpu),
        "loadavg_1min_before": load0, "loadavg_1min_after": os.getloadavg()[0],
    }


def run_nested_demo(threads: int, duration: float, repeats: int) -> dict:
    """configs/demo.yaml through build + execute (gauges, handoff, snapshots included),
    cut to ``duration`` s; a first short run in the same process loads the kernels."""
    import yaml

    from swe_stage.config import build
    from swe_stage.runner import execute

    with open(ROOT / "configs" / "demo.yaml") as f:
        section = yaml.safe_load(f)["stage1"]
    section["threads"] = threads
    section.setdefault("output", {})["progress"] = False
    walls, summary = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeats + 1):
            sec = copy.deepcopy(section)
            sec["duration"] = duration if k else min(duration, 60.0)  # k = 0: warm-up
            sim, plan = build(sec, ROOT / "configs")
            s = execute(sim, plan, Path(tmp) / f"run{k}", scenario="bench", progress=False)
            if k:
                walls.append(s["wall_time_s"])
                summary = s
    best = min(walls)
    updates = summary["cell_updates"]
    levels = [{"name": lv["name"], "nx": lv["nx"], "ny": lv["ny"], "linear": lv["linear"],
               "steps": lv["steps"], "substeps": lv["substeps"],
               "kernel_cell_updates_per_s_per_core": (lv["cell_updates_per_s"] or 0.0) / threads}
              for lv in summary["levels"]]
    return {
        "case": "nested_demo", "config": "configs/demo.yaml", "duration_s": duration,
        "threads": threads, "root_steps": summary["root_steps"], "cell_updates": updates,
        "wall_s_best": best, "wall_s_median": statistics.median(walls),
        "cell_updates_per_s_per_core": updates / best / threads,
        "cell_updates_per_s_per_core_median": updates / statistics.median(walls) / threads,
        "levels_last_run": levels,
        "note": "wall time of execute()'s time loop: kernels, driver, nesting, gauge and "
                "handoff sampling every root step, snapshots",
    }


# ----------------------------------------------------------------------------- report
def machine() -> dict:
    model = "unknown"
    flags = []
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model == "unknown":
                    model = line.split(":", 1)[1].strip()
                if line.startswith("flags") and not flags:
                    flags = line.split(":", 1)[1].split()
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "swe_stage"],
                                    cwd=ROOT, capture_output=True, text=True,
                                    timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", False
    return {
        "cpu_model": model, "cpu_count": os.cpu_count(),
        "avx512": any(fl.startswith("avx512") for fl in flags),
        "python": platform.python_version(), "numpy": np.__version__,
        "numba": numba.__version__, "numba_threading_layer": _threading_layer(),
        "numba_max_threads": numba.config.NUMBA_NUM_THREADS,
        "platform": platform.platform(), "git_commit": commit,
        "swe_stage_modified": dirty, "swe_stage_path": str(Path(K.__file__).parent),
    }


def _threading_layer() -> str:
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="write the results to this JSON file")
    ap.add_argument("--quick", action="store_true", help="small grids, short runs (smoke)")
    ap.add_argument("--threads", default="1,2", help="numba thread counts (default 1,2)")
    ap.add_argument("--cases", default="all",
                    help="comma list of: jagurs_linear, jagurs_nonlinear, beach_nonlinear, "
                         "large_linear, large_nonlinear, nested_demo (default all)")
    ap.add_argument("--repeats", type=int, default=None, help="timed blocks per case")
    ap.add_argument("--steps", type=int, default=None, help="steps per timed block")
    ap.add_argument("--ab", type=Path, metavar="DIR",
                    help="A/B: alternate each case between this checkout and the swe_stage "
                         "package under DIR (e.g. a `git worktree` of an older commit), "
                         "one subprocess per run, and report both and their ratio")
    ap.add_argument("--ab-rounds", type=int, default=3, help="runs of each side (A/B mode)")
    ap.add_argument("--ab-label", default="", help="what B is, for the JSON (A/B mode)")
    ap.add_argument("--single", help=argparse.SUPPRESS)  # internal: one case, JSON line
    args = ap.parse_args(argv)

    quick = args.quick
    n_ref, n_large = (200, 400) if quick else (1000, 2000)
    repeats = args.repeats or (2 if quick else 5)
    steps = args.steps or (5 if quick else 10)
    warmup = 5 if quick else 40
    threads = [int(t) for t in args.threads.split(",") if t]
    threads = [t for t in threads if t <= numba.config.NUMBA_NUM_THREADS] or [1]
    cases = {
        "jagurs_linear": (n_ref, True, False), "jagurs_nonlinear": (n_ref, False, False),
        "beach_nonlinear": (n_ref, False, True),
        "large_linear": (n_large, True, False), "large_nonlinear": (n_large, False, False),
    }
    wanted = list(cases) + ["nested_demo"] if args.cases == "all" else args.cases.split(",")

    def run_case(name: str, th: int) -> dict:
        if name == "nested_demo":
            return run_nested_demo(th, 120.0 if quick else 600.0, 1 if quick else 3)
        n, linear, beach = cases[name]
        return run_grid_case(name, n, linear, beach, th, steps, repeats, warmup)

    if args.single:
        print("RESULT " + json.dumps(run_case(args.single, threads[0])), flush=True)
        return 0
    if args.ab:
        return _ab(args, wanted, threads, run_flags=(["--quick"] if quick else [])
                   + ["--repeats", str(repeats), "--steps", str(steps)])
    results = []
    for th in threads:
        for name in wanted:
            t0 = time.perf_counter()
            r = run_case(name, th)
            results.append(r)
            extra = ""
            if "kernels_alone_cell_updates_per_s_per_core" in r:
                extra = (f", kernels alone "
                         f"{r['kernels_alone_cell_updates_per_s_per_core'] / 1e6:7.1f}; "
                         f"per CPU-s {r['cell_updates_per_cpu_s'] / 1e6:7.1f}, kernels "
                         f"{r['kernels_alone_cell_updates_per_cpu_s'] / 1e6:7.1f}")
            print(f"{name:17s} threads={th}: "
                  f"{r['cell_updates_per_s_per_core'] / 1e6:7.1f} M cell updates/s/core"
                  f"{extra}   ({time.perf_counter() - t0:.0f} s)", flush=True)
    for r in results:
        if r["case"].startswith(("jagurs", "beach", "large")):
            key = "linear" if r["equations"] == "linear" else "nonlinear"
            r["vs_jagurs"] = r["cell_updates_per_s_per_core"] / REFERENCE[
                f"{key}_with_bookkeeping"]
            r["vs_jagurs_kernels_alone"] = r["kernels_alone_cell_updates_per_s_per_core"] / \
                REFERENCE[f"{key}_kernels_alone"]
            r["meets_target"] = r["cell_updates_per_s_per_core"] >= TARGET[key]
    doc = {
        "benchmark": "swe_throughput", "quick": quick,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "machine": machine(), "reference": REFERENCE, "target": TARGET,
        "settings": {"repeats": repeats, "steps_per_repeat": steps, "warmup_steps": warmup,
                     "threads": threads, "per_core": "per numba thread"},
        "results": results,
    }
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


def _ab(args, wanted: list[str], threads: list[int], run_flags: list[str]) -> int:
    """Alternate each case between this checkout (A) and the package under ``args.ab``
    (B), in subprocesses, so that both see the same share of a busy machine."""
    sides = {"A": str(ROOT), "B": str(args.ab.resolve())}
    rows = []
    for th in threads:
        for name in wanted:
            runs: dict[str, list[dict]] = {"A": [], "B": []}
            for _ in range(args.ab_rounds):
                for side in ("B", "A"):
                    env = dict(os.environ, PYTHONPATH=sides[side])
                    cmd = [sys.executable, str(Path(__file__).resolve()), "--single", name,
                           "--threads", str(th), *run_flags]
                    out = subprocess.run(cmd, env=env, capture_output=True, text=True,
                                         timeout=3600)
                    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
                    if not line:
                        raise RuntimeError(f"{side} {name} failed:\n{out.stderr[-2000:]}")
                    runs[side].append(json.loads(line[-1][7:]))
            key = "cell_updates_per_s_per_core"
            best = {k: max(runs[k], key=lambda r: r[key]) for k in runs}
            row = {"case": name, "threads": th, "A": best["A"], "B": best["B"],
                   "A_over_B": best["A"][key] / best["B"][key]}
            kk = "kernels_alone_cell_updates_per_s_per_core"
            if kk in best["A"]:
                row["A_over_B_kernels_alone"] = best["A"][kk] / best["B"][kk]
            if name != "nested_demo":
                kind = "linear" if best["A"]["equations"] == "linear" else "nonlinear"
                for side in ("A", "B"):
                    r = best[side]
                    r["vs_jagurs"] = r[key] / REFERENCE[f"{kind}_with_bookkeeping"]
                    r["meets_target"] = r[key] >= TARGET[kind]
            rows.append(row)
            ck = "cell_updates_per_cpu_s"
            if ck in best["A"] and ck in best["B"]:
                ba = max(runs["A"], key=lambda r: r[ck])
                bb = max(runs["B"], key=lambda r: r[ck])
                row["A_over_B_per_cpu_s"] = ba[ck] / bb[ck]
                row["A_per_cpu_s"], row["B_per_cpu_s"] = ba[ck], bb[ck]
            cpu = (f"; per CPU-s A {row['A_per_cpu_s'] / 1e6:7.1f}  B "
                   f"{row['B_per_cpu_s'] / 1e6:7.1f}  A/B {row['A_over_B_per_cpu_s']:.2f}"
                   if "A_per_cpu_s" in row else "")
            print(f"{name:17s} threads={th}: A {best['A'][key] / 1e6:7.1f}  B "
                  f"{best['B'][key] / 1e6:7.1f} M cell updates/s/core  A/B "
                  f"{row['A_over_B']:.2f}{cpu}", flush=True)
    doc = {"benchmark": "swe_throughput A/B", "A": sides["A"], "B": sides["B"],
           "B_label": args.ab_label,
           "rounds": args.ab_rounds, "best_of_rounds": True,
           "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
           "command": " ".join([Path(sys.executable).name] + sys.argv),
           "machine": machine(), "reference": REFERENCE, "target": TARGET,
           "settings": {"run_flags": run_flags, "threads": threads,
                        "per_core": "per numba thread; per_cpu_s: per CPU-second"},
           "results": rows}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
