"""Open boundaries: particles created and deleted during a run, the buffer strip of an
edge driven by a constant state or a handoff file (mps_core.boundaries)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mps_core.boundaries import ConstantForcing, EdgeFrame, HandoffForcing, OpenBoundary
from mps_core.boundaries.channel import open_channel
from mps_core.checkpoint import read_checkpoint, write_checkpoint
from mps_core.lifecycle import append_particles, lattice_gids, remove_particles
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import BUFFER, FLUID, Particles
from mps_core.simulation import Simulation
from tsunami_io.handoff import read_handoff, write_handoff

L0 = 0.05
H = 0.5  # 10 particles deep
LENGTH = 2.0


def _params(scheme="emps", dim=2, **kw):
    return Params(l0=L0, dim=dim, c=sound_speed_for_depth(H), scheme=scheme, rebuild="auto",
                  **kw)


def _channel(U=0.0, scheme="emps", dim=2, outflow=True, forcing=None, length=LENGTH,
             breadth=None):
    pt, bnds, params = open_channel(_params(scheme, dim), H, length, U, outflow=outflow,
                                    forcing=forcing, breadth=breadth)
    return Simulation(pt, params, boundaries=bnds)


def _level_and_speed(sim, x0=0.5, x1=1.5):
    """Mean depth of the fluid in x0 < X < x1 (its volume over the window's area: N l0^d
    / ((x1 - x0) breadth)) and its mean u."""
    pt = sim.particles
    f = (pt.kind == FLUID) & (pt.x[:, 0] > x0) & (pt.x[:, 0] < x1)
    breadth = 1.0 if pt.dim == 2 else float(np.ptp(pt.x[f, 1]) + L0)
    depth = np.count_nonzero(f) * L0**pt.dim / ((x1 - x0) * breadth)
    return float(depth), float(np.mean(pt.v[f, 0]))


def _constant_handoff(tmp_path, U, t_end=10.0):
    """A stage-1-style handoff file of the steady state (level H over a bed at 0, u = U
    along +x) on the edge x = 0 from y = -1 to y = 1 (inland: +x, the polyline's right)."""
    times = np.arange(0.0, t_end + 0.5, 0.5)
    y = np.linspace(-1.0, 1.0, 5)
    x = np.zeros_like(y)
    shape = (times.size, y.size)
    path = tmp_path / "handoff.nc"
    write_handoff(path, time=times, x=x, y=y, eta=np.full(shape, H), u=np.full(shape, U),
                  v=np.zeros(shape), bed=np.zeros(y.size), producer="test",
                  resolution_m=L0, crs="local projected metres",
                  polyline=np.column_stack([x[[0, -1]], y[[0, -1]]]))
    return read_handoff(path)


# life cycle ------------------------------------------------------------------------------
def test_created_gids_are_unique_and_independent_of_the_order_of_creation():
    cells = np.array([5, 3, 5, 7, 3])
    parents = np.array([40, 11, 12, 9, 2])
    a = lattice_gids(1000, 17, 10, cells, parents)
    order = np.array([3, 0, 4, 2, 1])  # the same creations found in another order
    b = lattice_gids(1000, 17, 10, cells[order], parents[order])
    np.testing.assert_array_equal(a[order], b)
    assert np.unique(a).size == a.size and a.min() >= 1000
    later = lattice_gids(1000, 18, 10, cells, parents)
    assert not set(a) & set(later)
    with pytest.raises(ValueError, match="more than"):
        lattice_gids(0, 0, 10, np.zeros(9, np.int64), np.arange(9))


def test_append_and_remove_keep_every_array_and_extra_in_step():
    pt = Particles.from_positions(np.random.default_rng(1).random((6, 2)))
    pt.extra["x_build"] = pt.x.copy()
    pt.extra["lap"] = np.ones((6, 2))
    append_particles(pt, np.full((2, 2), 9.0), np.ones((2, 2)), BUFFER, np.array([70, 71]))
    assert pt.size == 8 and all(getattr(pt, f).shape[0] == 8 for f in ("x", "v", "p", "gid"))
    np.testing.assert_array_equal(pt.extra["x_build"][6:], 9.0)
    np.testing.assert_array_equal(pt.extra["lap"][6:], 0.0)
    remove = pt.gid % 2 == 1
    assert remove_particles(pt, remove) == 4
    np.testing.assert_array_equal(pt.gid, [0, 2, 4, 70])
    assert pt.extra["lap"].shape == (4, 2) and pt.kind[-1] == BUFFER


def test_edge_frame_rotates_the_handoff_velocity_into_the_inland_normal():
    frame = EdgeFrame.from_polyline([[0.0, -1.0], [0.0, 1.0]], inland="right")
    us, un = frame.rotate(2.0, 0.5)
    assert (float(un), float(us)) == pytest.approx((2.0, 0.5))
    x, y = frame.to_world(0.5, 3.0)
    assert (float(x), float(y)) == pytest.approx((3.0, -0.5))
    with pytest.raises(ValueError, match="not straight"):
        EdgeFrame.from_polyline([[0, 0], [1, 0.5], [2, 0]])
    with pytest.raises(ValueError, match="at least 2 points"):
        EdgeFrame.from_polyline([[0, 0]])


def test_a_strip_thinner_than_the_list_radius_is_refused():
    with pytest.raises(ValueError, match="thinner than the list radius"):
        OpenBoundary(ConstantForcing(H), l0=L0, dim=2, list_radius=0.116, layers=2)


# physics -------------------------------------------------------------------------------
def test_still_water_behind_a_constant_level_inflow_stays_level_and_at_rest():
    sim = _channel(0.0, outflow=False)
    n_fluid = sim.counts["fluid"]
    levels, speeds = [], []
    while sim.time < 1.0 - 1e-9:
        sim.run(sim.time + 0.1)
        lev, u = _level_and_speed(sim)
        levels.append(lev)
        speeds.append(u)
    assert max(abs(lev - H) for lev in levels) < 0.5 * L0
    assert abs(np.mean(speeds)) < 0.01 * math.sqrt(9.81 * H)
    assert sim.counts["fluid"] == n_fluid  # no particle made or lost


def test_steady_uniform_inflow_from_a_handoff_leaves_at_the_outflow(tmp_path):
    U = 0.5
    handoff = _constant_handoff(tmp_path, U)
    frame = EdgeFrame.from_polyline(handoff.polyline, inland="right")
    forcing = HandoffForcing(handoff, frame)
    # the 2D slice lies at s = 1 m along the edge (y = 0)
    pt, bnds, params = open_channel(_params(), H, LENGTH, U, forcing=forcing)
    assert bnds[0].s_rows[0] == 0.0
    pt, bnds, params = open_channel(_params(), H, LENGTH, U, forcing=forcing, s_slice=1.0)
    sim = Simulation(pt, params, boundaries=bnds)
    levels = []
    while sim.time < 3.0 - 1e-9:
        sim.run(sim.time + 0.25)
        levels.append(_level_and_speed(sim)[0])
    inflow, outflow = sim.summary()["open_boundaries"]
    flux_in = U * H * sim.time  # m² per metre of width
    assert inflow["flux_volume"] == pytest.approx(flux_in, rel=1e-9)
    # mass balance: the particles made at the edge carry the handoff's volume
    assert inflow["particle_volume"] == pytest.approx(inflow["flux_volume"], rel=0.02)
    # discharge in and out within 2 %, depth within 2 %
    assert -outflow["particle_volume"] == pytest.approx(inflow["particle_volume"], rel=0.02)
    assert max(abs(lev - H) for lev in levels) < 0.02 * H


def test_simps_still_water_behind_an_inflow_level_stays_level():
    sim = _channel(0.0, scheme="simps", outflow=False, length=1.0)
    n_fluid = sim.counts["fluid"]
    sim.run(0.4)
    lev, u = _level_and_speed(sim, 0.2, 0.8)
    assert abs(lev - H) < 0.5 * L0
    assert abs(u) < 0.02 * math.sqrt(9.81 * H)
    assert sim.counts["fluid"] == n_fluid
    assert np.all(sim.particles.p[sim.particles.kind == BUFFER] >= 0.0)


def test_3d_strip_carries_the_inflow_through_to_the_outflow():
    U = 0.5
    sim = _channel(U, dim=3, length=0.6, breadth=0.2)
    sim.run(0.3)
    inflow, outflow = sim.summary()["open_boundaries"]
    assert inflow["flux_volume"] == pytest.approx(U * H * 0.2 * 0.3, rel=1e-9)
    assert inflow["fluid_in"] > 0 and outflow["fluid_out"] > 0
    assert inflow["particle_volume"] == pytest.approx(inflow["flux_volume"], rel=0.1)
    gid = sim.particles.gid
    assert np.unique(gid).size == gid.size


def test_restart_in_the_middle_of_inflow_is_bit_for_bit(tmp_path):
    U = 0.5
    a = _channel(U)
    a.run(0.2)
    path = write_checkpoint(tmp_path / "c.h5", a.state_dict())
    a.run(0.3)
    b = _channel(U)
    b.load_state_dict(read_checkpoint(path))
    b.run(0.3)
    assert a.step_count == b.step_count
    for name in ("x", "v", "p", "kind", "gid"):
        ia, ib = np.argsort(a.particles.gid), np.argsort(b.particles.gid)
        np.testing.assert_array_equal(getattr(a.particles, name)[ia],
                                      getattr(b.particles, name)[ib], err_msg=name)
    assert a.summary()["open_boundaries"] == b.summary()["open_boundaries"]


# MPI -------------------------------------------------------------------------------------
def _mpi_open_channel(tmp_path, steps: int, dim: int, scheme: str) -> dict:
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    script = Path(__file__).resolve().parent / "mpi_scripts" / "open_channel.py"
    proc = subprocess.run([str(mpiexec), "-n", "2", sys.executable, str(script),
                           str(tmp_path), "--steps", str(steps), "--dim", str(dim),
                           "--scheme", scheme], cwd=root, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][0]
    return json.loads(line[len("RESULT "):])


@pytest.mark.parametrize(("dim", "scheme", "steps"), [(2, "emps", 1500), (3, "emps", 300),
                                                      (2, "simps", 200)])
def test_serial_and_two_ranks_give_the_same_particles_with_inflow_and_outflow(
        tmp_path, dim, scheme, steps):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent / "mpi_scripts"))
    from open_channel import case

    result = _mpi_open_channel(tmp_path, steps, dim, scheme)
    particles, strips, params = case(dim, scheme)
    sim = Simulation(particles, params, boundaries=strips)
    for _ in range(steps):
        sim.step()
    assert sim.summary()["open_boundaries"] == result["open_boundaries"]
    assert result["open_boundaries"][0]["fluid_in"] > 0  # particles were made on the way
    ref = np.load(tmp_path / "open_2ranks.npz")
    order = np.argsort(sim.particles.gid, kind="stable")
    for name in ("gid", "kind", "x", "v", "p"):
        mine = getattr(sim.particles, name)[order]
        if scheme == "emps" or name in ("gid", "kind"):  # E-MPS: bit for bit
            np.testing.assert_array_equal(mine, ref[name], err_msg=name)
        else:  # SI-MPS: the distributed CG sums in another order (round-off)
            scale = max(float(np.max(np.abs(mine))), 1e-12)
            np.testing.assert_allclose(mine, ref[name], rtol=0, atol=1e-9 * scale,
                                       err_msg=name)
