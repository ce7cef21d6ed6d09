"""CF-1.8 conventions shared by the netCDF products of every stage.

Every gridded product, gauge file and snapshot file carries the same global attributes
(``Conventions``, ``title``, ``institution``, ``source``, ``crs``, ``history``) and the same
encoding (zlib level 4, NaN as the fill value of floating variables, no fill value on
coordinates), so that a comparison of two stages' rasters is a subtraction and ncview, GMT,
QGIS and Panoply read both alike (``docs/outputs.md``).
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from tsunami_io.atomic import atomic_output

CONVENTIONS = "CF-1.8"
INSTITUTION = "tsunami-pipeline"


def global_attributes(title: str, crs: str, source: str, producer: str,
                      extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The global attributes of a product file: CF conventions, ``title``, ``source`` (the
    scheme that made it), ``crs`` and a ``history`` line stamped now by ``producer``."""
    attrs = {"Conventions": CONVENTIONS, "title": title, "institution": INSTITUTION,
             "source": source, "crs": crs,
             "history": f"{datetime.now(UTC).isoformat(timespec='seconds')} {producer}"}
    if extra:
        attrs.update(extra)
    return attrs


def netcdf_encoding(ds: xr.Dataset) -> dict[str, dict[str, Any]]:
    """Per-variable encoding: zlib level 4, NaN fill on floating data variables, no fill
    value on coordinates (CF forbids missing coordinate values)."""
    enc: dict[str, dict[str, Any]] = {}
    for name, var in ds.data_vars.items():
        e: dict[str, Any] = {"zlib": True, "complevel": 4}
        if np.issubdtype(var.dtype, np.floating):
            e["_FillValue"] = np.nan
        enc[str(name)] = e
    for name in ds.coords:
        enc[str(name)] = {"_FillValue": None}
    return enc


def write_dataset(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write ``ds`` as NETCDF4 to ``path`` through a temporary file and a rename."""
    with atomic_output(path) as tmp:
        ds.to_netcdf(tmp, format="NETCDF4", encoding=netcdf_encoding(ds))
    return Path(path)
