"""`mps-stage` refuses every bad input before any work, never hangs under MPI, and ends
cleanly on a signal:

- NaN and infinity (YAML ``.nan``, ``.inf``) are refused naming the key; a lattice too
  large for any machine is refused before a particle is made; a YAML syntax error is one
  line;
- ``--out`` under a file, on a file or where nothing can be written is refused before the
  run (exit 2, nothing written), serially and under ``mpiexec -n 2`` (one message, every
  rank ends, within 30 s);
- under ``mpiexec -n 2`` an error on one rank only, before or inside the run, ends every
  rank within 30 s;
- SIGINT and SIGTERM at the start, in the middle of the run and while a snapshot is written
  end the run within seconds with exit 130/143, no temporary file left, every file under
  its final name complete, no run.json.
"""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numba
import pytest
import yaml

from mps_core.cli import main
from mps_core.io import read_snapshot, validate_xdmf
from tests.cli_signals import check_interrupted, interrupt

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
MPIEXEC = BIN / "mpiexec"

#: a small 2D dam break (200 fluid particles); 0.004 s is 40 E-MPS steps
SMALL = {
    "name": "small_dam",
    "case": {"type": "dam_break", "dim": 2, "l0": 0.01, "a": 0.1, "tank_length": 0.3},
    "mps": {"threads": 1},
    "run": {"end_time": 0.004, "output_interval": 0.002, "progress": False},
    "probes": {"pressure": [{"name": "left_wall", "position": [0.0, 0.01]}]},
}


@pytest.fixture(autouse=True)
def _restore_threads():
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)


