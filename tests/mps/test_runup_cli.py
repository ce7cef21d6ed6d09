"""`mps-stage runup`: the stage-2 command writes its outputs from a scenario config and a
handoff file, `--check` writes nothing, every bad input exits 2 with one line naming the key
or file and nothing written, and a run on 2 MPI ranks writes the serial run's products."""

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
from tsunami_io.handoff import write_handoff

H = 0.5


def _scenario(tmp_path: Path, **stage2) -> Path:
    section = {"l0": 0.05, "length": 2.0, "dim": 2, "edge": {"inland": "right"},
               "terrain": {"kind": "flat", "depth": H}, "end_time": 0.3,
               "gauges": [{"name": "mid", "x": 1.0, "y": 0.0}],
               "handoff": {"polyline": [[1.5, -1.0], [1.5, 1.0]], "interval": 0.05},
               "output": {"checkpoint_interval": 0.15, "progress": False}}
    section.update(stage2)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump({"scenario": "flat", "stage2": section}, sort_keys=False))
    return path


def _handoff(tmp_path: Path) -> Path:
    times = np.arange(0.0, 5.25, 0.5)
    y = np.linspace(-1.0, 1.0, 5)
    shape = (times.size, y.size)
    path = tmp_path / "handoff_stage2.nc"
    write_handoff(path, time=times, x=np.zeros_like(y), y=y, eta=np.zeros(shape),
                  u=np.full(shape, 0.5), v=np.zeros(shape), bed=np.full(y.size, -H),
                  producer="swe_stage", resolution_m=0.05, crs="local projected metres",
                  polyline=[[0.0, -1.0], [0.0, 1.0]])
    return path


def _run(capsys, *args) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_runup_writes_products_gauges_the_stage3_handoff_and_run_json(tmp_path, capsys):
    out = tmp_path / "stage2"
    status, stdout, _ = _run(capsys, "runup", _scenario(tmp_path), "--inflow",
                             _handoff(tmp_path), "--out", out)
    assert status == 0, stdout
    names = {p.name for p in out.iterdir()}
    assert {"products.nc", "gauges.nc", "handoff_stage3.nc", "particles.xdmf", "run.json",
            "checkpoints"} <= names
    run = json.loads((out / "run.json").read_text())
    assert run["stage"] == "mps_runup" and run["status"] == "ok"
    assert run["mass_balance"]["handoff_flux_volume"] == pytest.approx(0.5 * H * 0.3)
    assert "mass balance" in stdout


def test_runup_check_validates_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "stage2"
    status, stdout, _ = _run(capsys, "runup", _scenario(tmp_path), "--inflow",
                             _handoff(tmp_path), "--out", out, "--check")
    assert status == 0 and stdout.startswith("mps-stage: config OK: flat run-up 2D")
    assert not out.exists()


@pytest.mark.parametrize(("stage2", "inflow", "key"), [
    ({"end_time": 50.0}, None, "--inflow"),  # the handoff does not cover the window
    ({}, "missing.nc", "--inflow"),
    ({"l0": float("nan")}, None, "stage2.l0"),
    ({"length": 2.02}, None, "stage2"),  # off the lattice
    ({"terrain": {"kind": "file", "path": "nowhere.nc"}}, None, "stage2.terrain"),
    ({"gauges": [{"name": "far", "x": 9.0, "y": 0.0}]}, None, "stage2.gauges"),
])
def test_bad_runup_input_exits_2_naming_the_key_and_writes_nothing(tmp_path, capsys, stage2,
                                                                    inflow, key):
    out = tmp_path / "stage2"
    handoff = tmp_path / inflow if inflow else _handoff(tmp_path)
    status, _, err = _run(capsys, "runup", _scenario(tmp_path, **stage2), "--inflow",
                          handoff, "--out", out)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith(f"mps-stage: config error: {key}"), err
    assert not out.exists()


def test_runup_without_a_stage2_section_or_with_out_a_file_exits_2(tmp_path, capsys):
    cfg = tmp_path / "empty.yaml"
    cfg.write_text("scenario: x\n")
    status, _, err = _run(capsys, "runup", cfg, "--inflow", _handoff(tmp_path), "--out",
                          tmp_path / "o")
    assert status == 2 and "stage2" in err and not (tmp_path / "o").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    status, _, err = _run(capsys, "runup", _scenario(tmp_path), "--inflow",
                          _handoff(tmp_path), "--out", blocker / "sub")
    assert status == 2 and "--out" in err


def test_runup_restart_continues_to_the_uninterrupted_products(tmp_path, capsys):
    scenario, handoff = _scenario(tmp_path), _handoff(tmp_path)
    assert _run(capsys, "runup", scenario, "--inflow", handoff, "--out", tmp_path / "a")[0] == 0
    first = sorted((tmp_path / "a" / "checkpoints").iterdir())[0]
    status, _, _ = _run(capsys, "runup", scenario, "--inflow", handoff, "--out",
                        tmp_path / "b", "--restart", first)
    assert status == 0
    with xr.open_dataset(tmp_path / "a" / "products.nc") as a, \
            xr.open_dataset(tmp_path / "b" / "products.nc") as b:
        np.testing.assert_array_equal(a["eta_max"].values, b["eta_max"].values)
        np.testing.assert_array_equal(a["speed_max"].values, b["speed_max"].values)


def test_runup_on_two_ranks_writes_the_serial_products(tmp_path, capsys):
    scenario, handoff = _scenario(tmp_path), _handoff(tmp_path)
    assert _run(capsys, "runup", scenario, "--inflow", handoff, "--out", tmp_path / "s")[0] == 0
    mpiexec = Path(sys.executable).parent / "mpiexec"
    exe = Path(sys.executable).with_name("mps-stage")
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([str(mpiexec), "-n", "2", str(exe), "runup", str(scenario),
                           "--inflow", str(handoff), "--out", str(tmp_path / "p")],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    serial = json.loads((tmp_path / "s" / "run.json").read_text())
    parallel = json.loads((tmp_path / "p" / "run.json").read_text())
    assert parallel["ranks"] == 2
    assert parallel["mass_balance"]["volume_change"] == serial["mass_balance"]["volume_change"]
    with xr.open_dataset(tmp_path / "s" / "products.nc") as a, \
            xr.open_dataset(tmp_path / "p" / "products.nc") as b:
        np.testing.assert_array_equal(a["eta_max"].values, b["eta_max"].values)
        np.testing.assert_allclose(a["speed_max"].values, b["speed_max"].values, atol=1e-12)


def test_every_stage2_key_has_a_row_in_docs_runup():
    import re

    from mps_core.runup import schema

    def keys(node, prefix=""):
        for name, sub in node.get("properties", {}).items():
            path = f"{prefix}{name}"
            yield path
            if isinstance(sub, dict):
                if "properties" in sub:
                    yield from keys(sub, f"{path}.")
                items = sub.get("items")
                if isinstance(items, dict) and "properties" in items:
                    yield from keys(items, f"{path}[].")

    doc = (Path(__file__).resolve().parents[2] / "docs" / "runup.md").read_text()
    table = doc.split("## The `stage2` keys", 1)[1].split("\n## ", 1)[0]
    documented = set()
    for row in re.findall(r"^\| (.+?) \|", table, re.M)[1:]:
        cells = re.findall(r"`([^`]+)`", row)
        documented.update(cells)
    leaves = set(keys(schema()))
    # a mapping key is documented through its children
    missing = {k for k in leaves if k not in documented
               and not any(d.startswith(k + ".") or d.startswith(k + "[]") for d in documented)}
    assert missing == set(), sorted(missing)
