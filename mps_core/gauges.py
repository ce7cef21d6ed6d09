"""Virtual gauges of a stage-2 run at stage-1 points (``gauges.nc``, the layout of stage 1's
``gauges.nc``, ``docs/outputs.md``), and the disc sampler that they share with the stage-3
handoff (:mod:`mps_core.handoff_sampler`).

A gauge at (x_g, y_g) of the stage-1 frame reads, at each :meth:`ParticleGauges.record`, the
fluid particles whose horizontal distance to it is below ``radius`` (default 1.5 l0):

    eta    = max_p z_p + l0/2                   (top of the fluid column)
    (u, v) = unrotate(mean_p u_s, mean_p u_n)   (column mean, stage-1 frame; u_s = 0 in 2D)
    depth  = max(eta - b, 0),  b = bed(x_g, y_g)

and NaN in all four when no fluid particle is within the radius (dry). Distances are the
same in the local frame (X, s) and in the stage-1 frame; a 2D particle sits at s = s_slice,
so a 2D gauge must lie within ``radius`` of the slice. A gauge outside the footprint of the
domain (:class:`mps_core.products.Footprint`) is refused, by name.

The sampling is one serial numba pass over the particles (:func:`_disc_columns`): each
particle looks up one bucket (side ``radius``) of a grid over the points, which lists the
points whose disc reaches it; O(particles + particle-point pairs).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numba import njit

from mps_core.boundaries.frame import EdgeFrame
from mps_core.jit import SERIAL
from mps_core.particles import FLUID, Particles
from mps_core.products import (
    ETA_ATTRS,
    PRODUCER,
    SOURCE,
    BedFunction,
    ColumnStats,
    Footprint,
    column_coords,
    evaluate_bed,
)
from tsunami_io.cf import global_attributes, write_dataset

__all__ = ["DiscSampler", "OutputSchedule", "ParticleGauges", "ScheduledColumns"]


@njit(**SERIAL)
def _disc_columns(x, v, kind, fluid, three_d, s_slice, pX, ps, r2, gX0, gs0, inv_b, nbx, nbs,
                  bstart, bpts, top, sum_s, sum_n, count):
    """For every fluid particle and every point within sqrt(r2) of it horizontally (local
    X, s): highest z, Σ u_s, Σ u_n and count per point. ``bstart``/``bpts`` list, per
    bucket of a grid over the points (CSR), the points whose disc reaches the bucket, so a
    particle looks at its own bucket only."""
    for p in range(x.shape[0]):
        if kind[p] != fluid:
            continue
        X, s, us, z = column_coords(x, v, p, three_d, s_slice)
        fi = (X - gX0) * inv_b
        fj = (s - gs0) * inv_b
        if not (fi >= 0.0 and fi < nbx and fj >= 0.0 and fj < nbs):
            continue
        b = int(fj) * nbx + int(fi)
        for q in range(bstart[b], bstart[b + 1]):
            k = bpts[q]
            dX = X - pX[k]
            ds = s - ps[k]
            if dX * dX + ds * ds < r2:
                if count[k] == 0 or z > top[k]:
                    top[k] = z
                sum_s[k] += us
                sum_n[k] += v[p, 0]
                count[k] += 1


class DiscSampler:
    """Column sums of the fluid particles within a horizontal ``radius`` of fixed stage-1
    points ``(m, 2)``, for a run in ``frame`` of dimension ``dim`` (2D: at ``s_slice``)."""

    def __init__(self, frame: EdgeFrame, points_xy: Any, radius: float, dim: int,
                 s_slice: float = 0.0) -> None:
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        if not (math.isfinite(radius) and radius > 0.0):
            raise ValueError(f"sampling radius must be positive, got {radius!r}")
        self.frame = frame
        self.radius = float(radius)
        self.dim = int(dim)
        self.s_slice = float(s_slice)
        s, X = frame.to_local(pts[:, 0], pts[:, 1])
        self.s = np.ascontiguousarray(s, dtype=np.float64)
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        r = self.radius
        self._g0 = (float(self.X.min()) - r, float(self.s.min()) - r)
        nbx = int(math.floor((float(self.X.max()) + r - self._g0[0]) / r)) + 1
        nbs = int(math.floor((float(self.s.max()) + r - self._g0[1]) / r)) + 1
        self._nb = (nbx, nbs)
        # the buckets (side r) that each point's disc reaches: at most 3 x 3 around it
        bi = np.floor((self.X - self._g0[0]) / r).astype(np.int64)
        bj = np.floor((self.s - self._g0[1]) / r).astype(np.int64)
        pairs_b, pairs_k = [], []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ci, cj = bi + di, bj + dj
                ok = (ci >= 0) & (ci < nbx) & (cj >= 0) & (cj < nbs)
                # distance from the point to the bucket's rectangle
                gx = np.clip(self.X, self._g0[0] + ci * r, self._g0[0] + (ci + 1) * r)
                gs = np.clip(self.s, self._g0[1] + cj * r, self._g0[1] + (cj + 1) * r)
                ok &= np.hypot(gx - self.X, gs - self.s) < r
                pairs_b.append((cj * nbx + ci)[ok])
                pairs_k.append(np.flatnonzero(ok))
        bucket = np.concatenate(pairs_b)
        point = np.concatenate(pairs_k)
        order = np.lexsort((point, bucket))
        self._bpts = np.ascontiguousarray(point[order], dtype=np.int64)
        self._bstart = np.searchsorted(bucket[order],
                                       np.arange(nbx * nbs + 1)).astype(np.int64)

    @property
    def size(self) -> int:
        return int(self.X.size)

    def stats(self, particles: Particles) -> ColumnStats:
        """The sums per point (all points, ``count`` 0 where dry)."""
        if particles.dim != self.dim:
            raise ValueError(f"particles are {particles.dim}D, the sampler's run {self.dim}D")
        m = self.size
        top = np.full(m, -np.inf)
        sum_s = np.zeros(m)
        sum_n = np.zeros(m)
        count = np.zeros(m, dtype=np.int64)
        _disc_columns(particles.x, particles.v, particles.kind, FLUID, self.dim == 3,
                      self.s_slice, self.X, self.s, self.radius ** 2, self._g0[0],
                      self._g0[1], 1.0 / self.radius, self._nb[0], self._nb[1],
                      self._bstart, self._bpts, top, sum_s, sum_n, count)
        return ColumnStats(np.arange(m, dtype=np.int64), top, sum_s, sum_n, count)


class OutputSchedule:
    """Output times ``start + k interval``: :meth:`due` says whether ``t`` has reached the
    next one. ``interval=None``: every call is due. ``start=None``: the first call's time."""

    def __init__(self, interval: float | None, start: float | None = None) -> None:
        if interval is not None and not (math.isfinite(interval) and interval > 0.0):
            raise ValueError(f"output interval must be positive, got {interval!r}")
        self.interval = None if interval is None else float(interval)
        self.start = None if start is None else float(start)
        self.k = 0

    def _eps(self) -> float:
        return 1e-9 * (self.interval or 1.0)

    def due(self, t: float) -> bool:
        if self.interval is None:
            return True
        if self.start is None:
            self.start = float(t)
        return t >= self.start + self.k * self.interval - self._eps()

    def advance(self, t: float) -> None:
        """Move past ``t``: the next output time is the first multiple after it."""
        if self.interval is None or self.start is None:
            return
        k = math.floor((t - self.start + self._eps()) / self.interval) + 1
        self.k = max(self.k + 1, int(k))

    def state_dict(self) -> dict[str, Any]:
        return {"start": math.nan if self.start is None else self.start, "k": self.k}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        start = float(state["start"])
        self.start = None if math.isnan(start) else start
        self.k = int(state["k"])


