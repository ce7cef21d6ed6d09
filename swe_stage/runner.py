"""Run a built stage-1 simulation: record gauges, handoff and snapshots; write products.

Nothing is written until the run has finished; each file is then written atomically and
``run.json`` last, so a directory with a ``run.json`` holds a complete, finished run.
"""

from __future__ import annotations

import math
import resource
import time
from pathlib import Path

import numpy as np

from swe_stage import io as sio
from swe_stage.config import Plan
from swe_stage.jit import set_threads
from swe_stage.solver import PointSampler, Simulation
from tsunami_io.handoff import write_handoff
from tsunami_io.progress import progress_bar
from tsunami_io.runjson import write_run_json


class _Recorder:
    """Samples points every root step and interpolates to fixed output times if asked."""

    def __init__(self, sim: Simulation, x, y, interval: float | None, duration: float) -> None:
        self.sampler = PointSampler.build(sim.levels, x, y)
        self.interval = interval
        self.times: list[float] = []
        self.rows: list[dict] = []
        self._prev: tuple[float, dict] | None = None
        if interval:
            self.out_times = np.arange(0.0, duration + 1e-9 * duration, interval)
            self._next = 0

    def record(self, sim: Simulation) -> None:
        now = (sim.t, self.sampler.sample(sim.levels, sim.opts.dry_tolerance))
        if not self.interval:
            self.times.append(now[0])
            self.rows.append(now[1])
        else:
            while self._next < self.out_times.size and self.out_times[self._next] <= now[0] + 1e-9:
                t_out = float(self.out_times[self._next])
                if self._prev is None or now[0] - self._prev[0] <= 0.0:
                    vals = now[1]
                else:
                    w = (t_out - self._prev[0]) / (now[0] - self._prev[0])
                    w = min(max(w, 0.0), 1.0)
                    vals = {k: (1 - w) * self._prev[1][k] + w * now[1][k] for k in now[1]}
                self.times.append(t_out)
                self.rows.append(vals)
                self._next += 1
        self._prev = now

    def arrays(self) -> tuple[np.ndarray, dict]:
        keys = self.rows[0].keys() if self.rows else ("eta", "u", "v", "depth", "bed")
        return np.asarray(self.times), {k: np.array([r[k] for r in self.rows]) for k in keys}


def _products_from_children(sim: Simulation) -> None:
    """Parent products under a nest are the nest's, coarse-grained (finest first): maxima
    are block maxima, the arrival time the block minimum; the parent's own values there
    come from restricted, not resolved, dynamics."""
    for L in reversed(sim.levels):
        P = L.parent
        if P is None:
            continue
        r = L.spec.ratio
        i0, j0 = L.spec.offset
        npy, npx = L.spec.ny // r, L.spec.nx // r
        sl = (slice(j0, j0 + npy), slice(i0, i0 + npx))

        def blocks(a, shape=(npy, r, npx, r)):
            return a.reshape(shape)

        P.eta_max[sl] = blocks(L.eta_max).max(axis=(1, 3))
        P.depth_max[sl] = blocks(L.depth_max).max(axis=(1, 3))
        P.speed_max[sl] = blocks(L.speed_max).max(axis=(1, 3))
        arr = np.where(L.arrival >= 0.0, L.arrival, np.inf)
        first = blocks(arr).min(axis=(1, 3))
        P.arrival[sl] = np.where(np.isfinite(first), first, -1.0)


