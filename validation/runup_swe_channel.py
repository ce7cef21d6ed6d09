"""Shallow water and MPS on the same channel: a solitary wave (H/d = 0.2, d = 0.5 m) run by
stage 1 over a flat channel 10 m long (dx = 0.1 m, a wall at x = 10 m), its handoff at
x = 6 m fed into stage 2 (2D, flat bed, the same wall), and the surface at the gauges
x = 7, 8, 9 m of both.

    python validation/runup_swe_channel.py --l0 0.025 --out validation/results

Writes runup_swe_channel_<l0>_<scheme>.json (per gauge: the peaks, their times, the
largest and the mean |η_MPS − η_SWE| over the wave height) and a .png of the series. The
target (issue of stage 2) is |Δη| within 10 % of the wave height.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

D, H = 0.5, 0.1
GAUGES = (7.0, 8.0, 9.0)


def scenario(l0: float, scheme: str = "emps", sound_speed: float | None = None) -> dict:
    stage1 = {"duration": 8.0, "cfl": 0.5, "manning": 0.0, "coordinates": "cartesian",
              "bathymetry": {"kind": "flat", "depth": D},
              "grids": [{"name": "G", "x0": 0.0, "y0": 0.0, "dx": 0.1, "nx": 100, "ny": 6}],
              "boundaries": {"west": {"kind": "incident",
                                      "solitary": {"amplitude": H, "depth": D,
                                                   "crest_time": 3.0}},
                             "east": "wall", "south": "wall", "north": "wall"},
              "gauges": [{"name": f"g{int(x)}", "x": x, "y": 0.3} for x in GAUGES],
              "handoff": {"polyline": [[6.0, 0.05], [6.0, 0.55]], "spacing": 0.1,
                          "interval": 0.02},
              "output": {"gauge_interval": 0.02, "progress": False}}
    stage2 = {"l0": l0, "length": 4.0, "dim": 2, "edge": {"inland": "right"},
              "end_time": 7.5, "gauge_interval": 0.02, "threads": 1, "scheme": scheme,
              "sound_speed": sound_speed, "output": {"progress": False}}
    return {"scenario": "swe_channel", "stage1": stage1, "stage2": stage2}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--l0", type=float, default=0.025)
    ap.add_argument("--scheme", choices=("emps", "simps"), default="emps")
    ap.add_argument("--sound-speed", type=float, default=None,
                    help="E-MPS sound speed (default: the stage's, 10 sqrt(g d_max))")
    ap.add_argument("--out", type=Path, default=Path("validation/results"))
    args = ap.parse_args(argv)
    import xarray as xr

    from mps_core.runup import build, load_scenario, make_simulation, run_runup
    from swe_stage.config import build as build1
    from swe_stage.config import load as load1
    from swe_stage.runner import execute

    tag = f"{args.l0:g}_{args.scheme}" + (f"_c{args.sound_speed:g}" if args.sound_speed else "")
    work = args.out / f"runup_swe_channel_{tag}"
    work.mkdir(parents=True, exist_ok=True)
    cfg = work / "scenario.yaml"
    cfg.write_text(yaml.safe_dump(scenario(args.l0, args.scheme, args.sound_speed)))
    section, base = load1(cfg)
    sim1, plan = build1(section, base)
    execute(sim1, plan, work / "stage1", scenario="swe_channel", progress=False)
    s2, st1, base, name = load_scenario(cfg)
    runup = build(s2, st1, base, work / "stage1" / "handoff_stage2.nc", name=name)
    sim = make_simulation(runup)
    wall = time.perf_counter()
    summary = run_runup(runup, sim, work / "stage2", progress=False)
    wall = time.perf_counter() - wall
    g1 = xr.open_dataset(work / "stage1" / "gauges.nc")
    g2 = xr.open_dataset(work / "stage2" / "gauges.nc")
    t2 = g2["time"].values
    result = {"l0": args.l0, "scheme": args.scheme, "sound_speed": runup.params.c,
              "particles": int(runup.particles.size), "steps": summary["steps"],
              "wall_s": wall, "mass_balance": summary["mass_balance"]["relative_difference"],
              "gauges": {}}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(GAUGES), 1, figsize=(7, 7), sharex=True)
    for ax, x in zip(axes, GAUGES, strict=True):
        name_g = f"g{int(x)}"
        e1 = np.interp(t2, g1["time"].values, g1["eta"].sel(gauge=name_g).values)
        e2 = g2["eta"].sel(gauge=name_g).values
        ok = np.isfinite(e2)
        diff = np.abs(e2[ok] - e1[ok]) / H
        result["gauges"][name_g] = {
            "swe_peak": float(e1.max()), "swe_peak_t": float(t2[np.argmax(e1)]),
            "mps_peak": float(np.nanmax(e2)), "mps_peak_t": float(t2[np.nanargmax(e2)]),
            "max_abs_diff_over_H": float(diff.max()),
            "mean_abs_diff_over_H": float(diff.mean())}
        ax.plot(t2, e1, label="stage 1 (SWE)")
        ax.plot(t2, e2, label="stage 2 (MPS)")
        ax.set_ylabel(f"η at x = {x:g} m (m)")
    axes[0].legend()
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(args.out / f"runup_swe_channel_{tag}.png", dpi=120)
    (args.out / f"runup_swe_channel_{tag}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["gauges"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
