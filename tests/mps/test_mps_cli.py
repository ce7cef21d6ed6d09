"""`mps-stage case` / `mps-stage check`: the example configs run and write every output; a
restart from a checkpoint gives the uninterrupted run's particles bit for bit; bad input is
refused before any work (exit 2, a message naming the key or file, no output directory);
an instability stops the run with exit 1 naming the step, time and particle."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
import xarray as xr
import yaml

from mps_core.case import OutputPlan, build, schema, validate
from mps_core.checkpoint import read_checkpoint, write_checkpoint
from mps_core.cli import main
from mps_core.io import read_index, read_snapshot, validate_xdmf
from mps_core.params import Params, sound_speed_for_depth

ROOT = Path(__file__).resolve().parents[2]
CASES = ROOT / "configs" / "cases"
PHASES = ("viscosity", "collision", "pressure", "pressure_gradient", "neighbour", "other")

#: a small 2D dam break (a = 0.1 m, l0 = a/10: 200 fluid particles) to 0.04 s: 400 E-MPS or 80
#: SI-MPS steps, long enough that a restart from the arrays in gid order instead of their
#: memory order, or with other stops, would differ (checked by breaking the CLI on purpose)
SMALL = {
    "name": "small_dam",
    "case": {"type": "dam_break", "dim": 2, "l0": 0.01, "a": 0.1, "tank_length": 0.3},
    "mps": {"threads": 1},
    "run": {"end_time": 0.04, "output_interval": 0.01, "checkpoint_interval": 0.02,
            "progress": False},
    "output": {"float32": False},
    "probes": {"pressure": [{"name": "left_wall", "position": [0.0, 0.01]}],
               "water_level": [{"name": "column", "position": 0.05}]},
}


@pytest.fixture(autouse=True)
def _restore_threads():
    """The runs set the numba thread count (mps.threads); give the next test its own."""
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)


def _write(path: Path, doc: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _run(capsys, *args: str) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _example(name: str, end_time: float, interval: float) -> dict:
    doc = yaml.safe_load((CASES / f"{name}.yaml").read_text())
    doc["mps"]["threads"] = 1
    doc["run"].update(end_time=end_time, output_interval=interval,
                      checkpoint_interval=interval, probe_interval=None)
    return doc


def _final_snapshot(out: Path) -> dict:
    return read_snapshot(out / read_index(out / "particles.xdmf")[-1].file)


# -- the example configs -----------------------------------------------------------------------

#: (config, end time of ~20 steps, fluid particles = column (a/l0) x (2a/l0) [x breadth])
EXAMPLES = [("mps_dambreak_2d", 1.0e-3, 20 * 40), ("mps_hydrostatic_2d", 2.0e-3, 20 * 20),
            ("mps_dambreak_3d", 2.5e-3, 8 * 16 * 4)]


@pytest.mark.parametrize("name,end,n_fluid", EXAMPLES)
def test_example_config_runs_and_writes_snapshots_xdmf_probes_checkpoints_and_run_json(
        name, end, n_fluid, tmp_path, capsys):
    doc = _example(name, end, end / 2)
    out = tmp_path / "out"
    progress = name == "mps_hydrostatic_2d"  # one run shows the progress bar
    args = ["case", _write(tmp_path / f"{name}.yaml", doc), "--out", out]
    status, stdout, err = _run(capsys, *args, *([] if progress else ["--no-progress"]))
    assert status == 0, err
    assert f"{name}:" in stdout and str(out) in stdout
    if progress:
        assert f"/{end:.4g} s" in err and "100%" in err  # tqdm on stderr, simulated time

    grids = validate_xdmf(out / "particles.xdmf")  # every DataItem matches its HDF5 dataset
    assert [g["time"] for g in grids] == pytest.approx([0.0, end / 2, end], rel=1e-9)
    final = _final_snapshot(out)
    assert final["attrs"]["time"] == pytest.approx(end, rel=1e-9)
    assert np.count_nonzero(final["kind"] == 0) == n_fluid
    assert set(np.unique(final["kind"]).tolist()) == {0, 1}  # fluid and walls, no dummies

    with xr.open_dataset(out / "probes.nc") as ds:
        assert ds.sizes["time"] == 3
        assert list(ds["sensor"].values) == [p["name"] for p in doc["probes"]["pressure"]]
        assert list(ds["gauge"].values) == [g["name"] for g in doc["probes"]["water_level"]]
        assert ds["pressure"].attrs["units"] == "Pa" and ds["eta"].attrs["units"] == "m"
        # the gauge in the column reads the column's top at the start (2a, or the depth)
        top = doc["case"].get("depth") or 2 * doc["case"]["a"]
        assert float(ds["eta"].isel(time=0, gauge=0)) == pytest.approx(top, abs=1e-12)
    assert len(list((out / "checkpoints").glob("checkpoint_*.h5"))) == 2

    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "ok" and run["scenario"] == name
    assert run["particles"]["fluid"] == n_fluid
    assert run["particles"]["total"] == sum(run["particles"][k] for k in
                                            ("fluid", "wall", "dummy", "rigid", "buffer"))
    assert run["steps"] == run["total_steps"] >= 10
    assert run["simulated_time_s"] == pytest.approx(end, rel=1e-9)
    assert set(PHASES) <= set(run["phases"])
    assert sum(p["wall_s"] for p in run["phases"].values()) == pytest.approx(
        run["wall_time_s"], rel=1e-3, abs=1e-5)
    assert run["particle_steps_per_s"] > 0 and run["wall_time_s"] > 0
    assert run["memory"]["peak_rss_bytes"] > 0
    assert run["files"]["snapshot_count"] == 3 and run["files"]["probes"] == "probes.nc"


def test_check_validates_an_example_without_writing(tmp_path, capsys):
    status, stdout, _ = _run(capsys, "check", CASES / "mps_dambreak_2d.yaml")
    assert status == 0
    assert "config OK" in stdout and "800 fluid" in stdout


def test_console_script_checks_a_config():
    exe = Path(sys.executable).with_name("mps-stage")
    res = subprocess.run([str(exe), "check", str(CASES / "mps_hydrostatic_2d.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "config OK" in res.stdout


# -- restart ----------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=[{"scheme": "emps"},
                                        {"scheme": "simps", "rebuild": "auto", "skin": 0.2}],
                ids=["emps", "simps-auto"])
def uninterrupted(request, tmp_path_factory):
    """The small dam break run to T = 0.04 s, with checkpoints at T/2 and T (E-MPS with a
    list per step; SI-MPS with lists rebuilt on displacement)."""
    tmp = tmp_path_factory.mktemp("uninterrupted")
    doc = copy.deepcopy(SMALL)
    doc["mps"].update(request.param)
    cfg = _write(tmp / "small.yaml", doc)
    out = tmp / "A"
    assert main(["case", str(cfg), "--out", str(out), "--no-progress"]) == 0
    ckpts = sorted((out / "checkpoints").glob("checkpoint_*.h5"))
    assert len(ckpts) == 2
    return cfg, out, ckpts[0]


def test_restart_from_the_half_time_checkpoint_gives_the_uninterrupted_particles_bit_for_bit(
        uninterrupted, tmp_path, capsys):
    cfg, a_dir, mid = uninterrupted
    # B: the run's own directory, as a run killed after its T/2 checkpoint leaves it (the
    # later snapshot files, the last checkpoint and run.json gone, the index still listing
    # them); C: a new directory
    b_dir = tmp_path / "B"
    shutil.copytree(a_dir, b_dir)
    entries = read_index(b_dir / "particles.xdmf")
    mid_step = read_checkpoint(mid)["step"]
    for e in entries:
        if e.step > mid_step:
            (b_dir / e.file).unlink()
    for f in (b_dir / "checkpoints").glob("checkpoint_*.h5"):
        if f.name != mid.name:
            f.unlink()
    (b_dir / "run.json").unlink()
    c_dir = tmp_path / "C"
    for out, ckpt in ((b_dir, b_dir / "checkpoints" / mid.name), (c_dir, mid)):
        status, _, err = _run(capsys, "case", cfg, "--out", out, "--restart", ckpt,
                              "--no-progress")
        assert status == 0, err

    ref = _final_snapshot(a_dir)
    start = read_snapshot(a_dir / next(e.file for e in entries if e.step == mid_step))
    assert not np.array_equal(start["position"], ref["position"])  # the fluid moved after T/2
    run_a = json.loads((a_dir / "run.json").read_text())
    for out in (b_dir, c_dir):
        got = _final_snapshot(out)
        assert got["attrs"]["step"] == ref["attrs"]["step"]
        assert got["attrs"]["time"] == ref["attrs"]["time"]
        assert np.array_equal(got["gid"], ref["gid"])  # both sorted by gid
        for name in ("position", "velocity", "pressure", "number_density"):
            assert got[name].dtype == np.float64
            assert np.array_equal(got[name], ref[name]), (out.name, name)
        run = json.loads((out / "run.json").read_text())
        assert run["total_steps"] == run_a["total_steps"]
        assert run["steps"] == run_a["total_steps"] - mid_step
        assert run["restart"]["step"] == mid_step
        with xr.open_dataset(out / "probes.nc") as p, \
                xr.open_dataset(a_dir / "probes.nc") as q:
            assert np.array_equal(p["time"].values, q["time"].values)
            assert np.array_equal(p["pressure"].values, q["pressure"].values, equal_nan=True)
    # the final checkpoints are the same state, every particle array to the bit
    end_a = read_checkpoint(sorted((a_dir / "checkpoints").glob("*.h5"))[-1], order="gid")
    end_b = read_checkpoint(sorted((b_dir / "checkpoints").glob("*.h5"))[-1], order="gid")
    for f in ("x", "v", "p", "n", "kind", "gid"):
        assert np.array_equal(end_a["particles"][f], end_b["particles"][f]), f
    # the killed run's directory is whole again: its index lists A's snapshots
    assert [(e.step, e.time) for e in read_index(b_dir / "particles.xdmf")] == \
        [(e.step, e.time) for e in read_index(a_dir / "particles.xdmf")]
    validate_xdmf(b_dir / "particles.xdmf")


def test_restart_with_a_different_config_is_refused_naming_the_parameter(
        uninterrupted, tmp_path, capsys):
    cfg, _, mid = uninterrupted
    doc = yaml.safe_load(cfg.read_text())
    doc["mps"]["c"] = 15.0
    out = tmp_path / "out"
    status, _, err = _run(capsys, "case", _write(tmp_path / "c15.yaml", doc), "--out", out,
                          "--restart", mid, "--no-progress")
    assert status == 2
    assert str(mid) in err and "mps.c" in err
    assert not out.exists()


# -- refusals ---------------------------------------------------------------------------------

def _box(doc):
    doc["case"] = {"type": "box", "dim": 2, "l0": 0.01, "size": [0.3, 0.25],
                   "fluid": [{"lo": [0.0, 0.0], "hi": [0.1, 0.2]}]}


def _set(path: str, value):
    def mutate(doc):
        *parents, last = path.split(".")
        node = doc
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return mutate


def _chain(*fns):
    def mutate(doc):
        for f in fns:
            f(doc)
    return mutate


BAD = {
    "missing_key": (lambda d: d["run"].pop("end_time"), "run.end_time", "missing"),
    "unknown_key": (_set("mps.viscosity", 1.0e-6), "mps", "'viscosity'"),
    "wrong_type": (_set("case.l0", "fine"), "case.l0", "number"),
    "yaml_exponent_as_text": (_set("mps.nu", "1e-6"), "mps.nu", "with a dot"),
    "unknown_case_type": (_set("case.type", "wave_flume"), "case.type", "wave_flume"),
    "fluid_outside_tank": (_chain(_box, lambda d: d["case"]["fluid"][0].update(
        hi=[0.4, 0.2])), "case.fluid[0]", "not inside the tank"),
    "overlapping_fluid_blocks": (_chain(_box, lambda d: d["case"]["fluid"].append(
        {"lo": [0.05, 0.0], "hi": [0.2, 0.1]})), "case.fluid[1]", "overlaps case.fluid[0]"),
    "tank_face_off_lattice": (_set("case.tank_length", 0.305), "case.tank_length",
                              "multiple of l0"),
    "unknown_scheme": (_set("mps.scheme", "sph"), "mps.scheme", "'sph'"),
    "unknown_operator": (_set("mps.gradient", "fd"), "mps.gradient", "'fd'"),
    "params_range": (_set("mps.smoothing", 1.5), "mps.smoothing", "[0, 1]"),
    "c_word": (_set("mps.c", "fast"), "mps.c", "'auto'"),
    "dt_above_sound_limit": (_set("mps.dt", 0.01), "mps.dt", "sound limit"),
    "probe_outside_tank": (lambda d: d["probes"]["pressure"][0].update(position=[0.5, 0.01]),
                           "probes.pressure[0].position", "outside the tank"),
    "probe_wrong_dimension": (lambda d: d["probes"]["water_level"][0].update(
        position=[0.05, 0.0]), "probes.water_level[0].position", "needs 1 entry"),
    "kind_cost_without_kinds_load": (_set("parallel.cost", {"fluid": 8}), "parallel.cost",
                                     "parallel.load: kinds"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_invalid_config_is_refused_with_exit_2_naming_the_key_and_creates_no_out_dir(
        case, tmp_path, capsys):
    mutate, key, words = BAD[case]
    doc = copy.deepcopy(SMALL)
    mutate(doc)
    out = tmp_path / "out"
    status, _, err = _run(capsys, "case", _write(tmp_path / "bad.yaml", doc), "--out", out,
                          "--no-progress")
    assert status == 2
    assert err.startswith("mps-stage: config error: ") and err.count("\n") == 1
    assert f"{key}:" in err and words in err, err
    assert not out.exists()
    assert _run(capsys, "check", tmp_path / "bad.yaml")[0] == 2


def test_nonexistent_config_file_is_refused_naming_it(tmp_path, capsys):
    missing = tmp_path / "nowhere.yaml"
    out = tmp_path / "out"
    status, _, err = _run(capsys, "case", missing, "--out", out)
    assert status == 2 and str(missing) in err and "does not exist" in err
    assert not out.exists()


@pytest.mark.parametrize("kind,words", [("garbage", "cannot open as HDF5"),
                                        ("missing", "does not exist"),
                                        ("foreign_checkpoint", "not a checkpoint of an MPS run")])
def test_bad_restart_file_is_refused_naming_it(kind, words, tmp_path, capsys):
    ckpt = tmp_path / "checkpoint.h5"
    if kind == "garbage":
        ckpt.write_bytes(b"not an HDF5 file")
    elif kind == "foreign_checkpoint":
        write_checkpoint(ckpt, {"time": 1.0, "series": np.arange(3.0)})
    out = tmp_path / "out"
    status, _, err = _run(capsys, "case", _write(tmp_path / "small.yaml", SMALL), "--out",
                          out, "--restart", ckpt, "--no-progress")
    assert status == 2
    assert err.startswith(f"mps-stage: restart error: {ckpt}: ") and words in err, err
    assert not out.exists()


# -- instability --------------------------------------------------------------------------------

def test_instability_stops_with_exit_1_naming_step_time_and_particle(tmp_path, capsys):
    """c = 0.5 m/s: the falling column outruns the sound speed within a few steps."""
    doc = copy.deepcopy(SMALL)
    doc["mps"]["c"] = 0.5
    doc["run"].update(end_time=0.5, output_interval=0.05, checkpoint_interval=None)
    out = tmp_path / "out"
    status, stdout, err = _run(capsys, "case", _write(tmp_path / "slow_c.yaml", doc), "--out",
                               out, "--no-progress")
    assert status == 1 and stdout == ""
    assert err.startswith("mps-stage: unstable: ") and err.count("\n") == 1
    m = re.search(r"step (\d+), t = (\S+) s, particle gid (\d+) at \(", err)
    assert m, err
    record = json.loads((out / "unstable.json").read_text())
    assert record["status"] == "unstable"
    assert record["step"] == int(m.group(1)) > 0 and record["gid"] == int(m.group(3))
    assert record["time_s"] == pytest.approx(float(m.group(2)), rel=1e-5)
    assert len(record["position"]) == 2
    assert not (out / "run.json").exists()  # nothing claims success
    validate_xdmf(out / "unstable.xdmf")  # the failed state, every particle, for ParaView
    assert read_index(out / "unstable.xdmf")[0].step == record["step"]


# -- builders and the output plan ---------------------------------------------------------------

#: (case section, fluid particles = volume / l0^d, H of c = auto)
BUILDS = {
    "dam_break_3d": ({"type": "dam_break", "dim": 3, "l0": 0.02, "a": 0.1},
                     5 * 10 * 2, 0.2),  # breadth a/2 = 2.5 l0 rounds to 2 l0
    "hydrostatic_2d": ({"type": "hydrostatic_tank", "l0": 0.01, "width": 0.2, "depth": 0.1},
                       20 * 10, 0.1),
    "hydrostatic_3d": ({"type": "hydrostatic_tank", "dim": 3, "l0": 0.02, "width": 0.2,
                        "breadth": 0.1, "depth": 0.1}, 10 * 5 * 5, 0.1),
    "box_two_blocks_2d": ({"type": "box", "l0": 0.01, "size": [0.3, 0.2],
                           "fluid": [{"lo": [0.0, 0.0], "hi": [0.05, 0.1]},
                                     {"lo": [0.2, 0.0], "hi": [0.3, 0.15]}]},
                          5 * 10 + 10 * 15, 0.15),
    "box_3d": ({"type": "box", "dim": 3, "l0": 0.02, "size": [0.2, 0.1, 0.2],
                "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.1, 0.1]}]}, 5 * 5 * 5, 0.1),
}


@pytest.mark.parametrize("name", sorted(BUILDS))
def test_case_builder_fills_the_fluid_blocks_on_the_lattice_inside_the_walls(name):
    section, n_fluid, depth = BUILDS[name]
    case = build(validate({"case": section, "run": {"end_time": 0.1}}))
    p = case.particles
    fluid = p.x[p.kind == 0]
    assert fluid.shape[0] == n_fluid
    # lattice points at cell centres (i + 1/2) l0, inside the tank interior
    cells = fluid / case.params.l0 - 0.5
    assert np.allclose(cells, np.rint(cells), atol=1e-9)
    assert np.all(fluid > 0) and np.all(fluid < case.tank.size)
    # walls on every side but the open top, and every particle inside the domain box
    solid = p.x[p.kind != 0]
    assert np.all(solid.min(axis=0) < 0) and np.all(solid[:, :-1].max(axis=0) > case.tank.size[:-1])
    lo, hi = np.array(case.params.domain_lo), np.array(case.params.domain_hi)
    assert np.all(p.x >= lo) and np.all(p.x <= hi)
    assert case.params.c == pytest.approx(sound_speed_for_depth(depth), rel=1e-12)  # c: auto


def test_output_plan_stops_at_every_interval_multiple_once_and_lands_on_the_end():
    plan = OutputPlan(end_time=0.7, output_interval=0.1, checkpoint_interval=0.25,
                      probe_interval=0.05)
    events = plan.schedule()
    times = np.array([e.time for e in events])
    assert np.all(np.diff(times) > 100 * plan.tolerance)  # no sliver stop (7 x 0.1 > 0.7)
    assert times[-1] == 0.7 and events[-1].snapshot and events[-1].checkpoint
    snaps = times[[e.snapshot for e in events]]
    assert snaps == pytest.approx(np.arange(1, 8) * 0.1, abs=1e-12)
    assert times[[e.checkpoint for e in events]] == pytest.approx([0.25, 0.5, 0.7])
    assert np.count_nonzero([e.probes for e in events]) == 14
    # every stop is k x interval exactly, never a running sum: a restart recomputes the floats
    multiples = {k * i for i in (0.1, 0.25, 0.05) for k in range(1, 15)} | {0.7}
    assert set(times.tolist()) <= multiples
    assert plan.schedule() == events


def test_keep_checkpoints_keeps_only_the_newest(tmp_path, capsys):
    doc = copy.deepcopy(SMALL)
    doc["run"].update(end_time=0.004, checkpoint_interval=0.001, keep_checkpoints=2)
    out = tmp_path / "out"
    assert _run(capsys, "case", _write(tmp_path / "k.yaml", doc), "--out", out,
                "--no-progress")[0] == 0
    kept = sorted(f.name for f in (out / "checkpoints").iterdir())
    assert kept == ["checkpoint_00000030.h5", "checkpoint_00000040.h5"]


# -- the schema -------------------------------------------------------------------------------

def test_schema_defaults_of_mps_equal_the_params_defaults():
    props = schema()["properties"]["mps"]["properties"]
    fields = {f.name: f for f in dataclasses.fields(Params)}
    for name, prop in props.items():
        if name in ("c", "sound_speed_factor"):
            continue
        default = fields[name].default
        assert prop["default"] == (list(default) if isinstance(default, tuple) else default), \
            name
    exposed = set(fields) - {"l0", "dim", "domain_lo", "domain_hi", "extra"}
    assert exposed == set(props) - {"sound_speed_factor"}


def _keys(node: dict, prefix: str, out: set) -> None:
    """Dotted keys of a schema node's properties (``probes.pressure[].radius`` for items)."""
    for name, prop in node.get("properties", {}).items():
        key = f"{prefix}.{name}" if prefix else name
        out.add(key)
        assert prop.get("description") or "properties" in prop, f"{key}: no description"
        _keys(prop, key, out)
        items = prop.get("items")
        if isinstance(items, dict):
            _keys(items, f"{key}[]", out)


def test_every_config_key_has_a_description_and_a_row_in_the_docs():
    root = schema()
    keys: set[str] = set()
    _keys(root, "", keys)
    for kind in ("dam_break", "hydrostatic_tank", "box"):
        _keys(root["definitions"][kind], "case", keys)
    doc = (ROOT / "docs" / "mps_cli.md").read_text()
    missing = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not missing, f"keys without a row in docs/mps_cli.md: {missing}"
