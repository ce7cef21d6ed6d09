"""The run-up domain over terrain (mps_core.terrain): the bed sampled into wall and dummy
particles on the lattice of the edge frame, still water over it, the flat floor under the
open boundary's strip, the same particles from a netCDF DEM as from the analytic bed it
was made from, and still water on a 1:10 beach that stays at rest behind a level inflow."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest
import xarray as xr
from scipy.spatial import cKDTree

from mps_core.boundaries import ConstantForcing, EdgeFrame, OpenBoundary
from mps_core.operators import reference_values
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import DUMMY, FLUID, WALL, Particles
from mps_core.simulation import Simulation
from mps_core.terrain import runup_domain
from tsunami_io.bathymetry import BathymetryError, elevation_at, plane_beach

L0 = 0.025
RE = 2.1 * L0
H0 = 0.15  # water depth at the edge: 6 l0
COT = 10.0  # the 1:10 beach
LENGTH = 1.8  # the shoreline at X = COT H0 = 1.5, land beyond
STRIP = 3 * L0
#: the stage-1 beach: h = min(1, x / 10) (land at x < 0); the edge x = 10 H0, inland -x
BEACH = {"kind": "plane_beach", "depth": 1.0, "cot_beta": COT, "shoreline_x": 0.0}
FRAME = EdgeFrame.from_polyline([[COT * H0, 0.0], [COT * H0, 1.0]], inland="left")


def _beach_bed(X):
    """The bed the run must see: -H0 + X/10 on 0 <= X <= LENGTH, flat beyond."""
    return -H0 + np.clip(X, 0.0, LENGTH) / COT


def _domain(dim=2, **kw):
    args = dict(l0=L0, re=RE, dim=dim, length=LENGTH, level=0.0, strip_depth=STRIP)
    if dim == 3:
        args["s_range"] = (0.25, 0.25 + 6 * L0)
    else:
        args["s_slice"] = 0.5
    args.update(kw)
    return runup_domain(FRAME, partial(elevation_at, BEACH), **args)


def _number_density(x_all, x_at, re=RE):
    """n_i = Σ_j w(r_ij), w = re/r - 1 (r < re), of the points x_at among x_all."""
    tree = cKDTree(x_all)
    out = np.zeros(x_at.shape[0])
    for i, nb in enumerate(tree.query_ball_point(x_at, re)):
        r = np.linalg.norm(x_all[nb] - x_at[i], axis=1)
        r = r[(r > 1e-12) & (r < re)]
        out[i] = np.sum(re / r - 1.0)
    return out


def _distance_below_bed(x, z):
    """Distance from points below the bed to the bed line (flat at -H0 for X < 0, the
    slope up to LENGTH, flat beyond): the nearest of its pieces."""
    flat = np.where(x < 0.0, -H0 - z, np.hypot(x, -H0 - z))
    a = np.array([0.0, -H0])
    b = np.array([LENGTH, -H0 + LENGTH / COT])
    d = b - a
    t = np.clip(((x - a[0]) * d[0] + (z - a[1]) * d[1]) / (d @ d), 0.0, 1.0)
    slope = np.hypot(x - a[0] - t * d[0], z - a[1] - t * d[1])
    return np.minimum(flat, slope)


def _strip(dom, params):
    """The seaward strip of the still-water tests: the level 0 at rest over the edge's bed."""
    return OpenBoundary(ConstantForcing(eta=dom.level, un=0.0, bed=dom.bed_edge),
                        l0=dom.l0, dim=dom.dim, list_radius=params.list_radius,
                        s_range=dom.s_range, s_slice=dom.s_slice, z_origin=dom.z_origin)


