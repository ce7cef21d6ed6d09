"""`mps-stage`: command line of the MPS engine.

    mps-stage case CONFIG --out DIR [--restart CHECKPOINT] [--no-progress]
    mps-stage check CONFIG [--restart CHECKPOINT]
    mps-stage runup SCENARIO --inflow HANDOFF --out DIR [--restart CHECKPOINT] [--check]

``runup`` is stage 2 (:mod:`mps_core.runup`, the ``stage2`` section of a scenario config,
``docs/runup.md``): products.nc, gauges.nc, the stage-3 handoff, snapshots, checkpoints and
run.json under DIR.

``case`` runs a standalone case (``mps_core.case``: dam break, hydrostatic tank, box of
fluid blocks) and writes under DIR::

    particles.xdmf + particles/particles_<step>.h5   snapshots (mps_core.io), every output
    checkpoints/checkpoint_<step>.h5                 restart files (mps_core.checkpoint)
    probes.nc                                        pressure sensors and water-level gauges
    run.json                                         written last: the run is complete

Exit status: 0 ok; 1 the run went unstable (one line ``mps-stage: unstable: ...`` with the
step, time, particle gid and position; ``unstable.json`` and ``unstable.xdmf`` hold the
failed state; no ``run.json``); 2 bad input (config, restart file, output path), refused
before any work: nothing is written and DIR is not created; 130 and 143: ended by SIGINT
and SIGTERM (every file under its final name is complete, no temporary file is left).
Under ``mpiexec`` an error on any rank ends every rank: the checks before the run are
agreed collectively, an exception inside the run aborts the communicator.

The time loop stops at every output time ``k x interval`` (:meth:`OutputPlan.schedule`)
and lands on it exactly; a run restarted from a checkpoint recomputes the same stops and
continues bit for bit (the checkpoint holds the complete solver state and the probe series).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mps_core.case import Case, CaseConfigError, RestartError
from tsunami_io.progress import progress_bar

CHECKPOINT_DIR = "checkpoints"
_CHECKPOINT = re.compile(r"checkpoint_(\d+)\.h5")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mps-stage", description="MPS engine (stages 2 and 3): "
                                "standalone cases from a YAML config.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("case", help="run a standalone case and write its outputs")
    run.add_argument("config", help="case config (YAML, see docs/mps_cli.md)")
    run.add_argument("--out", required=True, help="output directory")
    run.add_argument("--restart", metavar="CHECKPOINT",
                     help="continue from this checkpoint (same case config)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    ru = sub.add_parser("runup", help="stage 2: the run-up fed by the stage-1 handoff "
                        "(the stage2 section of a scenario config, docs/runup.md)")
    ru.add_argument("config", help="scenario config (YAML) with a stage2 section")
    ru.add_argument("--inflow", required=True, metavar="HANDOFF",
                    help="the stage-1 handoff file (handoff_stage2.nc)")
    ru.add_argument("--out", help="output directory (required unless --check)")
    ru.add_argument("--restart", metavar="CHECKPOINT",
                    help="continue from this checkpoint (same stage2 section)")
    ru.add_argument("--check", action="store_true",
                    help="validate the config, the handoff and the restart file, and exit")
    ru.add_argument("--no-progress", action="store_true", help="no progress bar")
    chk = sub.add_parser("check", help="validate the config (and a restart file) and exit")
    chk.add_argument("config")
    chk.add_argument("--restart", metavar="CHECKPOINT")
    return p


# -- preparation: everything that can refuse the input, before anything is written ----------

def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def load_restart(case: Case, sim, path: str | Path) -> dict:
    """Read the checkpoint at ``path``, check that it belongs to ``case`` and load it into
    ``sim`` and ``case.probes``; returns {checkpoint, step, time}. Raises CaseConfigError
    naming the file (or ``run.end_time`` for a checkpoint beyond the end)."""
    from mps_core.case import param_key
    from mps_core.checkpoint import CheckpointError, read_checkpoint
    from mps_core.runinfo import count_by_kind

    path = Path(path)
    key = str(path)
    try:
        state = read_checkpoint(path)
    except CheckpointError as exc:
        raise RestartError(key, str(exc).removeprefix(f"{path}: ")) from exc
    if not (all(k in state for k in ("particles", "params", "time", "step"))
            and isinstance(state["params"], dict) and isinstance(state["particles"], dict)):
        raise RestartError(key, "not a checkpoint of an MPS run (no particles/params/time/"
                              "step)")
    saved = state.get("case")
    saved_type = saved.get("type") if isinstance(saved, dict) else None
    if saved_type is not None and saved_type != case.type:
        raise RestartError(key, f"checkpoint of a {saved_type!r} case, the config is a "
                              f"{case.type!r} case")
    now = case.params.to_dict()
    for name, value in now.items():
        if name in ("threads", "extra"):
            continue  # the thread count does not change the result; extra is metadata
        old = state["params"].get(name)
        if not _same(old, value):
            where = param_key(name) if name not in ("domain_lo", "domain_hi") else "case"
            raise RestartError(key, f"written with {where} ({name}) = {old!r}, the config "
                                  f"gives {value!r}: restart with the config of the run")
    parts = state["particles"]
    gid, kind = np.asarray(parts.get("gid")), np.asarray(parts.get("kind"))
    if (gid.shape != case.particles.gid.shape or
            not np.array_equal(np.sort(gid), np.sort(case.particles.gid)) or
            count_by_kind(kind) != count_by_kind(case.particles.kind)):
        raise RestartError(key, f"its particles ({count_by_kind(kind)}) are not those of "
                              f"the case ({count_by_kind(case.particles.kind)})")
    t = float(state["time"])
    if t > case.plan.end_time + case.plan.tolerance:
        raise CaseConfigError("run.end_time", f"{case.plan.end_time:g} s is before the "
                              f"checkpoint's time {t:g} s ({path})")
    try:
        sim.load_state_dict(state)
        if case.probes.names:
            if "probes" not in state:
                raise ValueError("the checkpoint holds no probe series, the config has probes")
            case.probes.load_state_dict(state["probes"])
    except (ValueError, KeyError) as exc:
        raise RestartError(key, f"cannot continue from it: {exc}") from exc
    return {"checkpoint": str(path), "step": int(state["step"]), "time": t}


def prepare(config: str | Path, restart: str | Path | None = None, comm=None):
    """Load and build the case, its simulation (distributed over ``comm`` when it has more
    than one rank) and (optionally) the restart state: ``(case, sim, restart_info)``;
    raises CaseConfigError. Nothing is written."""
    from mps_core.case import build, load, make_simulation

    case = build(load(config))
    sim = make_simulation(case, comm)
    info = load_restart(case, sim, restart) if restart is not None else None
    return case, sim, info


# -- the run ------------------------------------------------------------------------------

def _checkpoints(directory: Path) -> list[tuple[int, Path]]:
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), f) for f in directory.iterdir()
             if (m := _CHECKPOINT.fullmatch(f.name))]
    return sorted(found)


def _clear_stale(out: Path, restart_step: int | None, probes: bool) -> None:
    """Remove what would misdescribe this run: an earlier run.json and failure record, the
    checkpoints after the restart step (all of them for a new run) and, for a new run or a
    case without probes, an earlier probes.nc."""
    for name in ("run.json", "unstable.json", "unstable.xdmf"):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / "unstable", ignore_errors=True)
    after = -1 if restart_step is None else restart_step
    for step, f in _checkpoints(out / CHECKPOINT_DIR):
        if step > after:
            f.unlink(missing_ok=True)
    if restart_step is None or not probes:
        (out / "probes.nc").unlink(missing_ok=True)


def _progress_bar(case: Case, sim, show: bool):
    return progress_bar(case.plan.end_time, case.name, initial=sim.time, show=show)


def _is_parallel(sim) -> bool:
    """Whether ``sim`` is a distributed run (:class:`mps_core.parallel.driver.
    ParallelSimulation`): its methods are collective and only rank 0 writes."""
    return hasattr(sim, "gather")


def _all_particles(sim):
    """Every particle of the run: the serial array, or the distributed one gathered on rank
    0 (sorted by gid; None on the other ranks; collective)."""
    return sim.gather() if _is_parallel(sim) else sim.particles


def run_case(case: Case, sim, out_dir: str | Path, *, restart: dict | None = None,
             progress: bool | None = None, baseline_rss: int | None = None,
             config_path: str | Path | None = None) -> dict:
    """Run ``sim`` (of ``case``, loaded from a checkpoint when ``restart`` is given) to the
    end time, writing snapshots, checkpoints, probes and, last, run.json under ``out_dir``;
    returns the run.json dict. An instability writes ``unstable.json``, an ``unstable``
    snapshot of every particle and the probes so far, then re-raises InstabilityError.

    A distributed ``sim`` runs this on every rank: snapshots, probes and checkpoints gather
    the particles on rank 0, which alone writes (and shows the progress bar)."""
    import numba

    from mps_core.checkpoint import write_checkpoint
    from mps_core.io import SnapshotWriter
    from mps_core.runinfo import peak_rss_bytes, run_summary, to_jsonable, write_run_json
    from mps_core.simulation import InstabilityError
    from tsunami_io.atomic import write_json_atomic

    out = Path(out_dir)
    plan, probes = case.plan, case.probes
    parallel = _is_parallel(sim)
    root = not parallel or sim.is_root
    ckpt_dir = out / CHECKPOINT_DIR
    snaps = None
    if root:
        out.mkdir(parents=True, exist_ok=True)
        _clear_stale(out, None if restart is None else restart["step"], bool(probes.names))
        snaps = SnapshotWriter(out, fields=plan.fields, float32=plan.float32,
                               kinds=plan.kinds, compression=plan.compression,
                               append=restart is not None and (out / "particles.xdmf").exists())
    attrs = {"case": case.name, "case_type": case.type, "stage": "mps_case"}
    start_step, start_time = sim.step_count, sim.time
    everyone = _all_particles(sim)
    if root:
        if restart is None and probes.names:
            probes.sample(everyone, sim.time)
        snaps.write(everyone, sim.time, sim.step_count)  # t = 0, or the restart state

    def checkpoint() -> None:
        state = sim.state_dict()  # collective in a distributed run: None off rank 0
        if not root:
            return
        state["case"] = {"name": case.name, "type": case.type,
                         "config_sha256": case.config_sha256()}
        if probes.names:
            state["probes"] = probes.state_dict()
        write_checkpoint(ckpt_dir / f"checkpoint_{sim.step_count:08d}.h5", state,
                         compression=plan.checkpoint_compression)
        if probes.names:
            probes.to_netcdf(out / "probes.nc", attrs=attrs)
        if plan.keep_checkpoints:
            for _, f in _checkpoints(ckpt_dir)[:-plan.keep_checkpoints]:
                f.unlink(missing_ok=True)

    dt_range = [math.inf, 0.0]

    def on_step(s) -> None:
        dt_range[0] = min(dt_range[0], s.dt)
        dt_range[1] = max(dt_range[1], s.dt)
        bar.update(min(s.time, plan.end_time) - bar.n)

    show = (plan.progress if progress is None else progress) and root
    bar = _progress_bar(case, sim, show)
    tol = plan.tolerance
    output_s = 0.0
    wall0 = time.perf_counter()
    try:
        for event in plan.schedule():
            if event.time <= sim.time + tol:
                continue  # before the restart point
            sim.run(event.time, callback=on_step)
            t0 = time.perf_counter()
            sampled = event.probes and probes.names
            if sampled or event.snapshot:
                everyone = _all_particles(sim)
            if root and sampled:
                probes.sample(everyone, sim.time)
            if root and event.snapshot:
                snaps.write(everyone, sim.time, sim.step_count)
            if event.checkpoint:
                checkpoint()
            bar.set_postfix_str(f"step {sim.step_count}", refresh=False)
            output_s += time.perf_counter() - t0
    except InstabilityError as exc:  # raised on every rank of a distributed run alike
        bar.close()
        if snaps is not None:
            snaps.close()
        record = {"status": "unstable", "case": case.name, "message": str(exc),
                  "reason": exc.reason, "step": exc.step, "time_s": exc.time, "gid": exc.gid,
                  "position": exc.position, "restart": restart}
        everyone = _all_particles(sim)
        if root:
            with contextlib.suppress(Exception):  # the record of a failure must not mask it
                SnapshotWriter(out, basename="unstable", fields=plan.fields,
                               float32=False).write(everyone, sim.time, sim.step_count)
                if probes.names:
                    probes.to_netcdf(out / "probes.nc", attrs=attrs)
            write_json_atomic(out / "unstable.json", to_jsonable(record))
        raise
    bar.close()
    wall = time.perf_counter() - wall0
    if snaps is not None:
        snaps.close()
    if root and probes.names:
        probes.to_netcdf(out / "probes.nc", attrs=attrs)

    steps = sim.step_count - start_step
    summ = sim.summary()  # collective in a distributed run
    phases = dict(summ["timers"])
    phases["output"] = output_s
    phases["other"] += max(0.0, wall - sum(phases.values()))
    extra = {
        "status": "ok",
        "case": {"name": case.name, "type": case.type, "dim": case.params.dim,
                 "config": None if config_path is None else str(config_path),
                 "config_sha256": case.config_sha256(), **case.info},
        "end_time_s": plan.end_time,
        "total_steps": sim.step_count,
        "restart": restart,
        "start_time_s": start_time,
        "dt_s": {"min": dt_range[0] if steps else None, "max": dt_range[1] if steps else None,
                 "last": sim.dt, "last_limit": sim.dt_limit},
        "params": case.params.to_dict(),
        "neighbour_rebuilds": summ["rebuilds"],
        "collisions": summ["collisions"],
        "solver": summ["solver"],
        "fluid_mass_kg": summ["fluid_mass"],
        "files": {"snapshots": "particles.xdmf",
                  "snapshot_count": len(snaps.entries) if snaps is not None else None,
                  "checkpoints": [f"{CHECKPOINT_DIR}/{f.name}"
                                  for _, f in _checkpoints(ckpt_dir)],
                  "probes": "probes.nc" if probes.names else None},
    }
    if parallel:
        # every rank's memory (sums), the decomposition; counts are global
        rss = sim.comm.allgather((peak_rss_bytes(), baseline_rss))
        extra.update(dim=case.params.dim, parallel=summ["parallel"])
        summary = run_summary(counts=sim.count_by_kind(), steps=steps, wall_time_s=wall,
                              phase_times=phases, simulated_time_s=sim.time,
                              threads=numba.get_num_threads(), ranks=sim.size,
                              baseline_rss_bytes=None if baseline_rss is None else
                              sum(b or 0 for _, b in rss),
                              peak_rss=sum(p for p, _ in rss), scenario=case.name,
                              stage="mps_case", scheme=case.params.scheme, extra=extra)
    else:
        summary = run_summary(particles=sim.particles, steps=steps, wall_time_s=wall,
                              phase_times=phases, simulated_time_s=sim.time,
                              threads=numba.get_num_threads(),
                              baseline_rss_bytes=baseline_rss, scenario=case.name,
                              stage="mps_case", scheme=case.params.scheme, extra=extra)
    if root:
        write_run_json(out / "run.json", summary)
    return summary


# -- entry point --------------------------------------------------------------------------

def _describe(case: Case, sim) -> str:
    from mps_core.case import expected_dt
    from mps_core.runinfo import count_by_kind

    counts = count_by_kind(case.particles.kind)
    dt, limit = expected_dt(case, sim)
    events = case.plan.schedule()
    n_snap = 1 + sum(e.snapshot for e in events)
    n_ckpt = sum(e.checkpoint for e in events)
    return (f"{case.name}: {case.type} {case.params.dim}D, {counts['total']} particles "
            f"({counts['fluid']} fluid, {counts['wall']} wall, {counts['dummy']} dummy), "
            f"l0 = {case.params.l0:g} m, scheme {case.params.scheme}, c = {case.params.c:.4g} "
            f"m/s, first dt = {dt:.3g} s ({limit}), >= {math.ceil(case.plan.end_time / dt)} "
            f"steps to t = {case.plan.end_time:g} s, {n_snap} snapshots, {n_ckpt} "
            f"checkpoints, {len(case.probes.names)} probes")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 run failed, 2 bad input, 130/143
    ended by SIGINT/SIGTERM).

    Under ``mpiexec`` every rank runs this and rank 0 prints. The checks before the run are
    agreed by all ranks (each learns that one failed, and all exit 2 with rank 0's one
    message); an exception or a signal inside the run aborts the job (``MPI_Abort``), so no
    rank is left waiting in a collective."""
    from mps_core.parallel.comm import launched_comm
    from tsunami_io.signals import Interrupted, exit_code, handle_signals

    with handle_signals():
        comm = None
        try:
            comm = launched_comm()  # under mpiexec: every rank runs this, rank 0 prints
            if comm is not None and comm.Get_size() == 1:
                comm = None
            return _main(argv, comm)
        except SystemExit:
            raise  # argparse: the same on every rank
        except KeyboardInterrupt as exc:
            code = exit_code(exc) if isinstance(exc, Interrupted) else 130
            print(f"mps-stage: {exc or 'interrupted'}", file=sys.stderr, flush=True)
            if comm is not None:
                comm.Abort(code)
            return code
        except BaseException:
            if comm is None:
                raise
            import traceback

            print(f"mps-stage: rank {comm.Get_rank()} failed, aborting every rank:",
                  file=sys.stderr)
            traceback.print_exc()
            sys.stderr.flush()
            comm.Abort(1)
            raise


