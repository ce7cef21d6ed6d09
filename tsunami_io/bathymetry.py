"""Bathymetry and topography sources shared by the stages: analytic generators, GEBCO-style
netCDF rasters, the NTHMP BP7 (Monai) grid, and :func:`elevation_at`, the elevation of a
stage-1 ``bathymetry`` config mapping at arbitrary points.

Two sign conventions meet here. Stage 1 works with the still-water depth h (positive below
the datum, negative on land); the MPS stages with the bed elevation z_b (positive up):

    z_b = -h

The analytic generators return h (they are stage 1's); :func:`read_netcdf` and
:func:`sample_elevation` work in elevation, as the files store it; :func:`elevation_at`
returns z_b for every ``kind`` of ``swe_stage/stage1.schema.yaml``:

    kind: file        z_b = E(x, y) - datum   (E bilinear in the raster ``variable``)
    kind: nthmp_bp07  z_b = -depth(x, y)      (bilinear in the Monai grid)
    kind: <generator> z_b = -h(x, y; keys)    (the mapping's other keys as parameters)

so that stage 1 (``swe_stage.bathymetry.depth_on_grid``, h = -z_b on its cell centres) and
stage 2 (``mps_core.terrain``, at its own lattice) sample one source. A raster is never
extrapolated: points outside it are refused with :class:`BathymetryError` naming the file.

numpy, with scipy (bilinear interpolation) and xarray (netCDF) imported where used.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GENERATORS", "BathymetryError", "conical_island", "elevation_at", "flat",
           "parabolic_canal", "paraboloid", "plane_beach", "read_netcdf", "resolve_path",
           "sample_elevation", "synthetic_bay"]


class BathymetryError(ValueError):
    """A bathymetry problem; the message names the file or the config key."""


# --------------------------------------------------------------------------- generators
# Each returns the still-water depth h(x, y) (m, positive down), stage 1's variable.


def plane_beach(x: np.ndarray, y: np.ndarray, *, depth: float, cot_beta: float,
                shoreline_x: float = 0.0) -> np.ndarray:
    """Plane beach rising toward -x (BP1/BP4 canonical beach): h = min(d, (x - x_s)/cot β)."""
    return np.minimum(depth, (x - shoreline_x) / cot_beta) + 0.0 * y


def flat(x: np.ndarray, y: np.ndarray, *, depth: float) -> np.ndarray:
    """Constant depth."""
    return np.full(np.broadcast(x, y).shape, float(depth))


def paraboloid(x: np.ndarray, y: np.ndarray, *, h0: float, a: float, xc: float = 0.0,
               yc: float = 0.0) -> np.ndarray:
    """Thacker (1981) basin: h = h0 (1 - r²/a²)."""
    r2 = (x - xc) ** 2 + (y - yc) ** 2
    return h0 * (1.0 - r2 / a**2)


def parabolic_canal(x: np.ndarray, y: np.ndarray, *, h0: float, a: float,
                    xc: float = 0.0) -> np.ndarray:
    """Thacker's planar basin: h = h0 (1 - (x - xc)²/a²), uniform in y."""
    return h0 * (1.0 - (x - xc) ** 2 / a**2) + 0.0 * y


def conical_island(x: np.ndarray, y: np.ndarray, *, depth: float, xc: float, yc: float,
                   base_radius: float, top_radius: float, height: float) -> np.ndarray:
    """Truncated cone on a flat bed (Briggs et al. 1995 geometry when scaled)."""
    r = np.hypot(x - xc, y - yc)
    frac = np.clip((base_radius - r) / (base_radius - top_radius), 0.0, 1.0)
    return depth - height * frac


