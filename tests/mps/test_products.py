"""Stage-2 products, gauges and the stage-3 handoff from synthetic particles (no simulation):
still water on a lattice, a uniform current in a rotated frame, moving fronts, and the
layouts against the datasets that ``swe_stage.io`` builds (tests may import both stages)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from mps_core.boundaries.frame import EdgeFrame
from mps_core.gauges import ParticleGauges
from mps_core.handoff_sampler import HandoffSampler
from mps_core.particles import FLUID, WALL, Particles
from mps_core.products import ColumnStats, ProductRaster
from tsunami_io.handoff import read_handoff

pytestmark = pytest.mark.usefixtures("one_numba_thread")

CRS = "local projected metres"
L0 = 0.1
LENGTH = 4.0
S_RANGE = (0.0, 2.0)
BED_Z = -1.0  # flat bed, elevation above the datum
LEVEL = 0.0  # still-water level
H = LEVEL - BED_Z
U_WORLD = np.array([1.2, -0.5])  # stage-1 velocity, |U| = 1.3


def flat_bed(x, y):
    return np.full(np.shape(x), BED_Z)


def frame_at(angle_deg: float, origin=(100.0, 50.0)) -> EdgeFrame:
    """Edge from ``origin`` along ``angle_deg`` (from +x), inland on its left."""
    a = math.radians(angle_deg)
    o = np.asarray(origin, float)
    return EdgeFrame.from_polyline([o, o + 10.0 * np.array([math.cos(a), math.sin(a)])],
                                   inland="left")


def lattice(dim: int, *, x_max: float = LENGTH, level: float = LEVEL, s_slice: float = 0.0
            ) -> np.ndarray:
    """Fluid lattice positions, spacing L0, from the bed to a top particle at level - l0/2:
    3D (X, s, z) over 0..x_max x S_RANGE, 2D (X, z)."""
    X = (np.arange(int(round(x_max / L0))) + 0.5) * L0
    z = BED_Z + (np.arange(int(round((level - BED_Z) / L0))) + 0.5) * L0
    if dim == 2:
        XX, ZZ = np.meshgrid(X, z, indexing="ij")
        return np.column_stack([XX.ravel(), ZZ.ravel()])
    s = S_RANGE[0] + (np.arange(int(round((S_RANGE[1] - S_RANGE[0]) / L0))) + 0.5) * L0
    XX, SS, ZZ = np.meshgrid(X, s, z, indexing="ij")
    return np.column_stack([XX.ravel(), SS.ravel(), ZZ.ravel()])


def particles_moving(pos: np.ndarray, frame: EdgeFrame, u_world, *, w: float = 0.3,
                     walls: bool = True) -> Particles:
    """Fluid at ``pos`` moving at the stage-1 horizontal velocity ``u_world`` (and a vertical
    ``w``, which no product reads), over a layer of wall particles that move fast (and must
    be ignored)."""
    dim = pos.shape[1]
    us, un = frame.rotate(*u_world)
    p = Particles.from_positions(pos, FLUID)
    p.v[:, 0] = un
    if dim == 3:
        p.v[:, 1] = us
    p.v[:, -1] = w
    if not walls:
        return p
    wall_pos = pos[np.isclose(pos[:, -1], pos[:, -1].min())].copy()
    wall_pos[:, -1] = BED_Z - 0.5 * L0 + 10.0  # far above the water: a wrong kind filter
    wall = Particles.from_positions(wall_pos, WALL)  # would raise eta
    wall.v[:, 0] = 50.0
    return Particles.concatenate([p, wall])


def raster(frame: EdgeFrame, dim: int = 3, **kw) -> ProductRaster:
    return ProductRaster(frame, l0=L0, dim=dim, length=LENGTH, bed=flat_bed,
                         s_range=S_RANGE if dim == 3 else None, **kw)


def cell_of(r: ProductRaster, frame: EdgeFrame, s, X) -> tuple[np.ndarray, np.ndarray]:
    x, y = frame.to_world(s, X)
    return (np.floor((y - r.y0) / r.cell).astype(int), np.floor((x - r.x0) / r.cell).astype(int))


# --------------------------------------------------------------------------------- products


def test_still_water_in_a_rotated_frame_gives_depth_level_and_the_unrotated_speed():
    frame = frame_at(30.0)
    r = raster(frame)
    p = particles_moving(lattice(3), frame, U_WORLD)
    for t in (0.0, 0.5, 1.0):
        r.update(p, t)
    wet = np.isfinite(r.eta_max)
    assert wet.sum() > 0.8 * (LENGTH * 2.0) / r.cell ** 2
    assert np.all(wet <= r.active)
    np.testing.assert_allclose(r.flow_depth_max[wet], H, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.eta_max[wet], LEVEL, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.speed_max[wet], 1.3, rtol=1e-12)
    assert np.all(np.isnan(r.arrival_time))  # nothing moved the surface
    # the bounding box of a rotated rectangle has cells outside it: NaN, bed included
    assert (~r.active).sum() > 0
    assert np.all(np.isnan(r.bed[~r.active])) and np.all(r.bed[r.active] == BED_Z)
    for name in ("eta_max", "flow_depth_max", "speed_max"):
        assert np.all(np.isnan(getattr(r, name)[~r.active]))
    # default raster: origin snapped to multiples of the cell (2 l0)
    assert r.cell == pytest.approx(2 * L0)
    assert r.x0 / r.cell == pytest.approx(round(r.x0 / r.cell), abs=1e-9)
    assert r.y0 / r.cell == pytest.approx(round(r.y0 / r.cell), abs=1e-9)


def test_cells_never_wet_are_nan_and_keep_their_bed():
    frame = frame_at(30.0)
    r = raster(frame)
    half = 0.5 * LENGTH
    r.update(particles_moving(lattice(3, x_max=half), frame, U_WORLD), 0.0)
    xc, yc = np.meshgrid(r.x_centres, r.y_centres)
    s, X = frame.to_local(xc, yc)
    beyond = r.active & (X > half + r.cell)  # the whole cell lies beyond the water
    inside = r.active & (X < half - r.cell) & (X > r.cell) & (s > S_RANGE[0] + r.cell) \
        & (s < S_RANGE[1] - r.cell)
    assert beyond.sum() > 20 and inside.sum() > 20
    for name in ("eta_max", "flow_depth_max", "speed_max", "arrival_time"):
        assert np.all(np.isnan(getattr(r, name)[beyond])), name
    assert np.all(r.bed[beyond] == BED_Z)
    assert np.all(np.isfinite(r.eta_max[inside]))
    ds = r.dataset(CRS)
    assert np.all(np.isnan(ds.flow_depth_max.values[beyond]))
    np.testing.assert_array_equal(ds.bathymetry.values[r.active], -BED_Z)


def test_2d_slice_marks_the_cells_it_crosses_and_reads_the_normal_velocity():
    frame = frame_at(30.0)
    s_slice = 0.7
    r = ProductRaster(frame, l0=L0, dim=2, length=LENGTH, bed=flat_bed, s_slice=s_slice)
    un = 0.8
    p = particles_moving(lattice(2), frame, frame.unrotate(0.0, un))
    r.update(p, 0.0)
    # the active cells are those the segment s = s_slice, 0 <= X <= LENGTH crosses
    X = np.linspace(0.0, LENGTH, 20001)
    j, i = cell_of(r, frame, np.full_like(X, s_slice), X)
    crossed = np.zeros_like(r.active)
    crossed[j, i] = True
    assert np.all(r.active[crossed])
    assert r.active.sum() <= crossed.sum() + 4  # plus at most a few corner touches
    wet = np.isfinite(r.eta_max)
    run = np.zeros(r.active.shape)  # length of the slice inside each cell
    np.add.at(run, (j, i), X[1] - X[0])
    assert np.all(wet[run > 1.01 * L0])  # a lattice line puts a particle every l0
    assert np.all(wet <= crossed)
    np.testing.assert_allclose(r.eta_max[wet], LEVEL, atol=1e-12)
    np.testing.assert_allclose(r.flow_depth_max[wet], H, atol=1e-12)
    np.testing.assert_allclose(r.speed_max[wet], un, rtol=1e-12)
    assert np.all(np.isnan(r.bed[~r.active])) and np.all(np.isnan(r.eta_max[~r.active]))
    # a gauge within the radius of the slice reads the column there
    g = ParticleGauges([("on_slice", *frame.to_world(s_slice + 0.5 * L0, 2.0))], frame,
                       l0=L0, dim=2, length=LENGTH, bed=flat_bed, s_slice=s_slice)
    g.record(p, 0.0)
    vals = g.values()
    np.testing.assert_allclose([vals["eta"][0, 0], vals["depth"][0, 0]], [LEVEL, H], atol=1e-12)
    np.testing.assert_allclose([vals["u"][0, 0], vals["v"][0, 0]],
                               un * np.asarray(frame.normal), rtol=1e-12)


@pytest.mark.parametrize("start", ["dry", "wet"])
def test_arrival_of_a_front_at_known_speed_within_one_update(start):
    """A front moving inland at c: over a dry bed (the water reaches the cell), or over
    still water as a bore two particles high (the surface rises). The arrival in a cell is
    the first update after the front reaches the cell's first lattice column."""
    frame = frame_at(30.0)
    r = raster(frame)
    c, X0, dt = 0.5, 0.5, 0.1
    times = np.arange(0.0, 6.0 + 1e-9, dt)
    full = lattice(3, level=LEVEL + 2 * L0)  # the bore: level + 2 l0 behind the front
    still = lattice(3)
    if start == "dry":
        moving = full[full[:, -1] < LEVEL]  # depth H behind the front, nothing ahead
        base = np.zeros((0, 3))
    else:
        moving = full[full[:, -1] > LEVEL]  # the two layers of the bore over still water
        base = still
    for t in times:
        pos = np.concatenate([base, moving[moving[:, 0] < X0 + c * t]])
        r.update(particles_moving(pos, frame, U_WORLD, walls=False), float(t))
    # the first column of each cell: the lowest X of the lattice columns in it
    j, i = cell_of(r, frame, moving[:, 1], moving[:, 0])
    first = np.full(r.active.shape, np.inf)
    np.minimum.at(first, (j, i), moving[:, 0])
    expected = (first - X0) / c
    reached = np.isfinite(first) & (first >= X0) & (expected < times[-1] - dt)
    assert reached.sum() > 100
    got = r.arrival_time[reached]
    assert np.all(got > expected[reached] - 1e-9)
    assert np.all(got <= expected[reached] + dt + 1e-9)
    # cells wet (dry start) or raised (wet start) at the first update did not "arrive"
    assert np.all(np.isnan(r.arrival_time[np.isfinite(first) & (first < X0)]))
    assert np.all(np.isnan(r.arrival_time[~r.active]))


