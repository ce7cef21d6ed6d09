"""Stage-1 configuration: load, validate (JSON schema + semantic checks), build the run.

Every problem is raised as :class:`ConfigError` naming the key (``stage1.grids[1].x0``)
before any work is done; the CLI turns it into one message and exit status 2.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from tsunami_io.inputs import (
    InputError,
    first_nonfinite,
    memory_refusal,
    read_yaml_mapping,
)

SECTION = "stage1"
#: top-level keys of a pipeline config (workflow/schemas/config.schema.yaml lists the same)
PIPELINE_KEYS = ("scenario", "stage1", "stage2", "stage3", "compare")
#: memory of a run per grid cell (bytes; measured: 136 for the check, the run keeps more)
BYTES_PER_CELL = 250
#: a scenario name (it names the results directory)
SCENARIO_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]*"


class ConfigError(ValueError):
    """An invalid config; ``key`` is the dotted path of the offending entry."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON schema of the stage-1 section (``swe_stage/stage1.schema.yaml``)."""
    with open(Path(__file__).with_name("stage1.schema.yaml")) as fh:
        return yaml.safe_load(fh)


def load(path: str | Path) -> tuple[dict, Path]:
    """Read a pipeline config (or a file holding only the stage-1 section).

    Returns the stage-1 section and the directory relative paths are resolved from.
    """
    path = Path(path)
    try:
        doc = read_yaml_mapping(path)
    except InputError as exc:
        raise ConfigError(exc.key, exc.message) from None
    if SECTION in doc:
        unknown = [str(k) for k in doc if k not in PIPELINE_KEYS]
        if unknown:
            raise ConfigError(unknown[0], f"unknown top-level key (allowed: "
                              f"{', '.join(PIPELINE_KEYS)})")
        scenario = doc.get("scenario")
        if scenario is not None and not (isinstance(scenario, str)
                                         and re.fullmatch(SCENARIO_PATTERN, scenario)):
            raise ConfigError("scenario", f"{scenario!r} is not a scenario name (letters, "
                              "digits, '_', '-', '.'; starts with a letter or digit)")
    section = doc[SECTION] if SECTION in doc else doc
    if not isinstance(section, dict):
        raise ConfigError(SECTION, "must be a mapping")
    return section, path.resolve().parent


def _key(path) -> str:
    out = SECTION
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def validate_schema(section: dict) -> None:
    """Finite numbers, then the JSON schema: the first error (deepest path) becomes a
    ConfigError naming its key."""
    import jsonschema

    bad = first_nonfinite(section, SECTION)
    if bad is not None:
        raise ConfigError(*bad)

    validator = jsonschema.Draft7Validator(schema())
    errors = sorted(validator.iter_errors(section), key=lambda e: (-len(e.path), str(e.path)))
    if not errors:
        return
    err = errors[0]
    if err.validator == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed))
        raise ConfigError(_key(err.path) if err.path else SECTION,
                          f"unknown key(s) {', '.join(map(repr, extra))} "
                          f"(allowed: {', '.join(allowed)})")
    if err.validator == "required":
        raise ConfigError(_key(err.path) if err.path else SECTION, err.message)
    if err.validator == "oneOf" and err.context:
        err = sorted(err.context, key=lambda e: -len(e.path))[0]
        raise ConfigError(_key(list(errors[0].path) + list(err.path)), err.message)
    raise ConfigError(_key(err.path) if err.path else SECTION, err.message)


@dataclass
class Plan:
    """What a run needs besides the simulation: products, gauges, handoff, snapshots."""

    duration: float
    crs: str
    gauges: list[dict] = field(default_factory=list)
    handoff: dict | None = None
    handoff_points: tuple | None = None  # (x, y, s)
    snapshot_interval: float | None = None
    gauge_interval: float | None = None
    progress: bool = True
    threads: int = 0
    section: dict = field(default_factory=dict)


