"""Property test of `mps-stage runup --check`: a valid stage2 section mutated at random (a
number made NaN, infinite, negative, zero, huge, a string or a list; a key dropped or
misspelt; the terrain file broken) gives exit 0, or exit 2 with one line naming a key or
file; never a traceback, and nothing is written. Bounded in `make test`; `make validate`
runs more examples."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml
from hypothesis import given, settings

from mps_core.cli import main
from tests.config_mutations import COMMON, cli_guard, mutated  # noqa: F401
from tsunami_io.handoff import write_handoff

STAGE2 = {"l0": 0.1, "length": 1.0, "dim": 2, "edge": {"inland": "right", "tolerance": 1.0},
          "terrain": {"kind": "flat", "depth": 0.5}, "end_time": 0.2, "level": 0.0,
          "gauges": [{"name": "mid", "x": 0.5, "y": 0.0}],
          "products": {"cell": 0.2, "every": 5},
          "handoff": {"polyline": [[0.8, -1.0], [0.8, 1.0]], "interval": 0.1,
                      "spacing": 0.2},
          "outflow": {"kind": "wall"},
          "output": {"checkpoint_interval": 0.1, "progress": False}}

ERROR = re.compile(r"mps-stage: (config|restart) error: ([\w.\[\]-]+|\S+\.(yaml|nc|h5)): .+")
pytestmark = pytest.mark.usefixtures("cli_guard")


@pytest.fixture(scope="module")
def handoff(tmp_path_factory):
    path = tmp_path_factory.mktemp("handoff") / "handoff_stage2.nc"
    times = np.arange(0.0, 2.25, 0.25)
    y = np.linspace(-1.0, 1.0, 5)
    shape = (times.size, y.size)
    write_handoff(path, time=times, x=np.zeros_like(y), y=y, eta=np.zeros(shape),
                  u=np.full(shape, 0.3), v=np.zeros(shape), bed=np.full(y.size, -0.5),
                  producer="swe_stage", resolution_m=0.1, crs="local projected metres",
                  polyline=[[0.0, -1.0], [0.0, 1.0]])
    return path


def _check(tmp_path, capsys, section, handoff) -> None:
    cfg = tmp_path / "scenario.yaml"
    cfg.write_text(yaml.safe_dump({"scenario": "prop", "stage2": section}))
    before = sorted(p.name for p in tmp_path.iterdir())
    status = main(["runup", str(cfg), "--inflow", str(handoff), "--out",
                   str(tmp_path / "out"), "--check"])
    err = capsys.readouterr().err.strip()
    assert status in (0, 2), (status, err)
    if status == 2:
        assert len(err.splitlines()) == 1, err
        assert ERROR.fullmatch(err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@settings(max_examples=120, **COMMON)
@given(section=mutated(STAGE2))
def test_mutated_stage2_sections_give_exit_0_or_a_one_line_error_naming_a_key(
        tmp_path, capsys, handoff, section):
    _check(tmp_path, capsys, section[0], handoff)


@pytest.mark.validation
@settings(max_examples=1000, **COMMON)
@given(section=mutated(STAGE2, most=5))
def test_many_mutated_stage2_sections_give_exit_0_or_a_one_line_error_naming_a_key(
        tmp_path, capsys, handoff, section):
    _check(tmp_path, capsys, section[0], handoff)
