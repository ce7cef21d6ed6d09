"""Readers for the NTHMP benchmark data kept in ``data/nthmp/`` (see its README.md).

Shared by the stages (stage 1's verification cases and the ``nthmp_bp07`` bathymetry of
:mod:`tsunami_io.bathymetry`; ``swe_stage.nthmp`` re-exports this module). Every reader
returns plain numpy arrays (in small NamedTuples, which also unpack like tuples). The data
directory is ``<repo>/data/nthmp`` unless the environment variable ``TSUNAMI_NTHMP_DATA``
names another one. Missing files raise FileNotFoundError with the full path.

File facts (checked against the files):

* BP1 ``canonical_profiles.txt``: 220 rows x/d = -2.0 ... 19.9 (step 0.1) and 8 times
  t/tau = 35, 40, ..., 70 (tau = sqrt(d/g)); eta/d, NaN = dry. H/d = 0.019, cot beta =
  19.85, shoreline at x = 0, offshore is +x.
* BP1 ``canonical_ts.txt``: eta/d at x/d = 0.25 (1200 samples, t/tau = 0.1 ... 120) and at
  x/d = 9.95 (480 samples, t/tau = 0.25 ... 120).
* BP4 ``Lab_runup.txt``: 77 rows of H/d, R/d, d [cm].
* BP4 ``profiles/Case0_<H/d>_t<NN>``: two columns x/d and eta/d (lab data; same axes as BP1)
  at t/tau = NN, for H/d = 0.0185 (NN = 30..70) and 0.3 (NN = 15..30).
* BP7 ``Benchmark_2_Bathymetry.txt``: x, y, z with y fastest; 393 (x) x 244 (y) points,
  0.014 m spacing on [0, 5.488] x [0, 3.402] m; z is depth below still water (m,
  positive down, negative on land).
* BP7 ``Benchmark_2_input.txt``: incident wave at x = 0, 451 samples every 0.05 s, 0 ... 22.5 s.
* BP7 ``gauges_ch5_ch7_ch9.csv``: 3992 samples every 0.05 s, 0 ... 199.55 s, in cm.
* BP7 ``OBS_RUNUP.txt``: 3 points (x, y) with run-up [m] for 6 experiment cases.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

ENV_VAR = "TSUNAMI_NTHMP_DATA"

#: BP1/BP4 canonical beach parameters (PMEL-135).
BP1_H_OVER_D = 0.019
BEACH_COT_BETA = 19.85

#: BP7 gauge positions [m] (Monai valley laboratory model).
BP7_GAUGE_POSITIONS: dict[str, tuple[float, float]] = {
    "ch5": (4.521, 1.196),
    "ch7": (4.521, 1.696),
    "ch9": (4.521, 2.196),
}
BP7_GRID_SPACING = 0.014

__all__ = [
    "ENV_VAR",
    "BP1_H_OVER_D",
    "BEACH_COT_BETA",
    "BP7_GAUGE_POSITIONS",
    "BP7_GRID_SPACING",
    "Bp01Profiles",
    "Series",
    "Bp01TimeSeries",
    "Bp04LabRunup",
    "Bp04Profile",
    "Bp07Bathymetry",
    "Bp07Gauges",
    "Bp07ObservedRunup",
    "data_dir",
    "bp01_profiles",
    "bp01_timeseries",
    "bp04_lab_runup",
    "bp04_profile",
    "bp04_profile_times",
    "bp07_bathymetry",
    "bp07_incident_wave",
    "bp07_gauges",
    "bp07_observed_runup",
]


class Bp01Profiles(NamedTuple):
    """BP1 analytic surface profiles: eta_over_d[i_x, i_t] (NaN = dry)."""

    x_over_d: FloatArray
    t_over_tau: FloatArray
    eta_over_d: FloatArray


class Series(NamedTuple):
    """A time series at one location (non-dimensional for BP1)."""

    x_over_d: float
    t_over_tau: FloatArray
    eta_over_d: FloatArray


class Bp01TimeSeries(NamedTuple):
    """The two BP1 analytic time series (x/d = 0.25 and x/d = 9.95)."""

    near: Series
    far: Series


class Bp04LabRunup(NamedTuple):
    """Synolakis (1987) laboratory run-up: H/d, R/d and still-water depth d [cm]."""

    H_over_d: FloatArray
    R_over_d: FloatArray
    d_cm: FloatArray


class Bp04Profile(NamedTuple):
    """A BP4 laboratory surface profile (columns x/d, eta/d)."""

    x_over_d: FloatArray
    eta_over_d: FloatArray


class Bp07Bathymetry(NamedTuple):
    """Monai valley bathymetry: depth[j, i] at (x[i], y[j]), m, positive down."""

    x: FloatArray
    y: FloatArray
    depth: FloatArray


class Bp07Gauges(NamedTuple):
    """Monai gauges: time [s], eta [m] per gauge, gauge positions (x, y) [m]."""

    t: FloatArray
    eta: dict[str, FloatArray]
    positions: dict[str, tuple[float, float]]


class Bp07ObservedRunup(NamedTuple):
    """Observed Monai run-up: points (x, y) [m], runup[i_point, i_case] [m], case names."""

    x: FloatArray
    y: FloatArray
    runup: FloatArray
    cases: list[str]


def data_dir() -> Path:
    """Directory of the NTHMP data: $TSUNAMI_NTHMP_DATA or <repo>/data/nthmp."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[1] / "data" / "nthmp"


