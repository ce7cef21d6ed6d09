"""Stage-2 products in the stage-1 vocabulary: maxima and arrival on a raster of the stage-1
frame, accumulated from the fluid particles (``products.nc``, the layout of stage 1's
``products_<grid>.nc``, ``docs/outputs.md``).

The run-up domain lives in the local frame of its seaward edge (:class:`EdgeFrame`),

    (x, y) = o + s t + X n,

with particle coordinates (X, s, z) in 3D and (X, z) in 2D, the vertical slice at
s = s_slice. Its *footprint* in the stage-1 frame is the rectangle 0 <= X <= length,
s0 <= s <= s1 (3D), or the segment 0 <= X <= length at s = s_slice (2D).

A *column* is the set of fluid particles whose stage-1 position (x, y) falls in one raster
cell (x, y axis-aligned, size ``cell``). Per column, at each :meth:`ProductRaster.update`:

    eta    = max_p z_p + l0/2                      (top of the fluid column: a particle
                                                    centre sits l0/2 below the surface)
    depth  = max(eta - b, 0),  b = bed(x_c, y_c)   (bed at the cell centre, evaluated once)
    (u, v) = unrotate(mean_p u_s, mean_p u_n)      (stage-1 frame; u_s = 0 in 2D)
    speed  = |(u, v)|

and over the run

    eta_max        = max_t eta,   flow_depth_max = max_t depth,   speed_max = max_t speed,
    arrival_time   = first t with |eta - eta_start| > arrival_threshold,

with ``eta_start`` the surface at the first update on cells wet then (or ``level0`` when
given) and the bed on cells dry then, so that on those the arrival is the first t with a
flow depth above the threshold. As in stage 1, only wet cells (at least one fluid particle)
are looked at at each update; a cell never wet keeps NaN in the maxima and the arrival.
``bed`` (and ``bathymetry`` = -bed, stage 1's name) is finite on every footprint cell.

Hot path: one serial numba pass over the particles (:func:`_bin_cells`) into persistent
work arrays, then numpy over the touched cells only. For MPI runs, :meth:`column_stats` gives
the compact per-rank sums, :meth:`ColumnStats.merge` combines the ranks' and
:meth:`accumulate` applies them.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numba import njit

from mps_core.boundaries.frame import EdgeFrame
from mps_core.jit import SERIAL, SERIAL_INLINE
from mps_core.particles import FLUID, Particles
from tsunami_io.cf import global_attributes, write_dataset

__all__ = ["PRODUCER", "SOURCE", "ColumnStats", "Footprint", "ProductRaster", "evaluate_bed"]

#: ``producer`` of every stage-2 file (history lines, the handoff's global attribute)
PRODUCER = "mps_core runup"
#: ``source`` global attribute of the stage-2 gridded and gauge files
SOURCE = "mps_core moving particle semi-implicit (MPS) run-up"

#: stage 1's surface attributes (swe_stage.io.ETA_ATTRS), copied: the stages never import
#: each other
ETA_ATTRS = {"units": "m", "standard_name": "water_surface_height_above_reference_datum",
             "long_name": "water surface elevation above the datum"}
#: the bed attributes of the handoff file (tsunami_io.handoff)
BED_ATTRS = {"units": "m", "long_name": "bed elevation above the vertical datum (positive up)",
             "comment": "no CF standard name describes a positive-up bed elevation across sea "
             "floor and dry land relative to a datum; see docs/handoff.md"}

BedFunction = Callable[[np.ndarray, np.ndarray], Any]


def evaluate_bed(bed: BedFunction, x: np.ndarray, y: np.ndarray, what: str) -> np.ndarray:
    """``bed(x, y)`` (elevation above the datum, m, positive up) as a float array shaped like
    ``x``; a non-finite value is refused (ValueError naming ``what`` and the point)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    b = np.broadcast_to(np.asarray(bed(x, y), dtype=np.float64), x.shape).copy()
    bad = ~np.isfinite(b)
    if bad.any():
        k = int(np.argmax(bad.reshape(-1)))
        raise ValueError(f"bed is not finite at {what} ({x.reshape(-1)[k]:g}, "
                         f"{y.reshape(-1)[k]:g}): {b.reshape(-1)[k]!r}")
    return b