def _main(argv: list[str] | None, comm) -> int:
    args = _parser().parse_args(argv)
    from mps_core.case import build, load, make_simulation
    from mps_core.parallel.comm import agree_error
    from mps_core.runinfo import current_rss_bytes, return_large_frees_to_os

    return_large_frees_to_os()  # freed particle-size arrays go back to the system
    baseline = current_rss_bytes()
    root = comm is None or comm.Get_rank() == 0
    agreement = comm.Dup() if comm is not None else None  # for the agreements alone

    def refused(exc: CaseConfigError) -> str:
        what = "restart error" if isinstance(exc, RestartError) else "config error"
        return f"mps-stage: {what}: {exc}"

    def agreed(error: str | None) -> bool:
        """Whether every rank may go on; prints the (first rank's) error on rank 0."""
        error = agree_error(agreement, error)
        if error is not None and root:
            print(error, file=sys.stderr)
        return error is None

    if args.command == "runup":
        return _runup(args, comm, root, agreed, refused)
    out = Path(args.out) if args.command == "case" else None

    def build_case():
        return build(load(args.config))

    def prepare(case):
        sim = make_simulation(case, comm)
        restart = load_restart(case, sim, args.restart) if args.restart is not None else None
        return sim, restart

    def describe(case, sim, restart) -> str:
        note = f", restart from step {restart['step']}" if restart else ""
        return f"{_describe(case, sim)}{note}"

    def run(case, sim, restart):
        return run_case(case, sim, out, restart=restart,
                        progress=False if args.no_progress else None,
                        baseline_rss=baseline, config_path=args.config)

    def report(case, summary) -> str:
        rate = summary["particle_steps_per_s"] or 0.0
        ranks = f"{summary['ranks']} ranks x " if summary["ranks"] > 1 else ""
        return (f"mps-stage: {case.name}: {summary['steps']} steps to t = "
                f"{summary['simulated_time_s']:.4g} s, {summary['particles']['total']} "
                f"particles ({summary['particles']['fluid']} fluid), "
                f"{summary['wall_time_s']:.2f} s wall, {rate / 1e6:.2f} M "
                f"particle-steps/s ({ranks}{summary['threads']} threads) -> {out}")

    unstable = None if out is None else f" (state in {out / 'unstable.json'})"
    return _checked_run(root, agreed, refused, build_case, prepare, out,
                        args.command == "check", describe, run, report, unstable)


