"""Particle snapshots (HDF5 per output) and their XDMF index: round trip by gid, an index
that references existing datasets of the declared shape and type, increasing times, and an
index that stays valid when a write fails or the process is killed mid-write. Also the
run.json summary (mps_core.runinfo), the other per-run output."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from mps_core.io import SnapshotError, SnapshotWriter, read_index, read_snapshot, validate_xdmf
from mps_core.particles import DUMMY, FLUID, WALL, Particles
from mps_core.runinfo import PhaseTimer, current_rss_bytes, run_summary, write_run_json

REPO = Path(__file__).resolve().parents[2]

# the XDMF number types a reader maps to numpy, written out here independently of mps_core.io
XDMF_DTYPES = {("Float", "4"): np.float32, ("Float", "8"): np.float64, ("Int", "1"): np.int8,
               ("Char", "1"): np.int8, ("Int", "4"): np.int32, ("Int", "8"): np.int64}


def _particles(dim: int, n_side: int, seed: int = 0) -> Particles:
    l0 = 0.01
    axes = [np.arange(n_side) * l0] * dim
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim) + 123.456
    rng = np.random.default_rng(seed)
    kinds = rng.choice(np.array([FLUID, WALL, DUMMY], dtype=np.int8), size=x.shape[0])
    p = Particles.from_positions(x, kinds)
    p.v = rng.normal(size=p.x.shape)
    p.p = rng.uniform(0.0, 5e4, p.size)
    p.n = rng.uniform(5.0, 7.0, p.size)
    p.permute(rng.permutation(p.size))  # the memory order of a Direct-search run
    return p


def _advance(p: Particles, rng: np.random.Generator, dt: float) -> None:
    p.x = p.x + dt * p.v
    p.p = p.p * rng.uniform(0.9, 1.1, p.size)
    p.permute(rng.permutation(p.size))


def _series(tmp_path, dim, *, float32=True, kinds=None, grow=False):
    """Write 4 snapshots; return the writer and the particles as they were at each write."""
    rng = np.random.default_rng(1)
    p = _particles(dim, 9 if dim == 2 else 5)
    written = []
    with SnapshotWriter(tmp_path / "out", float32=float32, kinds=kinds) as w:
        for k, (step, t) in enumerate([(0, 0.0), (150, 0.0375), (300, 0.075), (450, 0.1125)]):
            if grow and k == 2:  # inflow: new particles with new gids
                new = Particles.from_positions(p.x[:7] + 0.5, FLUID, gid_start=10_000)
                p = Particles(**{f: np.concatenate([getattr(p, f), getattr(new, f)])
                                 for f in ("x", "v", "p", "n", "kind", "body", "gid")})
            written.append((step, t, Particles(**{f: getattr(p, f).copy() for f in
                                                  ("x", "v", "p", "n", "kind", "body", "gid")})))
            w.write(p, t, step)
            _advance(p, rng, 0.0375)
    return w, written


@pytest.mark.parametrize("dim", [2, 3])
def test_snapshot_round_trip_gives_the_particles_by_gid_to_float32_precision(tmp_path, dim):
    w, written = _series(tmp_path, dim)
    for step, t, p in written:
        snap = read_snapshot(w.snapshot_path(step))
        order = np.argsort(p.gid)
        assert snap["attrs"]["time"] == t and snap["attrs"]["step"] == step
        np.testing.assert_array_equal(snap["gid"], p.gid[order])
        pos = np.zeros((p.size, 3), np.float32)
        pos[:, :dim] = p.x[order]  # rounded to float32; z padded with zeros in 2D
        vel = np.zeros((p.size, 3), np.float32)
        vel[:, :dim] = p.v[order]
        assert snap["position"].dtype == np.float32
        np.testing.assert_array_equal(snap["position"], pos)
        np.testing.assert_array_equal(snap["velocity"], vel)
        np.testing.assert_array_equal(snap["pressure"], p.p[order].astype(np.float32))
        np.testing.assert_array_equal(snap["number_density"], p.n[order].astype(np.float32))
        np.testing.assert_array_equal(snap["kind"], p.kind[order])
        assert snap["kind"].dtype == np.int32 and snap["gid"].dtype == np.int64
        # float32 keeps ~7 digits: positions 123.456 m from the origin to 1e-5 m
        np.testing.assert_allclose(snap["position"][:, :dim], p.x[order], rtol=0, atol=1e-5)


def test_float64_snapshots_are_exact(tmp_path):
    w, written = _series(tmp_path, 3, float32=False)
    step, _, p = written[-1]
    snap = read_snapshot(w.snapshot_path(step))
    order = np.argsort(p.gid)
    assert snap["position"].dtype == np.float64
    np.testing.assert_array_equal(snap["position"], p.x[order])
    np.testing.assert_array_equal(snap["pressure"], p.p[order])


def test_only_the_chosen_kinds_are_written(tmp_path):
    w, written = _series(tmp_path, 2, kinds=(FLUID, WALL))
    step, _, p = written[1]
    snap = read_snapshot(w.snapshot_path(step))
    keep = p.kind != DUMMY
    np.testing.assert_array_equal(snap["gid"], np.sort(p.gid[keep]))
    assert not np.any(snap["kind"] == DUMMY) and snap["attrs"]["n_particles_run"] == p.size
    validate_xdmf(w.index_path)


@pytest.mark.parametrize("dim", [2, 3])
def test_xdmf_references_existing_datasets_with_matching_shapes_and_types(tmp_path, dim):
    w, written = _series(tmp_path, dim, grow=True)  # the particle count changes in time
    root = ET.parse(w.index_path).getroot()
    assert root.tag == "Xdmf"
    series = root.find("Domain/Grid")
    assert (series.get("GridType"), series.get("CollectionType")) == ("Collection", "Temporal")
    grids = series.findall("Grid")
    assert len(grids) == len(written)
    times = []
    for grid, (step, t, p) in zip(grids, written, strict=True):
        assert grid.get("GridType") == "Uniform" and grid.get("Name") == f"step_{step:08d}"
        times.append(float(grid.find("Time").get("Value")))
        assert times[-1] == t  # the time string round-trips the float64
        topo = grid.find("Topology")
        assert topo.get("TopologyType") == "Polyvertex"
        assert int(topo.get("NumberOfElements")) == p.size
        assert grid.find("Geometry").get("GeometryType") == "XYZ"
        names = {a.get("Name"): a for a in grid.findall("Attribute")}
        assert set(names) == {"position", "velocity", "pressure", "number_density", "kind",
                              "gid"}
        assert names["position"].get("AttributeType") == "Vector"
        assert names["velocity"].get("AttributeType") == "Vector"
        assert all(names[k].get("AttributeType") == "Scalar"
                   for k in ("pressure", "number_density", "kind", "gid"))
        for item in grid.iter("DataItem"):
            assert item.get("Format") == "HDF"
            file, h5path = item.text.strip().split(":")
            target = w.index_path.parent / file
            assert target.is_file(), target
            dims = tuple(int(s) for s in item.get("Dimensions").split())
            with h5py.File(target, "r") as f:
                assert h5path in f, (target, h5path)
                ds = f[h5path]
                assert ds.shape == dims
                assert ds.dtype == XDMF_DTYPES[(item.get("NumberType"), item.get("Precision"))]
                assert dims[0] == p.size
                if h5path == "/connectivity":
                    np.testing.assert_array_equal(ds[()], np.arange(p.size))
                if h5path in ("/position", "/velocity"):
                    assert dims == (p.size, 3)
    assert times == [t for _, t, _ in written]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert [g["time"] for g in validate_xdmf(w.index_path)] == times


def test_meshio_reads_the_index_as_a_time_series(tmp_path):
    meshio = pytest.importorskip("meshio")
    w, written = _series(tmp_path, 3)
    with meshio.xdmf.TimeSeriesReader(w.index_path) as reader:
        points, cells = reader.read_points_cells()  # meshio takes the first grid's mesh
        _, _, p0 = written[0]
        order0 = np.argsort(p0.gid)
        np.testing.assert_array_equal(points, p0.x[order0].astype(np.float32))
        assert cells[0].type == "vertex" and len(cells[0].data) == p0.size
        for k, (_, t, p) in enumerate(written):
            time, point_data, _ = reader.read_data(k)
            assert time == t
            np.testing.assert_array_equal(point_data["pressure"],
                                          p.p[np.argsort(p.gid)].astype(np.float32))
            assert point_data["kind"].dtype == np.int32
            np.testing.assert_array_equal(point_data["gid"], np.sort(p.gid))


def test_a_failed_snapshot_write_leaves_the_previous_snapshots_readable(tmp_path, monkeypatch):
    p = _particles(2, 6)
    w = SnapshotWriter(tmp_path / "out")
    w.write(p, 0.0, 0)
    w.write(p, 0.1, 10)
    real = h5py.Group.create_dataset

    def failing(self, name, *args, **kwargs):
        if name == "pressure":
            raise OSError("disk full (simulated)")
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="disk full"):
        w.write(p, 0.2, 20)
    monkeypatch.undo()
    assert [g["time"] for g in validate_xdmf(w.index_path)] == [0.0, 0.1]
    assert not w.snapshot_path(20).exists()
    assert [f.name for f in w.snap_dir.iterdir() if f.name.startswith(".")] == []
    w.write(p, 0.2, 20)  # the writer carries on
    assert [g["time"] for g in validate_xdmf(w.index_path)] == [0.0, 0.1, 0.2]


def test_a_run_killed_mid_write_leaves_a_valid_index_of_the_complete_snapshots(tmp_path):
    out = tmp_path / "out"
    script = textwrap.dedent(f"""
        import os, signal, sys
        import h5py, numpy as np
        sys.path.insert(0, {str(REPO)!r})
        from mps_core.io import SnapshotWriter
        from mps_core.particles import Particles
        p = Particles.from_positions(np.random.default_rng(0).random((500, 3)))
        w = SnapshotWriter({str(out)!r})
        w.write(p, 0.0, 0)
        w.write(p, 0.5, 100)
        real = h5py.Group.create_dataset
        def killing(self, name, *args, **kwargs):
            if name == "velocity":
                os.kill(os.getpid(), signal.SIGKILL)
            return real(self, name, *args, **kwargs)
        h5py.Group.create_dataset = killing
        w.write(p, 1.0, 200)
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == -9, res.stderr
    assert [(g["grid"], g["time"]) for g in validate_xdmf(out / "particles.xdmf")] == \
        [("step_00000000", 0.0), ("step_00000100", 0.5)]
    leftovers = [f.name for f in (out / "particles").iterdir() if f.name.startswith(".")]
    assert len(leftovers) == 1 and leftovers[0].startswith(".particles_00000200.h5.tmp-")
    # the restarted run's writer removes the half-written temporary and continues the index
    p = Particles.from_positions(np.zeros((3, 3)))
    w = SnapshotWriter(out, append=True)
    assert [f.name for f in w.snap_dir.iterdir() if f.name.startswith(".")] == []
    w.write(p, 1.0, 200)
    assert [g["n"] for g in validate_xdmf(w.index_path)] == [500, 500, 3]