def test_merged_stats_of_two_ranks_and_a_restart_give_the_one_rank_products():
    frame = frame_at(-40.0)
    pos = lattice(3)
    rng = np.random.default_rng(3)
    whole = raster(frame)
    split = raster(frame)
    resumed = raster(frame)
    for k, t in enumerate((0.0, 0.2, 0.4)):
        q = pos.copy()
        q[:, -1] += 0.3 * L0 * np.sin(q[:, 0] + 2 * t)  # a moving surface
        p = particles_moving(q, frame, U_WORLD * (1 + t), walls=False)
        whole.update(p, t)
        half = rng.permutation(p.size) < p.size // 2
        parts = [Particles.from_positions(p.x[m]) for m in (half, ~half)]
        for part, m in zip(parts, (half, ~half), strict=True):
            part.v[:] = p.v[m]
        split.accumulate(ColumnStats.merge([split.column_stats(q) for q in parts]), t)
        if k == 1:
            state = whole.state_dict()
            resumed.load_state_dict(state)
        elif k == 2:
            resumed.update(p, t)
    for name in ("eta_max", "flow_depth_max", "speed_max", "arrival_time"):
        np.testing.assert_allclose(getattr(split, name), getattr(whole, name), rtol=1e-13,
                                   equal_nan=True)
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name))