def _path(*parts: str) -> Path:
    p = data_dir().joinpath(*parts)
    if not p.is_file():
        raise FileNotFoundError(
            f"NTHMP benchmark file not found: {p} (set {ENV_VAR} to the data directory)"
        )
    return p


# --------------------------------------------------------------------------- BP1


def bp01_profiles() -> Bp01Profiles:
    """BP1 analytic surface profiles (canonical_profiles.txt), NaN where dry."""
    p = _path("bp01", "canonical_profiles.txt")
    lines = p.read_text().splitlines()
    header_idx = next(i for i, ln in enumerate(lines) if ln.strip().startswith("x/d"))
    times = np.array([float(v) for v in re.findall(r"t/tau=([-+0-9.eE]+)", lines[header_idx])])
    rows = [ln.split() for ln in lines[header_idx + 1 :] if ln.strip()]
    table = np.array(rows, dtype=np.float64)
    if table.shape[1] != times.size + 1:
        raise ValueError(f"{p}: expected {times.size + 1} columns, got {table.shape[1]}")
    return Bp01Profiles(table[:, 0], times, table[:, 1:])


def bp01_timeseries() -> Bp01TimeSeries:
    """BP1 analytic time series of eta/d at x/d = 0.25 and x/d = 9.95 (canonical_ts.txt)."""
    p = _path("bp01", "canonical_ts.txt")
    lines = p.read_text().splitlines()
    header_idx = next(i for i, ln in enumerate(lines) if ln.strip().startswith("t/tau"))
    xs = [float(v) for v in re.findall(r"x/d=([-+0-9.eE]+)", lines[header_idx])]
    table = np.genfromtxt(p, skip_header=header_idx + 1, delimiter="\t", dtype=np.float64)
    if table.ndim != 2 or table.shape[1] < 4 or len(xs) != 2:
        raise ValueError(f"{p}: unexpected layout")
    out = []
    for k, x in enumerate(xs):
        t, e = table[:, 2 * k], table[:, 2 * k + 1]
        keep = ~np.isnan(t)
        out.append(Series(x, t[keep], e[keep]))
    return Bp01TimeSeries(out[0], out[1])


# --------------------------------------------------------------------------- BP4


def bp04_lab_runup() -> Bp04LabRunup:
    """Synolakis (1987) laboratory run-up on the 1:19.85 beach (Lab_runup.txt)."""
    a = np.loadtxt(_path("bp04", "Lab_runup.txt"), comments="#", ndmin=2)
    return Bp04LabRunup(a[:, 0], a[:, 1], a[:, 2])


def _case_tag(case: str | float) -> str:
    s = str(case).strip().removeprefix("Case")
    return s.replace(".", "_")