def test_a_restarted_run_replaces_the_snapshots_after_its_restart_step(tmp_path):
    p = _particles(2, 5)
    w = SnapshotWriter(tmp_path)
    for step in (0, 10, 20, 30):
        w.write(p, step * 0.01, step)
    w = SnapshotWriter(tmp_path, append=True)  # restart from the checkpoint of step 15
    w.write(p, 0.2, 20)
    assert [e.step for e in read_index(w.index_path)] == [0, 10, 20]
    assert not w.snapshot_path(30).exists()
    assert [g["time"] for g in validate_xdmf(w.index_path)] == [0.0, 0.1, 0.2]
    fresh = SnapshotWriter(tmp_path)  # a new run in the same directory starts over
    assert read_index(fresh.index_path) == [] and not w.snapshot_path(0).exists()


def test_snapshot_times_must_increase(tmp_path):
    p = _particles(2, 4)
    w = SnapshotWriter(tmp_path)
    w.write(p, 1.0, 10)
    with pytest.raises(ValueError, match="not after the previous snapshot"):
        w.write(p, 1.0, 11)


def test_validate_xdmf_names_a_missing_dataset(tmp_path):
    w, written = _series(tmp_path, 2)
    with h5py.File(w.snapshot_path(written[1][0]), "a") as f:
        del f["pressure"]
    with pytest.raises(SnapshotError, match=r"step_00000150.*'pressure'.*missing"):
        validate_xdmf(w.index_path)


