"""Probes sampled from the particles: pressure sensors and water-level gauges.

Axes: particle coordinates are (x, y, z) in 3D and (x, z) in 2D; the last coordinate is the
vertical in both. A sensor has a full position (d coordinates); a gauge a horizontal one
(x, y in 3D; x in 2D).

**Pressure sensor** at x_s, radius r_s (default re), over the particles of the chosen kinds
(default fluid, wall and rigid: the kinds whose pressure the schemes compute; dummies carry
none). With neighbours j (|x_j - x_s| < r_s) and the MPS weight w_j = r_s/|x_j - x_s| - 1,
the reading is the value at x_s of the weighted least-squares linear fit

    P(x) ≈ a + b · (x - x_s),   minimising Σ_j w_j (P_j - a - b · (x_j - x_s))²,

i.e. ``a`` (``order=1``, default). It is exact for a linear pressure field (hydrostatics)
whatever the arrangement of the neighbours, including a one-sided support at a wall or near
the surface. When the fit is ill-posed (fewer than d + 1 neighbours, or neighbours on one
line or plane: condition number of the scaled moment matrix above 1e8) the reading falls
back to the weighted mean Σ w_j P_j / Σ w_j (``order=0``, which can also be asked for): a
weighted mean reads a linear field at the neighbours' weighted centroid rather than at x_s.
A particle exactly at x_s gives its own pressure. No neighbour (a dry sensor): NaN.

**Water-level gauge** at horizontal position x_h, radius r_h (default l0): the heights z_j
of the fluid particles whose horizontal distance to x_h is below r_h, sorted upwards, are
scanned from the lowest for the first gap wider than ``max_gap`` (default re: a particle
farther than re above the one below it does not interact with it). The level is the height
of the last particle below that gap plus l0/2 (particle centres sit l0/2 below the surface
that their lattice represents). This is the top of the continuous water column: droplets
and detached jets above it are ignored, and an air pocket taller than ``max_gap`` ends the
column at its lower edge. No particle in the column (a dry gauge): NaN. The number-density
free-surface flag is not used: it marks surface particles but not the height between them.

Sampling builds a KD-tree (scipy ``cKDTree``) over the particles within the probes' bounding
box; probes are not a hot path. Output: :meth:`ProbeSet.to_netcdf` (CF-1.8, written
atomically) and :meth:`ProbeSet.to_csv`; :meth:`ProbeSet.state_dict` goes into checkpoints.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mps_core.particles import FLUID, KIND_NAMES, RIGID, WALL, Particles
from tsunami_io.atomic import atomic_output

__all__ = ["ProbeSet", "PressureSensor", "WaterLevelGauge", "sensor_pressure",
           "column_level"]

_COND_MAX = 1.0e8


@dataclass(frozen=True)
class PressureSensor:
    name: str
    position: tuple[float, ...]  # d coordinates, vertical last
    radius: float
    kinds: tuple[int, ...]
    order: int


@dataclass(frozen=True)
class WaterLevelGauge:
    name: str
    position: tuple[float, ...]  # d - 1 horizontal coordinates
    radius: float
    kinds: tuple[int, ...]
    max_gap: float


def sensor_pressure(x: np.ndarray, p: np.ndarray, point: np.ndarray, radius: float,
                    order: int = 1) -> float:
    """Pressure at ``point`` from neighbours ``x[m, d]`` with pressures ``p[m]`` (all within
    ``radius``), as documented in the module docstring."""
    if x.shape[0] == 0:
        return float("nan")
    dx = x - point
    r = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    at = r <= 1e-12 * radius
    if at.any():
        return float(p[at].mean())
    w = np.where(r < radius, radius / r - 1.0, 0.0)
    wsum = w.sum()
    if not wsum > 0.0:
        return float("nan")
    shepard = float(w @ p / wsum)
    d = x.shape[1]
    if order == 0 or np.count_nonzero(w) < d + 1:
        return shepard
    basis = np.empty((x.shape[0], d + 1))
    basis[:, 0] = 1.0
    basis[:, 1:] = dx / radius  # scaled so that the moment matrix is O(1)
    moment = basis.T @ (w[:, None] * basis)
    if np.linalg.cond(moment) > _COND_MAX:
        return shepard
    coef = np.linalg.solve(moment, basis.T @ (w * p))
    return float(coef[0])


def column_level(z: np.ndarray, max_gap: float, l0: float) -> float:
    """Top of the continuous column of heights ``z`` (from the lowest) plus l0/2; NaN if
    empty."""
    if z.size == 0:
        return float("nan")
    z = np.sort(z)
    gaps = np.flatnonzero(np.diff(z) > max_gap)
    top = z[gaps[0]] if gaps.size else z[-1]
    return float(top + 0.5 * l0)


class ProbeSet:
    """Pressure sensors and water-level gauges, sampled in time.

    ``l0`` is the initial particle spacing and ``re`` the effective radius (the default
    sensor radius and gauge gap). Names are unique across sensors and gauges.
    """

    def __init__(self, l0: float, re: float):
        if not (l0 > 0.0 and re > 0.0):
            raise ValueError(f"l0 and re must be positive, got l0={l0}, re={re}")
        self.l0 = float(l0)
        self.re = float(re)
        self.sensors: list[PressureSensor] = []
        self.gauges: list[WaterLevelGauge] = []
        self._times: list[float] = []
        self._pressure: list[np.ndarray] = []
        self._level: list[np.ndarray] = []

    # -- definition ------------------------------------------------------------------------
    def _check_name(self, name: str) -> str:
        if not isinstance(name, str) or not name or any(c in name for c in ",\"\n\r"):
            raise ValueError(f"probe name must be a non-empty string without commas, quotes "
                             f"or newlines, got {name!r}")
        if name in self.names:
            raise ValueError(f"probe name {name!r} is already used")
        if self._times:
            raise RuntimeError("probes cannot be added after sampling has started")
        return name

    @staticmethod
    def _kinds(kinds: Iterable[int]) -> tuple[int, ...]:
        out = tuple(sorted({int(k) for k in kinds}))
        bad = [k for k in out if k not in KIND_NAMES]
        if bad or not out:
            raise ValueError(f"probe kinds must be a non-empty subset of {KIND_NAMES}, got "
                             f"{kinds}")
        return out

    def add_pressure(self, name: str, position: Sequence[float], radius: float | None = None,
                     kinds: Iterable[int] = (FLUID, WALL, RIGID), order: int = 1) -> None:
        """A pressure sensor at ``position`` (d coordinates, vertical last)."""
        pos = tuple(float(c) for c in position)
        if len(pos) not in (2, 3):
            raise ValueError(f"sensor {name!r}: position needs 2 or 3 coordinates, got {pos}")
        radius = self.re if radius is None else float(radius)
        if not radius > 0.0 or order not in (0, 1):
            raise ValueError(f"sensor {name!r}: radius must be positive and order 0 or 1")
        self.sensors.append(PressureSensor(self._check_name(name), pos, radius,
                                           self._kinds(kinds), int(order)))

    def add_water_level(self, name: str, position: Sequence[float] | float,
                        radius: float | None = None, kinds: Iterable[int] = (FLUID,),
                        max_gap: float | None = None) -> None:
        """A water-level gauge at horizontal ``position`` (x in 2D, (x, y) in 3D)."""
        pos = tuple(float(c) for c in np.atleast_1d(position))
        if len(pos) not in (1, 2):
            raise ValueError(f"gauge {name!r}: position needs 1 (2D) or 2 (3D) horizontal "
                             f"coordinates, got {pos}")
        radius = self.l0 if radius is None else float(radius)
        max_gap = self.re if max_gap is None else float(max_gap)
        if not (radius > 0.0 and max_gap > 0.0):
            raise ValueError(f"gauge {name!r}: radius and max_gap must be positive")
        self.gauges.append(WaterLevelGauge(self._check_name(name), pos, radius,
                                           self._kinds(kinds), max_gap))

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sensors] + [g.name for g in self.gauges]

    # -- sampling --------------------------------------------------------------------------
    def _candidates(self, particles: Particles, kinds: tuple[int, ...], lo: np.ndarray,
                    hi: np.ndarray, axes: slice) -> np.ndarray:
        """Indices of the particles of ``kinds`` inside the box [lo, hi] on ``axes``."""
        x = particles.x[:, axes]
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        inside &= np.isin(particles.kind, np.asarray(kinds, dtype=particles.kind.dtype))
        return np.flatnonzero(inside)

    def _sample_pressure(self, particles: Particles) -> np.ndarray:
        out = np.full(len(self.sensors), np.nan)
        d = particles.dim
        for kinds in sorted({s.kinds for s in self.sensors}):
            group = [(k, s) for k, s in enumerate(self.sensors) if s.kinds == kinds]
            pts = np.array([s.position for _, s in group])
            rad = np.array([s.radius for _, s in group])
            if pts.shape[1] != d:
                raise ValueError(f"pressure sensors have {pts.shape[1]} coordinates, the "
                                 f"particles {d}")
            idx = self._candidates(particles, kinds, (pts - rad[:, None]).min(0),
                                   (pts + rad[:, None]).max(0), slice(None))
            if idx.size == 0:
                continue
            tree = cKDTree(particles.x[idx])
            hits = tree.query_ball_point(pts, rad)
            for i, ((k, s), near) in enumerate(zip(group, hits, strict=True)):
                j = idx[np.asarray(near, dtype=np.int64)]
                out[k] = sensor_pressure(particles.x[j], particles.p[j], pts[i], s.radius,
                                         s.order)
        return out

    def _sample_level(self, particles: Particles) -> np.ndarray:
        out = np.full(len(self.gauges), np.nan)
        d = particles.dim
        h = slice(0, d - 1)
        for kinds in sorted({g.kinds for g in self.gauges}):
            group = [(k, g) for k, g in enumerate(self.gauges) if g.kinds == kinds]
            pts = np.array([g.position for _, g in group])
            rad = np.array([g.radius for _, g in group])
            if pts.shape[1] != d - 1:
                raise ValueError(f"water-level gauges have {pts.shape[1]} horizontal "
                                 f"coordinates, the particles are {d}-D")
            idx = self._candidates(particles, kinds, (pts - rad[:, None]).min(0),
                                   (pts + rad[:, None]).max(0), h)
            if idx.size == 0:
                continue
            tree = cKDTree(particles.x[idx, h])
            hits = tree.query_ball_point(pts, rad)
            for (k, g), near in zip(group, hits, strict=True):
                j = idx[np.asarray(near, dtype=np.int64)]
                out[k] = column_level(particles.x[j, d - 1], g.max_gap, self.l0)
        return out

    def sample(self, particles: Particles, time: float) -> dict[str, float]:
        """Sample every probe at ``time``; returns {name: value}. Times must not decrease;
        a sample at the time of the last one replaces it (a restarted run repeating its
        first output)."""
        time = float(time)
        if self._times and time < self._times[-1]:
            raise ValueError(f"probe sample at t = {time} is before the last one "
                             f"(t = {self._times[-1]})")
        pressure = self._sample_pressure(particles) if self.sensors else np.empty(0)
        level = self._sample_level(particles) if self.gauges else np.empty(0)
        if self._times and time == self._times[-1]:
            self._times.pop()
            self._pressure.pop()
            self._level.pop()
        self._times.append(time)
        self._pressure.append(pressure)
        self._level.append(level)
        return dict(zip(self.names, [*pressure.tolist(), *level.tolist()], strict=True))

    # -- results ---------------------------------------------------------------------------
    @property
    def times(self) -> np.ndarray:
        return np.asarray(self._times, dtype=np.float64)

    @property
    def pressure(self) -> np.ndarray:
        """(time, sensor) pressures (Pa)."""
        return np.array(self._pressure, dtype=np.float64).reshape(len(self._times),
                                                                  len(self.sensors))

    @property
    def water_level(self) -> np.ndarray:
        """(time, gauge) water levels (m, vertical coordinate of the MPS frame)."""
        return np.array(self._level, dtype=np.float64).reshape(len(self._times),
                                                               len(self.gauges))

    def state_dict(self) -> dict:
        """The sampled series, for a checkpoint (the probe definitions come from the config)."""
        return {"time": self.times, "pressure": self.pressure, "water_level": self.water_level}

    def load_state_dict(self, state: dict) -> None:
        """Restore the series of :meth:`state_dict` (same probes, same order)."""
        t = np.asarray(state["time"], dtype=np.float64)
        p = np.asarray(state["pressure"], dtype=np.float64)
        h = np.asarray(state["water_level"], dtype=np.float64)
        if p.shape != (t.size, len(self.sensors)) or h.shape != (t.size, len(self.gauges)):
            raise ValueError(f"probe state has pressure {p.shape} and water_level {h.shape} "
                             f"for {t.size} times; this ProbeSet has {len(self.sensors)} "
                             f"sensors and {len(self.gauges)} gauges")
        self._times = t.tolist()
        self._pressure = list(p)
        self._level = list(h)

    def to_dataset(self, attrs: dict | None = None):
        """The series as a CF-1.8 ``xarray.Dataset`` (dimensions time, sensor, gauge)."""
        import xarray as xr

        names_v = ("x", "y", "z")
        coords = {"time": ("time", self.times, {"units": "s", "standard_name": "time",
                                                "long_name": "simulation time", "axis": "T"})}
        data = {}
        if self.sensors:
            d = len(self.sensors[0].position)
            axes = names_v if d == 3 else ("x", "z")
            coords["sensor"] = ("sensor", np.array([s.name for s in self.sensors],
                                                   dtype=object),
                                {"long_name": "pressure sensor name",
                                 "cf_role": "timeseries_id"})
            for a, axis in enumerate(axes):
                coords[f"sensor_{axis}"] = ("sensor", np.array([s.position[a] for s in
                                                                 self.sensors]),
                                            {"units": "m", "long_name": f"sensor {axis}"})
            data["pressure"] = (("time", "sensor"), self.pressure, {
                "units": "Pa", "standard_name": "sea_water_pressure_due_to_sea_water",
                "long_name": "pressure at the sensor (MPS pressure, 0 at the free surface)",
                "coordinates": " ".join(f"sensor_{a}" for a in axes),
                "comment": "weighted least-squares linear fit of the particle pressures "
                           "within the sensor radius (MPS weight), read at the sensor; NaN "
                           "where no particle is within the radius"})
            coords["sensor_radius"] = ("sensor", np.array([s.radius for s in self.sensors]),
                                       {"units": "m", "long_name": "sensor radius"})
        if self.gauges:
            h = len(self.gauges[0].position)
            axes = ("x", "y")[:h]
            coords["gauge"] = ("gauge", np.array([g.name for g in self.gauges], dtype=object),
                               {"long_name": "gauge name", "cf_role": "timeseries_id"})
            for a, axis in enumerate(axes):
                coords[axis] = ("gauge", np.array([g.position[a] for g in self.gauges]),
                                {"units": "m", "long_name": f"gauge {axis}"})
            data["eta"] = (("time", "gauge"), self.water_level, {
                "units": "m", "standard_name": "water_surface_height_above_reference_datum",
                "long_name": "water level: top of the continuous fluid column + l0/2",
                "coordinates": " ".join(axes),
                "comment": "vertical coordinate of the MPS frame (the datum when the "
                           "geometry puts the still-water datum at z = 0); NaN where dry"})
            coords["gauge_radius"] = ("gauge", np.array([g.radius for g in self.gauges]),
                                      {"units": "m", "long_name": "gauge column radius"})
        gattrs = {"Conventions": "CF-1.8", "featureType": "timeSeries",
                  "title": "mps_core probes", "institution": "tsunami-pipeline",
                  "source": "mps_core particle probes",
                  "history": f"{datetime.now(UTC).isoformat(timespec='seconds')} mps_core",
                  "l0_m": self.l0, "re_m": self.re}
        gattrs.update(attrs or {})
        return xr.Dataset(data, coords=coords, attrs=gattrs)

    def to_netcdf(self, path: str | os.PathLike[str], attrs: dict | None = None) -> Path:
        """Write :meth:`to_dataset` to ``path`` (NETCDF4, atomically)."""
        ds = self.to_dataset(attrs)
        enc = {name: {"_FillValue": np.nan, "zlib": True, "complevel": 4}
               for name in ds.data_vars}
        enc.update({name: {"_FillValue": None} for name in ds.coords
                    if ds[name].dtype.kind == "f"})
        target = Path(path)
        with atomic_output(target) as tmp:
            ds.to_netcdf(tmp, format="NETCDF4", engine="netcdf4", encoding=enc)
        return target

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """One row per sample: ``time_s``, ``<sensor>.pressure_Pa``..., ``<gauge>.eta_m``...
        (``nan`` where a probe was dry), written atomically."""
        header = (["time_s"] + [f"{s.name}.pressure_Pa" for s in self.sensors]
                  + [f"{g.name}.eta_m" for g in self.gauges])
        rows = np.column_stack([self.times, self.pressure, self.water_level])
        target = Path(path)
        with atomic_output(target) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for row in rows:
                w.writerow([repr(float(v)) for v in row])
        return target