def test_binning_of_many_random_particles_matches_numpy():
    """Not a timing assertion (shared CPUs): the kernel handles 200 k random particles,
    some outside the footprint's cells, and bins each fluid particle in a footprint cell
    once (the binning of numpy's floor)."""
    frame = frame_at(30.0)
    r = raster(frame)
    rng = np.random.default_rng(0)
    n = 200_000
    pos = np.column_stack([rng.uniform(-0.5, LENGTH + 0.5, n), rng.uniform(-0.5, 2.5, n),
                           rng.uniform(BED_Z, LEVEL, n)])
    p = particles_moving(pos, frame, U_WORLD, walls=False)
    stats = r.column_stats(p)
    j, i = cell_of(r, frame, pos[:, 1], pos[:, 0])
    ok = (i >= 0) & (i < r.nx) & (j >= 0) & (j < r.ny)
    expected = np.zeros(r.active.shape, dtype=np.int64)
    np.add.at(expected, (j[ok], i[ok]), 1)
    expected[~r.active] = 0
    got = np.zeros(r.nx * r.ny, dtype=np.int64)
    got[stats.index] = stats.count
    np.testing.assert_array_equal(got.reshape(r.active.shape), expected)
    inside = (pos[:, 0] >= 0) & (pos[:, 0] < LENGTH) & (pos[:, 1] >= 0) & (pos[:, 1] < 2.0)
    assert stats.count.sum() >= inside.sum()
    assert np.unique(stats.index).size == stats.index.size
    assert r.column_stats(p).count.sum() == expected.sum()  # the work arrays were reset


