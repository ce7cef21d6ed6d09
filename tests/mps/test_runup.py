"""Stage 2 from the Python API (mps_core.runup): a run-up domain built from a handoff file
and a terrain source writes the stage-1 vocabulary, balances the volume the handoff carries
through its edge, restarts bit for bit, hands stage 3 the level and velocity it sees, and
refuses bad input naming the key or file before any work."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from mps_core.boundaries.channel import open_channel
from mps_core.case import CaseConfigError
from mps_core.handoff_sampler import HandoffSampler
from mps_core.params import Params, sound_speed_for_depth
from mps_core.runup import build, load_restart, make_simulation, run_runup, validate
from mps_core.simulation import Simulation
from tsunami_io.handoff import read_handoff, write_handoff

L0 = 0.05
H = 0.5


def _handoff(path, U=0.5, t_end=10.0, eta=0.0, fmt=None):
    """A handoff on the edge x = 0, y = -1..1 of still water H deep (bed -H) carrying a
    current U along +x."""
    times = np.arange(0.0, t_end + 0.25, 0.5)
    y = np.linspace(-1.0, 1.0, 5)
    x = np.zeros_like(y)
    shape = (times.size, y.size)
    write_handoff(path, time=times, x=x, y=y, eta=np.full(shape, eta), u=np.full(shape, U),
                  v=np.zeros(shape), bed=np.full(y.size, -H), producer="test",
                  resolution_m=L0, crs="local projected metres",
                  polyline=np.column_stack([x[[0, -1]], y[[0, -1]]]))
    return path


def _section(**kw):
    base = {"l0": L0, "length": 2.0, "dim": 2, "edge": {"inland": "right"},
            "terrain": {"kind": "flat", "depth": H}, "end_time": 0.6,
            "gauges": [{"name": "mid", "x": 1.0, "y": 0.0}],
            "handoff": {"polyline": [[1.5, -1.0], [1.5, 1.0]], "interval": 0.1},
            "output": {"progress": False}}
    base.update(kw)
    return validate(base)


def test_a_runup_writes_the_stage1_vocabulary_and_balances_the_volume_through_its_edge(
        tmp_path):
    h = _handoff(tmp_path / "h.nc")
    cfg = _section(end_time=2.5, outflow={"kind": "level", "speed": 0.5})
    runup = build(cfg, {}, tmp_path, h, name="flat")
    sim = make_simulation(runup)
    summary = run_runup(runup, sim, tmp_path / "out")
    balance = summary["mass_balance"]
    inflow, outflow = balance["edges"]
    # the handoff carries U H t per metre of width in; the level outflow as much out
    assert inflow["flux_volume"] == pytest.approx(0.5 * H * 2.5, rel=1e-9)
    # the change of the fluid volume in the domain against the volume through the edges
    assert abs(balance["relative_difference"]) < 0.02
    with xr.open_dataset(tmp_path / "out" / "products.nc") as ds:
        assert {"eta_max", "flow_depth_max", "speed_max", "arrival_time", "bed"} <= set(ds)
        depth = ds["flow_depth_max"].values
        assert np.nanmin(depth) > 0.9 * H  # the surge raised the level everywhere
        assert np.nanmax(ds["speed_max"].values) > 0.3
    with xr.open_dataset(tmp_path / "out" / "gauges.nc") as ds:
        assert list(ds["gauge"].values) == ["mid"]
    stage3 = read_handoff(tmp_path / "out" / "handoff_stage3.nc")
    assert stage3.producer == "mps_core runup"
    assert stage3.time.size >= 20
    assert (tmp_path / "out" / "run.json").is_file()


def test_a_runup_restarted_from_a_checkpoint_continues_bit_for_bit(tmp_path):
    h = _handoff(tmp_path / "h.nc")
    cfg = _section(end_time=0.4, output={"progress": False, "checkpoint_interval": 0.2})
    a = build(cfg, {}, tmp_path, h)
    sim_a = make_simulation(a)
    run_runup(a, sim_a, tmp_path / "a")
    first = sorted((tmp_path / "a" / "checkpoints").iterdir())[0]
    b = build(cfg, {}, tmp_path, h)
    sim_b = make_simulation(b)
    info = load_restart(b, sim_b, first)
    assert 0.19 < info["time"] < 0.21
    run_runup(b, sim_b, tmp_path / "b", restart=info)
    ia, ib = np.argsort(sim_a.particles.gid), np.argsort(sim_b.particles.gid)
    for name in ("gid", "x", "v", "p"):
        np.testing.assert_array_equal(getattr(sim_a.particles, name)[ia],
                                      getattr(sim_b.particles, name)[ib], err_msg=name)
    with xr.open_dataset(tmp_path / "a" / "products.nc") as pa, \
            xr.open_dataset(tmp_path / "b" / "products.nc") as pb:
        np.testing.assert_array_equal(pa["eta_max"].values, pb["eta_max"].values)


def test_the_stage3_handoff_of_a_steady_uniform_flow_is_the_imposed_level_and_velocity():
    U = 0.5
    params = Params(l0=L0, dim=2, c=sound_speed_for_depth(H), rebuild="auto")
    pt, strips, params = open_channel(params, H, 2.0, U)
    sim = Simulation(pt, params, boundaries=strips)
    frame = strips[0].forcing  # noqa: F841 (constant forcing: the channel's own frame)
    from mps_core.boundaries import EdgeFrame

    edge = EdgeFrame.from_polyline([[0.0, -1.0], [0.0, 1.0]], inland="right")
    sampler = HandoffSampler([[1.0, -1.0], [1.0, 1.0]], edge, spacing=0.1, interval=0.1,
                             l0=L0, dim=2, bed=lambda x, y: np.zeros_like(x), s_slice=0.0,
                             start=1.0)
    while sim.time < 3.0 - 1e-9:
        sim.run(sim.time + 0.05)
        if sim.time >= 1.0 - 1e-9:
            sampler.record(sim.particles, sim.time)
    values = sampler.values()
    assert np.mean(values["eta"]) == pytest.approx(H, rel=0.03)
    assert np.mean(values["u"]) == pytest.approx(U, rel=0.03)
    assert abs(np.mean(values["v"])) < 1e-12


# refusals --------------------------------------------------------------------------------
def _refused(tmp_path, key, section=None, handoff=None, stage1=None):
    h = handoff if handoff is not None else _handoff(tmp_path / "h.nc")
    with pytest.raises(CaseConfigError) as err:
        build(section if section is not None else _section(), stage1 or {}, tmp_path, h)
    assert err.value.key == key, str(err.value)
    assert not (tmp_path / "out").exists()
    return str(err.value)


def test_a_handoff_that_does_not_cover_the_run_window_is_refused(tmp_path):
    msg = _refused(tmp_path, "--inflow", _section(end_time=20.0))
    assert "covers t = 0..10 s" in msg


def test_a_missing_handoff_and_one_of_another_format_version_are_refused(tmp_path):
    _refused(tmp_path, "--inflow", handoff=tmp_path / "none.nc")
    path = _handoff(tmp_path / "v.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs["handoff_format_version"] = "99"
    ds.to_netcdf(tmp_path / "v99.nc")
    assert "format" in _refused(tmp_path, "--inflow", handoff=tmp_path / "v99.nc")


def test_a_handoff_with_nan_is_refused(tmp_path):
    path = _handoff(tmp_path / "n.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    eta = ds["eta"].values.copy()
    eta[3, 2] = np.nan
    ds["eta"].values = eta
    ds.to_netcdf(tmp_path / "nan.nc", encoding={"eta": {"_FillValue": None}})
    _refused(tmp_path, "--inflow", handoff=tmp_path / "nan.nc")


def test_a_domain_outside_the_dem_and_a_missing_dem_are_refused(tmp_path):
    x = np.linspace(-1.0, 1.0, 21)
    y = np.linspace(-1.0, 1.0, 21)
    dem = xr.Dataset({"elevation": (("y", "x"), np.full((21, 21), -H))},
                     coords={"x": x, "y": y})
    dem.to_netcdf(tmp_path / "dem.nc")
    terrain = {"kind": "file", "path": "dem.nc"}
    assert "dem.nc" in _refused(tmp_path, "stage2.terrain", _section(terrain=terrain))
    _refused(tmp_path, "stage2.terrain", _section(terrain={"kind": "file", "path": "no.nc"}))


def test_l0_too_coarse_for_the_water_at_the_edge_is_refused(tmp_path):
    assert "3" in _refused(tmp_path, "stage2.l0", _section(l0=0.2, length=2.0))


def test_bad_stage2_keys_are_refused_naming_them():
    with pytest.raises(CaseConfigError) as err:
        validate({"l0": float("nan"), "length": 2.0})
    assert err.value.key == "stage2.l0"
    with pytest.raises(CaseConfigError) as err:
        validate({"l0": 0.05})
    assert err.value.key == "stage2.length"
    with pytest.raises(CaseConfigError) as err:
        validate({"l0": 0.05, "length": 1.0, "handoff": {"polyline": [[0.0, 0.0]]}})
    assert err.value.key == "stage2.handoff.polyline"
    with pytest.raises(CaseConfigError) as err:
        validate({"l0": 0.05, "length": 1.0, "lenght": 2.0})
    assert err.value.key == "stage2" and "lenght" in str(err.value)


def test_a_handoff_that_does_not_cover_the_domains_edge_is_refused(tmp_path):
    # the handoff's polyline runs y = -1..1 (s = 0..2 m); a 3D domain reaching s = 2.5 m
    msg = _refused(tmp_path, "stage2.edge",
                   _section(dim=3, length=0.5, edge={"inland": "right", "s_range": [0.0, 2.5]},
                            gauges=[], handoff=None))
    assert "not covered by the handoff polyline" in msg
