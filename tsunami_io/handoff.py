"""The stage-to-stage handoff boundary file: the one module that writes, reads and checks it.

A handoff file carries the state of the water along one interface polyline as time series:
stage 1 (``swe_stage``) writes it on the offshore edge of the stage-2 domain, stage 2
(``mps_core`` run-up) writes another one on the edge of the stage-3 urban domain. The format
is specified in ``docs/handoff.md``; in short, a NETCDF4 file with dimensions ``time`` and
``point``, coordinates ``time``, ``x``, ``y``, ``s`` and variables ``eta``, ``u``, ``v``,
``depth`` (all ``(time, point)``) and ``bed`` (``(point,)``), plus required global attributes.

Producers call :func:`write_handoff` (validated, atomic); consumers call :func:`read_handoff`,
which validates, loads everything into memory and closes the file, and then use
:meth:`Handoff.require_coverage` / :meth:`Handoff.require_edge` to refuse a run the file cannot
drive, and :meth:`Handoff.at_time` / :meth:`Handoff.sample` to interpolate (linear in time and
along the polyline, never extrapolating).

Imports only numpy, xarray and the standard library (``mps_core`` imports this module).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from tsunami_io.atomic import atomic_output

__all__ = [
    "CONVENTIONS",
    "EARTH_RADIUS_M",
    "FORMAT_VERSION",
    "Handoff",
    "HandoffError",
    "polyline_points",
    "read_handoff",
    "validate_handoff",
    "write_handoff",
]

FORMAT_VERSION = "1"
CONVENTIONS = "CF-1.8"
#: Mean Earth radius (IUGG) used for distances when the coordinates are lon/lat degrees.
EARTH_RADIUS_M = 6_371_008.8

#: Relative tolerance (of the covered span) within which a requested time or distance that
#: falls just outside the file's range is clamped onto it instead of refused (float noise).
RANGE_RTOL = 1e-9

REQUIRED_ATTRS = (
    "Conventions",
    "handoff_format_version",
    "producer",
    "resolution_m",
    "crs",
    "polyline",
    "title",
    "history",
)
_RESERVED_ATTRS = ("Conventions", "handoff_format_version", "producer", "resolution_m", "crs",
                   "polyline")

_UNIT_ALIASES: dict[str, frozenset[str]] = {
    "s": frozenset({"s", "sec", "second", "seconds"}),
    "m": frozenset({"m", "meter", "meters", "metre", "metres"}),
    "m s-1": frozenset({"m s-1", "m/s", "m s^-1", "m.s-1", "m s**-1", "meter second-1",
                        "metre second-1", "meters second-1", "metres second-1"}),
    "degrees_east": frozenset({"degrees_east", "degree_east", "degrees_e", "degree_e",
                               "degreese", "degreee"}),
    "degrees_north": frozenset({"degrees_north", "degree_north", "degrees_n", "degree_n",
                                "degreesn", "degreen"}),
}

# name -> (dims, units); x/y units depend on the frame and are handled separately.
_LAYOUT: dict[str, tuple[tuple[str, ...], str | None]] = {
    "time": (("time",), "s"),
    "x": (("point",), None),
    "y": (("point",), None),
    "s": (("point",), "m"),
    "eta": (("time", "point"), "m"),
    "u": (("time", "point"), "m s-1"),
    "v": (("time", "point"), "m s-1"),
    "depth": (("time", "point"), "m"),
    "bed": (("point",), "m"),
}

_VAR_ATTRS: dict[str, dict[str, str]] = {
    "time": {
        "units": "s",
        "standard_name": "time",
        "long_name": "time since the event origin (t = 0 of stage 1, shared by all stages)",
        "axis": "T",
    },
    "s": {
        "units": "m",
        "long_name": "distance along the handoff polyline from its first vertex",
    },
    "eta": {
        "units": "m",
        "standard_name": "water_surface_height_above_reference_datum",
        "long_name": "water surface elevation above the vertical datum",
        "comment": "datum: the producer's vertical datum (bed and eta share it)",
    },
    "u": {
        "units": "m s-1",
        "standard_name": "barotropic_eastward_sea_water_velocity",
        "long_name": "depth-averaged eastward water velocity",
    },
    "v": {
        "units": "m s-1",
        "standard_name": "barotropic_northward_sea_water_velocity",
        "long_name": "depth-averaged northward water velocity",
    },
    "depth": {
        "units": "m",
        "standard_name": "sea_floor_depth_below_sea_surface",
        "long_name": "total water depth (eta - bed where wet, 0 where dry)",
    },
    "bed": {
        "units": "m",
        "long_name": "bed elevation above the vertical datum (positive up)",
        "comment": "no CF standard name describes a positive-up bed elevation across sea "
        "floor and dry land relative to a datum; see docs/handoff.md",
    },
}

_XY_ATTRS: dict[bool, dict[str, dict[str, str]]] = {
    False: {
        "x": {"units": "m", "standard_name": "projection_x_coordinate",
              "long_name": "x (easting) of handoff point in the stage-1 projected frame"},
        "y": {"units": "m", "standard_name": "projection_y_coordinate",
              "long_name": "y (northing) of handoff point in the stage-1 projected frame"},
    },
    True: {
        "x": {"units": "degrees_east", "standard_name": "longitude",
              "long_name": "longitude of handoff point"},
        "y": {"units": "degrees_north", "standard_name": "latitude",
              "long_name": "latitude of handoff point"},
    },
}

_GEOGRAPHIC_CRS_MARKERS = ("lon/lat", "lonlat", "lat/lon", "longitude", "latitude",
                           "epsg:4326", "geographic", "degrees")


class HandoffError(ValueError):
    """A handoff file (or the arrays meant for one) is malformed or cannot serve a consumer.

    The message names the file and the variable, attribute or coverage problem.
    """


# --------------------------------------------------------------------------- geometry helpers


def _crs_is_geographic(crs: str) -> bool:
    text = crs.lower()
    return any(marker in text for marker in _GEOGRAPHIC_CRS_MARKERS)


def _haversine(lon1: np.ndarray, lat1: np.ndarray, lon2: np.ndarray,
               lat2: np.ndarray) -> np.ndarray:
    """Great-circle distance (m) between lon/lat points in degrees."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dphi = p2 - p1
    dlmb = np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dphi / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlmb / 2) ** 2
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def _step_lengths(x: np.ndarray, y: np.ndarray, spherical: bool) -> np.ndarray:
    """Lengths (m) of the segments between consecutive points."""
    if spherical:
        return _haversine(x[:-1], y[:-1], x[1:], y[1:])
    return np.hypot(np.diff(x), np.diff(y))