def layout(section: dict) -> list:
    """Grid specs of a stage-1 section, linked and checked; gauges and the handoff
    polyline inside the grids. Needs no bathymetry: the workflow calls it at parse time.

    The root gives dx (dy); a nest derives parent.dx / ratio. Raises ConfigError.
    """
    from swe_stage.grid import GridError, GridSpec, link_nests

    validate_schema(section)
    spherical = section.get("coordinates", "cartesian") == "spherical"
    manning = float(section.get("manning", 0.025))
    specs: list[GridSpec] = []
    by_name: dict[str, GridSpec] = {}
    for k, g in enumerate(section["grids"]):
        key = f"{SECTION}.grids[{k}]"
        if g["name"] in by_name:
            raise ConfigError(f"{key}.name", f"grid name {g['name']!r} is already used")
        parent = g.get("parent")
        ratio = int(g.get("ratio", 3))
        if parent is None:
            if k != 0:
                raise ConfigError(f"{key}.parent", "only the first grid may omit 'parent'")
            if "dx" not in g:
                raise ConfigError(f"{key}.dx", "the root grid needs 'dx'")
            dx = float(g["dx"])
            dy = float(g.get("dy", dx))
        else:
            if "dx" in g or "dy" in g:
                raise ConfigError(f"{key}.dx", "a nest derives its spacing from the parent "
                                  "and the ratio; remove 'dx'/'dy'")
            if parent not in by_name:
                raise ConfigError(f"{key}.parent", f"parent '{parent}' is not a grid defined "
                                  "before this one")
            p = by_name[parent]
            dx = p.dx / ratio
            dy = p.dy / ratio
        _check_extent(key, float(g["x0"]), float(g["y0"]), dx, dy, int(g["nx"]),
                      int(g["ny"]), None if parent is None else by_name[parent])
        spec = GridSpec(name=g["name"], x0=float(g["x0"]), y0=float(g["y0"]), dx=dx, dy=dy,
                        nx=int(g["nx"]), ny=int(g["ny"]), spherical=spherical,
                        linear=bool(g.get("linear", False)),
                        manning=float(g.get("manning", manning)), parent=parent, ratio=ratio,
                        coupling=g.get("coupling", "two_way"), substeps=g.get("substeps"),
                        key=f"{SECTION}.grids")
        specs.append(spec)
        by_name[spec.name] = spec
    try:
        link_nests(specs)
    except GridError as exc:
        raise ConfigError(exc.key, str(exc).split(": ", 1)[1]) from exc
    cells = sum(spec.nx * spec.ny for spec in specs)
    too_big = memory_refusal(cells, BYTES_PER_CELL, "grid cells")
    if too_big is not None:
        raise ConfigError(f"{SECTION}.grids", f"{too_big} (check nx and ny)")
    root = specs[0]
    seen: dict[str, int] = {}
    for k, gauge in enumerate(section.get("gauges", [])):
        if gauge["name"] in seen:
            raise ConfigError(f"{SECTION}.gauges[{k}].name", f"gauge name {gauge['name']!r} "
                              f"is already used by gauges[{seen[gauge['name']]}]")
        seen[gauge["name"]] = k
        if not root.contains(np.array([gauge["x"]]), np.array([gauge["y"]]), 0.5)[0]:
            raise ConfigError(f"{SECTION}.gauges[{k}]", f"gauge '{gauge['name']}' at "
                              f"({gauge['x']:g}, {gauge['y']:g}) is outside the grids")
    if "handoff" in section:
        name = section["handoff"].get("file", "handoff_stage2.nc")
        if Path(name).name != name or name in (".", ".."):
            raise ConfigError(f"{SECTION}.handoff.file", f"{name!r} must be a file name "
                              "without a directory: the handoff is written into --out")
        handoff_points(section["handoff"], specs, float(section["duration"]))
    interval = section.get("output", {}).get("snapshot_interval")
    if interval is not None:
        frames = float(section["duration"]) / float(interval) + 2.0
        too_big = memory_refusal(frames * cells, 8, "snapshot values")
        if too_big is not None:
            raise ConfigError(f"{SECTION}.output.snapshot_interval", too_big)
    return specs


def _check_extent(key: str, x0: float, y0: float, dx: float, dy: float, nx: int, ny: int,
                  parent) -> None:
    """The grid's spacing, far corner and offset in parent cells are finite, non-zero
    numbers (huge or tiny values overflow where each is finite alone)."""
    if not (dx > 0.0 and dy > 0.0 and x0 + dx != x0 and y0 + dy != y0):
        raise ConfigError(f"{key}.dx", f"spacing {dx:g} x {dy:g} is too small for the corner "
                          f"({x0:g}, {y0:g})")
    if not (math.isfinite(x0 + nx * dx) and math.isfinite(y0 + ny * dy)):
        raise ConfigError(f"{key}.nx", f"the grid's far corner ({x0:g} + {nx} x {dx:g}, "
                          f"{y0:g} + {ny} x {dy:g}) overflows")
    if parent is not None and not (math.isfinite((x0 - parent.x0) / parent.dx)
                                   and math.isfinite((y0 - parent.y0) / parent.dy)):
        raise ConfigError(f"{key}.x0", "the corner is out of range of the parent grid")


