# Shared by every stage's rules: which config file is in use, its validation, and the helper
# functions that name the files of a scenario (results/<scenario>/...). Rules call these
# helpers; no paths are composed inside rules and no lambdas are used there.
#
# Validation happens here, when Snakemake parses the workflow, so that an invalid config
# stops `snakemake` (also `snakemake -n`) before any job runs, with one message naming the
# key. Two layers:
#   1. the top level (`scenario`, `stage1`, and the reserved `stage2`, `stage3`, `compare`)
#      against workflow/schemas/config.schema.yaml with snakemake.utils.validate, and every
#      number of every section finite (YAML's .nan and .inf pass a JSON schema's bounds);
#   2. the `stage1` section against the schema shipped with swe_stage, plus the layout
#      checks that need no bathymetry or source: nest tree and alignment, gauges and the
#      handoff polyline inside the grids. Checks that need the bathymetry (files, CFL on the
#      initial state) are made by `swe-stage run` itself, which refuses the config with exit
#      status 2 and a message naming the key in the job's log.
# Later stages add their own section checks here in the same way.

import math
import os
from pathlib import Path

import yaml
from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from swe_stage.config import ConfigError
from swe_stage.config import layout as stage1_layout
from tsunami_io.inputs import first_nonfinite


# ------------------------------------------------------------------------------ config file
def _config_file() -> str:
    """The one config file this run uses (the rules pass it to the stage CLIs).

    The Snakefile loads configs/demo.yaml only when no --configfile is given, so the list
    holds exactly the user's file, or the default. Several files, or `--config stage1=...`,
    would give Snakemake a merged config that no single file holds, while the stages read
    their file: refused, so that what was validated here is what runs.
    """
    files = [str(f) for f in workflow.configfiles]
    if len(files) != 1:
        raise WorkflowError(
            f"give exactly one config file (--configfile FILE), got {len(files)}: "
            f"{', '.join(files) or 'none'}; the stages read their section from that one file")
    path = Path(files[0])
    if path.is_absolute():
        try:
            path = path.relative_to(Path.cwd())
        except ValueError:
            pass
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    for section in ("stage1", "stage2", "stage3", "compare"):
        if config.get(section) != doc.get(section):
            raise WorkflowError(
                f"config section '{section}' differs from the one in {path} (--config or a "
                "second config file changed it); the stages read the file, so put the "
                "change into a config file and pass that with --configfile")
    return str(path)


CONFIGFILE = _config_file()
validate(config, schema="../schemas/config.schema.yaml")
_NONFINITE = first_nonfinite(config)  # every section, the reserved ones included
if _NONFINITE is not None:
    raise WorkflowError(f"invalid config {CONFIGFILE}: {': '.join(_NONFINITE)}")
SCENARIO = config["scenario"]
STAGE1 = config["stage1"]


try:
    STAGE1_GRIDS = stage1_layout(STAGE1)
except ConfigError as exc:
    raise WorkflowError(f"invalid config {CONFIGFILE}: {exc}") from None


# ------------------------------------------------------------------------------ stage 1 paths
def stage1_dir() -> str:
    """Output directory of stage 1 (the `--out` of `swe-stage run`)."""
    return f"results/{SCENARIO}/stage1"


def stage1_outdir(wildcards, output) -> str:
    """`--out` of `swe-stage run`, taken from the rule's outputs (params function)."""
    return os.path.dirname(output.run)


def stage1_log(rule: str) -> str:
    return f"results/{SCENARIO}/logs/{rule}.log"


def stage1_benchmark(rule: str) -> str:
    return f"results/{SCENARIO}/benchmarks/{rule}.tsv"


