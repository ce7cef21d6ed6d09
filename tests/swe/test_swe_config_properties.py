"""Property test of `swe-stage check`: a valid config mutated at random (a number made NaN,
infinite, negative, zero, huge, a string or a list; a key dropped or misspelt; a file path
broken) gives exit 0, or exit 2 with one line naming a key; never a traceback, and nothing
is written. Bounded to about a minute in `make test`; `make validate` runs more examples."""

from __future__ import annotations

import re

import pytest
import yaml
from hypothesis import given, settings

from swe_stage.cli import main
from tests.config_mutations import COMMON, cli_guard, mutated  # noqa: F401
from tests.swe.test_cli import BASE

#: one line: "swe-stage: config error: <key>: <message>", the key a config key or the file
ERROR = re.compile(r"swe-stage: config error: (stage1[\w.\[\]-]*|scenario|\S+\.yaml|"
                   r"[A-Za-z_][\w]*): .+")

pytestmark = pytest.mark.usefixtures("cli_guard")


def _check(tmp_path, capsys, doc) -> None:
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    before = sorted(p.name for p in tmp_path.iterdir())
    status = main(["check", str(cfg)])
    err = capsys.readouterr().err.strip()
    assert status in (0, 2), (status, err)
    if status == 2:
        assert len(err.splitlines()) == 1, err
        assert ERROR.fullmatch(err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@settings(max_examples=250, **COMMON)
@given(case=mutated(BASE))
def test_mutated_configs_give_exit_0_or_a_one_line_error_naming_a_key(tmp_path, capsys, case):
    _check(tmp_path, capsys, case[0])


@pytest.mark.validation
@settings(max_examples=2000, **COMMON)
@given(case=mutated(BASE, most=5))
def test_many_mutated_configs_give_exit_0_or_a_one_line_error_naming_a_key(tmp_path, capsys,
                                                                          case):
    _check(tmp_path, capsys, case[0])