def _checked_run(root: bool, agreed, refused, build, prepare, out: Path | None, check: bool,
                 describe, run, report, unstable_note: str | None = None) -> int:
    """The two phases of every command: ``build()`` (local work) and ``prepare(thing) ->
    (sim, restart)`` with the output directory (collective), each refusal agreed over the
    ranks (exit 2, one line, nothing written); then ``--check``'s summary line, or
    ``run(thing, sim, restart)`` and its ``report`` line (an instability: exit 1; an
    interruption removes the directories this made and still empty)."""
    from mps_core.simulation import InstabilityError
    from tsunami_io.inputs import InputError, prepare_output_dir, remove_if_empty

    error = None
    thing = None
    try:  # local work, no collective
        thing = build()
    except CaseConfigError as exc:
        error = refused(exc)
    if not agreed(error):
        return 2
    created: list[Path] = []
    sim = restart = None
    try:  # collective in a distributed run
        sim, restart = prepare(thing)
        if out is not None and not check and root:
            created = prepare_output_dir(out, "--out")
    except (CaseConfigError, InputError) as exc:
        error = refused(exc) if isinstance(exc, CaseConfigError) else \
            f"mps-stage: config error: {exc}"
    if not agreed(error):
        return 2
    if check:
        if root:
            print(f"mps-stage: config OK: {describe(thing, sim, restart)}")
        return 0
    try:
        summary = run(thing, sim, restart)
    except InstabilityError as exc:
        if root:
            print(f"mps-stage: unstable: {exc}{unstable_note or ''}", file=sys.stderr)
        return 1
    except BaseException:
        remove_if_empty(created)
        raise
    if root:
        print(report(thing, summary))
    return 0