def _gauge_list(gauges: Any) -> list[tuple[str, float, float]]:
    out: list[tuple[str, float, float]] = []
    for g in gauges:
        if isinstance(g, Mapping):
            name, x, y = g["name"], g["x"], g["y"]
        else:
            name, x, y = g
        if not isinstance(name, str) or not name:
            raise ValueError(f"gauge name must be a non-empty string, got {name!r}")
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"gauge {name!r} has a non-finite position ({x}, {y})")
        if any(name == o[0] for o in out):
            raise ValueError(f"gauge name {name!r} is used twice")
        out.append((name, x, y))
    if not out:
        raise ValueError("no gauges given")
    return out


class ScheduledColumns:
    """A series of column samples at fixed points (``sampler``: a :class:`DiscSampler`)
    taken on an :class:`OutputSchedule` (``schedule``); subclasses store a record in
    ``record_stats(stats, t)`` (merged over the ranks in a distributed run)."""

    sampler: DiscSampler
    schedule: OutputSchedule

    def record(self, particles: Particles, t: float) -> bool:
        """Sample the points at ``t`` if a record is due; returns whether it was."""
        if not self.schedule.due(t):
            return False
        self.record_stats(self.sampler.stats(particles), t)
        return True

    def record_stats(self, stats: ColumnStats, t: float) -> None:
        raise NotImplementedError