# the bed and the water -----------------------------------------------------------------
def test_walls_lie_within_one_l0_below_a_plane_beach_and_fluid_between_bed_and_level():
    dom = _domain()
    x = dom.particles.x
    kind = dom.particles.kind
    np.testing.assert_allclose(dom.bed_local(x[:, 0]), _beach_bed(x[:, 0]), atol=1e-12)
    terrain = x[:, 0] <= LENGTH  # beyond: the wall closing the land end
    wall = (kind == WALL) & terrain
    dist = _distance_below_bed(x[wall, 0], x[wall, 1])
    assert np.all(x[wall, 1] < _beach_bed(x[wall, 0]))  # below the bed
    assert dist.max() <= L0 * (1 + 1e-9)  # within one l0 of it (along the normal)
    # no gap: every lattice column of the terrain has its wall particle
    cols = np.round(x[(kind != FLUID) & terrain, 0] / L0 - 0.5).astype(int)
    assert set(np.round(x[wall, 0] / L0 - 0.5).astype(int)) == set(cols)
    dummy = (kind == DUMMY) & terrain
    assert _distance_below_bed(x[dummy, 0], x[dummy, 1]).min() > 0.5 * L0
    fluid = kind == FLUID
    assert np.all(x[fluid, 1] > _beach_bed(x[fluid, 0]))  # none below the bed
    assert np.all(x[fluid, 1] < 0.0)  # none above the level
    assert np.all((x[fluid, 0] > 0.0) & (x[fluid, 0] < LENGTH))
    # every lattice node between the bed and the level is fluid
    Xc = (np.arange(int(LENGTH / L0)) + 0.5) * L0
    zc = (np.arange(-int(H0 / L0) - 1, 0) + 0.5) * L0
    XX, ZZ = np.meshgrid(Xc, zc)
    assert dom.counts["fluid"] == np.count_nonzero(ZZ > _beach_bed(XX))
    assert dom.counts == {"fluid": np.count_nonzero(fluid),
                          "wall": np.count_nonzero(kind == WALL),
                          "dummy": np.count_nonzero(kind == DUMMY)}
    assert np.array_equal(dom.particles.gid, np.arange(dom.n))
    assert np.all(x >= np.array(dom.domain_lo)) and np.all(x <= np.array(dom.domain_hi))


def test_fluid_and_wall_particles_near_the_bed_have_the_full_number_density():
    """With the strip's particles in place, every fluid particle deeper than re below the
    level (the edge included) and every wall particle under more than 2 re of water has
    n = n0 of the lattice interior (within 3 %), in 2D and next to the side walls in 3D."""
    n0, _ = reference_values(L0, RE, 2)
    params = Params(l0=L0, dim=2)
    dom = _domain()
    strip = _strip(dom, params).initial_particles(0.0, 9.81, 1000.0)
    x_all = np.concatenate([dom.particles.x, strip.x])
    x, kind = dom.particles.x, dom.particles.kind
    deep_fluid = (kind == FLUID) & (x[:, 1] < -RE)
    wet_wall = ((kind == WALL) & (x[:, 0] > 0.0)
                & (_beach_bed(x[:, 0]) < -2.0 * RE))
    assert deep_fluid.sum() > 50 and wet_wall.sum() > 10
    ratio = _number_density(x_all, x[deep_fluid | wet_wall]) / n0
    assert np.abs(ratio - 1.0).max() < 0.03

    n0_3d, _ = reference_values(L0, RE, 3)
    dom3 = _domain(3, length=0.6)
    params3 = Params(l0=L0, dim=3)
    strip3 = _strip(dom3, params3).initial_particles(0.0, 9.81, 1000.0)
    x3, kind3 = dom3.particles.x, dom3.particles.kind
    x_all3 = np.concatenate([x3, strip3.x])
    s_lo, s_hi = dom3.s_range
    side = np.minimum(x3[:, 1] - s_lo, s_hi - x3[:, 1]) < L0  # next to a side wall
    corner = (kind3 == FLUID) & (x3[:, 2] < -RE) & side
    assert corner.sum() > 20
    ratio3 = _number_density(x_all3, x3[corner]) / n0_3d
    assert np.abs(ratio3 - 1.0).max() < 0.03