def _runup(args, comm, root: bool, agreed, refused) -> int:
    """``mps-stage runup``: build (every check before any work, agreed over the ranks),
    then run and write under ``--out`` (:func:`mps_core.runup.run_runup`)."""
    from mps_core.runup import build, load_restart, load_scenario, make_simulation, run_runup

    if args.out is None and not args.check:
        agreed("mps-stage: config error: --out: required (or --check)")
        return 2
    out = None if args.out is None else Path(args.out)

    def build_runup():
        section, stage1, base, name = load_scenario(args.config)
        return build(section, stage1, base, args.inflow, name=name)

    def prepare(runup):
        sim = make_simulation(runup, comm)
        restart = load_restart(runup, sim, args.restart) if args.restart else None
        return sim, restart

    def describe(runup, sim, restart) -> str:
        counts = runup.info["counts"]
        note = f", restart from step {restart['step']}" if restart else ""
        return (f"{runup.name} run-up {runup.params.dim}D, {runup.particles.size} particles "
                f"({counts['fluid']} fluid), l0 = {runup.params.l0:g} m, t = "
                f"{runup.start_time:g}..{runup.end_time:g} s of {args.inflow}, inland "
                f"{runup.info['edge_inland']}{note}")

    def run(runup, sim, restart):
        return run_runup(runup, sim, out, restart=restart,
                         progress=False if args.no_progress else None)

    def report(runup, summary) -> str:
        balance = summary["mass_balance"]["relative_difference"]
        note = "" if balance is None else f", mass balance {100 * balance:+.2f} %"
        return (f"mps-stage: {runup.name} run-up: {summary['steps']} steps to t = "
                f"{runup.end_time:.4g} s, {summary['particles']['total']} particles"
                f"{note}, {summary['wall_time_s']:.2f} s wall -> {out}")

    return _checked_run(root, agreed, refused, build_runup, prepare, out, args.check,
                        describe, run, report)


if __name__ == "__main__":
    sys.exit(main())