def synthetic_bay(x: np.ndarray, y: np.ndarray, *, coast_x: float = 100.0e3,
                  bay_y: float = 200.0e3, bay_width: float = 10.0e3,
                  bay_length: float = 6.0e3, plain_slope: float = 1.0 / 300.0,
                  shelf_width: float = 50.0e3, shelf_depth: float = 150.0,
                  slope_width: float = 50.0e3, ocean_depth: float = 4000.0) -> np.ndarray:
    """Synthetic ocean, continental slope, shelf and bay with a coastal plain (demo).

    Land lies west of the coast x_c(y) = coast_x - L cos²(π (y - y_b)/W) inside the bay
    (|y - y_b| < W/2) and coast_x elsewhere. With s = x - x_c(y): a coastal plain rises
    inland at ``plain_slope`` (h = s · slope < 0), the shelf deepens linearly to
    ``shelf_depth`` over ``shelf_width``, the slope to ``ocean_depth`` over
    ``slope_width`` (a smooth cosine ramp), then the abyssal plain.
    """
    yy = (y - bay_y) / bay_width
    indent = np.where(np.abs(yy) < 0.5, bay_length * np.cos(np.pi * yy) ** 2, 0.0)
    s = x - (coast_x - indent)
    h = np.where(s < 0.0, s * plain_slope, 0.0)
    on_shelf = (s >= 0.0) & (s < shelf_width)
    h = np.where(on_shelf, shelf_depth * s / shelf_width, h)
    ramp = np.clip((s - shelf_width) / slope_width, 0.0, 1.0)
    deep = shelf_depth + (ocean_depth - shelf_depth) * 0.5 * (1.0 - np.cos(np.pi * ramp))
    return np.where(s >= shelf_width, deep, h)


GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "flat": flat,
    "plane_beach": plane_beach,
    "paraboloid": paraboloid,
    "parabolic_canal": parabolic_canal,
    "conical_island": conical_island,
    "synthetic_bay": synthetic_bay,
}


# --------------------------------------------------------------------------- rasters


def read_netcdf(path: str | Path, variable: str = "elevation"):
    """Open a GEBCO-style file: returns (xc, yc, elevation[ny, nx]) with increasing coords.

    Coordinates are ``lon``/``lat`` (or ``longitude``/``latitude``) or ``x``/``y``;
    ``variable`` is elevation positive up (m).
    """
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise BathymetryError(f"bathymetry file '{path}' does not exist")
    try:
        ds = xr.open_dataset(path)
    except Exception as exc:  # netCDF4 raises several types for a bad file
        raise BathymetryError(f"bathymetry file '{path}' cannot be read as netCDF: {exc}") from exc
    with ds:
        if variable not in ds:
            raise BathymetryError(f"bathymetry file '{path}' has no variable '{variable}' "
                                  f"(it has: {', '.join(map(str, ds.data_vars))})")
        da = ds[variable]
        names = {"x": None, "y": None}
        for cand_x, cand_y in (("lon", "lat"), ("longitude", "latitude"), ("x", "y")):
            if cand_x in da.dims and cand_y in da.dims:
                names = {"x": cand_x, "y": cand_y}
                break
        if names["x"] is None:
            raise BathymetryError(f"bathymetry file '{path}': variable '{variable}' must have "
                                  f"dimensions lat/lon or y/x, it has {da.dims}")
        da = da.transpose(names["y"], names["x"]).sortby(names["x"]).sortby(names["y"])
        z = np.asarray(da.values, dtype=float)
        xc = np.asarray(da[names["x"]].values, dtype=float)
        yc = np.asarray(da[names["y"]].values, dtype=float)
    if not np.all(np.isfinite(z)):
        raise BathymetryError(f"bathymetry file '{path}': '{variable}' has missing or "
                              "non-finite values")
    if xc.size < 2 or yc.size < 2:
        raise BathymetryError(f"bathymetry file '{path}' needs at least 2 x 2 points")
    return xc, yc, z


@lru_cache(maxsize=4)
def _read_netcdf_cached(path: str, mtime_ns: int, size: int, variable: str):
    """:func:`read_netcdf` once per file version (path, mtime, size), arrays read-only."""
    out = read_netcdf(path, variable)
    for a in out:
        a.flags.writeable = False
    return out


def _read_raster(path: Path, variable: str, cache: dict | None):
    """The raster of ``path``: from ``cache`` (a caller's dict) or the module's cache of the
    last few files read (keyed by their modification time, so a rewritten file is read
    again)."""
    key = (str(path), variable)
    if cache is not None:
        if key not in cache:
            cache[key] = read_netcdf(path, variable)
        return cache[key]
    try:
        st = os.stat(path)
    except OSError:
        return read_netcdf(path, variable)  # raises the missing-file error
    return _read_netcdf_cached(str(path), st.st_mtime_ns, st.st_size, variable)


