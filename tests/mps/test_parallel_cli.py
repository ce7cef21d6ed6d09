"""``mpiexec -n 2 mps-stage case CONFIG --out DIR`` on a tiny 3D dam break (6,740 particles,
20 steps): the same snapshots, probes and checkpoints as the serial command, written once
(by rank 0), run.json with the ranks and the decomposition; ``--restart`` moves between 1
and 2 ranks both ways. Both list neighbours in the serial 'direct' order (by bucket, x slab
and gid), so the outputs agree to the bit; the 2-rank run compiles its kernels on a fresh
numba cache while the serial one loads them, so the equality does not depend on how the
kernels were compiled."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from mps_core.cli import main
from mps_core.io import read_index, read_snapshot, validate_xdmf

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
MPIEXEC, MPS_STAGE = BIN / "mpiexec", BIN / "mps-stage"
END, INTERVAL = 2.5e-3, 1.25e-3  # 20 steps, outputs and checkpoints at steps 10 and 20

CONFIG = {
    "name": "tiny3d",
    "case": {"type": "dam_break", "dim": 3, "l0": 0.0125, "a": 0.1, "tank_length": 0.45,
             "breadth": 0.05},
    "mps": {"scheme": "emps", "c": "auto", "rebuild": "auto", "skin": 0.2, "threads": 1},
    "run": {"end_time": END, "output_interval": INTERVAL, "checkpoint_interval": INTERVAL,
            "progress": False},
    "output": {"float32": False},
    "parallel": {"partition": "sfc", "balance_threshold": 0.02, "load": "kinds",
                 "cost": {"fluid": 8}},
    "probes": {"pressure": [{"name": "left_wall", "position": [0.0, 0.025, 0.0125]}],
               "water_level": [{"name": "column", "position": [0.025, 0.025]}]},
}


def mpi_stage(nprocs: int, *args, numba_cache: Path | None = None
              ) -> subprocess.CompletedProcess:
    assert MPIEXEC.exists() and MPS_STAGE.exists(), f"no mpiexec/mps-stage in {BIN}"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    if numba_cache is not None:
        env["NUMBA_CACHE_DIR"] = str(numba_cache)
    return subprocess.run([str(MPIEXEC), "-n", str(nprocs), str(MPS_STAGE), *map(str, args)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """The serial and 2-rank runs, and each restarted from the other's first checkpoint."""
    base = tmp_path_factory.mktemp("parallel_cli")
    cfg = base / "tiny3d.yaml"
    cfg.write_text(yaml.safe_dump(CONFIG))
    dirs = {k: base / k for k in ("serial", "two", "two_from_serial", "serial_from_two")}
    assert main(["case", str(cfg), "--out", str(dirs["serial"])]) == 0
    fresh = base / "fresh_numba_cache"
    proc = mpi_stage(2, "case", cfg, "--out", dirs["two"], numba_cache=fresh)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert any(fresh.rglob("*.nbi")), "the 2-rank run did not compile into its own cache"
    dirs["stdout"] = proc.stdout
    first = "checkpoints/checkpoint_00000010.h5"
    proc = mpi_stage(2, "case", cfg, "--out", dirs["two_from_serial"], "--restart",
                     dirs["serial"] / first)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert main(["case", str(cfg), "--out", str(dirs["serial_from_two"]), "--restart",
                 str(dirs["two"] / first)]) == 0
    return dirs


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to the bit (NaN entries, e.g. a dry gauge, must match)."""
    a, b = np.asarray(a), np.asarray(b)
    if not np.issubdtype(a.dtype, np.floating):
        return np.array_equal(a, b)
    return np.array_equal(a, b, equal_nan=True)


def _round_off(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to round-off (1e-9 of the largest value; NaN entries must match): the probes
    sum over the particles in memory order serially and in gid order after the gather."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    ok = ~np.isnan(a)
    if not ok.any():
        return True
    scale = max(float(np.max(np.abs(a[ok]))), 1e-30)
    return float(np.max(np.abs(a[ok] - b[ok]))) <= 1e-9 * scale


def snapshots(out: Path) -> list[tuple[int, float, dict]]:
    return [(e.step, e.time, read_snapshot(out / e.file))
            for e in read_index(out / "particles.xdmf")]


def assert_same_snapshots(a: Path, b: Path, steps: list[int]) -> None:
    sa = {s: (t, d) for s, t, d in snapshots(a)}
    sb = {s: (t, d) for s, t, d in snapshots(b)}
    for step in steps:
        (ta, da), (tb, db) = sa[step], sb[step]
        assert ta == tb
        for name in ("position", "velocity", "pressure", "number_density", "kind", "gid"):
            assert _close(da[name], db[name]), f"step {step}: {name}"


def test_two_rank_command_runs_and_prints_once(runs):
    lines = [ln for ln in runs["stdout"].splitlines() if ln.startswith("mps-stage:")]
    assert len(lines) == 1 and "20 steps" in lines[0] and "2 ranks x 1 threads" in lines[0]


def test_two_rank_command_writes_the_serial_snapshots_and_probes(runs):
    validate_xdmf(runs["two"] / "particles.xdmf")
    assert [s for s, _, _ in snapshots(runs["two"])] == [0, 10, 20]
    assert_same_snapshots(runs["serial"], runs["two"], [0, 10, 20])
    with xr.open_dataset(runs["serial"] / "probes.nc") as s, \
            xr.open_dataset(runs["two"] / "probes.nc") as p:
        assert _round_off(s["pressure"].values, p["pressure"].values)
        assert _round_off(s["eta"].values, p["eta"].values)


def test_two_rank_run_json_counts_every_particle_once_and_reports_the_ranks(runs):
    serial = json.loads((runs["serial"] / "run.json").read_text())
    two = json.loads((runs["two"] / "run.json").read_text())
    assert two["status"] == "ok" and two["ranks"] == 2 and serial["ranks"] == 1
    assert two["particles"] == serial["particles"] and two["dim"] == 3
    assert two["total_steps"] == serial["total_steps"] == 20
    assert two["parallel"]["method"] == "sfc" and sum(two["parallel"]["owned"]) == 6740
    assert {"halo", "decomposition"} <= set(two["phases"])
    assert two["files"]["checkpoints"] == serial["files"]["checkpoints"] == [
        "checkpoints/checkpoint_00000010.h5", "checkpoints/checkpoint_00000020.h5"]


def test_restart_moves_between_one_and_two_ranks_and_continues_to_the_bit(runs):
    assert_same_snapshots(runs["serial"], runs["two_from_serial"], [10, 20])
    assert_same_snapshots(runs["serial"], runs["serial_from_two"], [10, 20])
    restarted = json.loads((runs["two_from_serial"] / "run.json").read_text())
    assert restarted["restart"]["step"] == 10 and restarted["ranks"] == 2


def test_two_rank_command_refuses_a_pressure_solve_it_cannot_distribute(tmp_path):
    doc = {**CONFIG, "mps": {**CONFIG["mps"], "scheme": "simps", "laplacian": "lsmps"}}
    cfg = tmp_path / "lsmps.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    proc = mpi_stage(2, "check", cfg)
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mps-stage:")]
    assert len(errors) == 1 and "config error: mps.laplacian:" in errors[0]