def test_the_floor_under_the_strips_is_flat_at_the_edge_bed_and_reaches_re_beyond():
    dom = _domain(far_strip_depth=STRIP)
    x, kind = dom.particles.x, dom.particles.kind
    np.testing.assert_allclose(dom.bed_edge, [-H0], atol=1e-12)
    np.testing.assert_allclose(dom.bed_far, [-H0 + LENGTH / COT], atol=1e-12)
    X = np.linspace(-1.0, 0.0, 11)
    np.testing.assert_array_equal(dom.bed_local(X), np.full(X.size, dom.bed_edge[0]))
    solid = kind != FLUID
    under = solid & (x[:, 0] < 0.0)
    # every column under the strip is the column at the edge: the same levels and kinds
    ref = solid & np.isclose(x[:, 0], -0.5 * L0)
    for Xi in np.unique(x[under, 0]):
        col = solid & np.isclose(x[:, 0], Xi)
        np.testing.assert_array_equal(np.sort(x[col, 1]), np.sort(x[ref, 1]))
        assert np.all(x[col & (kind == WALL), 1] > dom.bed_edge[0] - L0)
    assert x[solid, 0].min() <= -STRIP - RE
    assert x[solid, 0].max() >= LENGTH + STRIP + RE
    # the strip's particles stand on that floor: the lattice above it, none in the solid
    strip = _strip(dom, Params(l0=L0, dim=2)).initial_particles(0.0, 9.81, 1000.0)
    assert strip.x[:, 1].min() == pytest.approx(dom.bed_edge[0] + 0.5 * L0)
    d, _ = cKDTree(x).query(strip.x)
    assert d.min() == pytest.approx(L0)
    # with a far strip, no wall closes the land end: the floor alone beyond LENGTH
    beyond = solid & (x[:, 0] > LENGTH)
    assert np.all(x[beyond, 1] < dom.bed_far[0])


def test_a_2d_domain_is_the_middle_slice_of_a_3d_one():
    dom3 = _domain(3, length=0.9)
    j = dom3.s_rows.size // 2
    s_mid = dom3.s_rows[j]
    dom2 = _domain(2, length=0.9, s_slice=s_mid)
    np.testing.assert_array_equal(dom2.bed_edge, dom3.bed_edge[j:j + 1])
    x3, k3 = dom3.particles.x, dom3.particles.kind
    on = np.isclose(x3[:, 1], s_mid)
    for kind in (FLUID, WALL, DUMMY):
        a = x3[on & (k3 == kind)][:, [0, 2]]
        b = dom2.particles.x[dom2.particles.kind == kind]
        a = a[np.lexsort(a.T[::-1])]
        b = b[np.lexsort(b.T[::-1])]
        np.testing.assert_allclose(a, b, atol=1e-12)


# the DEM ---------------------------------------------------------------------------------
#: an oblique edge over the beach (tangent (0.6, 0.8), inland (-0.8, 0.6)): the bed varies
#: along both axes of the frame
OBLIQUE = EdgeFrame.from_polyline([[1.5, 0.0], [2.1, 0.8]], inland="left")
DEM_L0 = 0.04


def _write_dem(path, x0=-1.0, x1=3.0, y0=-0.5, y1=2.5, dx=0.05):
    """A GEBCO-style netCDF DEM (x, y, elevation) of the beach, finer than its stage 1."""
    xs = np.arange(x0, x1 + 0.5 * dx, dx)
    ys = np.arange(y0, y1 + 0.5 * dx, dx)
    X, Y = np.meshgrid(xs, ys)
    elev = -plane_beach(X, Y, depth=1.0, cot_beta=COT)
    xr.Dataset({"elevation": (("y", "x"), elev)}, coords={"x": xs, "y": ys},
               attrs={"title": "test DEM"}).to_netcdf(path)


def _oblique(elevation):
    return runup_domain(OBLIQUE, elevation, l0=DEM_L0, re=2.1 * DEM_L0, dim=3, length=2.0,
                        level=0.0, strip_depth=3 * DEM_L0, s_range=(0.0, 8 * DEM_L0))


def test_a_netcdf_dem_gives_the_same_particles_as_the_analytic_bed_it_was_made_from(tmp_path):
    _write_dem(tmp_path / "dem.nc")
    from_file = _oblique(partial(elevation_at, {"kind": "file", "path": "dem.nc"},
                                 base_dir=tmp_path))
    analytic = _oblique(partial(elevation_at, BEACH))
    assert from_file.counts == analytic.counts and analytic.counts["fluid"] > 500
    np.testing.assert_array_equal(from_file.particles.kind, analytic.particles.kind)
    np.testing.assert_allclose(from_file.particles.x, analytic.particles.x, atol=1e-12)
    np.testing.assert_allclose(from_file.bed_edge, analytic.bed_edge, atol=1e-12)
    # the bed at the edge follows the oblique beach row by row: h = x / 10 at each row
    x, _ = OBLIQUE.to_world(analytic.s_rows, np.zeros(analytic.s_rows.size))
    np.testing.assert_allclose(analytic.bed_edge, -x / COT, atol=1e-12)


