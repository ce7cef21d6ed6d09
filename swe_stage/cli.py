"""`swe-stage`: command line of stage 1.

    swe-stage run CONFIG [--out DIR] [--scenario NAME] [--no-progress]
    swe-stage check CONFIG

CONFIG is the pipeline config (the stage reads its ``stage1`` section) or a file holding only
that section. An invalid config is refused before any work: one message naming the key,
exit status 2, nothing written; the output directory is created (or checked writable)
before the run. SIGINT and SIGTERM end the run at any moment with exit status 130 and 143:
a file is never left half written under its name, nor a temporary file behind.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swe-stage", description="Stage 1: shallow-water tsunami "
                                "propagation on nested grids (Okada source to the coast).")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run stage 1 and write its products")
    run.add_argument("config", help="pipeline config (YAML) or a stage1 section file")
    run.add_argument("--out", help="output directory (default results/<scenario>/stage1)")
    run.add_argument("--scenario", help="scenario name (default: the config's 'scenario')")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    chk = sub.add_parser("check", help="validate the config and exit")
    chk.add_argument("config")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 run failed, 2 bad input, 130/143
    ended by SIGINT/SIGTERM)."""
    from tsunami_io.signals import Interrupted, exit_code, handle_signals

    with handle_signals():
        try:
            return _main(argv)
        except Interrupted as exc:
            print(f"swe-stage: {exc}", file=sys.stderr)
            return exit_code(exc)
        except KeyboardInterrupt:
            print("swe-stage: interrupted", file=sys.stderr)
            return 130


def _main(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)
    import yaml

    from swe_stage.config import SCENARIO_PATTERN, ConfigError, build, load
    from tsunami_io.inputs import InputError, prepare_output_dir, remove_if_empty

    try:
        section, base = load(args.config)
        sim, plan = build(section, base)
    except ConfigError as exc:
        print(f"swe-stage: config error: {exc}", file=sys.stderr)
        return 2
    if args.command == "check":
        levels = ", ".join(f"{L.name} {L.spec.nx}x{L.spec.ny} dt={L.dt:.3g}s"
                           for L in sim.levels)
        print(f"swe-stage: config OK ({levels})")
        return 0
    scenario = args.scenario
    if scenario is None:
        with open(args.config) as fh:
            doc = yaml.safe_load(fh) or {}
        scenario = str(doc.get("scenario", Path(args.config).stem))
    elif not re.fullmatch(SCENARIO_PATTERN, scenario):
        print(f"swe-stage: config error: --scenario: {scenario!r} is not a scenario name "
              "(letters, digits, '_', '-', '.')", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("results") / scenario / "stage1"
    try:
        created = prepare_output_dir(out, "--out")
    except InputError as exc:
        print(f"swe-stage: config error: {exc}", file=sys.stderr)
        return 2

    from swe_stage.runner import execute
    from swe_stage.solver import SimulationUnstable

    try:
        summary = execute(sim, plan, out, scenario=scenario,
                          progress=False if args.no_progress else None)
    except SimulationUnstable as exc:
        remove_if_empty(created)
        print(f"swe-stage: {exc}", file=sys.stderr)
        return 1
    except BaseException:
        remove_if_empty(created)
        raise
    mb = summary["mass_balance"]
    rel = mb["relative_residual"]
    rate = summary["cell_updates_per_s"] or 0.0
    print(f"swe-stage: {scenario}: {summary['root_steps']} root steps, "
          f"{len(summary['levels'])} grids, t = {summary['duration_s']:.1f} s in "
          f"{summary['wall_time_s']:.1f} s wall ({rate / 1e6:.1f} M cell updates/s, "
          f"{summary['threads']} threads), volume residual "
          f"{rel if rel is None else f'{rel:.2e}'} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
