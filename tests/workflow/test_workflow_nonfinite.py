"""The workflow refuses NaN and infinity in every section of the config (the reserved
stage sections included) when it parses the config, before any job, naming the key."""

from __future__ import annotations

import pytest

from tests.workflow.test_workflow import config_with, snakemake


def _nan_duration(doc):
    doc["stage1"]["duration"] = float("nan")


def _inf_in_a_reserved_section(doc):
    doc["stage2"] = {"mps": {"l0": float("inf")}}


@pytest.mark.parametrize("change, message", [
    (_nan_duration, "stage1.duration: must be a finite number, got nan"),
    (_inf_in_a_reserved_section, "stage2.mps.l0: must be a finite number, got inf"),
])
def test_nan_and_infinity_stop_the_workflow_before_any_job(change, message, tmp_path):
    config = config_with(tmp_path, change)
    assert ".nan" in config.read_text() or ".inf" in config.read_text()
    res = snakemake("--cores", "1", "--directory", str(tmp_path), "--configfile", str(config),
                    cwd=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode != 0
    assert message in out, out
    assert "Job stats" not in out
    assert not (tmp_path / "results").exists()