def test_a_domain_reaching_outside_the_dem_is_refused_naming_the_file(tmp_path):
    _write_dem(tmp_path / "coarse_gebco.nc", x0=0.0)  # the domain reaches x = -0.1
    with pytest.raises(BathymetryError, match=r"coarse_gebco\.nc.*outside the raster"):
        _oblique(partial(elevation_at, {"kind": "file", "path": str(tmp_path /
                                                                    "coarse_gebco.nc")}))


# refusals --------------------------------------------------------------------------------
def test_water_shallower_than_three_particles_at_the_edge_is_refused():
    with pytest.raises(ValueError, match="too coarse for the water depth at the edge.*"
                                         "fewer than 3 particles deep"):
        _domain(level=-H0 + 2.5 * L0)
    _domain(level=-H0 + 3.0 * L0)  # three deep is enough


def test_a_non_finite_elevation_is_refused_naming_the_point():
    def holes(x, y):
        z = elevation_at(BEACH, x, y)
        return np.where(np.abs(x - 1.0) < 0.02, np.nan, z)

    with pytest.raises(ValueError, match=r"elevation is not finite at \(x, y\) = \(1\.01\d*, 0\) "
                                          r"\(X = 0\.48"):
        runup_domain(FRAME, holes, l0=L0, re=RE, dim=2, length=LENGTH, level=0.0,
                     strip_depth=STRIP)


def test_sizes_off_the_lattice_are_refused():
    with pytest.raises(ValueError, match="length = 1.81 is not a positive whole multiple"):
        _domain(length=1.81)
    with pytest.raises(ValueError, match="s_range width"):
        _domain(3, s_range=(0.0, 0.11))
    with pytest.raises(ValueError, match="z_top = -0.1 must lie above the level"):
        _domain(z_top=-0.1)


# still water ------------------------------------------------------------------------------
def test_still_water_on_a_1_in_10_beach_stays_at_rest_behind_a_level_inflow():
    """2D E-MPS, l0 = 2 cm, 12 cm deep at the edge (6 l0), the shoreline 1.2 m inland (the
    lattice's last fluid column at 1.09 m), 1 s: the shoreline (the most inland fluid
    particle) moves less than 2 l0, the fluid count is unchanged, the mean velocity stays
    small."""
    l0, h0 = 0.02, 0.12
    frame = EdgeFrame.from_polyline([[COT * h0, 0.0], [COT * h0, 1.0]], inland="left")
    params = Params(l0=l0, dim=2, c=sound_speed_for_depth(h0), rebuild="auto", threads=1)
    layers = math.ceil(params.list_radius / l0 - 1e-9)
    dom = runup_domain(frame, partial(elevation_at, BEACH), l0=l0, re=params.re_max, dim=2,
                       length=1.5, level=0.0, strip_depth=layers * l0)
    np.testing.assert_allclose(dom.bed_edge, [-h0], atol=1e-12)
    strip = _strip(dom, params)
    g = -float(params.gravity[-1])
    particles = Particles.concatenate([dom.particles,
                                       strip.initial_particles(0.0, g, params.rho)])
    sim = Simulation(particles, params.replace(domain_lo=dom.domain_lo,
                                               domain_hi=dom.domain_hi), boundaries=[strip])
    n_fluid = sim.counts["fluid"]

    def shoreline():
        pt = sim.particles
        return float(pt.x[pt.kind == FLUID, 0].max())

    shore0 = shoreline()
    # the last column whose top level (-l0/2) lies above the bed
    assert shore0 == pytest.approx(COT * (h0 - 0.5 * l0) - 0.5 * l0)
    shifts, means = [], []
    while sim.time < 1.0 - 1e-9:
        sim.run(sim.time + 0.1)
        shifts.append(shoreline() - shore0)
        pt = sim.particles
        means.append(float(np.mean(pt.v[pt.kind == FLUID, 0])))
    assert max(abs(s) for s in shifts) < 2.0 * l0
    assert sim.counts["fluid"] == n_fluid
    assert abs(np.mean(means)) < 0.01 * math.sqrt(9.81 * h0)