def build(section: dict, base_dir: Path | None = None):
    """Validate ``section`` and build ``(Simulation, Plan)``; raises ConfigError.

    Nothing is written; the t = 0 sources are applied and the CFL limit is checked on the
    initial state.
    """
    from swe_stage.bathymetry import BathymetryError, depth_on_grid
    from swe_stage.solver import Boundary, Options, Simulation

    specs = layout(section)
    spherical = specs[0].spherical
    base_dir = base_dir or Path.cwd()
    # bathymetry
    bcfg = section["bathymetry"]
    depths = []
    cache: dict = {}
    for spec in specs:
        try:
            depths.append(depth_on_grid(spec, bcfg, base_dir, cache))
        except BathymetryError as exc:
            raise ConfigError(f"{SECTION}.bathymetry", str(exc)) from exc
        except TypeError as exc:  # wrong generator parameters
            raise ConfigError(f"{SECTION}.bathymetry", f"bad parameters for kind "
                              f"'{bcfg['kind']}': {exc}") from exc
        except FileNotFoundError as exc:
            raise ConfigError(f"{SECTION}.bathymetry", str(exc)) from exc
    opts = Options(g=float(section.get("gravity", 9.81)),
                   dry_tolerance=float(section.get("dry_tolerance", 1e-3)),
                   arrival_threshold=float(section.get("arrival_threshold", 0.01)),
                   cfl=float(section.get("cfl", 0.8)),
                   coriolis=bool(section.get("coriolis", True)))
    boundaries = {side: _boundary(section.get("boundaries", {}).get(side, "open"), side,
                                  base_dir, opts.g, Boundary)
                  for side in ("west", "east", "south", "north")}
    dt = section.get("dt")
    try:
        sim = Simulation(specs, depths, options=opts, dt=dt, boundaries=boundaries)
    except ValueError as exc:
        raise ConfigError(f"{SECTION}.dt" if "dt =" in str(exc) else f"{SECTION}.grids",
                          str(exc)) from exc
    _add_sources(sim, section.get("source", {}), base_dir)
    try:
        sim.start()  # t = 0 sources and the CFL check on the initial state, before any output
    except ValueError as exc:
        raise ConfigError(f"{SECTION}.dt", str(exc)) from exc
    plan = Plan(duration=float(section["duration"]),
                crs=section.get("crs", "WGS84 lon/lat" if spherical else "local projected metres"),
                gauges=list(section.get("gauges", [])),
                snapshot_interval=section.get("output", {}).get("snapshot_interval"),
                gauge_interval=section.get("output", {}).get("gauge_interval"),
                progress=section.get("output", {}).get("progress", True),
                threads=int(section.get("threads", 0)), section=section)
    if "handoff" in section:
        plan.handoff = dict(section["handoff"])
        plan.handoff_points = handoff_points(plan.handoff, specs, plan.duration)
    if section.get("dt") is None:
        sim.fit_to_duration(plan.duration)
    return sim, plan


