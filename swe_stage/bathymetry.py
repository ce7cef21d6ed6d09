"""Bathymetry of stage 1: the still-water depth h on a grid's cell centres.

h is positive below the datum and negative on land (h = -elevation). The sources (analytic
generators, GEBCO-style netCDF, the NTHMP BP7 grid) live in :mod:`tsunami_io.bathymetry`,
shared with the MPS stages; this module samples them on a :class:`GridSpec`, so each nest
level samples the bathymetry at its own resolution, and re-exports their names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swe_stage.grid import GridSpec
from tsunami_io.bathymetry import (  # noqa: F401  (re-exported for stage 1's callers)
    GENERATORS,
    BathymetryError,
    conical_island,
    elevation_at,
    flat,
    parabolic_canal,
    paraboloid,
    plane_beach,
    read_netcdf,
    sample_elevation,
    synthetic_bay,
)


def depth_on_grid(spec: GridSpec, cfg: dict[str, Any], base_dir: Path | None = None,
                  cache: dict | None = None) -> np.ndarray:
    """Still-water depth h[ny, nx] = -z_b of a grid from the ``bathymetry`` config section
    (:func:`tsunami_io.bathymetry.elevation_at` at the cell centres; ``cache`` holds the
    rasters read, shared by the grids of one run)."""
    X, Y = np.meshgrid(spec.x_centres, spec.y_centres)
    h = -elevation_at(cfg, X, Y, base_dir, cache=cache)
    return np.ascontiguousarray(h, dtype=np.float64)
