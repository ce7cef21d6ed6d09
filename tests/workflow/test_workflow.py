"""The Snakemake workflow: job graph of the demo, a real run of the tiny case (products,
plots, report), and configs that are refused before any job runs.

Snakemake runs as a subprocess with the venv's executable, in a temporary working directory
(``--directory``) so that nothing is written into the repository.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tsunami_io.handoff import read_handoff

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SNAKEMAKE = BIN / "snakemake"
DEMO = ROOT / "configs" / "demo.yaml"
TINY = ROOT / "configs" / "cases" / "tiny.yaml"


def snakemake(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    return subprocess.run([str(SNAKEMAKE), "--snakefile", str(ROOT / "Snakefile"), *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def job_counts(text: str) -> dict[str, int]:
    """The 'Job stats' table of a Snakemake run or dry run: rule -> count."""
    table = text.split("Job stats:", 1)[1].split("total", 1)[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)\s*$", table, re.M)}


def config_with(tmp_path: Path, change) -> Path:
    """A copy of the tiny config, modified by ``change(doc)``."""
    doc = yaml.safe_load(TINY.read_text())
    change(doc)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.parametrize("how", ["default", "configfile"])
def test_dry_run_of_demo_lists_propagate_plot_and_all(how, tmp_path):
    if how == "default":  # `configfile:` of the Snakefile, relative to the working directory
        (tmp_path / "configs").symlink_to(ROOT / "configs")
        res = snakemake("-n", "-p", cwd=tmp_path)
        config = "configs/demo.yaml"
    else:
        res = snakemake("-n", "-p", "--directory", str(tmp_path), "--configfile", str(DEMO),
                        cwd=tmp_path)
        config = str(DEMO)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert job_counts(out) == {"propagate": 1, "plot_stage1": 1, "all": 1}
    grids = [g["name"] for g in yaml.safe_load(DEMO.read_text())["stage1"]["grids"]]
    stage1 = "results/demo/stage1"
    expected = ([f"{stage1}/products_{g}.nc" for g in grids]
                + [f"{stage1}/snapshots_{g}.nc" for g in grids]
                + [f"{stage1}/plots/eta_max_{g}.png" for g in grids]
                + [f"{stage1}/{f}" for f in ("gauges.nc", "handoff_stage2.nc", "run.json",
                                             f"plots/inundation_{grids[-1]}.png",
                                             "plots/gauges.png", "plots/handoff.png")])
    for path in expected:
        assert path in out, path
    # the stage reads the very file the workflow was given
    assert f"swe-stage run {config} --out {stage1} --scenario demo" in out


def test_tiny_case_runs_to_products_plots_and_report(tmp_path):
    res = snakemake("--cores", "2", "--directory", str(tmp_path), "--configfile", str(TINY),
                    cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert job_counts(res.stdout + res.stderr) == {"propagate": 1, "plot_stage1": 1, "all": 1}
    stage1 = tmp_path / "results" / "tiny" / "stage1"
    for name in ("products_coarse.nc", "products_fine.nc", "snapshots_coarse.nc",
                 "snapshots_fine.nc", "gauges.nc", "handoff_stage2.nc", "run.json"):
        assert (stage1 / name).stat().st_size > 0, name
    for name in ("eta_max_coarse.png", "eta_max_fine.png", "inundation_fine.png",
                 "gauges.png", "handoff.png"):
        assert (stage1 / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    run = json.loads((stage1 / "run.json").read_text())
    assert run["scenario"] == "tiny"
    assert [lv["name"] for lv in run["levels"]] == ["coarse", "fine"]
    assert run["duration_s"] >= 240.0
    assert abs(run["mass_balance"]["relative_residual"]) < 1e-10
    read_handoff(stage1 / "handoff_stage2.nc").require_coverage(0.0, 240.0)
    logs = tmp_path / "results" / "tiny"
    assert "swe-stage: tiny:" in (logs / "logs" / "propagate.log").read_text()
    for rule in ("propagate", "plot_stage1"):
        assert (logs / "benchmarks" / f"{rule}.tsv").is_file(), rule
    # complete: a second invocation has nothing to do
    again = snakemake("-n", "--directory", str(tmp_path), "--configfile", str(TINY),
                      cwd=tmp_path)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr
    # the report collects the five figures with their captions
    rep = snakemake("--directory", str(tmp_path), "--configfile", str(TINY), "--report",
                    str(tmp_path / "report.html"), cwd=tmp_path)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    html = (tmp_path / "report.html").read_text()
    assert "over the sea of one" in html and "inundation_fine.png" in html


def _unknown_key(doc):
    doc["stage1"]["bogus"] = 1


def _misaligned_nest(doc):
    doc["stage1"]["grids"][1]["x0"] += 50.0


def _gauge_outside(doc):
    doc["stage1"]["gauges"][0]["x"] = -500.0


def _bad_scenario(doc):
    doc["scenario"] = "two words"


def _misspelt_section(doc):
    doc["stage_2"] = {}


@pytest.mark.parametrize("change, message", [
    (_unknown_key, "stage1: unknown key(s) 'bogus'"),
    (_misaligned_nest, "stage1.grids[1].x0: nest 'fine' corner (1050, 2600) is not aligned"),
    (_gauge_outside, "stage1.gauges[0]: gauge 'offshore'"),
    (_bad_scenario, "'two words' does not match"),
    (_misspelt_section, "'stage_2' was unexpected"),
])
def test_invalid_config_stops_before_any_job(change, message, tmp_path):
    config = config_with(tmp_path, change)
    res = snakemake("--cores", "1", "--directory", str(tmp_path), "--configfile", str(config),
                    cwd=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode != 0
    assert message in out, out
    assert "Job stats" not in out
    assert not (tmp_path / "results").exists()


def test_merged_config_is_refused(tmp_path):
    """Snakemake would merge two files (or --config) into a config no file holds."""
    two = snakemake("-n", "--directory", str(tmp_path), "--configfile", str(TINY), str(DEMO),
                    cwd=tmp_path)
    assert two.returncode != 0
    assert "give exactly one config file" in two.stdout + two.stderr
    override = snakemake("-n", "--directory", str(tmp_path), "--configfile", str(TINY),
                         "--config", "stage1={'duration': 5.0}", cwd=tmp_path)
    assert override.returncode != 0
    assert "config section 'stage1' differs from the one in" in override.stdout + override.stderr


def _schema_keys(node: dict, defs: dict) -> set[str]:
    """Names of every key the schema accepts, at any depth."""
    if "$ref" in node:
        node = defs[node["$ref"].rsplit("/", 1)[1]]
    keys: set[str] = set()
    for sub in node.get("oneOf", []):
        keys |= _schema_keys(sub, defs)
    for name, sub in node.get("properties", {}).items():
        keys |= {name} | _schema_keys(sub, defs)
    if isinstance(node.get("items"), dict):
        keys |= _schema_keys(node["items"], defs)
    return keys


def test_docs_key_table_matches_the_stage1_schema():
    """The table of stage-1 keys in docs/stage1.md names every key of the schema, and no other."""
    schema = yaml.safe_load((ROOT / "swe_stage" / "stage1.schema.yaml").read_text())
    keys = _schema_keys(schema, schema.get("definitions", {}))
    text = (ROOT / "docs" / "stage1.md").read_text()
    table = text.split("## Config keys", 1)[1].split("\n## ", 1)[0]
    documented = set()
    for row in re.findall(r"^\| (.+?) \|", table, re.M)[1:]:  # first column, after the header
        for token in re.findall(r"`([^`]+)`", row):
            documented |= {part for part in re.split(r"[.\[\]]", token) if part}
    assert keys - documented == set(), "keys missing from the README table"
    assert documented - keys - {"<side>"} == set(), "README keys that the schema lacks"


def test_test_module_basenames_are_unique():
    """pytest imports test modules by basename (no packages under tests/): two files of one
    name in different folders stop the whole collection."""
    names = [p.name for p in (ROOT / "tests").rglob("test_*.py")]
    assert len(names) == len(set(names)), sorted(n for n in set(names) if names.count(n) > 1)