@dataclass(frozen=True)
class Footprint:
    """The run-up domain in the stage-1 frame: 0 <= X <= ``length`` and ``s_range`` (3D) or
    the slice s = ``s_slice`` (2D) of ``frame``."""

    frame: EdgeFrame
    length: float
    dim: int
    s_range: tuple[float, float] | None = None
    s_slice: float = 0.0

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {self.dim!r}")
        if not (math.isfinite(self.length) and self.length > 0.0):
            raise ValueError(f"domain length must be positive, got {self.length!r}")
        if self.dim == 3:
            if self.s_range is None:
                raise ValueError("a 3D domain needs s_range (its extent along the edge)")
            s0, s1 = (float(v) for v in self.s_range)
            if not (math.isfinite(s0) and math.isfinite(s1) and s1 > s0):
                raise ValueError(f"s_range {self.s_range} is not an increasing pair")
            object.__setattr__(self, "s_range", (s0, s1))
        elif not math.isfinite(self.s_slice):
            raise ValueError(f"s_slice must be finite, got {self.s_slice!r}")

    @property
    def s_bounds(self) -> tuple[float, float]:
        """(s0, s1): the domain along the edge; (s_slice, s_slice) in 2D."""
        if self.dim == 3:
            assert self.s_range is not None
            return self.s_range
        return float(self.s_slice), float(self.s_slice)

    def corners(self) -> np.ndarray:
        """Stage-1 (x, y) of the rectangle's corners (3D, 4) or the slice's ends (2D, 2)."""
        s0, s1 = self.s_bounds
        if self.dim == 3:
            s = np.array([s0, s1, s1, s0])
            X = np.array([0.0, 0.0, self.length, self.length])
        else:
            s = np.array([s0, s0])
            X = np.array([0.0, self.length])
        return np.column_stack(self.frame.to_world(s, X))

    def describe(self) -> str:
        """The domain in words, for messages."""
        s0, s1 = self.s_bounds
        along = f"{s0:g} <= s <= {s1:g}" if self.dim == 3 else f"the slice s = {s0:g}"
        return f"0 <= X <= {self.length:g}, {along}"

    def cells_overlapping(self, x0: float, y0: float, cell: float, nx: int, ny: int
                          ) -> np.ndarray:
        """(ny, nx) mask of the raster cells that the footprint overlaps (separating axes:
        the raster's x and y, the frame's t and n). 3D: an overlap of positive area; 2D:
        every cell the slice segment touches."""
        xe = x0 + np.arange(nx + 1) * cell
        ye = y0 + np.arange(ny + 1) * cell
        shape = (ny, nx)
        xa = np.broadcast_to(xe[None, :-1], shape)
        xb = np.broadcast_to(xe[None, 1:], shape)
        ya = np.broadcast_to(ye[:-1, None], shape)
        yb = np.broadcast_to(ye[1:, None], shape)
        corners = self.corners()
        tol = 1e-9 * cell
        strict = self.dim == 3

        def overlap(lo_a, hi_a, lo_b, hi_b):
            lo, hi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
            return lo < hi - tol if strict else lo <= hi + tol

        ok = overlap(xa, xb, corners[:, 0].min(), corners[:, 0].max())
        ok &= overlap(ya, yb, corners[:, 1].min(), corners[:, 1].max())
        cx = np.stack([xa, xb, xb, xa])
        cy = np.stack([ya, ya, yb, yb])
        s, X = self.frame.to_local(cx, cy)
        s0, s1 = self.s_bounds
        ok &= overlap(s.min(axis=0), s.max(axis=0), s0, s1)
        ok &= overlap(X.min(axis=0), X.max(axis=0), 0.0, self.length)
        return ok

    def check_point(self, name: str, x: float, y: float, radius: float, what: str) -> None:
        """Refuse (ValueError naming ``what`` ``name``) a point outside the footprint: 3D,
        outside the rectangle; 2D, off the slice segment by ``radius`` or more."""
        s, X = (float(a) for a in self.frame.to_local(x, y))
        s0, s1 = self.s_bounds
        eps = 1e-9 * max(1.0, self.length)
        inside = -eps <= X <= self.length + eps
        if self.dim == 3:
            inside &= s0 - eps <= s <= s1 + eps
        else:
            inside &= abs(s - s0) < radius
        if not inside:
            raise ValueError(f"{what} {name!r} at ({x:g}, {y:g}) lies outside the stage-2 "
                             f"domain (X = {X:g}, s = {s:g}; the domain is {self.describe()})")


