"""Stage-1 products in CF-1.8 netCDF (xarray), each file written atomically.

- ``products_<grid>.nc``: ``eta_max``, ``flow_depth_max``, ``speed_max``, ``arrival_time``,
  ``bathymetry`` (still-water depth before the event) and ``deformation`` on (y, x) or
  (lat, lon) cell centres;
- ``gauges.nc``: ``eta``, ``u``, ``v``, ``depth`` on (time, gauge);
- ``snapshots_<grid>.nc``: ``eta`` and ``depth`` on (time, y, x) when requested.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from tsunami_io.cf import global_attributes, write_dataset

__all__ = ["gauges_dataset", "products_dataset", "snapshots_dataset", "write_dataset"]

SOURCE = "swe_stage nonlinear shallow-water leap-frog (Arakawa C grid)"

ETA_ATTRS = {"units": "m", "standard_name": "water_surface_height_above_reference_datum",
             "long_name": "water surface elevation above the datum"}


def _coords(spec) -> dict:
    if spec.spherical:
        return {"lon": ("lon", spec.x_centres, {"units": "degrees_east",
                                                "standard_name": "longitude",
                                                "long_name": "longitude of cell centre",
                                                "axis": "X"}),
                "lat": ("lat", spec.y_centres, {"units": "degrees_north",
                                                "standard_name": "latitude",
                                                "long_name": "latitude of cell centre",
                                                "axis": "Y"})}
    return {"x": ("x", spec.x_centres, {"units": "m", "standard_name": "projection_x_coordinate",
                                        "long_name": "x (easting) of cell centre", "axis": "X"}),
            "y": ("y", spec.y_centres, {"units": "m", "standard_name": "projection_y_coordinate",
                                        "long_name": "y (northing) of cell centre", "axis": "Y"})}


def _dims(spec) -> tuple[str, str]:
    return ("lat", "lon") if spec.spherical else ("y", "x")


def _global_attrs(title: str, crs: str, extra: dict | None = None) -> dict:
    return global_attributes(title, crs, SOURCE, "swe_stage", extra)


def products_dataset(level, h_initial: np.ndarray, crs: str, dry_tol: float) -> xr.Dataset:
    """Maximum-value and arrival products of one level as a CF dataset."""
    spec = level.spec
    dims = _dims(spec)
    eta_max = np.where(np.isfinite(level.eta_max), level.eta_max, np.nan)
    arrival = np.where(level.arrival >= 0.0, level.arrival, np.nan)
    data = {
        "eta_max": (dims, eta_max, {**ETA_ATTRS, "long_name": "maximum water surface "
                                    "elevation above the datum", "cell_methods":
                                    "time: maximum", "comment": "NaN where never wet"}),
        "flow_depth_max": (dims, level.depth_max, {
            "units": "m", "standard_name": "sea_floor_depth_below_sea_surface",
            "long_name": "maximum total water depth (flow depth on land)",
            "cell_methods": "time: maximum"}),
        "speed_max": (dims, level.speed_max, {
            "units": "m s-1", "standard_name": "sea_water_speed",
            "long_name": "maximum depth-averaged current speed", "cell_methods": "time: maximum"}),
        "arrival_time": (dims, arrival, {
            "units": "s", "long_name": "first time |eta - eta_start| exceeds the arrival "
            "threshold", "comment": "NaN where the wave never arrived"}),
        "bathymetry": (dims, h_initial, {
            "units": "m",
            "long_name": "still-water depth below the datum before the event (positive down, "
            "negative on land)",
            "positive": "down"}),
        "deformation": (dims, h_initial - level.h, {
            "units": "m", "long_name": "vertical seafloor displacement of the source "
            "(positive up)"}),
    }
    attrs = _global_attrs(f"swe_stage products, grid {spec.name}", crs, {
        "grid_name": spec.name, "grid_level": spec.level, "dx": spec.dx, "dy": spec.dy,
        "dx_units": "degrees" if spec.spherical else "m", "linear": int(spec.linear),
        "manning_n": spec.manning, "dry_tolerance_m": dry_tol})
    return xr.Dataset(data, coords=_coords(spec), attrs=attrs)


def gauges_dataset(names: list[str], xs, ys, times: np.ndarray, values: dict, crs: str,
                   spherical: bool) -> xr.Dataset:
    """Gauge time series on (time, gauge)."""
    unit_x = "degrees_east" if spherical else "m"
    unit_y = "degrees_north" if spherical else "m"
    coords = {
        "time": ("time", times, {"units": "s", "standard_name": "time",
                                 "long_name": "time since the event origin"}),
        "gauge": ("gauge", np.array(names, dtype=object), {"long_name": "gauge name",
                                                           "cf_role": "timeseries_id"}),
        "x": ("gauge", np.asarray(xs, float), {
            "units": unit_x, "long_name": "gauge x",
            "standard_name": "longitude" if spherical else "projection_x_coordinate"}),
        "y": ("gauge", np.asarray(ys, float), {
            "units": unit_y, "long_name": "gauge y",
            "standard_name": "latitude" if spherical else "projection_y_coordinate"}),
    }
    data = {
        "eta": (("time", "gauge"), values["eta"], ETA_ATTRS),
        "u": (("time", "gauge"), values["u"], {
            "units": "m s-1", "standard_name": "barotropic_eastward_sea_water_velocity",
            "long_name": "depth-averaged eastward velocity"}),
        "v": (("time", "gauge"), values["v"], {
            "units": "m s-1", "standard_name": "barotropic_northward_sea_water_velocity",
            "long_name": "depth-averaged northward velocity"}),
        "depth": (("time", "gauge"), values["depth"], {
            "units": "m", "standard_name": "sea_floor_depth_below_sea_surface",
            "long_name": "total water depth"}),
    }
    attrs = _global_attrs("swe_stage gauges", crs, {"featureType": "timeSeries"})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def snapshots_dataset(level, times: list[float], states: list[tuple], crs: str) -> xr.Dataset:
    """Surface and depth snapshots of one level on (time, y, x); ``states`` holds
    (eta, depth) pairs taken at ``times`` (the first root step at or after each multiple of
    the snapshot interval)."""
    spec = level.spec
    dims = ("time",) + _dims(spec)
    eta = np.stack([e for e, _ in states]).astype(np.float32)
    depth = np.stack([d for _, d in states]).astype(np.float32)
    coords = {"time": ("time", np.asarray(times), {"units": "s", "standard_name": "time",
                                                   "long_name": "time since the event origin"}),
              **_coords(spec)}
    data = {"eta": (dims, eta, ETA_ATTRS),
            "depth": (dims, depth, {"units": "m", "long_name": "total water depth",
                                    "standard_name": "sea_floor_depth_below_sea_surface"})}
    return xr.Dataset(data, coords=coords,
                      attrs=_global_attrs(f"swe_stage snapshots, grid {spec.name}", crs))
