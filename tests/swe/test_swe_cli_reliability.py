"""`swe-stage` refuses every bad input before any work and ends cleanly on a signal:

- NaN and infinity (YAML ``.nan``, ``.inf``) are refused naming the key (JSON schema takes
  them for numbers); unknown top-level keys, duplicate gauge and grid names and a handoff
  file outside ``--out`` are refused; a YAML syntax error is one line;
- ``--out`` under a file, on a file or where nothing can be written is refused before the
  simulation runs (exit 2, nothing written);
- SIGINT and SIGTERM at the start, in the middle of the run and while the products are
  written end the run within seconds with exit 130/143, leave no temporary file and no
  file under its final name that is not complete (and no run.json).
"""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr
import yaml

from swe_stage.cli import main
from tests.cli_signals import check_interrupted, interrupt
from tests.swe.test_cli import BASE

ROOT = Path(__file__).resolve().parents[2]


def _config(tmp_path: Path, mutate=None, name: str = "config.yaml") -> Path:
    doc = copy.deepcopy(BASE)
    if mutate is not None:
        mutate(doc)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _refused(tmp_path, capsys, path: Path, key: str, *extra: str) -> str:
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-progress", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert key in err, err
    assert not out.exists()
    return err


NONFINITE = {
    "duration_inf": (lambda s: s.update(duration=float("inf")), "stage1.duration"),
    "gauge_interval_nan": (lambda s: s["output"].update(gauge_interval=float("nan")),
                           "stage1.output.gauge_interval"),
    "dt_nan": (lambda s: s.update(dt=float("nan")), "stage1.dt"),
    "dry_tolerance_nan": (lambda s: s.update(dry_tolerance=float("nan")),
                          "stage1.dry_tolerance"),
    "level_value_nan": (lambda s: s["boundaries"].update(east={"kind": "level",
                                                               "value": float("nan")}),
                        "stage1.boundaries.east.value"),
    "gravity_inf": (lambda s: s.update(gravity=float("inf")), "stage1.gravity"),
    "grid_corner_nan": (lambda s: s["grids"][0].update(x0=float("nan")),
                        "stage1.grids[0].x0"),
    "fault_slip_minus_inf": (lambda s: s["source"]["okada"]["faults"][0].update(
        slip=float("-inf")), "stage1.source.okada.faults[0].slip"),
}


@pytest.mark.parametrize("case", sorted(NONFINITE))
def test_nan_and_infinity_are_refused_naming_the_key(tmp_path, capsys, case):
    mutate, key = NONFINITE[case]
    path = _config(tmp_path, lambda d: mutate(d["stage1"]))
    assert ".nan" in path.read_text() or ".inf" in path.read_text()  # as a user writes them
    err = _refused(tmp_path, capsys, path, key + ":")
    assert "finite" in err


def test_unknown_top_level_key_is_refused(tmp_path, capsys):
    path = _config(tmp_path, lambda d: d.update(stage_1={"duration": 1.0}))
    _refused(tmp_path, capsys, path, "stage_1: unknown top-level key")


def test_duplicate_gauge_names_are_refused(tmp_path, capsys):
    def twice(d):
        d["stage1"]["gauges"].append({"name": "g1", "x": 1600.0, "y": 1350.0})

    _refused(tmp_path, capsys, _config(tmp_path, twice), "stage1.gauges[1].name")


def test_duplicate_grid_names_are_refused(tmp_path, capsys):
    def twice(d):
        d["stage1"]["grids"][1]["name"] = "G0"
        d["stage1"]["grids"][1]["parent"] = "G0"

    _refused(tmp_path, capsys, _config(tmp_path, twice), "stage1.grids[1].name")


@pytest.mark.parametrize("name", ["/tmp/elsewhere.nc", "../up.nc", "sub/handoff.nc"])
def test_a_handoff_file_outside_the_output_directory_is_refused(tmp_path, capsys, name):
    path = _config(tmp_path, lambda d: d["stage1"]["handoff"].update(file=name))
    _refused(tmp_path, capsys, path, "stage1.handoff.file")
    assert not Path(name).is_absolute() or not Path(name).exists()


