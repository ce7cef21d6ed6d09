"""The shared CF conventions and run.json writer give every stage the same file layout."""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from tsunami_io.cf import global_attributes, netcdf_encoding, write_dataset
from tsunami_io.runjson import write_run_json


def test_products_written_with_cf_attributes_and_nan_fill(tmp_path):
    ds = xr.Dataset({"eta_max": (("y", "x"), np.array([[0.5, np.nan]]), {"units": "m"})},
                    coords={"x": ("x", [0.0, 1.0]), "y": ("y", [0.0])},
                    attrs=global_attributes("t", "local projected metres", "src", "prod"))
    enc = netcdf_encoding(ds)
    assert enc["eta_max"]["_FillValue"] is not None and np.isnan(enc["eta_max"]["_FillValue"])
    assert enc["x"] == {"_FillValue": None}
    path = write_dataset(ds, tmp_path / "p.nc")
    assert [p.name for p in tmp_path.iterdir()] == ["p.nc"]  # no temporary left
    with xr.open_dataset(path) as back:
        assert back.attrs["Conventions"] == "CF-1.8"
        assert back.attrs["crs"] == "local projected metres"
        assert back.attrs["history"].endswith(" prod")
        assert "_FillValue" not in back["x"].attrs
        np.testing.assert_array_equal(back["eta_max"].values, [[0.5, np.nan]])


def test_run_json_is_strict_json_with_non_finite_as_null(tmp_path):
    path = write_run_json(tmp_path / "run.json",
                          {"a": np.float64(np.inf), "b": np.arange(2), "c": tmp_path})
    data = json.loads(path.read_text())
    assert data == {"a": None, "b": [0, 1], "c": str(tmp_path)}