# ----------------------------------------------------------------------------------- gauges


def test_gauges_read_level_depth_and_velocity_and_nan_when_dry():
    frame = frame_at(30.0)
    half = 0.5 * LENGTH
    gx, gy = frame.to_world([0.9, 1.1, 1.0], [1.0, 1.55, half + 1.0])
    gauges = ParticleGauges([("g1", gx[0], gy[0]), {"name": "g2", "x": gx[1], "y": gy[1]},
                             ("dry", gx[2], gy[2])], frame, l0=L0, dim=3, length=LENGTH,
                            bed=flat_bed, s_range=S_RANGE, interval=0.2)
    p = particles_moving(lattice(3, x_max=half), frame, U_WORLD)
    for t in np.arange(0.0, 1.0 + 1e-9, 0.05):
        gauges.record(p, float(t))
    vals = gauges.values()
    assert len(gauges.times) == 6
    np.testing.assert_allclose(np.diff(gauges.times), 0.2, atol=1e-9)
    np.testing.assert_allclose(vals["eta"][:, :2], LEVEL, atol=1e-12)
    np.testing.assert_allclose(vals["depth"][:, :2], H, atol=1e-12)
    np.testing.assert_allclose(vals["u"][:, :2], U_WORLD[0], rtol=1e-12)
    np.testing.assert_allclose(vals["v"][:, :2], U_WORLD[1], rtol=1e-12)
    for k in ("eta", "u", "v", "depth"):
        assert np.all(np.isnan(vals[k][:, 2])), k
    ds = gauges.dataset(CRS)
    assert list(ds.gauge.values) == ["g1", "g2", "dry"]
    assert ds.eta.dims == ("time", "gauge")


def test_a_gauge_outside_the_domain_is_refused_by_name():
    frame = frame_at(30.0)
    x, y = frame.to_world(1.0, LENGTH + 0.5)
    with pytest.raises(ValueError, match="'harbour'.*outside the stage-2 domain"):
        ParticleGauges([("inside", *frame.to_world(1.0, 1.0)), ("harbour", x, y)], frame,
                       l0=L0, dim=3, length=LENGTH, bed=flat_bed, s_range=S_RANGE)
    x, y = frame.to_world(0.7 + 3 * L0, 1.0)  # off a 2D slice by more than the radius
    with pytest.raises(ValueError, match="'off_slice'"):
        ParticleGauges([("off_slice", x, y)], frame, l0=L0, dim=2, length=LENGTH,
                       bed=flat_bed, s_slice=0.7)


# ---------------------------------------------------------------------------------- handoff


def uniform_flow(frame: EdgeFrame, U: float, t: float, rng, *, x_max: float = LENGTH
                 ) -> Particles:
    """The lattice carried at U inland (periodic over the domain's length), velocities
    with 2 % noise."""
    pos = lattice(3, x_max=x_max)
    pos[:, 0] = np.mod(pos[:, 0] + U * t, x_max)
    p = Particles.from_positions(pos, FLUID)
    p.v[:, 0] = U * (1.0 + 0.02 * rng.standard_normal(p.size))
    p.v[:, 1] = 0.02 * U * rng.standard_normal(p.size)
    return p