def _to_local_metres(x: np.ndarray, y: np.ndarray, lon0: float,
                     lat0: float) -> tuple[np.ndarray, np.ndarray]:
    """Equirectangular projection of lon/lat degrees about (lon0, lat0), in metres."""
    k = math.pi / 180.0 * EARTH_RADIUS_M
    return (np.asarray(x) - lon0) * k * math.cos(math.radians(lat0)), (np.asarray(y) - lat0) * k


def polyline_points(
    vertices: Any, spacing: float, *, spherical: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along a polyline at (at most, and about) ``spacing`` metres, with ``s``.

    ``vertices`` is a ``(k, 2)`` array of ``(x, y)`` (or ``(lon, lat)`` degrees when
    ``spherical``; then lengths are great-circle metres and points are spaced linearly in
    lon/lat within each segment). Every segment is divided into the fewest equal pieces no
    longer than ``spacing``, so both ends and every vertex are points, exactly. Consecutive
    duplicate vertices are dropped. Returns ``(x, y, s)`` with ``s`` the distance (m) along the
    polyline from the first vertex, strictly increasing.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 2:
        raise ValueError(f"polyline vertices must have shape (k >= 2, 2), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("polyline vertices must be finite")
    spacing = float(spacing)
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"spacing must be a positive finite number, got {spacing!r}")
    keep = np.ones(v.shape[0], dtype=bool)
    keep[1:] = np.any(v[1:] != v[:-1], axis=1)
    v = v[keep]
    if v.shape[0] < 2:
        raise ValueError("polyline has zero length (all vertices coincide)")
    lengths = _step_lengths(v[:, 0], v[:, 1], spherical)
    xs, ys, ss = [v[:1, 0]], [v[:1, 1]], [np.zeros(1)]
    s0 = 0.0
    for j, length in enumerate(lengths):
        n = max(1, math.ceil(length / spacing - 1e-9))
        frac = np.arange(1, n + 1, dtype=np.float64) / n
        px = v[j, 0] + frac * (v[j + 1, 0] - v[j, 0])
        py = v[j, 1] + frac * (v[j + 1, 1] - v[j, 1])
        ps = s0 + frac * length
        px[-1], py[-1] = v[j + 1, 0], v[j + 1, 1]
        s0 = s0 + float(length)
        ps[-1] = s0
        xs.append(px)
        ys.append(py)
        ss.append(ps)
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ss)