def execute(sim: Simulation, plan: Plan, out_dir: str | Path, scenario: str = "run",
            progress: bool | None = None) -> dict:
    """Run to ``plan.duration`` and write every product under ``out_dir``; returns run.json."""
    out_dir = Path(out_dir)
    threads = set_threads(plan.threads)
    h_initial = {L.name: L.h_initial for L in sim.levels}
    sim.start()
    gauges = None
    if plan.gauges:
        gauges = _Recorder(sim, [g["x"] for g in plan.gauges], [g["y"] for g in plan.gauges],
                           plan.gauge_interval, plan.duration)
        gauges.record(sim)
    handoff = None
    if plan.handoff is not None:
        x, y, s = plan.handoff_points
        handoff = _Recorder(sim, x, y, float(plan.handoff.get("interval", 1.0)), plan.duration)
        handoff.record(sim)
    snaps: dict[str, list] = {L.name: [] for L in sim.levels}
    snap_times: list[float] = []
    next_snap = 0.0

    def take_snapshot() -> None:
        snap_times.append(sim.t)
        for L in sim.levels:
            snaps[L.name].append((L.eta.astype(np.float32),
                                  np.maximum(L.eta + L.h, 0.0).astype(np.float32)))

    if plan.snapshot_interval:
        take_snapshot()
        next_snap = plan.snapshot_interval
    show = plan.progress if progress is None else progress
    bar = progress_bar(plan.duration, "stage 1", time_format=".0f") if show else None
    v_start = sim.root.volume()
    wall0 = time.perf_counter()

    def on_step(s: Simulation) -> None:
        nonlocal next_snap
        if gauges is not None:
            gauges.record(s)
        if handoff is not None:
            handoff.record(s)
        if plan.snapshot_interval and s.t >= next_snap - 1e-9:
            take_snapshot()
            next_snap += plan.snapshot_interval
        if bar is not None:
            bar.n = min(s.t, plan.duration)
            bar.refresh() if s.step_count % 50 == 0 else None

    try:
        sim.run(plan.duration, callback=on_step)
    finally:
        if bar is not None:
            bar.n = min(sim.t, plan.duration)
            bar.close()
    wall = time.perf_counter() - wall0
    v_end = sim.root.volume()

    _products_from_children(sim)
    crs = plan.crs
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for L in sim.levels:
        ds = sio.products_dataset(L, h_initial[L.name], crs, sim.opts.dry_tolerance)
        files.append(sio.write_dataset(ds, out_dir / f"products_{L.name}.nc").name)
    if gauges is not None:
        t, vals = gauges.arrays()
        ds = sio.gauges_dataset([g["name"] for g in plan.gauges], [g["x"] for g in plan.gauges],
                                [g["y"] for g in plan.gauges], t, vals, crs,
                                sim.root.spec.spherical)
        files.append(sio.write_dataset(ds, out_dir / "gauges.nc").name)
    if handoff is not None:
        t, vals = handoff.arrays()
        x, y, s = plan.handoff_points
        used = {sim.levels[k].spec.dx for k in np.unique(handoff.sampler.level_index)}
        res = min(used)
        if sim.root.spec.spherical:
            res = res * math.pi / 180.0 * 6371e3
        path = write_handoff(out_dir / plan.handoff.get("file", "handoff_stage2.nc"), t, x, y,
                             vals["eta"], vals["u"], vals["v"], vals["bed"][-1],
                             producer="swe_stage", resolution_m=float(res), crs=crs,
                             polyline=np.asarray(plan.handoff["polyline"], float), s=s,
                             depth=vals["depth"],
                             attrs={"title": f"stage-1 to stage-2 handoff, scenario {scenario}"},
                             spherical=sim.root.spec.spherical)
        files.append(path.name)
    if plan.snapshot_interval:
        for L in sim.levels:
            ds = sio.snapshots_dataset(L, snap_times, snaps[L.name], crs)
            files.append(sio.write_dataset(ds, out_dir / f"snapshots_{L.name}.nc").name)

    levels = []
    total_updates = 0
    for L in sim.levels:
        updates = L.steps * L.cells
        total_updates += updates
        levels.append({"name": L.name, "level": L.spec.level, "nx": L.spec.nx, "ny": L.spec.ny,
                       "dx": L.spec.dx, "dt_s": L.dt, "substeps": L.substeps,
                       "linear": L.spec.linear, "steps": L.steps, "cell_updates": updates,
                       "kernel_wall_s": round(L.wall_time, 4),
                       "cell_updates_per_s": updates / L.wall_time if L.wall_time else None,
                       "volume_m3": L.volume(), "edge_inflow_m3": L.inflow})
    residual = v_end - v_start - sim.boundary_inflow
    summary = {
        "scenario": scenario,
        "stage": "stage1",
        "duration_s": sim.t,
        "root_steps": sim.step_count,
        "threads": threads,
        "wall_time_s": round(wall, 3),
        "cell_updates": total_updates,
        "cell_updates_per_s": total_updates / wall if wall > 0 else None,
        "cell_updates_per_s_per_core": total_updates / wall / threads if wall > 0 else None,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "levels": levels,
        "mass_balance": {
            "volume_start_m3": v_start, "volume_end_m3": v_end,
            "boundary_inflow_m3": sim.boundary_inflow, "residual_m3": residual,
            "relative_residual": residual / v_start if v_start else None,
            "note": "root grid volume; with two-way nests it includes the nests"},
        "files": files,
    }
    write_run_json(out_dir / "run.json", summary)
    return summary
