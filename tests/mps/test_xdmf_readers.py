"""``particles.xdmf`` is read step by step, positions included, by meshio's time-series
reader and by VTK's XDMF reader (``vtkXdmfReader``, the reader ParaView uses): a reader of
either kind follows the particles, not only the first snapshot's geometry."""

from __future__ import annotations

import numpy as np
import pytest

from mps_core.io import SnapshotWriter
from mps_core.particles import FLUID, WALL, Particles


def _series(out, steps: int = 3):
    """Snapshots of 9 particles (stored out of gid order) that move between the steps."""
    rng = np.random.default_rng(7)
    x0 = rng.random((9, 2))
    written = []
    with SnapshotWriter(out, float32=False) as w:
        for k in range(steps):
            p = Particles.from_positions(x0 + 0.1 * k, [FLUID] * 6 + [WALL] * 3)
            p.gid[:] = p.gid[::-1].copy()  # memory order is not gid order
            p.p[:] = 10.0 * k + np.arange(9)
            w.write(p, 0.05 * k, 10 * k)
            order = np.argsort(p.gid)
            pos = np.zeros((9, 3))
            pos[:, :2] = p.x[order]
            written.append((0.05 * k, pos, p.p[order].copy()))
    return out / "particles.xdmf", written


def test_meshio_time_series_reader_gives_the_positions_of_every_step(tmp_path):
    meshio = pytest.importorskip("meshio")
    index, written = _series(tmp_path / "out")
    with meshio.xdmf.TimeSeriesReader(index) as reader:
        reader.read_points_cells()
        assert reader.num_steps == len(written)
        for k, (t, pos, p) in enumerate(written):
            time, point_data, _ = reader.read_data(k)
            assert time == t
            np.testing.assert_array_equal(point_data["position"], pos)
            np.testing.assert_array_equal(point_data["pressure"], p)
    assert not np.array_equal(written[0][1], written[-1][1])  # the particles moved


def test_vtk_xdmf_reader_moves_the_points_with_every_step(tmp_path):
    pytest.importorskip("vtkmodules.vtkIOXdmf2")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

    index, written = _series(tmp_path / "out")
    reader = vtkXdmfReader()
    reader.SetFileName(str(index))
    reader.UpdateInformation()
    info = reader.GetOutputInformation(0)
    times = list(info.Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS()))
    assert times == pytest.approx([t for t, _, _ in written], abs=0, rel=1e-15)
    for t, pos, p in written:
        reader.UpdateTimeStep(t)
        grid = reader.GetOutputDataObject(0)
        if grid.IsA("vtkMultiBlockDataSet"):
            grid = grid.GetBlock(0)
        assert grid.GetNumberOfPoints() == len(pos)
        assert grid.GetNumberOfCells() == len(pos)  # one vertex cell per particle
        np.testing.assert_array_equal(vtk_to_numpy(grid.GetPoints().GetData()), pos)
        np.testing.assert_array_equal(vtk_to_numpy(grid.GetPointData().GetArray("pressure")),
                                      p)