def sample_elevation(xc: np.ndarray, yc: np.ndarray, z: np.ndarray, x: np.ndarray,
                     y: np.ndarray, source: str) -> np.ndarray:
    """Bilinear interpolation of the raster z[ny, nx] at (xc, yc) onto the points (x, y).

    Never extrapolates: a point outside [xc₀, xc₋₁] x [yc₀, yc₋₁] (beyond 1e-9 of the
    extent) or a non-finite coordinate is refused with :class:`BathymetryError` naming
    ``source``."""
    from scipy.interpolate import RegularGridInterpolator

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    x, y = np.broadcast_arrays(x, y)
    if x.size == 0:
        return np.zeros(x.shape)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise BathymetryError(f"bathymetry {source}: a point to sample has a non-finite "
                              "coordinate")
    eps_x = 1e-9 * max(1.0, abs(xc[-1] - xc[0]))
    eps_y = 1e-9 * max(1.0, abs(yc[-1] - yc[0]))
    if (x.min() < xc[0] - eps_x or x.max() > xc[-1] + eps_x or y.min() < yc[0] - eps_y
            or y.max() > yc[-1] + eps_y):
        raise BathymetryError(
            f"bathymetry {source} covers x {xc[0]:g}..{xc[-1]:g}, y {yc[0]:g}..{yc[-1]:g} "
            f"but the points sampled span x {x.min():g}..{x.max():g}, "
            f"y {y.min():g}..{y.max():g} (outside the raster)")
    interp = RegularGridInterpolator((yc, xc), z, method="linear", bounds_error=False,
                                     fill_value=None)
    pts = np.column_stack([np.clip(y.ravel(), yc[0], yc[-1]), np.clip(x.ravel(), xc[0], xc[-1])])
    return interp(pts).reshape(x.shape)


def resolve_path(cfg: Mapping[str, Any], base_dir: Path | None = None) -> Path:
    """The file of a ``kind: file`` mapping, relative paths taken from ``base_dir``."""
    path = Path(cfg["path"])
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    return path


def elevation_at(cfg: Mapping[str, Any], x, y, base_dir: Path | None = None, *,
                 cache: dict | None = None) -> np.ndarray:
    """Bed elevation z_b (m, positive up; z_b = -h) of the stage-1 ``bathymetry`` mapping
    ``cfg`` at the points (x, y) of the stage-1 frame (any broadcastable shapes).

    ``kind: file`` reads ``path`` (relative to ``base_dir``), ``variable`` (default
    ``elevation``) and subtracts ``datum`` (default 0): z_b = E - datum. ``kind:
    nthmp_bp07`` is the Monai grid of ``data/nthmp/bp07``; a generator ``kind`` takes the
    mapping's other keys as its parameters (a wrong key raises TypeError). A file is read
    once per version (or once per ``cache``, a dict the caller keeps); points outside a
    raster raise :class:`BathymetryError` naming it."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    kind = cfg.get("kind")
    if kind == "file":
        if "path" not in cfg:
            raise BathymetryError("bathymetry.path: kind 'file' needs a path")
        path = resolve_path(cfg, base_dir)
        variable = cfg.get("variable", "elevation")
        xc, yc, z = _read_raster(path, variable, cache)
        elev = sample_elevation(xc, yc, z, x, y, f"file '{path}'")
        return elev - float(cfg.get("datum", 0.0))
    if kind == "nthmp_bp07":
        from tsunami_io.nthmp import bp07_bathymetry

        key = ("nthmp_bp07", "depth")
        if cache is not None and key in cache:
            xc, yc, depth = cache[key]
        else:
            xc, yc, depth = bp07_bathymetry()
            if cache is not None:
                cache[key] = (xc, yc, depth)
        return sample_elevation(xc, yc, -depth, x, y, "NTHMP BP7 (Monai)")
    if kind in GENERATORS:
        params = {k: v for k, v in cfg.items() if k != "kind"}
        return -np.asarray(GENERATORS[kind](x, y, **params), dtype=float)
    raise BathymetryError(f"bathymetry.kind: unknown kind '{kind}'")
