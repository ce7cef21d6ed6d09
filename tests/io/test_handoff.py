"""Tests for the stage-to-stage handoff file (tsunami_io.handoff) and atomic writes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from tsunami_io.atomic import atomic_output, write_json_atomic
from tsunami_io.handoff import (
    CONVENTIONS,
    FORMAT_VERSION,
    Handoff,
    HandoffError,
    polyline_points,
    read_handoff,
    validate_handoff,
    write_handoff,
)

VERTICES = np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 400.0]])
SPACING = 70.0

# A field linear in t and s: interpolation (linear in both) must reproduce it.
A_T, A_S, A_0 = 0.002, -0.0005, 0.3


def _linear(t: np.ndarray, s: np.ndarray, a0: float = A_0) -> np.ndarray:
    return a0 + A_T * t[:, None] + A_S * s[None, :]


def _fields(t_end: float = 600.0, nt: int = 13) -> dict:
    x, y, s = polyline_points(VERTICES, SPACING)
    t = np.linspace(0.0, t_end, nt)
    bed = -20.0 + 0.01 * s
    eta = _linear(t, s)
    return {
        "time": t, "x": x, "y": y, "s": s, "bed": bed,
        "eta": eta, "u": _linear(t, s, 1.0), "v": _linear(t, s, -1.0),
    }


def _write(path: Path, **overrides) -> Path:
    f = _fields()
    kwargs = {
        "producer": "swe_stage", "resolution_m": 25.0, "crs": "local projected metres",
        "polyline": VERTICES, "s": f["s"],
    }
    args = {k: f[k] for k in ("time", "x", "y", "eta", "u", "v", "bed")}
    for key, value in overrides.items():
        (args if key in args else kwargs)[key] = value
    return write_handoff(path, **args, **kwargs)


@pytest.fixture()
def handoff_file(tmp_path: Path) -> Path:
    return _write(tmp_path / "stage1_to_stage2.nc")


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """Copy a valid handoff file to ``dst`` after ``edit(ds)`` (bypassing the writer)."""
    with xr.open_dataset(src, decode_times=False) as ds:
        ds = edit(ds.load())
        ds.to_netcdf(dst, format="NETCDF4")
    return dst


# ------------------------------------------------------------------------------- round trip


def test_round_trip_preserves_values_exactly(handoff_file: Path) -> None:
    f = _fields()
    h = read_handoff(handoff_file)
    assert isinstance(h, Handoff)
    for name in ("time", "x", "y", "s", "eta", "u", "v", "bed"):
        np.testing.assert_array_equal(getattr(h, name), f[name], err_msg=name)
        assert getattr(h, name).dtype == np.float64
    np.testing.assert_array_equal(h.depth, np.maximum(f["eta"] - f["bed"][None, :], 0.0))
    assert h.producer == "swe_stage"
    assert h.resolution_m == 25.0
    assert h.crs == "local projected metres"
    np.testing.assert_array_equal(h.polyline, VERTICES)
    assert h.source == str(handoff_file)
    assert not h.spherical


def test_file_is_netcdf4_with_cf_attributes(handoff_file: Path) -> None:
    with netCDF4.Dataset(handoff_file) as nc:
        assert nc.data_model == "NETCDF4"
        assert nc.Conventions == CONVENTIONS == "CF-1.8"
        assert nc.handoff_format_version == FORMAT_VERSION == "1"
        for key in ("producer", "resolution_m", "crs", "polyline", "title", "history"):
            assert key in nc.ncattrs(), key
        assert json.loads(nc.polyline) == VERTICES.tolist()
        assert set(nc.dimensions) == {"time", "point"}
        expected = {
            "time": ("s", "time"),
            "x": ("m", "projection_x_coordinate"),
            "y": ("m", "projection_y_coordinate"),
            "s": ("m", None),
            "eta": ("m", "water_surface_height_above_reference_datum"),
            "u": ("m s-1", "barotropic_eastward_sea_water_velocity"),
            "v": ("m s-1", "barotropic_northward_sea_water_velocity"),
            "depth": ("m", "sea_floor_depth_below_sea_surface"),
            "bed": ("m", None),
        }
        for name, (units, standard_name) in expected.items():
            var = nc.variables[name]
            assert var.units == units, name
            assert var.long_name, name
            assert getattr(var, "standard_name", None) == standard_name, name
            assert "_FillValue" not in var.ncattrs(), name
        for name in ("eta", "u", "v", "depth"):
            assert nc.variables[name].dimensions == ("time", "point")
        assert nc.variables["bed"].dimensions == ("point",)


def test_spherical_frame_uses_degrees_and_great_circle_s(tmp_path: Path) -> None:
    verts = np.array([[140.0, 38.0], [140.1, 38.0], [140.1, 38.05]])
    x, y, s = polyline_points(verts, 2000.0, spherical=True)
    t = np.array([0.0, 60.0])
    zeros = np.zeros((2, x.size))
    path = write_handoff(tmp_path / "ll.nc", t, x, y, zeros, zeros, zeros, -np.ones(x.size),
                         producer="swe_stage", resolution_m=900.0, crs="WGS84 lon/lat",
                         polyline=verts)
    h = read_handoff(path)
    assert h.spherical
    with netCDF4.Dataset(path) as nc:
        assert nc.variables["x"].units == "degrees_east"
        assert nc.variables["y"].units == "degrees_north"
        assert nc.variables["x"].standard_name == "longitude"
    # 0.1 degree of longitude at 38N, then 0.05 degree of latitude (~ 8.76 km + 5.56 km).
    # default s: great-circle steps between the points (linear in lon/lat within a segment)
    np.testing.assert_allclose(h.s[-1], s[-1], rtol=1e-6)
    assert 14_000 < h.s[-1] < 14_700
    s_edge = h.require_edge([[140.05, 38.0], [140.1, 38.025]], tol=1.0)
    s_vertex = s[np.flatnonzero((x == 140.1) & (y == 38.0))[0]]
    np.testing.assert_allclose(s_edge, [s_vertex / 2, (s_vertex + s[-1]) / 2], rtol=1e-3)
    with pytest.raises(HandoffError, match="point 0"):
        h.require_edge([[140.05, 38.001]], tol=50.0)  # ~111 m north of the line


def test_attrs_add_title_and_history_but_not_reserved(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.nc", attrs={"title": "Test case", "history": "made by a test",
                                            "source_case": "bp4"})
    h = read_handoff(path)
    assert h.attrs["title"] == "Test case"
    assert h.attrs["source_case"] == "bp4"
    assert h.attrs["history"].endswith("made by a test")
    assert "write_handoff" in h.attrs["history"].splitlines()[0]
    with pytest.raises(HandoffError, match="'handoff_format_version'"):
        _write(tmp_path / "b.nc", attrs={"handoff_format_version": "2"})
    assert not (tmp_path / "b.nc").exists()


# ------------------------------------------------------------------------------- atomicity


def test_failed_write_leaves_no_file_and_no_temporary(tmp_path: Path, monkeypatch) -> None:
    def boom(self, path, *args, **kwargs):
        Path(path).write_bytes(b"half a netCDF file")  # a partial file at the temp name
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", boom)
    target = tmp_path / "out" / "handoff.nc"
    with pytest.raises(OSError, match="disk full"):
        _write(target)
    assert not target.exists()
    assert list(target.parent.iterdir()) == []


def test_failed_write_keeps_the_previous_file(handoff_file: Path, monkeypatch) -> None:
    before = handoff_file.read_bytes()

    def boom(self, path, *args, **kwargs):
        Path(path).write_bytes(b"junk")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", boom)
    with pytest.raises(RuntimeError):
        _write(handoff_file)
    assert handoff_file.read_bytes() == before
    assert sorted(p.name for p in handoff_file.parent.iterdir()) == [handoff_file.name]


def test_invalid_arrays_write_nothing(tmp_path: Path) -> None:
    f = _fields()
    target = tmp_path / "bad.nc"
    with pytest.raises(HandoffError):
        _write(target, u=np.where(f["u"] > 0, np.nan, f["u"]))
    assert list(tmp_path.iterdir()) == []


def test_atomic_output_replaces_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "er" / "file.txt"
    with atomic_output(target) as tmp:
        assert tmp.parent == target.parent
        assert tmp.name.startswith(f".{target.name}.tmp-{os.getpid()}-")
        assert not target.exists()
        tmp.write_text("one")
    assert target.read_text() == "one"
    with pytest.raises(KeyError), atomic_output(target) as tmp:
        tmp.write_text("two")
        raise KeyError("fail")
    assert target.read_text() == "one"
    assert [p.name for p in target.parent.iterdir()] == ["file.txt"]


def test_atomic_output_requires_the_writer_to_create_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError), atomic_output(tmp_path / "x.bin"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_write_json_atomic(tmp_path: Path) -> None:
    path = write_json_atomic(tmp_path / "sub" / "summary.json", {"a": 1, "b": [1.5, "x"]})
    assert json.loads(path.read_text()) == {"a": 1, "b": [1.5, "x"]}
    assert path.read_text().endswith("\n")
    with pytest.raises(TypeError):
        write_json_atomic(tmp_path / "sub" / "bad.json", {"a": object()})
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "sub" / "nan.json", {"a": float("nan")})
    assert sorted(p.name for p in path.parent.iterdir()) == ["summary.json"]


# ------------------------------------------------------------------------------- validation


def test_missing_eta_is_refused_naming_variable_and_file(handoff_file: Path) -> None:
    bad = _rewrite(handoff_file, handoff_file.with_name("no_eta.nc"),
                   lambda ds: ds.drop_vars("eta"))
    with pytest.raises(HandoffError) as err:
        read_handoff(bad)
    assert "'eta'" in str(err.value) and "missing" in str(err.value)
    assert "no_eta.nc" in str(err.value)


def test_nan_in_u_is_refused(tmp_path: Path, handoff_file: Path) -> None:
    f = _fields()
    u = f["u"].copy()
    u[3, 2] = np.nan
    with pytest.raises(HandoffError, match=r"variable 'u' .*non-finite.*\(3, 2\)"):
        _write(tmp_path / "nan_u.nc", u=u)

    def poke(ds):
        ds["u"][3, 2] = np.nan
        return ds

    bad = _rewrite(handoff_file, tmp_path / "nan_u_file.nc", poke)
    with pytest.raises(HandoffError, match=r"nan_u_file\.nc: variable 'u'"):
        read_handoff(bad)


def test_decreasing_time_is_refused(tmp_path: Path, handoff_file: Path) -> None:
    f = _fields()
    t = f["time"].copy()
    t[5], t[6] = t[6], t[5]
    with pytest.raises(HandoffError, match="variable 'time' is not strictly increasing"):
        _write(tmp_path / "t.nc", time=t)
    bad = _rewrite(handoff_file, tmp_path / "t_file.nc",
                   lambda ds: ds.assign_coords(time=ds["time"].copy(data=ds["time"].values[::-1])))
    with pytest.raises(HandoffError, match=r"t_file\.nc: variable 'time' is not strictly"):
        read_handoff(bad)


def test_wrong_shape_is_refused(tmp_path: Path, handoff_file: Path) -> None:
    f = _fields()
    with pytest.raises(HandoffError, match=r"variable 'eta' has shape \(13, 5\), expected"):
        _write(tmp_path / "shape.nc", eta=f["eta"][:, :5])
    with pytest.raises(HandoffError, match="variable 'bed' has shape"):
        _write(tmp_path / "shape.nc", bed=f["bed"][:-1])
    bad = _rewrite(handoff_file, tmp_path / "dims.nc", lambda ds: ds.transpose("point", "time"))
    with pytest.raises(HandoffError, match=r"variable 'eta' has dimensions \('point', 'time'\)"):
        read_handoff(bad)
    assert not (tmp_path / "shape.nc").exists()


def test_wrong_units_and_attributes_are_refused(tmp_path: Path, handoff_file: Path) -> None:
    def kmh(ds):
        ds["v"].attrs["units"] = "km/h"
        return ds

    with pytest.raises(HandoffError, match=r"variable 'v' has units 'km/h', expected 'm s-1'"):
        read_handoff(_rewrite(handoff_file, tmp_path / "units.nc", kmh))

    def version(ds):
        ds.attrs["handoff_format_version"] = "2"
        return ds

    with pytest.raises(HandoffError, match="'handoff_format_version'"):
        read_handoff(_rewrite(handoff_file, tmp_path / "v2.nc", version))

    def no_crs(ds):
        del ds.attrs["crs"]
        return ds

    with pytest.raises(HandoffError, match="global attribute 'crs' is missing"):
        read_handoff(_rewrite(handoff_file, tmp_path / "nocrs.nc", no_crs))

    with pytest.raises(HandoffError, match="'crs'"):
        _write(tmp_path / "crs.nc", crs="WGS84 lon/lat", spherical=False)


def test_negative_depth_and_missing_file_are_refused(tmp_path: Path) -> None:
    f = _fields()
    with pytest.raises(HandoffError, match="variable 'depth' is negative"):
        _write(tmp_path / "d.nc", depth=-np.ones_like(f["eta"]))
    with pytest.raises(HandoffError, match="does not exist"):
        read_handoff(tmp_path / "nowhere.nc")
    junk = tmp_path / "junk.nc"
    junk.write_text("not netcdf")
    with pytest.raises(HandoffError, match="cannot be opened"):
        read_handoff(junk)


def test_validate_handoff_on_dataset(handoff_file: Path) -> None:
    with xr.open_dataset(handoff_file, decode_times=False) as ds:
        validate_handoff(ds.load())
        with pytest.raises(HandoffError, match=r"<dataset>: variable 'bed' is missing"):
            validate_handoff(ds.drop_vars("bed"))
        with pytest.raises(HandoffError, match=r"mine: variable 's' has units"):
            validate_handoff(ds.assign_coords(s=ds["s"].assign_attrs(units="km")), "mine")


# ---------------------------------------------------------------------------- interpolation


def test_at_time_is_linear_and_exact_at_samples(handoff_file: Path) -> None:
    h = read_handoff(handoff_file)
    for t in (0.0, 17.3, 50.0, 333.3, 599.99, 600.0):
        got = h.at_time(t)
        np.testing.assert_allclose(got["eta"], _linear(np.array([t]), h.s)[0],
                                   rtol=0, atol=1e-13)
        np.testing.assert_allclose(got["u"], _linear(np.array([t]), h.s, 1.0)[0],
                                   rtol=0, atol=1e-13)
        np.testing.assert_array_equal(got["bed"], h.bed)
    np.testing.assert_array_equal(h.at_time(h.time[4])["eta"], h.eta[4])
    np.testing.assert_array_equal(h.at_time(h.time[-1])["v"], h.v[-1])


def test_sample_is_linear_in_time_and_along_s(handoff_file: Path) -> None:
    h = read_handoff(handoff_file)
    sq = np.linspace(h.s[0], h.s[-1], 57)
    for t in (0.0, 123.4, 600.0):
        got = h.sample(t, sq)
        expect = A_0 + A_T * t + A_S * sq
        np.testing.assert_allclose(got["eta"], expect, rtol=0, atol=1e-13)
        np.testing.assert_allclose(got["bed"], -20.0 + 0.01 * sq, rtol=0, atol=1e-12)
        assert got["eta"].shape == sq.shape
    scalar = h.sample(10.0, 200.0)
    assert np.ndim(scalar["eta"]) == 0
    assert float(scalar["eta"]) == pytest.approx(A_0 + A_T * 10.0 + A_S * 200.0, abs=1e-13)


def test_no_extrapolation(handoff_file: Path) -> None:
    h = read_handoff(handoff_file)
    with pytest.raises(HandoffError, match=r"covers t = 0\.\.600 s; t = 600\.5 s is outside"):
        h.at_time(600.5)
    with pytest.raises(HandoffError, match="outside"):
        h.at_time(-1.0)
    with pytest.raises(HandoffError, match=r"covers s = 0\.\.700 m .* s = 701 m is outside"):
        h.sample(10.0, [0.0, 701.0])
    with pytest.raises(HandoffError):
        h.sample(700.0, [0.0])
    # float noise at the ends is not a refusal
    h.at_time(600.0 * (1 + 1e-13))
    h.sample(600.0, 700.0 * (1 + 1e-13))


# -------------------------------------------------------------------------------- coverage


def test_require_coverage_messages(handoff_file: Path) -> None:
    h = read_handoff(handoff_file)
    h.require_coverage(0.0, 600.0)
    h.require_coverage(100.0, 200.0, 50.0, 700.0)
    with pytest.raises(HandoffError) as err:
        h.require_coverage(0.0, 900.0)
    assert str(err.value) == (
        f"handoff file {handoff_file} covers t = 0..600 s but the run needs 0..900 s"
    )
    with pytest.raises(HandoffError, match=r"covers s = 0\.\.700 m along its polyline but "
                                           r"mps_core runup needs 0\.\.800 m"):
        h.require_coverage(0.0, 600.0, 0.0, 800.0, consumer="mps_core runup")
    with pytest.raises(HandoffError, match="needs -5..700 m"):
        h.require_coverage(0.0, 600.0, s_start=-5.0)
    with pytest.raises(ValueError):
        h.require_coverage(0.0, float("nan"))
    with pytest.raises(ValueError):
        h.require_coverage(600.0, 0.0)


def test_require_edge(handoff_file: Path) -> None:
    h = read_handoff(handoff_file)
    edge = np.array([[10.0, 0.2], [300.0, 0.0], [299.7, 250.0], [300.0, 400.0]])
    s = h.require_edge(edge, tol=0.5)
    np.testing.assert_allclose(s, [10.0, 300.0, 550.0, 700.0], atol=1e-9)
    bad = np.vstack([edge, [[250.0, 250.0], [0.0, 50.0]]])
    with pytest.raises(HandoffError) as err:
        h.require_edge(bad, tol=0.5, consumer="stage 3")
    msg = str(err.value)
    assert "point 4 (250, 250)" in msg and "stage 3's edge" in msg
    assert "lies 50 m" in msg and "tolerance 0.5 m" in msg and str(handoff_file) in msg
    with pytest.raises(ValueError):
        h.require_edge(edge, tol=float("nan"))


# --------------------------------------------------------------------------- polyline points


def test_polyline_points_spacing_and_endpoints() -> None:
    x, y, s = polyline_points(VERTICES, SPACING)
    pts = np.column_stack([x, y])
    np.testing.assert_array_equal(pts[0], VERTICES[0])
    np.testing.assert_array_equal(pts[-1], VERTICES[-1])
    # every vertex is a point, exactly, and its s is the length up to it
    for vert, s_vert in zip(VERTICES, (0.0, 300.0, 700.0), strict=True):
        hit = np.flatnonzero(np.all(pts == vert, axis=1))
        assert hit.size == 1
        assert s[hit[0]] == s_vert
    steps = np.hypot(np.diff(x), np.diff(y))
    np.testing.assert_allclose(steps, np.diff(s), rtol=1e-12)
    assert np.all(steps <= SPACING * (1 + 1e-12))
    assert np.all(steps > 0.75 * SPACING)  # 300/5 = 60 and 400/6 = 66.7
    assert np.all(np.diff(s) > 0)
    assert x.size == 1 + 5 + 6


def test_polyline_points_edge_cases() -> None:
    x, y, s = polyline_points([[0, 0], [10, 0]], 100.0)  # spacing longer than the line
    np.testing.assert_array_equal(x, [0.0, 10.0])
    np.testing.assert_array_equal(s, [0.0, 10.0])
    x, _, s = polyline_points([[0, 0], [100, 0]], 25.0)  # exact division: no sliver
    np.testing.assert_array_equal(x, [0.0, 25.0, 50.0, 75.0, 100.0])
    x, _, s = polyline_points([[0, 0], [0, 0], [50, 0]], 25.0)  # repeated vertex dropped
    np.testing.assert_array_equal(s, [0.0, 25.0, 50.0])
    for bad in ([[0, 0]], [[0, 0], [0, 0]], [[0, 0, 0], [1, 1, 1]]):
        with pytest.raises(ValueError):
            polyline_points(bad, 1.0)
    with pytest.raises(ValueError):
        polyline_points([[0, 0], [1, 0]], 0.0)