def test_a_yaml_syntax_error_is_one_line_with_its_position(tmp_path, capsys):
    path = tmp_path / "broken.yaml"
    path.write_text("stage1:\n  duration: 10\n  grids: [\n    {name: G0\n")
    err = _refused(tmp_path, capsys, path, str(path))
    assert "not valid YAML" in err and "line " in err


def test_a_bad_scenario_name_is_refused(tmp_path, capsys):
    path = _config(tmp_path, lambda d: d.update(scenario="../../etc"))
    _refused(tmp_path, capsys, path, "scenario")


@pytest.fixture
def no_run(monkeypatch):
    """Fail the test if the simulation starts: the output checks must come first."""
    import swe_stage.runner

    def refuse(*args, **kwargs):
        raise AssertionError("the run started before --out was checked")

    monkeypatch.setattr(swe_stage.runner, "execute", refuse)


def test_out_under_a_file_is_refused_before_the_run(tmp_path, capsys, no_run):
    (tmp_path / "afile").write_text("x")
    assert main(["run", str(_config(tmp_path)), "--out", str(tmp_path / "afile" / "sub"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "afile" in err and len(err.strip().splitlines()) == 1


def test_out_on_an_existing_file_is_refused_before_the_run(tmp_path, capsys, no_run):
    (tmp_path / "afile").write_text("x")
    assert main(["run", str(_config(tmp_path)), "--out", str(tmp_path / "afile"),
                 "--no-progress"]) == 2
    assert "--out" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "x"


def test_out_where_nothing_can_be_written_is_refused_before_the_run(tmp_path, capsys, no_run):
    assert main(["run", str(_config(tmp_path)), "--out", "/proc/swe_stage_test_out",
                 "--no-progress"]) == 2
    assert "--out: cannot write into /proc/swe_stage_test_out" in capsys.readouterr().err


# -- signals ----------------------------------------------------------------------------

#: a run of ~10 s that prints a marker and pauses in the netCDF close of its first product
#: file (the moment the lock of the netCDF library is held), so that a signal can be sent
#: "during the writes"
SLOW_WRITE = r"""
import sys, time
import xarray.backends.netCDF4_ as nc4
real = nc4.NetCDF4DataStore.close
def close(self, **kw):
    print("WRITING", flush=True)
    time.sleep(1.5)
    return real(self, **kw)
nc4.NetCDF4DataStore.close = close
from swe_stage.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _start(tmp_path: Path, when: str) -> tuple[subprocess.Popen, Path]:
    duration = 60.0 if when == "writes" else 1200.0
    cfg = _config(tmp_path, lambda d: d["stage1"].update(duration=duration))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT),
                                                       os.environ.get("PYTHONPATH", "")]))
    args = ["run", str(cfg), "--out", str(out), "--no-progress"]
    cmd = [sys.executable, "-c", SLOW_WRITE, *args]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return proc, out


def _left_clean(out: Path) -> None:
    """No temporary file; every netCDF file under its final name opens complete; no
    run.json (the run did not finish)."""
    if not out.exists():
        return
    names = sorted(p.name for p in out.rglob("*"))
    assert not [n for n in names if ".tmp-" in n], names
    assert "run.json" not in names
    for f in out.glob("*.nc"):
        with xr.open_dataset(f) as ds:
            ds.load()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("when", ["start", "middle", "writes"])
def test_a_signal_ends_the_run_cleanly_with_128_plus_its_number(tmp_path, signum, when):
    proc, out = _start(tmp_path, when)
    # "middle": the output directory is created just before the run starts
    rc, err, took = interrupt(proc, signum, when, out.exists, 2.0)
    check_interrupted(rc, err, took, signum, when)
    _left_clean(out)
    if when == "writes":  # the file being written when the signal came was completed
        assert out.is_dir() and list(out.glob("products_*.nc"))


def test_the_top_level_keys_are_those_of_the_workflow_schema():
    from swe_stage.config import PIPELINE_KEYS

    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
    assert set(PIPELINE_KEYS) == set(schema["properties"])