@dataclass
class ColumnStats:
    """Sums over the fluid particles of some columns: ``index`` (flat cell or point index,
    int64, unique), ``top`` (highest z), ``sum_s``, ``sum_n`` (Σ u_s, Σ u_n of the local
    frame) and ``count``. A column with ``count == 0`` has ``top = -inf``."""

    index: np.ndarray
    top: np.ndarray
    sum_s: np.ndarray
    sum_n: np.ndarray
    count: np.ndarray

    @staticmethod
    def merge(parts: Sequence[ColumnStats]) -> ColumnStats:
        """The stats of the union of disjoint particle sets (MPI ranks): max of ``top``,
        sums of the rest, per index."""
        index = np.concatenate([p.index for p in parts]).astype(np.int64)
        uniq, inv = np.unique(index, return_inverse=True)
        top = np.full(uniq.size, -np.inf)
        np.maximum.at(top, inv, np.concatenate([p.top for p in parts]))

        def total(name: str, dtype) -> np.ndarray:
            return np.bincount(inv, weights=np.concatenate([getattr(p, name) for p in parts]),
                               minlength=uniq.size).astype(dtype)

        return ColumnStats(uniq, top, total("sum_s", np.float64), total("sum_n", np.float64),
                           total("count", np.int64))

    def surface(self, l0: float, frame: EdgeFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta, u, v) of each column: top + l0/2 and the stage-1 mean velocity; NaN where
        the column is empty."""
        wet = self.count > 0
        n = np.where(wet, self.count, 1)
        eta = np.where(wet, self.top + 0.5 * l0, np.nan)
        us = np.where(wet, self.sum_s / n, np.nan)
        un = np.where(wet, self.sum_n / n, np.nan)
        u, v = frame.unrotate(us, un)
        return eta, u, v


def _frame_args(frame: EdgeFrame) -> tuple[float, float, float, float, float, float]:
    (ox, oy), (tx, ty), (nx, ny) = frame.origin, frame.tangent, frame.normal
    return float(ox), float(oy), float(tx), float(ty), float(nx), float(ny)


@njit(**SERIAL_INLINE)
def column_coords(x, v, p, three_d, s_slice):
    """(X, s, u_s, z) of particle p in the edge frame: a 2D run's slice lies at
    ``s_slice``, with no velocity along the edge."""
    if three_d:
        return x[p, 0], x[p, 1], v[p, 1], x[p, 2]
    return x[p, 0], s_slice, 0.0, x[p, 1]


@njit(**SERIAL)
def _bin_cells(x, v, kind, fluid, three_d, s_slice, ox, oy, tx, ty, nxv, nyv, x0, y0,
               inv_cell, ncx, ncy, active, top, sum_s, sum_n, count, touched):
    """Add each fluid particle to the raster cell of its stage-1 position: highest z, Σ u_s,
    Σ u_n and count per cell (work arrays, zero / any where untouched); the cells touched
    for the first time are appended to ``touched``. Returns their number."""
    m = 0
    for p in range(x.shape[0]):
        if kind[p] != fluid:
            continue
        X, s, us, z = column_coords(x, v, p, three_d, s_slice)
        fi = (ox + s * tx + X * nxv - x0) * inv_cell
        fj = (oy + s * ty + X * nyv - y0) * inv_cell
        if not (fi >= 0.0 and fi < ncx and fj >= 0.0 and fj < ncy):
            continue
        c = int(fj) * ncx + int(fi)
        if not active[c]:
            continue
        if count[c] == 0:
            touched[m] = c
            m += 1
            top[c] = z
        elif z > top[c]:
            top[c] = z
        sum_s[c] += us
        sum_n[c] += v[p, 0]
        count[c] += 1
    return m


class ProductRaster:
    """Maxima and arrival of the fluid particles on a raster of the stage-1 frame (module
    docstring for the definitions).

    The raster is ``nx`` x ``ny`` cells of size ``cell`` (default 2 l0) with its lower-left
    corner at (``x0``, ``y0``); by default it is the bounding box of the footprint with the
    corner snapped down to multiples of ``cell``. Cells outside the footprint stay NaN,
    ``bed`` included. ``bed(x, y)`` is the bed elevation (m above the datum, positive up),
    evaluated once at the footprint's cell centres.
    """

    def __init__(self, frame: EdgeFrame, *, l0: float, dim: int, length: float,
                 bed: BedFunction, s_range: tuple[float, float] | None = None,
                 s_slice: float = 0.0, cell: float | None = None, x0: float | None = None,
                 y0: float | None = None, nx: int | None = None, ny: int | None = None,
                 arrival_threshold: float = 0.01, level0: float | None = None,
                 name: str = "stage2") -> None:
        if not (math.isfinite(l0) and l0 > 0.0):
            raise ValueError(f"l0 must be positive, got {l0!r}")
        self.footprint = Footprint(frame, float(length), int(dim), s_range, float(s_slice))
        self.frame = frame
        self.l0 = float(l0)
        self.cell = 2.0 * self.l0 if cell is None else float(cell)
        if not (math.isfinite(self.cell) and self.cell > 0.0):
            raise ValueError(f"cell must be positive, got {cell!r}")
        if not (math.isfinite(arrival_threshold) and arrival_threshold > 0.0):
            raise ValueError(f"arrival_threshold must be positive, got {arrival_threshold!r}")
        self.arrival_threshold = float(arrival_threshold)
        self.level0 = None if level0 is None else float(level0)
        self.name = str(name)
        given = [v is not None for v in (x0, y0, nx, ny)]
        if any(given) and not all(given):
            raise ValueError("give all of x0, y0, nx, ny for an explicit raster, or none")
        if all(given):
            self.x0, self.y0, self.nx, self.ny = float(x0), float(y0), int(nx), int(ny)
            if self.nx < 1 or self.ny < 1:
                raise ValueError(f"raster needs nx, ny >= 1, got {nx}, {ny}")
        else:
            c = self.footprint.corners()
            lo, hi = c.min(axis=0), c.max(axis=0)
            i0 = np.floor(lo / self.cell + 1e-9)
            self.x0, self.y0 = float(i0[0] * self.cell), float(i0[1] * self.cell)
            n = np.maximum(np.ceil((hi - i0 * self.cell) / self.cell - 1e-9), 1).astype(int)
            self.nx, self.ny = int(n[0]), int(n[1])
        self.active = self.footprint.cells_overlapping(self.x0, self.y0, self.cell,
                                                       self.nx, self.ny)
        if not self.active.any():
            raise ValueError(f"the raster (x0 = {self.x0:g}, y0 = {self.y0:g}, "
                             f"{self.nx} x {self.ny} cells of {self.cell:g} m) does not "
                             f"overlap the domain ({self.footprint.describe()})")
        shape = (self.ny, self.nx)
        X, Y = np.meshgrid(self.x_centres, self.y_centres)
        self.bed = np.full(shape, np.nan)
        self.bed[self.active] = evaluate_bed(bed, X[self.active], Y[self.active],
                                             "raster cell centre")
        self.eta_max = np.full(shape, np.nan)
        self.flow_depth_max = np.full(shape, np.nan)
        self.speed_max = np.full(shape, np.nan)
        self.arrival_time = np.full(shape, np.nan)
        self.eta_start = np.full(shape, np.nan)
        self.updates = 0
        self.t_first = math.nan
        self.t_last = math.nan
        ncell = self.nx * self.ny
        self._active_flat = np.ascontiguousarray(self.active.reshape(-1))
        self._top = np.full(ncell, -np.inf)
        self._sum_s = np.zeros(ncell)
        self._sum_n = np.zeros(ncell)
        self._count = np.zeros(ncell, dtype=np.int64)

    @property
    def x_centres(self) -> np.ndarray:
        return self.x0 + (np.arange(self.nx) + 0.5) * self.cell

    @property
    def y_centres(self) -> np.ndarray:
        return self.y0 + (np.arange(self.ny) + 0.5) * self.cell

    # -- accumulation ------------------------------------------------------------------------
    def column_stats(self, particles: Particles) -> ColumnStats:
        """The sums of the fluid particles per raster cell, over the cells that hold any."""
        if particles.dim != self.footprint.dim:
            raise ValueError(f"particles are {particles.dim}D, the raster's domain is "
                             f"{self.footprint.dim}D")
        n = particles.size
        touched = np.empty(min(n, self.nx * self.ny), dtype=np.int64)
        m = _bin_cells(particles.x, particles.v, particles.kind, FLUID,
                       self.footprint.dim == 3, self.footprint.s_slice,
                       *_frame_args(self.frame), self.x0, self.y0, 1.0 / self.cell,
                       self.nx, self.ny, self._active_flat, self._top, self._sum_s,
                       self._sum_n, self._count, touched)
        idx = touched[:m].copy()
        stats = ColumnStats(idx, self._top[idx], self._sum_s[idx], self._sum_n[idx],
                            self._count[idx])
        self._top[idx] = -np.inf
        self._sum_s[idx] = 0.0
        self._sum_n[idx] = 0.0
        self._count[idx] = 0
        return stats

    def accumulate(self, stats: ColumnStats, t: float) -> None:
        """Take the columns of ``stats`` (unique cells; all the fluid of the run) at time
        ``t`` into the maxima and the arrival."""
        t = float(t)
        c = stats.index
        eta, u, v = stats.surface(self.l0, self.frame)
        wet = np.isfinite(eta)
        c, eta, u, v = c[wet], eta[wet], u[wet], v[wet]
        bed = self.bed.reshape(-1)[c]
        depth = np.maximum(eta - bed, 0.0)
        speed = np.hypot(u, v)
        if self.updates == 0:
            start = self.eta_start.reshape(-1)
            start[self._active_flat] = self.bed.reshape(-1)[self._active_flat]
            start[c] = eta if self.level0 is None else self.level0
            self.t_first = t
        for arr, val in ((self.eta_max, eta), (self.flow_depth_max, depth),
                         (self.speed_max, speed)):
            flat = arr.reshape(-1)
            flat[c] = np.fmax(flat[c], val)
        arrival = self.arrival_time.reshape(-1)
        hit = np.isnan(arrival[c]) & (np.abs(eta - self.eta_start.reshape(-1)[c])
                                      > self.arrival_threshold)
        arrival[c[hit]] = t
        self.updates += 1
        self.t_last = t

    def update(self, particles: Particles, t: float) -> None:
        """Take the fluid particles at time ``t`` into the products (one rank's run)."""
        self.accumulate(self.column_stats(particles), t)

    # -- restart -------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The accumulated state (arrays and counters) for a checkpoint."""
        return {"eta_max": self.eta_max.copy(), "flow_depth_max": self.flow_depth_max.copy(),
                "speed_max": self.speed_max.copy(), "arrival_time": self.arrival_time.copy(),
                "eta_start": self.eta_start.copy(), "updates": self.updates,
                "t_first": self.t_first, "t_last": self.t_last}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the raster must be built the same way)."""
        for key in ("eta_max", "flow_depth_max", "speed_max", "arrival_time", "eta_start"):
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape != (self.ny, self.nx):
                raise ValueError(f"product state {key!r} has shape {arr.shape}, the raster "
                                 f"{(self.ny, self.nx)}")
            getattr(self, key)[...] = arr
        self.updates = int(state["updates"])
        self.t_first = float(state["t_first"])
        self.t_last = float(state["t_last"])

    # -- output --------------------------------------------------------------------------------
    def dataset(self, crs: str) -> xr.Dataset:
        """The products as a CF-1.8 dataset in stage 1's ``products_<grid>.nc`` layout, plus
        ``bed``; ``crs`` labels the stage-1 frame."""
        dims = ("y", "x")
        never = "NaN where never wet (no fluid particle in the cell at any update)"
        data = {
            "eta_max": (dims, self.eta_max, {
                **ETA_ATTRS, "long_name": "maximum water surface elevation above the datum",
                "cell_methods": "time: maximum", "comment": never}),
            "flow_depth_max": (dims, self.flow_depth_max, {
                "units": "m", "standard_name": "sea_floor_depth_below_sea_surface",
                "long_name": "maximum total water depth (flow depth on land)",
                "cell_methods": "time: maximum", "comment": never}),
            "speed_max": (dims, self.speed_max, {
                "units": "m s-1", "standard_name": "sea_water_speed",
                "long_name": "maximum depth-averaged current speed",
                "cell_methods": "time: maximum", "comment": never}),
            "arrival_time": (dims, self.arrival_time, {
                "units": "s", "long_name": "first time |eta - eta_start| exceeds the arrival "
                "threshold", "comment": "NaN where the wave never arrived; eta_start is the "
                "bed on cells dry at the first update (the arrival is then the first time "
                "the flow depth exceeds the threshold)"}),
            "bathymetry": (dims, -self.bed, {
                "units": "m",
                "long_name": "still-water depth below the datum before the event (positive "
                "down, negative on land)",
                "positive": "down"}),
            "bed": (dims, self.bed, BED_ATTRS),
        }
        coords = {
            "x": ("x", self.x_centres, {"units": "m", "standard_name": "projection_x_coordinate",
                                        "long_name": "x (easting) of cell centre", "axis": "X"}),
            "y": ("y", self.y_centres, {"units": "m", "standard_name": "projection_y_coordinate",
                                        "long_name": "y (northing) of cell centre", "axis": "Y"}),
        }
        fp = self.footprint
        extra = {"grid_name": self.name, "dx": self.cell, "dy": self.cell, "dx_units": "m",
                 "dry_tolerance_m": 0.0, "l0_m": self.l0, "dim": fp.dim,
                 "arrival_threshold_m": self.arrival_threshold,
                 "edge_frame": json.dumps({"origin": list(self.frame.origin),
                                           "tangent": list(self.frame.tangent),
                                           "normal": list(self.frame.normal)}),
                 "domain": fp.describe(), "updates": self.updates,
                 "time_first_update_s": self.t_first, "time_last_update_s": self.t_last}
        attrs = global_attributes(f"mps_core run-up products, raster {self.name}", crs,
                                  SOURCE, PRODUCER, extra)
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def write(self, path: str | os.PathLike[str], crs: str) -> Path:
        """Write :meth:`dataset` to ``path`` (NETCDF4, atomically)."""
        return write_dataset(self.dataset(crs), path)