def test_handoff_round_trip_of_a_uniform_flow(tmp_path):
    frame = frame_at(120.0)
    U = 0.7
    rng = np.random.default_rng(1)
    line = np.column_stack(frame.to_world([0.3, 1.0, 1.7], [2.0, 2.2, 2.0]))
    hs = HandoffSampler(line, frame, spacing=0.25, interval=0.2, l0=L0, dim=3, bed=flat_bed,
                        length=LENGTH, s_range=S_RANGE)
    for t in np.arange(0.0, 1.0 + 1e-9, 0.05):
        hs.record(uniform_flow(frame, U, float(t), rng), float(t))
    path = hs.write(tmp_path / "handoff_stage3.nc", CRS)
    h = read_handoff(path)
    assert h.producer == "mps_core runup"
    assert h.resolution_m == L0 and h.crs == CRS
    assert h.time.size == 6
    np.testing.assert_allclose(h.time, np.arange(6) * 0.2, atol=1e-9)
    assert np.all(np.diff(np.hypot(np.diff(h.x), np.diff(h.y))) < 1e-9 + 0.25)
    np.testing.assert_allclose(h.s[-1], np.sum(np.hypot(*np.diff(line, axis=0).T)))
    np.testing.assert_allclose(h.eta, LEVEL, atol=1e-12)
    np.testing.assert_allclose(h.depth, H, atol=1e-12)
    np.testing.assert_allclose(h.bed, BED_Z)
    u_world = U * np.asarray(frame.normal)
    assert np.max(np.abs(h.u - u_world[0])) <= 0.03 * U
    assert np.max(np.abs(h.v - u_world[1])) <= 0.03 * U


def test_handoff_dry_points_sit_on_the_bed(tmp_path):
    frame = frame_at(30.0)
    rng = np.random.default_rng(2)
    line = np.column_stack(frame.to_world([1.0, 1.0], [0.5, 3.5]))  # wet, then dry
    hs = HandoffSampler(line, frame, spacing=0.2, interval=0.5, l0=L0, dim=3, bed=flat_bed)
    for t in (0.0, 0.5, 1.0):
        hs.record(uniform_flow(frame, 0.0, t, rng, x_max=0.5 * LENGTH), t)
    h = read_handoff(hs.write(tmp_path / "h.nc", CRS))
    _, X = frame.to_local(h.x, h.y)
    dry = X > 0.5 * LENGTH + hs.radius
    wet = X < 0.5 * LENGTH - hs.radius
    assert dry.sum() >= 3 and wet.sum() >= 3
    np.testing.assert_array_equal(h.eta[:, dry], BED_Z)
    np.testing.assert_array_equal(h.depth[:, dry], 0.0)
    np.testing.assert_array_equal(h.u[:, dry], 0.0)
    np.testing.assert_array_equal(h.v[:, dry], 0.0)
    np.testing.assert_allclose(h.depth[:, wet], H, atol=1e-12)


def test_handoff_of_a_2d_run_writes_the_crossing_at_both_ends_of_a_short_segment(tmp_path):
    frame = frame_at(30.0)
    s_slice, un = 0.7, 0.6
    line = np.column_stack(frame.to_world([0.2, 1.4], [1.0, 2.5]))  # crosses s = 0.7 once
    hs = HandoffSampler(line, frame, spacing=0.2, interval=0.5, l0=L0, dim=2,
                        s_slice=s_slice, bed=flat_bed, length=LENGTH)
    p = particles_moving(lattice(2), frame, frame.unrotate(0.0, un))
    for t in (0.0, 0.5, 1.0):
        hs.record(p, t)
    h = read_handoff(hs.write(tmp_path / "h2d.nc", CRS))
    assert h.x.size == 2
    np.testing.assert_allclose(np.hypot(np.diff(h.x), np.diff(h.y)), L0)
    cs, cX = frame.to_local(*hs.crossing[:2])
    assert cs == pytest.approx(s_slice)
    assert cX == pytest.approx(1.0 + 1.5 * (s_slice - 0.2) / 1.2)
    np.testing.assert_allclose(0.5 * (h.x + h.x[::-1]), hs.crossing[0])
    for name in ("eta", "u", "v", "depth"):
        arr = getattr(h, name)
        np.testing.assert_array_equal(arr[:, 0], arr[:, 1])
    np.testing.assert_allclose(h.eta, LEVEL, atol=1e-12)
    np.testing.assert_allclose(h.u, un * frame.normal[0], rtol=1e-12)
    np.testing.assert_allclose(h.v, un * frame.normal[1], rtol=1e-12)
    assert "requested_polyline" in h.attrs and h.attrs["crossing_s_m"] > 0
    parallel = np.column_stack(frame.to_world([0.1, 0.5], [1.0, 2.0]))  # s < s_slice
    with pytest.raises(ValueError, match="cross the slice"):
        HandoffSampler(parallel, frame, spacing=0.2, interval=0.5, l0=L0, dim=2,
                       s_slice=s_slice, bed=flat_bed)