def test_extra_arrays_and_body_are_written_on_request(tmp_path):
    p = _particles(2, 4)
    p.extra["free_surface"] = p.n < 6.0
    p.extra["u_star"] = p.v * 2.0
    w = SnapshotWriter(tmp_path, fields=("pressure", "body", "free_surface", "u_star"))
    w.write(p, 0.0, 0)
    snap = read_snapshot(w.snapshot_path(0))
    order = np.argsort(p.gid)
    np.testing.assert_array_equal(snap["free_surface"], p.extra["free_surface"][order])
    assert snap["u_star"].shape == (p.size, 3) and snap["body"].dtype == np.int32
    validate_xdmf(w.index_path)
    with pytest.raises(KeyError, match="nope"):
        SnapshotWriter(tmp_path / "b", fields=("nope",)).write(p, 0.0, 0)


def test_run_summary_counts_kinds_and_reports_throughput_and_memory(tmp_path):
    baseline = current_rss_bytes()
    p = _particles(3, 6)  # 216 particles of kinds fluid / wall / dummy
    timer = PhaseTimer()
    timer.add("neighbours", 1.5)
    timer.add("pressure", 2.0)
    with timer("output"):
        pass
    s = run_summary(particles=p, steps=100, wall_time_s=5.0, phase_times=timer.times,
                    threads=2, simulated_time_s=0.25, baseline_rss_bytes=baseline,
                    stage="stage2", extra={"mass_balance": {"residual_kg": np.float64(0.0)},
                                           "files": [tmp_path / "particles.xdmf"]})
    counts = {k: int(np.sum(p.kind == v)) for k, v in (("fluid", FLUID), ("wall", WALL),
                                                       ("dummy", DUMMY))}
    assert s["particles"] == {**counts, "rigid": 0, "buffer": 0, "total": 216}
    assert s["particle_steps"] == 21_600 and s["particle_steps_per_s"] == 21_600 / 5.0
    assert s["particle_steps_per_s_per_core"] == 21_600 / 10.0
    assert s["phases"]["pressure"]["fraction"] == 0.4
    assert s["phases"]["other"]["wall_s"] == pytest.approx(1.5, abs=1e-3)
    assert s["memory"]["peak_rss_bytes"] >= s["memory"]["particle_arrays_bytes"] > 0
    assert s["memory"]["particle_arrays_bytes_per_particle"] == p.nbytes() / 216
    path = write_run_json(tmp_path / "run.json", s)
    back = json.loads(path.read_text())
    assert back["files"] == [str(tmp_path / "particles.xdmf")]
    assert back["mass_balance"]["residual_kg"] == 0.0 and back["stage"] == "stage2"
