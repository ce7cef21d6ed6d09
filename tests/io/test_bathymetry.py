"""The shared bathymetry sources (tsunami_io.bathymetry): elevation_at of every kind of the
stage-1 mapping, a raster never extrapolated, and stage 1's depth the negative of it."""

from __future__ import annotations

import os

import numpy as np
import pytest
import xarray as xr

from tsunami_io import bathymetry as B


def _plane_dem(path, xs, ys, a=0.1, b=-0.02, c=-3.0, name="elevation"):
    """A GEBCO-style raster of the plane E = a x + b y + c (bilinear interpolation is
    exact on it)."""
    X, Y = np.meshgrid(xs, ys)
    xr.Dataset({name: (("y", "x"), a * X + b * Y + c)},
               coords={"x": xs, "y": ys}).to_netcdf(path)
    return lambda x, y: a * x + b * y + c


def test_elevation_of_a_generator_is_minus_its_depth():
    cfg = {"kind": "plane_beach", "depth": 2.0, "cot_beta": 10.0, "shoreline_x": 5.0}
    x = np.linspace(-10.0, 40.0, 51)
    y = np.zeros_like(x)
    z = B.elevation_at(cfg, x, y)
    np.testing.assert_array_equal(z, -B.plane_beach(x, y, depth=2.0, cot_beta=10.0,
                                                    shoreline_x=5.0))
    assert z.max() == pytest.approx(1.5) and z.min() == -2.0


def test_file_elevation_is_bilinear_minus_the_datum_at_any_point(tmp_path):
    xs, ys = np.linspace(0.0, 10.0, 11), np.linspace(-2.0, 3.0, 6)
    plane = _plane_dem(tmp_path / "dem.nc", xs, ys)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0.0, 10.0, 200), rng.uniform(-2.0, 3.0, 200)
    cfg = {"kind": "file", "path": "dem.nc", "datum": 0.5}
    z = B.elevation_at(cfg, x, y, base_dir=tmp_path)
    np.testing.assert_allclose(z, plane(x, y) - 0.5, atol=1e-12)


def test_points_outside_the_raster_are_refused_naming_the_file(tmp_path):
    xs, ys = np.linspace(0.0, 10.0, 11), np.linspace(0.0, 5.0, 6)
    _plane_dem(tmp_path / "small_dem.nc", xs, ys)
    cfg = {"kind": "file", "path": str(tmp_path / "small_dem.nc")}
    with pytest.raises(B.BathymetryError, match=r"small_dem\.nc.*outside the raster"):
        B.elevation_at(cfg, np.array([5.0, 10.5]), np.array([1.0, 1.0]))
    with pytest.raises(B.BathymetryError, match="non-finite coordinate"):
        B.elevation_at(cfg, np.array([np.nan]), np.array([1.0]))


def test_a_rewritten_file_is_read_again(tmp_path):
    xs, ys = np.linspace(0.0, 1.0, 3), np.linspace(0.0, 1.0, 3)
    path = tmp_path / "dem.nc"
    _plane_dem(path, xs, ys, c=1.0)
    cfg = {"kind": "file", "path": str(path)}
    assert B.elevation_at(cfg, 0.0, 0.0) == pytest.approx(1.0)
    path.unlink()
    _plane_dem(path, xs, ys, c=-4.0)
    os.utime(path, ns=(1, 1))  # a different modification time even on a coarse clock
    assert B.elevation_at(cfg, 0.0, 0.0) == pytest.approx(-4.0)


def test_nthmp_bp07_elevation_is_minus_the_monai_depth_at_its_nodes():
    from tsunami_io.nthmp import bp07_bathymetry

    b = bp07_bathymetry()
    X, Y = np.meshgrid(b.x[::40], b.y[::40])
    z = B.elevation_at({"kind": "nthmp_bp07"}, X, Y)
    np.testing.assert_allclose(z, -b.depth[::40, ::40], atol=1e-12)


def test_unknown_kind_is_refused_naming_it():
    with pytest.raises(B.BathymetryError, match="unknown kind 'lava'"):
        B.elevation_at({"kind": "lava"}, 0.0, 0.0)


def test_stage1_depth_on_grid_is_minus_the_shared_elevation_and_reexports_it(tmp_path):
    from swe_stage import bathymetry as SB
    from swe_stage import nthmp as SN
    from swe_stage.grid import GridSpec
    from tsunami_io import nthmp as N

    assert SB.BathymetryError is B.BathymetryError and SB.read_netcdf is B.read_netcdf
    assert SN.bp07_bathymetry is N.bp07_bathymetry and SN.__all__ == N.__all__
    xs, ys = np.linspace(0.0, 100.0, 21), np.linspace(0.0, 50.0, 11)
    _plane_dem(tmp_path / "dem.nc", xs, ys)
    spec = GridSpec(name="g", nx=10, ny=5, dx=10.0, dy=10.0, x0=0.0, y0=0.0)
    X, Y = np.meshgrid(spec.x_centres, spec.y_centres)
    for cfg in ({"kind": "file", "path": "dem.nc", "datum": 1.0},
                {"kind": "conical_island", "depth": 1.0, "xc": 50.0, "yc": 25.0,
                 "base_radius": 20.0, "top_radius": 5.0, "height": 2.0}):
        h = SB.depth_on_grid(spec, cfg, tmp_path)
        np.testing.assert_array_equal(h, -B.elevation_at(cfg, X, Y, tmp_path))