# --------------------------------------------------------------------------------- validation


def _units_ok(units: Any, expected: str) -> bool:
    if not isinstance(units, str):
        return False
    return units.strip().lower() in {u.lower() for u in _UNIT_ALIASES[expected]}


def _parse_polyline(text: Any, source: str) -> np.ndarray:
    try:
        verts = np.asarray(json.loads(text), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HandoffError(
            f"handoff file {source}: global attribute 'polyline' is not JSON text of "
            f"[[x, y], ...] vertices ({exc})"
        ) from exc
    if verts.ndim != 2 or verts.shape[1] != 2 or verts.shape[0] < 2:
        raise HandoffError(
            f"handoff file {source}: global attribute 'polyline' must list at least two "
            f"[x, y] vertices, got an array of shape {verts.shape}"
        )
    if not np.all(np.isfinite(verts)):
        raise HandoffError(f"handoff file {source}: global attribute 'polyline' has non-finite "
                           "vertices")
    return verts


def validate_handoff(ds: xr.Dataset, source: str = "<dataset>") -> None:
    """Check ``ds`` against the handoff format; raise :class:`HandoffError` naming the problem.

    Checked: required global attributes (version ``"1"``, positive ``resolution_m``, JSON
    ``polyline``, ``crs`` consistent with the x/y units); dimensions ``time`` and ``point``;
    presence, dimensions and units of every variable; finite values everywhere; ``time`` and
    ``s`` strictly increasing; ``depth >= 0``; at least two times and two points.
    """
    attrs = ds.attrs
    for key in REQUIRED_ATTRS:
        if key not in attrs:
            raise HandoffError(f"handoff file {source}: global attribute '{key}' is missing")
    if str(attrs["handoff_format_version"]) != FORMAT_VERSION:
        raise HandoffError(
            f"handoff file {source}: global attribute 'handoff_format_version' is "
            f"{attrs['handoff_format_version']!r}; this reader understands {FORMAT_VERSION!r}"
        )
    if not str(attrs["Conventions"]).startswith("CF-"):
        raise HandoffError(f"handoff file {source}: global attribute 'Conventions' is "
                           f"{attrs['Conventions']!r}, expected {CONVENTIONS!r}")
    try:
        resolution = float(attrs["resolution_m"])
    except (TypeError, ValueError):
        resolution = float("nan")
    if not (math.isfinite(resolution) and resolution > 0.0):
        raise HandoffError(f"handoff file {source}: global attribute 'resolution_m' must be a "
                           f"positive number of metres, got {attrs['resolution_m']!r}")
    for key in ("producer", "crs"):
        if not isinstance(attrs[key], str) or not attrs[key].strip():
            raise HandoffError(f"handoff file {source}: global attribute '{key}' must be a "
                               "non-empty string")
    _parse_polyline(attrs["polyline"], source)

    for dim in ("time", "point"):
        if dim not in ds.dims:
            raise HandoffError(f"handoff file {source}: dimension '{dim}' is missing")

    for name, (dims, _units) in _LAYOUT.items():
        if name not in ds.variables:
            raise HandoffError(f"handoff file {source}: variable '{name}' is missing")
        var = ds.variables[name]
        if tuple(var.dims) != dims:
            raise HandoffError(
                f"handoff file {source}: variable '{name}' has dimensions {tuple(var.dims)}, "
                f"expected {dims}"
            )
        if not np.issubdtype(var.dtype, np.number):
            raise HandoffError(f"handoff file {source}: variable '{name}' is not numeric "
                               f"(dtype {var.dtype})")
        if "units" not in var.attrs:
            raise HandoffError(f"handoff file {source}: variable '{name}' has no 'units' "
                               "attribute")

    spherical = _units_ok(ds.variables["x"].attrs["units"], "degrees_east")
    expected = {"x": "degrees_east" if spherical else "m",
                "y": "degrees_north" if spherical else "m"}
    for name, (_dims, units) in _LAYOUT.items():
        want = expected.get(name, units)
        assert want is not None
        got = ds.variables[name].attrs["units"]
        if not _units_ok(got, want):
            extra = " (x and y must both be metres or degrees_east/degrees_north)" \
                if name in ("x", "y") else ""
            raise HandoffError(f"handoff file {source}: variable '{name}' has units {got!r}, "
                               f"expected {want!r}{extra}")
    if spherical != _crs_is_geographic(attrs["crs"]):
        frame = "lon/lat degrees" if spherical else "metres"
        raise HandoffError(
            f"handoff file {source}: global attribute 'crs' = {attrs['crs']!r} contradicts the "
            f"x/y units ({frame})"
        )

    for name in _LAYOUT:
        values = np.asarray(ds.variables[name].values)
        bad = ~np.isfinite(values)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise HandoffError(
                f"handoff file {source}: variable '{name}' has {int(bad.sum())} non-finite "
                f"value(s) (NaN/inf), first at index {where}"
            )

    nt, npt = ds.sizes["time"], ds.sizes["point"]
    if nt < 2:
        raise HandoffError(f"handoff file {source}: variable 'time' has {nt} value(s); a "
                           "handoff needs at least two times")
    if npt < 2:
        raise HandoffError(f"handoff file {source}: dimension 'point' has {npt} point(s); a "
                           "handoff polyline needs at least two")
    for name, unit in (("time", "s"), ("s", "m")):
        values = np.asarray(ds.variables[name].values, dtype=np.float64)
        steps = np.diff(values)
        if np.any(steps <= 0.0):
            i = int(np.argmax(steps <= 0.0))
            raise HandoffError(
                f"handoff file {source}: variable '{name}' is not strictly increasing "
                f"({name}[{i}] = {values[i]:g} {unit}, {name}[{i + 1}] = {values[i + 1]:g} {unit})"
            )
    depth = np.asarray(ds.variables["depth"].values)
    if np.any(depth < 0.0):
        where = tuple(int(i) for i in np.argwhere(depth < 0.0)[0])
        raise HandoffError(f"handoff file {source}: variable 'depth' is negative at index "
                           f"{where} ({float(depth[where]):g} m); dry points must hold 0")


# ------------------------------------------------------------------------------------ writing


def _as_float_array(name: str, value: Any, shape: tuple[int, ...], source: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HandoffError(f"handoff file {source}: variable '{name}' is not numeric ({exc})") \
            from exc
    if arr.shape != shape:
        raise HandoffError(f"handoff file {source}: variable '{name}' has shape {arr.shape}, "
                           f"expected {shape}")
    return arr


def _plain_attr(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def write_handoff(
    path: str | os.PathLike[str],
    time: Any,
    x: Any,
    y: Any,
    eta: Any,
    u: Any,
    v: Any,
    bed: Any,
    *,
    producer: str,
    resolution_m: float,
    crs: str,
    polyline: Any = None,
    s: Any = None,
    depth: Any = None,
    attrs: Mapping[str, Any] | None = None,
    spherical: bool | None = None,
) -> Path:
    """Validate the arrays and write a handoff file atomically; return its path.

    ``time (nt,)`` in s; ``x, y, bed (np,)``; ``eta, u, v (nt, np)``. ``polyline`` defaults
    to the points themselves; ``s`` defaults to the cumulative distance between consecutive
    points; ``depth`` defaults to ``max(eta - bed, 0)``. ``spherical`` (x/y are lon/lat
    degrees) defaults to what ``crs`` says. ``attrs`` adds global attributes (``title``, or a
    producer ``history`` line that is kept under the writer's own); it may not override the
    format's own attributes. Nothing is written unless everything validates.
    """
    target = Path(path)
    source = str(target)
    t = np.asarray(time, dtype=np.float64)
    if t.ndim != 1:
        raise HandoffError(f"handoff file {source}: variable 'time' must be 1-D, got shape "
                           f"{t.shape}")
    xa = np.asarray(x, dtype=np.float64)
    if xa.ndim != 1:
        raise HandoffError(f"handoff file {source}: variable 'x' must be 1-D, got shape "
                           f"{xa.shape}")
    nt, npt = t.shape[0], xa.shape[0]
    ya = _as_float_array("y", y, (npt,), source)
    bed_a = _as_float_array("bed", bed, (npt,), source)
    eta_a = _as_float_array("eta", eta, (nt, npt), source)
    u_a = _as_float_array("u", u, (nt, npt), source)
    v_a = _as_float_array("v", v, (nt, npt), source)
    if spherical is None:
        spherical = _crs_is_geographic(crs)
    if depth is None:
        with np.errstate(invalid="ignore"):
            wet = eta_a - bed_a[None, :]
            depth_a = np.where(wet > 0.0, wet, 0.0)
    else:
        depth_a = _as_float_array("depth", depth, (nt, npt), source)
    if s is None:
        steps = _step_lengths(xa, ya, spherical) if npt > 1 else np.zeros(0)
        s_a = np.concatenate([[0.0], np.cumsum(steps)])
    else:
        s_a = _as_float_array("s", s, (npt,), source)
    if polyline is None:
        verts = np.column_stack([xa, ya])
    else:
        verts = np.asarray(polyline, dtype=np.float64)
    polyline_text = json.dumps(verts.tolist())  # shape is checked by validate_handoff

    extra = dict(attrs or {})
    for key in _RESERVED_ATTRS:
        if key in extra:
            raise HandoffError(f"handoff file {source}: global attribute '{key}' is set by the "
                               "writer and may not be passed in attrs")
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    history = f"{stamp} {producer}: written by tsunami_io.handoff.write_handoff"
    earlier = extra.pop("history", None)
    if earlier:
        history = f"{history}\n{earlier}"
    global_attrs: dict[str, Any] = {
        "Conventions": CONVENTIONS,
        "handoff_format_version": FORMAT_VERSION,
        "title": f"Stage handoff boundary time series from {producer}",
        "producer": producer,
        "resolution_m": float(resolution_m),
        "crs": crs,
        "polyline": polyline_text,
    }
    global_attrs.update(extra)
    global_attrs["history"] = history

    xy_attrs = _XY_ATTRS[bool(spherical)]
    ds = xr.Dataset(
        data_vars={
            "eta": (("time", "point"), eta_a, _VAR_ATTRS["eta"]),
            "u": (("time", "point"), u_a, _VAR_ATTRS["u"]),
            "v": (("time", "point"), v_a, _VAR_ATTRS["v"]),
            "depth": (("time", "point"), depth_a, _VAR_ATTRS["depth"]),
            "bed": (("point",), bed_a, _VAR_ATTRS["bed"]),
        },
        coords={
            "time": (("time",), t, _VAR_ATTRS["time"]),
            "x": (("point",), xa, xy_attrs["x"]),
            "y": (("point",), ya, xy_attrs["y"]),
            "s": (("point",), s_a, _VAR_ATTRS["s"]),
        },
        attrs=global_attrs,
    )
    validate_handoff(ds, source=source)
    encoding = {name: {"dtype": "float64", "_FillValue": None} for name in _LAYOUT}
    with atomic_output(target) as tmp:
        ds.to_netcdf(tmp, mode="w", format="NETCDF4", engine="netcdf4", encoding=encoding)
    return target


# ------------------------------------------------------------------------------------ reading


@dataclass(eq=False)
class Handoff:
    """A validated handoff file held in memory (the file itself is closed).

    Arrays: ``time (nt,)`` s; ``x, y, s, bed (np,)``; ``eta, u, v, depth (nt, np)``.
    ``attrs`` are the global attributes; ``source`` names the file in error messages;
    ``spherical`` is true when x/y are lon/lat degrees.
    """

    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    eta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    depth: np.ndarray
    bed: np.ndarray
    attrs: dict[str, Any] = field(default_factory=dict)
    source: str = "<handoff>"
    spherical: bool = False

    # -- metadata
    @property
    def producer(self) -> str:
        """Who wrote the file (``"swe_stage"``, ``"mps_core runup"``, ...)."""
        return str(self.attrs.get("producer", ""))

    @property
    def resolution_m(self) -> float:
        """Grid or particle spacing of the producer, metres."""
        return float(self.attrs.get("resolution_m", float("nan")))

    @property
    def crs(self) -> str:
        """The horizontal frame of ``x``/``y``."""
        return str(self.attrs.get("crs", ""))

    @property
    def polyline(self) -> np.ndarray:
        """The interface polyline vertices, ``(k, 2)``."""
        return _parse_polyline(self.attrs.get("polyline", "[]"), self.source)

    @property
    def t_range(self) -> tuple[float, float]:
        """First and last time, s."""
        return float(self.time[0]), float(self.time[-1])

    @property
    def s_range(self) -> tuple[float, float]:
        """First and last distance along the polyline, m."""
        return float(self.s[0]), float(self.s[-1])

    # -- interpolation
    def _time_index(self, t: float) -> tuple[int, float]:
        t0, t1 = self.t_range
        tol = RANGE_RTOL * max(1.0, t1 - t0)
        t = float(t)
        if not (math.isfinite(t) and t0 - tol <= t <= t1 + tol):
            raise HandoffError(
                f"handoff file {self.source} covers t = {t0:g}..{t1:g} s; t = {t:g} s is "
                "outside it (no extrapolation)"
            )
        t = min(max(t, t0), t1)
        i = int(np.searchsorted(self.time, t, side="right")) - 1
        i = min(max(i, 0), self.time.shape[0] - 2)
        w = (t - self.time[i]) / (self.time[i + 1] - self.time[i])
        return i, float(w)

    def at_time(self, t: float) -> dict[str, np.ndarray]:
        """Fields over ``point`` at time ``t``, linear in time: eta, u, v, depth (and bed).

        Raises :class:`HandoffError` when ``t`` is outside the file's time range.
        """
        i, w = self._time_index(t)
        out = {name: (1.0 - w) * arr[i] + w * arr[i + 1]
               for name, arr in (("eta", self.eta), ("u", self.u), ("v", self.v),
                                 ("depth", self.depth))}
        out["bed"] = self.bed.copy()
        return out

    def sample(self, t: float, s_query: Any) -> dict[str, np.ndarray]:
        """Fields at time ``t`` and distances ``s_query`` (m), linear in time and along s.

        Returns arrays shaped like ``s_query`` for eta, u, v, depth and bed. Raises
        :class:`HandoffError` when ``t`` or any ``s_query`` is outside the file's range.
        """
        sq = np.asarray(s_query, dtype=np.float64)
        s0, s1 = self.s_range
        tol = RANGE_RTOL * max(1.0, s1 - s0)
        outside = ~np.isfinite(sq) | (sq < s0 - tol) | (sq > s1 + tol)
        if np.any(outside):
            bad = float(sq.reshape(-1)[int(np.argmax(outside.reshape(-1)))])
            raise HandoffError(
                f"handoff file {self.source} covers s = {s0:g}..{s1:g} m along its polyline; "
                f"s = {bad:g} m is outside it (no extrapolation)"
            )
        sq = np.clip(sq, s0, s1)
        fields = self.at_time(t)
        return {name: np.interp(sq, self.s, values) for name, values in fields.items()}

    # -- refusals
    def require_coverage(
        self,
        t_start: float,
        t_end: float,
        s_start: float | None = None,
        s_end: float | None = None,
        *,
        consumer: str = "the run",
    ) -> None:
        """Refuse (:class:`HandoffError`) unless the file covers ``[t_start, t_end]`` s and,
        when given, ``[s_start, s_end]`` m along the polyline."""
        t0, t1 = self.t_range
        tol = RANGE_RTOL * max(1.0, t1 - t0)
        if not (math.isfinite(t_start) and math.isfinite(t_end)) or t_end < t_start:
            raise ValueError(f"need finite t_start <= t_end, got {t_start!r}, {t_end!r}")
        if t_start < t0 - tol or t_end > t1 + tol:
            raise HandoffError(
                f"handoff file {self.source} covers t = {t0:g}..{t1:g} s but {consumer} needs "
                f"{t_start:g}..{t_end:g} s"
            )
        if s_start is None and s_end is None:
            return
        s0, s1 = self.s_range
        a = s0 if s_start is None else float(s_start)
        b = s1 if s_end is None else float(s_end)
        if not (math.isfinite(a) and math.isfinite(b)) or b < a:
            raise ValueError(f"need finite s_start <= s_end, got {a!r}, {b!r}")
        tol = RANGE_RTOL * max(1.0, s1 - s0)
        if a < s0 - tol or b > s1 + tol:
            raise HandoffError(
                f"handoff file {self.source} covers s = {s0:g}..{s1:g} m along its polyline "
                f"but {consumer} needs {a:g}..{b:g} m"
            )

    def require_edge(
        self, points_xy: Any, tol: float, *, consumer: str = "the run"
    ) -> np.ndarray:
        """Check that every point of a consumer's edge lies within ``tol`` m of the polyline.

        ``points_xy`` is ``(m, 2)`` in the file's frame (metres, or lon/lat degrees when the
        file is spherical; distances are then measured in a local equirectangular projection).
        The handoff polyline is the chain of the file's points (they include every vertex).
        Returns the distance ``s`` (m) along the handoff polyline of each point's nearest
        position, for use with :meth:`sample`. Raises :class:`HandoffError` naming the first
        point farther than ``tol``.
        """
        pts = np.asarray(points_xy, dtype=np.float64)
        if pts.ndim == 1 and pts.shape[0] == 2:
            pts = pts[None, :]
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"points_xy must be a finite (m, 2) array, got shape {pts.shape}")
        tol = float(tol)
        if not (math.isfinite(tol) and tol >= 0.0):
            raise ValueError(f"tol must be a non-negative number of metres, got {tol!r}")
        if self.spherical:
            lon0, lat0 = float(np.mean(self.x)), float(np.mean(self.y))
            hx, hy = _to_local_metres(self.x, self.y, lon0, lat0)
            px, py = _to_local_metres(pts[:, 0], pts[:, 1], lon0, lat0)
        else:
            hx, hy, px, py = self.x, self.y, pts[:, 0], pts[:, 1]
        ax, ay = hx[:-1], hy[:-1]
        dx, dy = np.diff(hx), np.diff(hy)
        seg2 = dx * dx + dy * dy
        s_out = np.empty(pts.shape[0])
        for k in range(pts.shape[0]):
            with np.errstate(invalid="ignore", divide="ignore"):
                f = ((px[k] - ax) * dx + (py[k] - ay) * dy) / seg2
            f = np.clip(np.nan_to_num(f, nan=0.0), 0.0, 1.0)
            dist = np.hypot(ax + f * dx - px[k], ay + f * dy - py[k])
            j = int(np.argmin(dist))
            if dist[j] > tol:
                raise HandoffError(
                    f"handoff file {self.source}: point {k} ({pts[k, 0]:g}, {pts[k, 1]:g}) of "
                    f"{consumer}'s edge lies {dist[j]:.6g} m from the handoff polyline "
                    f"(tolerance {tol:g} m)"
                )
            s_out[k] = self.s[j] + f[j] * (self.s[j + 1] - self.s[j])
        return s_out


def read_handoff(path: str | os.PathLike[str]) -> Handoff:
    """Open, validate and load a handoff file into memory; the file is closed on return.

    Raises :class:`HandoffError` if the file is absent, unreadable or fails
    :func:`validate_handoff`.
    """
    target = Path(path)
    source = str(target)
    if not target.is_file():
        raise HandoffError(f"handoff file {source} does not exist (has its producer run?)")
    try:
        ds = xr.open_dataset(target, engine="netcdf4", decode_times=False,
                             decode_timedelta=False, cache=False)
    except Exception as exc:  # netCDF4/HDF5 raise a variety of types
        raise HandoffError(f"handoff file {source} cannot be opened as netCDF: {exc}") from exc
    with ds:
        ds = ds.load()
        validate_handoff(ds, source=source)

        def arr(name: str) -> np.ndarray:
            return np.array(ds.variables[name].values, dtype=np.float64)

        return Handoff(
            time=arr("time"), x=arr("x"), y=arr("y"), s=arr("s"),
            eta=arr("eta"), u=arr("u"), v=arr("v"), depth=arr("depth"), bed=arr("bed"),
            attrs={k: _plain_attr(val) for k, val in ds.attrs.items()},
            source=source,
            spherical=_units_ok(ds.variables["x"].attrs["units"], "degrees_east"),
        )