class ParticleGauges(ScheduledColumns):
    """Virtual gauges (name, x, y) of the stage-1 frame, sampled from the particles (module
    docstring for the definitions). ``interval`` (s) thins the records to the first call at
    or after each ``start + k interval`` (default: every call, as stage 1 samples every root
    step); the recorded time is that call's ``t``."""

    def __init__(self, gauges: Sequence[Any], frame: EdgeFrame, *, l0: float, dim: int,
                 length: float, bed: BedFunction, s_range: tuple[float, float] | None = None,
                 s_slice: float = 0.0, radius: float | None = None,
                 interval: float | None = None, start: float | None = None) -> None:
        if not (math.isfinite(l0) and l0 > 0.0):
            raise ValueError(f"l0 must be positive, got {l0!r}")
        self.l0 = float(l0)
        self.radius = 1.5 * self.l0 if radius is None else float(radius)
        self.footprint = Footprint(frame, float(length), int(dim), s_range, float(s_slice))
        self.frame = frame
        glist = _gauge_list(gauges)
        for name, x, y in glist:
            self.footprint.check_point(name, x, y, self.radius, "gauge")
        self.names = [g[0] for g in glist]
        self.x = np.array([g[1] for g in glist])
        self.y = np.array([g[2] for g in glist])
        self.bed = evaluate_bed(bed, self.x, self.y, "gauge")
        self.sampler = DiscSampler(frame, np.column_stack([self.x, self.y]), self.radius,
                                   self.footprint.dim, self.footprint.s_slice)
        self.schedule = OutputSchedule(interval, start)
        self.times: list[float] = []
        self._rows: list[np.ndarray] = []  # (4, gauges): eta, u, v, depth

    def record_stats(self, stats: ColumnStats, t: float) -> None:
        """Record the (merged, for MPI) per-gauge sums of :meth:`DiscSampler.stats` at ``t``."""
        eta, u, v = stats.surface(self.l0, self.frame)
        depth = np.maximum(eta - self.bed, 0.0)  # NaN stays NaN
        self.times.append(float(t))
        self._rows.append(np.stack([eta, u, v, depth]))
        self.schedule.advance(t)

    def values(self) -> dict[str, np.ndarray]:
        """``eta``, ``u``, ``v``, ``depth`` as (time, gauge) arrays."""
        rows = (np.stack(self._rows) if self._rows
                else np.zeros((0, 4, len(self.names))))
        return {k: rows[:, i, :] for i, k in enumerate(("eta", "u", "v", "depth"))}

    def state_dict(self) -> dict[str, Any]:
        """The series so far and the schedule, for a checkpoint."""
        vals = self.values()
        return {"times": np.asarray(self.times), **vals, "schedule": self.schedule.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.times = [float(t) for t in np.asarray(state["times"])]
        self._rows = [np.stack([np.asarray(state[k])[i] for k in ("eta", "u", "v", "depth")])
                      for i in range(len(self.times))]
        self.schedule.load_state_dict(state["schedule"])

    def dataset(self, crs: str) -> xr.Dataset:
        """The series as a CF-1.8 dataset in stage 1's ``gauges.nc`` layout."""
        vals = self.values()
        dry = "NaN where dry (no fluid particle within the gauge radius)"
        coords = {
            "time": ("time", np.asarray(self.times, dtype=np.float64), {
                "units": "s", "standard_name": "time",
                "long_name": "time since the event origin"}),
            "gauge": ("gauge", np.array(self.names, dtype=object), {
                "long_name": "gauge name", "cf_role": "timeseries_id"}),
            "x": ("gauge", self.x, {"units": "m", "long_name": "gauge x",
                                    "standard_name": "projection_x_coordinate"}),
            "y": ("gauge", self.y, {"units": "m", "long_name": "gauge y",
                                    "standard_name": "projection_y_coordinate"}),
        }
        data = {
            "eta": (("time", "gauge"), vals["eta"], {**ETA_ATTRS, "comment": dry}),
            "u": (("time", "gauge"), vals["u"], {
                "units": "m s-1", "standard_name": "barotropic_eastward_sea_water_velocity",
                "long_name": "depth-averaged eastward velocity", "comment": dry}),
            "v": (("time", "gauge"), vals["v"], {
                "units": "m s-1", "standard_name": "barotropic_northward_sea_water_velocity",
                "long_name": "depth-averaged northward velocity", "comment": dry}),
            "depth": (("time", "gauge"), vals["depth"], {
                "units": "m", "standard_name": "sea_floor_depth_below_sea_surface",
                "long_name": "total water depth", "comment": dry}),
            "bed": (("gauge",), self.bed, {
                "units": "m", "long_name": "bed elevation above the vertical datum "
                "(positive up)"}),
        }
        extra = {"featureType": "timeSeries", "l0_m": self.l0, "gauge_radius_m": self.radius,
                 "dim": self.footprint.dim, "domain": self.footprint.describe()}
        attrs = global_attributes("mps_core run-up gauges", crs, SOURCE, PRODUCER, extra)
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def write(self, path: str | os.PathLike[str], crs: str) -> Path:
        """Write :meth:`dataset` to ``path`` (NETCDF4, atomically)."""
        return write_dataset(self.dataset(crs), path)