def test_handoff_needs_two_records(tmp_path):
    frame = frame_at(0.0)
    line = np.column_stack(frame.to_world([0.5, 1.5], [1.0, 1.0]))
    hs = HandoffSampler(line, frame, spacing=0.5, interval=1.0, l0=L0, dim=3, bed=flat_bed)
    hs.record(uniform_flow(frame, 0.0, 0.0, np.random.default_rng(0)), 0.0)
    with pytest.raises(ValueError, match="at least two times"):
        hs.write(tmp_path / "h.nc", CRS)
    assert not (tmp_path / "h.nc").exists()


# ---------------------------------------------------------------------------------- layouts


def _var_attrs(var: xr.DataArray) -> dict:
    keys = ("units", "standard_name", "long_name", "cell_methods", "positive", "axis",
            "cf_role")
    return {k: var.attrs.get(k) for k in keys}


def test_products_layout_is_stage_1s(tmp_path):
    from swe_stage import io as sio
    from swe_stage.grid import GridSpec
    from swe_stage.solver import Level, Options

    spec = GridSpec(name="L0", x0=0.0, y0=0.0, dx=10.0, nx=4, ny=3)
    level = Level(spec, np.full((3, 4), 5.0), Options())
    ref = sio.products_dataset(level, level.h_initial, CRS, 1e-3)
    frame = frame_at(30.0)
    r = raster(frame)
    r.update(particles_moving(lattice(3), frame, U_WORLD), 0.0)
    ours = xr.open_dataset(r.write(tmp_path / "products.nc", CRS), decode_times=False)
    assert set(ref.data_vars) - set(ours.data_vars) == {"deformation"}  # no source in stage 2
    assert set(ours.data_vars) - set(ref.data_vars) == {"bed"}
    for name in set(ref.variables) - {"deformation"}:
        assert ours[name].dims == ref[name].dims, name
        assert _var_attrs(ours[name]) == _var_attrs(ref[name]), name
        assert ours[name].dtype == np.float64
    for key in ("Conventions", "institution", "crs", "dx", "dy", "dx_units",
                "dry_tolerance_m", "grid_name"):
        assert key in ours.attrs, key
    assert ours.attrs["Conventions"] == ref.attrs["Conventions"]
    assert ours.attrs["institution"] == ref.attrs["institution"]
    assert ours.attrs["history"].endswith("mps_core runup")
    assert ours.attrs["dx"] == pytest.approx(2 * L0)
    assert np.isnan(ours.eta_max.encoding["_FillValue"])
    ours.close()


def test_gauges_layout_is_stage_1s(tmp_path):
    from swe_stage import io as sio

    names = ["a", "b"]
    values = {k: np.zeros((3, 2)) for k in ("eta", "u", "v", "depth")}
    ref = sio.gauges_dataset(names, [1.0, 2.0], [3.0, 4.0], np.arange(3.0), values, CRS,
                             spherical=False)
    frame = frame_at(30.0)
    xy = [frame.to_world(1.0, 1.0), frame.to_world(1.5, 2.0)]
    g = ParticleGauges([(n, *p) for n, p in zip(names, xy, strict=True)], frame, l0=L0,
                       dim=3, length=LENGTH, bed=flat_bed, s_range=S_RANGE)
    p = particles_moving(lattice(3), frame, U_WORLD)
    for t in (0.0, 0.1, 0.2):
        g.record(p, t)
    ours = xr.open_dataset(g.write(tmp_path / "gauges.nc", CRS), decode_times=False)
    assert set(ours.data_vars) - set(ref.data_vars) == {"bed"}
    assert set(ref.data_vars) <= set(ours.data_vars)
    for name in ref.variables:
        assert ours[name].dims == ref[name].dims, name
        assert _var_attrs(ours[name]) == _var_attrs(ref[name]), name
    assert ours.attrs["featureType"] == ref.attrs["featureType"] == "timeSeries"
    assert list(ours.gauge.values) == names
    ours.close()