def stage1_outputs() -> dict:
    """Every file `swe-stage run` writes for this config, by name (run.json last)."""
    out = {"products": [f"{stage1_dir()}/products_{g.name}.nc" for g in STAGE1_GRIDS]}
    if STAGE1.get("gauges"):
        out["gauges"] = f"{stage1_dir()}/gauges.nc"
    if "handoff" in STAGE1:
        out["handoff"] = str(Path(stage1_dir()) / STAGE1["handoff"].get("file",
                                                                       "handoff_stage2.nc"))
    if STAGE1.get("output", {}).get("snapshot_interval"):
        out["snapshots"] = [f"{stage1_dir()}/snapshots_{g.name}.nc" for g in STAGE1_GRIDS]
    out["run"] = f"{stage1_dir()}/run.json"
    return out


def stage1_plot_inputs() -> dict:
    """The stage-1 files the plots read."""
    out = stage1_outputs()
    return {k: out[k] for k in ("products", "gauges", "handoff") if k in out}


def stage1_finest_grid() -> str:
    """Name of the finest grid (smallest spacing; the last of equals)."""
    return min(reversed(STAGE1_GRIDS), key=lambda g: g.dx * g.dy).name


def stage1_nests() -> dict:
    """Grid name -> parent name (None for the root), for the nest outlines on the maps."""
    return {g.name: g.parent for g in STAGE1_GRIDS}


def stage1_plots() -> dict:
    """The stage-1 figures by name (plain paths, for targets such as `rule all`)."""
    plots = f"{stage1_dir()}/plots"
    out = {"plot_maxima": [f"{plots}/eta_max_{g.name}.png" for g in STAGE1_GRIDS],
           "plot_inundation": f"{plots}/inundation_{stage1_finest_grid()}.png"}
    if STAGE1.get("gauges"):
        out["plot_gauges"] = f"{plots}/gauges.png"
    if "handoff" in STAGE1:
        out["plot_handoff"] = f"{plots}/handoff.png"
    return out


# caption (relative to workflow/rules, where the producing rule is) and report subcategory
_STAGE1_REPORT = {
    "plot_maxima": ("../report/eta_max.rst", "Maximum surface"),
    "plot_inundation": ("../report/inundation.rst", "Inundation"),
    "plot_gauges": ("../report/gauges.rst", "Gauges"),
    "plot_handoff": ("../report/handoff.rst", "Handoff to stage 2"),
}


def stage1_report_plots() -> dict:
    """The stage-1 figures flagged for `snakemake --report`: only the rule that makes them
    uses this (Snakemake resolves a caption against the file of the rule that names it)."""
    return {name: report(path, caption=_STAGE1_REPORT[name][0], category="Stage 1",
                         subcategory=_STAGE1_REPORT[name][1])
            for name, path in stage1_plots().items()}


def stage1_data_files() -> list[str]:
    """Input files the stage-1 section refers to (bathymetry, initial surface, edge series),
    resolved as swe_stage resolves them: relative to the config file's directory."""
    base = Path(CONFIGFILE).parent
    paths = []
    bathy = STAGE1["bathymetry"]
    if bathy["kind"] == "file" and "path" in bathy:
        paths.append(bathy["path"])
    if "initial_surface" in STAGE1.get("source", {}):
        paths.append(STAGE1["source"]["initial_surface"]["path"])
    for side in STAGE1.get("boundaries", {}).values():
        if isinstance(side, dict) and "timeseries" in side:
            paths.append(side["timeseries"]["path"])
    return [p if os.path.isabs(p) else str(base / p) for p in paths]


# ------------------------------------------------------------------------------ resources
def stage1_threads() -> int:
    """Numba threads of `swe-stage run`: the config's `threads`, or (0) all cores; Snakemake
    lowers it to --cores."""
    return int(STAGE1.get("threads", 0)) or (os.cpu_count() or 1)


def stage1_mem_mb() -> int:
    """Rough peak memory of `swe-stage run` (MB): interpreter and JIT, ~20 float64 arrays
    per cell, and the float32 snapshots that are held until the end of the run."""
    cells = sum(g.nx * g.ny for g in STAGE1_GRIDS)
    interval = STAGE1.get("output", {}).get("snapshot_interval")
    snapshots = math.floor(STAGE1["duration"] / interval) + 2 if interval else 0
    return int(400 + cells * (20 * 8 + 8 * snapshots) / 1e6)