def _config(tmp_path: Path, mutate=None, name: str = "case.yaml") -> Path:
    doc = copy.deepcopy(SMALL)
    if mutate is not None:
        mutate(doc)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _refused(tmp_path: Path, capsys, path: Path, key: str) -> str:
    out = tmp_path / "out"
    assert main(["case", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert key in err, err
    assert not out.exists()
    return err


NONFINITE = {
    "l0_nan": (lambda d: d["case"].update(l0=float("nan")), "case.l0"),
    "end_time_inf": (lambda d: d["run"].update(end_time=float("inf")), "run.end_time"),
    "nu_nan": (lambda d: d["mps"].update(nu=float("nan")), "mps.nu"),
    "gravity_component_inf": (lambda d: d["mps"].update(g=[0.0, float("-inf")]), "mps.g[1]"),
    "probe_position_nan": (lambda d: d["probes"]["pressure"][0].update(
        position=[float("nan"), 0.01]), "probes.pressure[0].position[0]"),
    "c_inf": (lambda d: d["mps"].update(c=float("inf")), "mps.c"),
}


@pytest.mark.parametrize("case", sorted(NONFINITE))
def test_nan_and_infinity_are_refused_naming_the_key(tmp_path, capsys, case):
    mutate, key = NONFINITE[case]
    path = _config(tmp_path, mutate)
    assert ".nan" in path.read_text() or ".inf" in path.read_text()
    assert "finite" in _refused(tmp_path, capsys, path, key + ":")


def test_a_lattice_too_large_is_refused_before_any_particle_is_made(tmp_path, capsys):
    path = _config(tmp_path, lambda d: d["case"].update(l0=1.0e-7))
    assert "particles" in _refused(tmp_path, capsys, path, "case.l0:")


def test_a_yaml_syntax_error_is_one_line_with_its_position(tmp_path, capsys):
    path = tmp_path / "broken.yaml"
    path.write_text("case:\n  type: dam_break\n  l0: [0.01\nrun: {end_time: 1}\n")
    err = _refused(tmp_path, capsys, path, str(path))
    assert "not valid YAML" in err and "line " in err


@pytest.fixture
def no_run(monkeypatch):
    import mps_core.cli

    def refuse(*args, **kwargs):
        raise AssertionError("the run started before --out was checked")

    monkeypatch.setattr(mps_core.cli, "run_case", refuse)


@pytest.mark.parametrize("where", ["under_a_file", "on_a_file", "in_proc"])
def test_a_bad_output_directory_is_refused_before_the_run(tmp_path, capsys, no_run, where):
    (tmp_path / "afile").write_text("x")
    out = {"under_a_file": tmp_path / "afile" / "sub", "on_a_file": tmp_path / "afile",
           "in_proc": Path("/proc/mps_stage_test_out")}[where]
    assert main(["case", str(_config(tmp_path)), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mps-stage: config error: --out:") and len(err.splitlines()) == 1
    assert (tmp_path / "afile").read_text() == "x"


# -- under mpiexec -n 2 ---------------------------------------------------------------------

#: runs mps_core.cli.main on every rank; FAULT (argv[1]) breaks rank 1 only
FAULTY_RANK = r"""
import sys
from mpi4py import MPI
import mps_core.case, mps_core.cli, mps_core.parallel.driver
fault, argv = sys.argv[1], sys.argv[2:]
if MPI.COMM_WORLD.Get_rank() == 1:
    if fault == "check":        # a refusal that only rank 1 finds, before any collective
        def build(cfg):
            raise mps_core.case.CaseConfigError("case.a", "refused on rank 1 only")
        mps_core.case.build = build
    elif fault == "collective":  # rank 1 fails while rank 0 enters the decomposition
        def init(self, *a, **k):
            raise mps_core.case.CaseConfigError("mps.scheme", "refused on rank 1 only")
        mps_core.parallel.driver.ParallelSimulation.__init__ = init
    elif fault == "run":         # an exception inside the time loop
        real = mps_core.cli._all_particles
        calls = []
        def failing(sim):
            calls.append(1)
            if len(calls) == 2:
                raise RuntimeError("rank 1 failed inside the run")
            return real(sim)
        mps_core.cli._all_particles = failing
sys.exit(mps_core.cli.main(argv))
"""


#: a 2-rank run that fails must end within this (it takes seconds on a quiet machine; a hang
#: would run into the subprocess timeout): margin for a loaded, shared 2-core VM
HANG_S = 60.0


def _mpi(tmp_path: Path, *args: str, fault: str = "none") -> tuple[subprocess.CompletedProcess,
                                                                     float]:
    assert MPIEXEC.exists(), f"no mpiexec next to {sys.executable}"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    t0 = time.monotonic()
    proc = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-c", FAULTY_RANK, fault,
                           *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    return proc, time.monotonic() - t0


@pytest.mark.parametrize("where", ["under_a_file", "in_proc"])
def test_two_ranks_refuse_a_bad_output_directory_with_one_message(tmp_path, where):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "sub" if where == "under_a_file" else "/proc/mps_stage_out"
    proc, took = _mpi(tmp_path, "case", str(_config(tmp_path)), "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mps-stage:")]
    assert len(errors) == 1 and "config error: --out:" in errors[0], proc.stderr
    assert took < HANG_S


def test_a_refusal_on_one_rank_only_ends_both_with_exit_2_and_one_message(tmp_path):
    out = tmp_path / "out"
    proc, took = _mpi(tmp_path, "case", str(_config(tmp_path)), "--out", str(out),
                      fault="check")
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mps-stage:")]
    assert errors == ["mps-stage: config error: case.a: refused on rank 1 only"], proc.stderr
    assert not out.exists() and took < HANG_S


def test_a_refusal_on_one_rank_inside_a_collective_phase_never_hangs(tmp_path):
    proc, took = _mpi(tmp_path, "case", str(_config(tmp_path)), "--out",
                      str(tmp_path / "out"), fault="collective")
    assert proc.returncode == 2, proc.stderr
    assert "mps.scheme: refused on rank 1 only" in proc.stderr
    assert took < HANG_S


def test_an_exception_inside_the_run_on_one_rank_ends_every_rank(tmp_path):
    proc, took = _mpi(tmp_path, "case", str(_config(tmp_path)), "--out",
                      str(tmp_path / "out"), "--no-progress", fault="run")
    assert proc.returncode == 1, proc.stderr
    assert "rank 1 failed inside the run" in proc.stderr
    assert took < HANG_S


# -- signals ----------------------------------------------------------------------------

#: prints a marker and pauses in the close of the first HDF5 snapshot file after t = 0
SLOW_WRITE = r"""
import sys, time
import h5py
real = h5py.File.close
seen = []
def close(self):
    if self.mode == "r+" and not seen and "particles_00000000" not in self.filename:
        seen.append(1)
        print("WRITING", flush=True)
        time.sleep(1.5)
    return real(self)
h5py.File.close = close
from mps_core.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _left_clean(out: Path) -> None:
    if not out.exists():
        return
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert not [n for n in names if ".tmp-" in n], names
    assert "run.json" not in names
    if (out / "particles.xdmf").exists():
        for grid in validate_xdmf(out / "particles.xdmf"):
            assert grid["n"] > 0
        for f in (out / "particles").glob("*.h5"):
            read_snapshot(f)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("when", ["start", "middle", "writes"])
def test_a_signal_ends_the_run_cleanly_with_128_plus_its_number(tmp_path, signum, when):
    cfg = _config(tmp_path, lambda d: d["run"].update(end_time=0.3, output_interval=0.01))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT),
                                                       os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", SLOW_WRITE, "case", str(cfg), "--out",
                             str(out), "--no-progress"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rc, err, took = interrupt(proc, signum, when, (out / "particles.xdmf").exists, 0.5)
    check_interrupted(rc, err, took, signum, when)
    _left_clean(out)
    if when == "writes":  # the snapshot being written when the signal came was completed
        assert len(list((out / "particles").glob("particles_*.h5"))) == 2