def bp04_profile_times(case: str | float) -> list[int]:
    """Available t/tau values of the BP4 profiles for ``case`` ("0.0185" or "0.3")."""
    tag = _case_tag(case)
    d = data_dir() / "bp04" / "profiles"
    if not d.is_dir():
        raise FileNotFoundError(f"NTHMP benchmark directory not found: {d}")
    pat = re.compile(rf"^Case{re.escape(tag)}_t(\d+)$")
    return sorted(int(m.group(1)) for f in d.iterdir() if (m := pat.match(f.name)))


def bp04_profile(case: str | float, t: int) -> Bp04Profile:
    """BP4 laboratory surface profile ``Case<case>_t<t>``: (x/d, eta/d), sorted by x.

    ``case`` is the H/d value, e.g. "0.0185", "0_0185" or 0.3; ``t`` is t/tau.
    The first column is x/d (shoreline 0, toe at 19.85), the second eta/d.
    """
    a = np.loadtxt(_path("bp04", "profiles", f"Case{_case_tag(case)}_t{int(t)}"), ndmin=2)
    order = np.argsort(a[:, 0], kind="stable")
    return Bp04Profile(a[order, 0], a[order, 1])


# --------------------------------------------------------------------------- BP7


def bp07_bathymetry() -> Bp07Bathymetry:
    """Monai valley bathymetry on its regular 0.014 m grid: depth[ny, nx], positive down."""
    p = _path("bp07", "Benchmark_2_Bathymetry.txt")
    a = np.loadtxt(p, skiprows=1)
    x, ix = np.unique(a[:, 0], return_inverse=True)
    y, iy = np.unique(a[:, 1], return_inverse=True)
    if x.size * y.size != a.shape[0]:
        raise ValueError(f"{p}: {a.shape[0]} points do not fill a {y.size} x {x.size} grid")
    depth = np.full((y.size, x.size), np.nan)
    depth[iy, ix] = a[:, 2]
    if np.isnan(depth).any():
        raise ValueError(f"{p}: duplicate points, grid not filled")
    return Bp07Bathymetry(x, y, depth)


def bp07_incident_wave() -> tuple[FloatArray, FloatArray]:
    """Incident wave at the offshore boundary x = 0: (t [s], eta [m])."""
    a = np.loadtxt(_path("bp07", "Benchmark_2_input.txt"), skiprows=1, ndmin=2)
    return a[:, 0], a[:, 1]


def bp07_gauges() -> Bp07Gauges:
    """Measured water level at gauges ch5, ch7, ch9, converted from cm to metres."""
    p = _path("bp07", "gauges_ch5_ch7_ch9.csv")
    with p.open() as fh:
        header = fh.readline().strip().split(",")
    a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    eta: dict[str, FloatArray] = {}
    for k, col in enumerate(header[1:], start=1):
        m = re.fullmatch(r"\s*(\w+)\s*\((\w+)\)\s*", col)
        name, unit = (m.group(1), m.group(2)) if m else (col.strip(), "cm")
        scale = {"cm": 0.01, "m": 1.0, "mm": 0.001}[unit]
        eta[name] = a[:, k] * scale
    positions = {n: BP7_GAUGE_POSITIONS[n] for n in eta if n in BP7_GAUGE_POSITIONS}
    return Bp07Gauges(a[:, 0], eta, positions)


def bp07_observed_runup() -> Bp07ObservedRunup:
    """Observed Monai run-up (Matsuyama & Tanaka 2001, compiled by Yamazaki 2009)."""
    p = _path("bp07", "OBS_RUNUP.txt")
    lines = p.read_text().splitlines()
    cases: list[str] = []
    rows: list[list[float]] = []
    for ln in lines:
        tok = ln.split()
        if not tok:
            continue
        if not cases and all(re.fullmatch(r"\d+_\d+", s) for s in tok):
            cases = tok
            continue
        if cases:
            try:
                vals = [float(s) for s in tok]
            except ValueError:
                continue
            if len(vals) == 2 + len(cases):
                rows.append(vals)
    if not rows:
        raise ValueError(f"{p}: no run-up rows found")
    a = np.array(rows)
    return Bp07ObservedRunup(a[:, 0], a[:, 1], a[:, 2:], cases)
