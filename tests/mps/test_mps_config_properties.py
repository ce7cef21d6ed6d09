"""Property test of `mps-stage check`: valid case configs (a 2D dam break with probes and a
3D box of two fluid blocks) mutated at random (a number made NaN, infinite, negative, zero,
huge, a string or a list; a key dropped or misspelt; the restart file broken) give exit 0,
or exit 2 with one line naming a key or file; never a traceback, and nothing is written.
Bounded to about a minute in `make test`; `make validate` runs more examples."""

from __future__ import annotations

import re

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from mps_core.cli import main
from tests.config_mutations import COMMON, cli_guard, mutated  # noqa: F401

DAM = {
    "name": "prop_dam",
    "case": {"type": "dam_break", "dim": 2, "l0": 0.02, "a": 0.1, "tank_length": 0.3},
    "mps": {"scheme": "emps", "threads": 1, "nu": 1.0e-6, "gravity_ramp": 0.0},
    "run": {"end_time": 0.01, "output_interval": 0.005, "checkpoint_interval": 0.005},
    "output": {"float32": False, "kinds": ["fluid", "wall"]},
    "parallel": {"partition": "rcb", "balance_threshold": 0.05},
    "probes": {"pressure": [{"name": "p0", "position": [0.0, 0.02], "radius": 0.04}],
               "water_level": [{"name": "w0", "position": 0.05}]},
}
BOX = {
    "name": "prop_box",
    "case": {"type": "box", "dim": 3, "l0": 0.05, "size": [0.3, 0.2, 0.3],
             "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.2, 0.2]},
                       {"lo": [0.2, 0.0, 0.0], "hi": [0.3, 0.2, 0.1]}]},
    "mps": {"scheme": "simps", "threads": 1, "solver_rtol": 1.0e-8},
    "run": {"end_time": 0.01},
}

ERROR = re.compile(r"mps-stage: (config|restart) error: ([\w.\[\]-]+|\S+\.(yaml|h5)): .+")

pytestmark = pytest.mark.usefixtures("cli_guard")


def _check(tmp_path, capsys, doc, restart: str | None) -> None:
    cfg = tmp_path / "case.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    before = sorted(p.name for p in tmp_path.iterdir())
    status = main(["check", str(cfg), *(["--restart", restart] if restart else [])])
    err = capsys.readouterr().err.strip()
    assert status in (0, 2), (status, err)
    if status == 2:
        assert len(err.splitlines()) == 1, err
        assert ERROR.fullmatch(err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


RESTART = st.sampled_from([None, None, None, "nowhere/checkpoint_00000010.h5", "case.yaml"])


@settings(max_examples=200, **COMMON)
@given(case=st.one_of(mutated(DAM), mutated(BOX)), restart=RESTART)
def test_mutated_case_configs_give_exit_0_or_a_one_line_error_naming_a_key(tmp_path, capsys,
                                                                          case, restart):
    _check(tmp_path, capsys, case[0], restart and str(tmp_path / restart))


@pytest.mark.validation
@settings(max_examples=1500, **COMMON)
@given(case=st.one_of(mutated(DAM, most=5), mutated(BOX, most=5)), restart=RESTART)
def test_many_mutated_case_configs_give_exit_0_or_a_one_line_error_naming_a_key(
        tmp_path, capsys, case, restart):
    _check(tmp_path, capsys, case[0], restart and str(tmp_path / restart))