def _boundary(cfg, side: str, base_dir: Path, g: float, Boundary):
    key = f"{SECTION}.boundaries.{side}"
    if isinstance(cfg, str):
        return Boundary(kind=cfg)
    kind = cfg["kind"]
    if kind not in ("incident", "level"):
        return Boundary(kind=kind)
    given = [k for k in ("solitary", "timeseries", "value") if k in cfg]
    if len(given) != 1:
        raise ConfigError(key, f"a '{kind}' edge needs exactly one of 'solitary', "
                          "'timeseries' or 'value'")
    if "value" in cfg:
        value = float(cfg["value"])

        def constant(t, _s, value=value):
            return value

        return Boundary(kind=kind, level=constant)
    if "solitary" in cfg:
        s = cfg["solitary"]
        H, d = float(s["amplitude"]), float(s["depth"])
        gamma = math.sqrt(3.0 * H / (4.0 * d))
        c = math.sqrt(g * d * (1.0 + H / d))
        t0 = float(s.get("crest_time", 0.0))

        def level(t, _s, H=H, d=d, gamma=gamma, c=c, t0=t0):
            return H / np.cosh(gamma * c * (t - t0) / d) ** 2

        return Boundary(kind=kind, level=level)
    ts = cfg["timeseries"]
    path = Path(ts["path"])
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise ConfigError(f"{key}.timeseries.path", f"file '{path}' does not exist")
    try:
        data = np.loadtxt(path, comments="#", skiprows=int(ts.get("skip_rows", 0)), ndmin=2)
    except ValueError as exc:
        raise ConfigError(f"{key}.timeseries.path", f"file '{path}' is not two numeric "
                          f"columns: {exc}") from exc
    if data.shape[1] < 2 or data.shape[0] < 2 or np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"{key}.timeseries.path", f"file '{path}' needs two columns "
                          "(time, level) with increasing time")
    tt = data[:, 0] + float(ts.get("time_shift", 0.0))
    ee = data[:, 1]

    def level(t, _s, tt=tt, ee=ee):
        return np.interp(t, tt, ee, left=ee[0], right=0.0 if kind == "incident" else ee[-1])

    return Boundary(kind=kind, level=level)


def _add_sources(sim, src: dict, base_dir: Path) -> None:
    from swe_stage import sources

    if "okada" in src:
        try:
            sim.sources.append(sources.OkadaSource.from_config(src["okada"], sim))
        except ValueError as exc:
            raise ConfigError(f"{SECTION}.source.okada", str(exc)) from exc
    if "initial_surface" in src:
        cfg = src["initial_surface"]
        path = Path(cfg["path"])
        if not path.is_absolute():
            path = base_dir / path
        try:
            sources.initial_surface_from_file(sim, path, cfg.get("variable", "eta"))
        except (ValueError, OSError) as exc:
            raise ConfigError(f"{SECTION}.source.initial_surface.path", str(exc)) from exc
    if "solitary" in src:
        sources.solitary_initial(sim, **src["solitary"])


def handoff_points(cfg: dict, specs, duration: float | None = None) -> tuple:
    """Points (x, y, s) of the handoff polyline; refuses points outside the grids.

    ``spacing`` defaults to the finest grid spacing (in metres on a spherical grid, where
    the polyline is in lon/lat degrees and s in great-circle metres). With ``duration``,
    a series (points x output times) that would not fit the memory is refused.
    """
    from swe_stage.grid import EARTH_RADIUS
    from tsunami_io.handoff import polyline_points

    spherical = bool(specs[0].spherical)
    verts = np.asarray(cfg["polyline"], float)
    inside = specs[0].contains(verts[:, 0], verts[:, 1], 0.5)
    if not inside.all():  # the root is a rectangle: its vertices inside, the polyline is
        k = int(np.argmin(inside))
        raise ConfigError(f"{SECTION}.handoff.polyline[{k}]", f"vertex ({verts[k, 0]:g}, "
                          f"{verts[k, 1]:g}) lies outside the grids")
    finest = min(s.dx for s in specs)
    if spherical:
        finest = finest * math.pi / 180.0 * EARTH_RADIUS
    spacing = float(cfg.get("spacing", finest))
    length = float(np.hypot(*np.diff(verts, axis=0).T).sum())
    if spherical:
        length *= math.pi / 180.0 * EARTH_RADIUS  # an upper bound in metres
    if duration is not None:
        samples = (length / spacing + len(verts)) * (duration / float(cfg.get("interval", 1.0))
                                                     + 2.0)
        too_big = memory_refusal(samples, 5 * 8, "handoff samples")
        if too_big is not None:
            raise ConfigError(f"{SECTION}.handoff.spacing", f"{too_big} (check spacing and "
                              "interval)")
    try:
        x, y, s = polyline_points(verts, spacing, spherical=spherical)
    except ValueError as exc:
        raise ConfigError(f"{SECTION}.handoff.polyline", str(exc)) from exc
    inside = np.zeros(x.size, dtype=bool)
    for spec in specs:
        inside |= spec.contains(x, y, 0.5)
    if not inside.all():
        k = int(np.argmin(inside))
        raise ConfigError(f"{SECTION}.handoff.polyline", f"point ({x[k]:g}, {y[k]:g}) of the "
                          "polyline lies outside the grids")
    return x, y, s
