"""Standalone MPS cases from YAML: load, validate (JSON schema + semantic checks), build.

A case config has the sections ``name``, ``case`` (geometry, keys by ``case.type``), ``mps``
(the :class:`mps_core.params.Params` fields), ``run`` (end time and intervals), ``output``
(snapshot layout) and ``probes``; the schema is ``mps_core/case.schema.yaml`` and every key
is documented in ``docs/mps_cli.md``. Every case type reduces to a *tank*: an interior box
from the origin to ``size`` (faces on lattice planes, floor at height 0, open or closed at
the top) holding one or more fluid blocks. Types are registered in :data:`CASE_TYPES`:

    dam_break          column a x height_ratio a against the left wall (geometry.dam_break)
    hydrostatic_tank   tank of width (x breadth) filled to depth at rest (geometry.hydrostatic_tank)
    box                tank of any size with a list of fluid blocks

Every problem is raised as :class:`CaseConfigError` naming the key (``case.fluid[1]``,
``mps.scheme``) before any work: the schema first, then the geometry (fluid inside the tank,
faces on the lattice, blocks not overlapping), then :class:`Params` itself (its ValueError
is re-raised naming ``mps.<field>``), then the probes (inside the tank) and the output plan.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mps_core import geometry
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import KIND_NAMES, Particles
from mps_core.probes import ProbeSet
from tsunami_io.inputs import (
    InputError,
    first_nonfinite,
    memory_refusal,
    read_yaml_mapping,
)

__all__ = ["CASE_TYPES", "Case", "CaseConfigError", "Event", "OutputPlan", "Tank", "build",
           "load", "make_simulation", "param_key", "schema", "validate"]

SCHEMA_PATH = Path(__file__).with_name("case.schema.yaml")
KIND_IDS = {name: k for k, name in KIND_NAMES.items()}
#: the most output events a run may schedule (a typo in an interval would flood the disk)
MAX_EVENTS = 100_000
#: memory of a run per particle (bytes; measured: 600 for the check of a 3D box, the run's
#: neighbour lists and solver keep more)
BYTES_PER_PARTICLE = 1500


class CaseConfigError(ValueError):
    """An invalid case config (or restart file); ``key`` is the dotted path of the entry."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


class RestartError(CaseConfigError):
    """A restart file that cannot be read or does not belong to the run (``key``: its
    path)."""


# -- schema ---------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON schema of a case config (``mps_core/case.schema.yaml``)."""
    with open(SCHEMA_PATH, encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def _key(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "config"


def _resolve(sub: dict, root: dict) -> dict:
    ref = sub.get("$ref")
    if ref is None:
        return sub
    node: Any = root
    for part in ref.lstrip("#/").split("/"):
        node = node[part]
    return node


def _type_hint(err) -> str:
    """A hint for YAML's classic trap: ``1e-6`` (no dot) is read as text, not as a number."""
    if err.validator == "type" and isinstance(err.instance, str):
        try:
            float(err.instance)
        except ValueError:
            return ""
        return f" (YAML reads {err.instance} as text: write it with a dot, e.g. 1.0e-6)"
    return ""


def schema_errors(config: dict, root: dict, section: str = "") -> None:
    """JSON-schema check of ``config`` against ``root``; the deepest error becomes a
    CaseConfigError naming its key (under ``section``, e.g. ``stage2``, where given)."""
    import jsonschema

    validator = jsonschema.Draft7Validator(root)
    errors = sorted(validator.iter_errors(config), key=lambda e: (-len(e.path), str(e.path)))
    if not errors:
        return
    err = errors[0]
    key = _key(err.path)
    if section:
        key = f"{section}.{key}" if err.path else section
    if err.validator == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed))
        raise CaseConfigError(key, f"unknown key(s) {', '.join(map(repr, extra))} "
                              f"(allowed: {', '.join(allowed)})")
    if err.validator == "required":
        missing = [k for k in err.validator_value if k not in err.instance]
        name = missing[0] if missing else err.message
        raise CaseConfigError(f"{key}.{name}" if err.path or section else name,
                              f"missing required key {name!r}")
    raise CaseConfigError(key, err.message + _type_hint(err))


def read_mapping(path: str | Path) -> dict:
    """The YAML mapping in the file ``path``; CaseConfigError naming the file when it is
    missing, unreadable, not YAML (one line) or not a mapping."""
    try:
        return read_yaml_mapping(path)
    except InputError as exc:
        raise CaseConfigError(exc.key, exc.message) from None


def _apply_defaults(value: Any, sub: dict, root: dict) -> Any:
    """``value`` with the schema's ``default`` filled in for every missing key (recursing into
    objects, arrays of objects, ``$ref`` and the ``if``/``then`` of the case types)."""
    import jsonschema

    sub = _resolve(sub, root)
    if isinstance(value, dict):
        props = dict(sub.get("properties", {}))
        for branch in sub.get("allOf", []):
            if "if" in branch and jsonschema.Draft7Validator(branch["if"]).is_valid(value):
                props.update(_resolve(branch["then"], root).get("properties", {}))
        out = dict(value)
        for name, prop in props.items():
            prop = _resolve(prop, root)
            if name not in out and "default" in prop:
                out[name] = copy.deepcopy(prop["default"])
            if name in out:
                out[name] = _apply_defaults(out[name], prop, root)
        return out
    if isinstance(value, list) and isinstance(sub.get("items"), dict):
        return [_apply_defaults(v, sub["items"], root) for v in value]
    return value


def load(path: str | Path) -> dict:
    """Read and :func:`validate` the case YAML at ``path``; the name defaults to its stem."""
    path = Path(path)
    doc = read_mapping(path)
    doc.setdefault("name", re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem) or "case")
    return validate(doc)


def validate(config: dict) -> dict:
    """Schema check and defaults; returns the complete config (the input is not changed).
    The semantic checks that need the geometry run in :func:`build`."""
    if not isinstance(config, dict):
        raise CaseConfigError("config", "the config must be a mapping")
    bad = first_nonfinite(config)
    if bad is not None:  # YAML's .nan and .inf are numbers to the schema
        raise CaseConfigError(*bad)
    schema_errors(config, schema())
    out = _apply_defaults(config, schema(), schema())
    out.setdefault("name", "case")
    par = config.get("parallel") or {}
    if par.get("cost") and out["parallel"]["load"] != "kinds":
        raise CaseConfigError("parallel.cost", "a cost per kind is read only with "
                              "parallel.load: kinds (the default 'pairs' measures the load)")
    return out


# -- geometry ---------------------------------------------------------------------------------

@dataclass
class Tank:
    """The interior box [0, size] and its fluid blocks, with the config key of each piece."""

    dim: int
    l0: float
    size: np.ndarray
    open_top: bool
    wall_layers: int
    size_keys: tuple[str, ...]  # config key of each axis of ``size``
    blocks: list[tuple[np.ndarray, np.ndarray]]
    block_keys: list[str]

    @property
    def depth(self) -> float:
        """Height of the highest fluid block's top above the floor (H of ``c = auto``)."""
        return max(float(hi[-1]) for _, hi in self.blocks)


def _dam_break_tank(cfg: dict) -> Tank:
    dim, l0, a = cfg["dim"], float(cfg["l0"]), float(cfg["a"])
    hc = float(cfg["height_ratio"]) * a
    length = 5.0 * a if cfg["tank_length"] is None else float(cfg["tank_length"])
    height = hc + 2.0 * l0 if cfg["tank_height"] is None else float(cfg["tank_height"])
    if dim == 2:
        size, keys = [length, height], ("case.tank_length", "case.tank_height")
        hi = [a, hc]
    else:
        b = cfg["breadth"]
        b = max(1, round(0.5 * a / l0)) * l0 if b is None else float(b)
        size, keys = [length, b, height], ("case.tank_length", "case.breadth", "case.tank_height")
        hi = [a, b, hc]
    return Tank(dim, l0, np.array(size), bool(cfg["open_top"]), int(cfg["wall_layers"]),
                keys, [(np.zeros(dim), np.array(hi))], ["case.a"])


def _dam_break_particles(cfg: dict, tank: Tank, re: float) -> Particles:
    a = float(cfg["a"])
    return geometry.dam_break(a, tank.l0, re, dim=tank.dim,
                              height_ratio=float(cfg["height_ratio"]),
                              tank_length=float(tank.size[0]),
                              tank_height=float(tank.size[-1]),
                              breadth=float(tank.size[1]) if tank.dim == 3 else None,
                              open_top=tank.open_top, wall_layers=tank.wall_layers)


def _hydrostatic_tank(cfg: dict) -> Tank:
    dim, l0 = cfg["dim"], float(cfg["l0"])
    width, depth = float(cfg["width"]), float(cfg["depth"])
    freeboard = 2.0 * l0 if cfg["freeboard"] is None else float(cfg["freeboard"])
    if dim == 2:
        size, keys = [width, depth + freeboard], ("case.width", "case.freeboard")
    else:
        b = width if cfg["breadth"] is None else float(cfg["breadth"])
        size, keys = [width, b, depth + freeboard], ("case.width", "case.breadth",
                                                    "case.freeboard")
    hi = np.array(size)
    hi[-1] = depth
    return Tank(dim, l0, np.array(size), True, int(cfg["wall_layers"]), keys,
                [(np.zeros(dim), hi)], ["case.depth"])


def _hydrostatic_particles(cfg: dict, tank: Tank, re: float) -> Particles:
    return geometry.hydrostatic_tank(float(tank.size[0]), float(cfg["depth"]), tank.l0, re,
                                     dim=tank.dim,
                                     breadth=float(tank.size[1]) if tank.dim == 3 else None,
                                     freeboard=float(tank.size[-1]) - float(cfg["depth"]),
                                     wall_layers=tank.wall_layers)


def _box_tank(cfg: dict) -> Tank:
    dim, l0 = cfg["dim"], float(cfg["l0"])
    _length(cfg["size"], dim, "case.size")
    blocks, keys = [], []
    for k, blk in enumerate(cfg["fluid"]):
        key = f"case.fluid[{k}]"
        lo = _length(blk["lo"], dim, f"{key}.lo")
        hi = _length(blk["hi"], dim, f"{key}.hi")
        if np.any(hi <= lo):
            raise CaseConfigError(key, f"hi {hi.tolist()} must exceed lo {lo.tolist()} on "
                                  "every axis")
        blocks.append((lo, hi))
        keys.append(key)
    return Tank(dim, l0, np.array(cfg["size"], float), bool(cfg["open_top"]),
                int(cfg["wall_layers"]), ("case.size",) * dim, blocks, keys)


def _box_particles(cfg: dict, tank: Tank, re: float) -> Particles:
    parts = [geometry.fluid_block(lo, hi, tank.l0) for lo, hi in tank.blocks]
    parts.append(geometry.box_tank(np.zeros(tank.dim), tank.size, tank.l0, re,
                                   open_top=tank.open_top, wall_layers=tank.wall_layers))
    return Particles.concatenate(parts)


@dataclass(frozen=True)
class CaseType:
    """A registered case type: ``tank(cfg)`` (layout from the config alone, for the checks and
    ``c = auto``) and ``particles(cfg, tank, re)`` (fluid, walls and dummies)."""

    tank: Callable[[dict], Tank]
    particles: Callable[[dict, Tank, float], Particles]


#: case types by ``case.type`` (the schema lists the same names)
CASE_TYPES: dict[str, CaseType] = {
    "dam_break": CaseType(_dam_break_tank, _dam_break_particles),
    "hydrostatic_tank": CaseType(_hydrostatic_tank, _hydrostatic_particles),
    "box": CaseType(_box_tank, _box_particles),
}


def _length(vec, n: int, key: str, dim: int | None = None, what: str = "") -> np.ndarray:
    """``vec`` as an array of ``n`` numbers, else a CaseConfigError naming ``key``."""
    if len(vec) != n:
        dim = n if dim is None else dim
        raise CaseConfigError(key, f"needs {n} {'entry' if n == 1 else 'entries'}{what} in a "
                              f"{dim}D case, got {len(vec)}")
    return np.asarray(vec, float)


def _on_lattice(value: float, l0: float) -> bool:
    q = value / l0
    if not math.isfinite(q):
        return False
    return abs(q - round(q)) <= 1e-6 * max(1.0, abs(q)) and round(q) >= 1


def _check_tank(tank: Tank) -> None:
    """Faces on lattice planes (walls l0/2 from the fluid), fluid inside the tank."""
    tol = 1e-9 * tank.l0
    axes = range(tank.dim) if not tank.open_top else range(tank.dim - 1)
    for k in axes:
        if not _on_lattice(float(tank.size[k]), tank.l0):
            raise CaseConfigError(tank.size_keys[k], f"tank size {float(tank.size[k]):g} m on "
                                  f"axis {k} is not a positive multiple of l0 = {tank.l0:g} m "
                                  "(tank faces must lie on lattice planes)")
    for (lo, hi), key in zip(tank.blocks, tank.block_keys, strict=True):
        if np.any(lo < -tol) or np.any(hi > tank.size + tol):
            box = " x ".join(f"[0, {s:g}]" for s in tank.size)
            raise CaseConfigError(key, f"fluid block {lo.tolist()} .. {hi.tolist()} is not "
                                  f"inside the tank {box}")


def _check_count(tank: Tank, re: float) -> None:
    """Refuse a case whose particles (fluid blocks, walls and dummies) would not fit the
    machine's memory, before any particle is generated."""
    cells = [float(s) / tank.l0 for s in tank.size]
    layers = 2 * (tank.wall_layers + math.ceil(re / tank.l0) + 1)
    solid = math.prod(c + layers for c in cells) - math.prod(cells)
    fluid = sum(math.prod(float(h - lo) / tank.l0 + 1.0 for lo, h in zip(blo, bhi,
                                                                        strict=True))
                for blo, bhi in tank.blocks)
    too_big = memory_refusal(solid + fluid, BYTES_PER_PARTICLE, "particles")
    if too_big is not None:
        raise CaseConfigError("case.l0", f"{too_big} at l0 = {tank.l0:g} m in a tank of "
                              f"{_box(tank.size)} m")


def _check_fluid(particles: Particles, tank: Tank) -> None:
    """Every block holds lattice points and no two blocks share one (the generators put the
    fluid blocks first, in order)."""
    counts = [geometry.lattice(lo, hi, tank.l0).shape[0] for lo, hi in tank.blocks]
    for n, (lo, hi), key in zip(counts, tank.blocks, tank.block_keys, strict=True):
        if n == 0:
            raise CaseConfigError(key, f"fluid block {lo.tolist()} .. {hi.tolist()} holds no "
                                  f"lattice point at l0 = {tank.l0:g} m")
    cells = np.rint(particles.x[: sum(counts)] / tank.l0 - 0.5).astype(np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    dup = np.flatnonzero(first[inverse.ravel()] != np.arange(cells.shape[0]))
    if dup.size:
        i = int(dup[0])
        j = int(first[inverse.ravel()[i]])
        raise CaseConfigError(tank.block_keys[owner[i]],
                              f"fluid block overlaps {tank.block_keys[owner[j]]}")


# -- parameters ---------------------------------------------------------------------------

_NOT_MPS = {"l0": "case.l0", "dim": "case.dim", "domain_lo": "case", "domain_hi": "case",
            "extra": "mps"}


def param_key(message: str) -> str:
    """Config key of the Params field that ``message`` (a ValueError) names first."""
    best: tuple[int, str] | None = None
    for f in dataclasses.fields(Params):
        m = re.search(rf"(?<![A-Za-z0-9_]){re.escape(f.name)}(?![A-Za-z0-9_])", message)
        if m and (best is None or m.start() < best[0]):
            best = (m.start(), _NOT_MPS.get(f.name, f"mps.{f.name}"))
    return best[1] if best else "mps"


def _params(cfg: dict, tank: Tank) -> Params:
    mps = dict(cfg["mps"])
    c = mps.pop("c")
    factor = float(mps.pop("sound_speed_factor"))
    if mps["g"] is not None:
        _length(mps["g"], tank.dim, "mps.g")
        mps["g"] = tuple(float(v) for v in mps["g"])
    if isinstance(c, str):
        if c != "auto":
            raise CaseConfigError("mps.c", f"must be a number (m/s) or 'auto', got {c!r}")
        g = mps["g"] if mps["g"] is not None else (9.81,)
        gmag = float(np.linalg.norm(g))
        if not gmag > 0.0:
            raise CaseConfigError("mps.c", "'auto' needs gravity (g is zero): give c in m/s")
        c = sound_speed_for_depth(tank.depth, gmag, factor)
    try:
        return Params(l0=tank.l0, dim=tank.dim, c=float(c), **mps)
    except ValueError as exc:
        raise CaseConfigError(param_key(str(exc)), str(exc)) from exc


def _domain(particles: Particles, tank: Tank) -> tuple[tuple, tuple]:
    """The box fluid particles may not leave: the solid's extent (half a spacing beyond the
    outermost lattice points), plus the tank's interior height above an open top."""
    lo = particles.x.min(axis=0) - 0.5 * tank.l0
    hi = particles.x.max(axis=0) + 0.5 * tank.l0
    if tank.open_top:
        hi[-1] += float(tank.size[-1])
    return tuple(lo.tolist()), tuple(hi.tolist())


# -- probes -------------------------------------------------------------------------------

def _probes(cfg: dict, tank: Tank, params: Params) -> ProbeSet:
    probes = ProbeSet(params.l0, params.re)
    d = tank.dim
    tol = 1e-9 * tank.l0
    for k, s in enumerate(cfg["probes"]["pressure"]):
        key = f"probes.pressure[{k}]"
        pos = _length(s["position"], d, f"{key}.position")
        if np.any(pos < -tol) or np.any(pos > tank.size + tol):
            raise CaseConfigError(f"{key}.position", f"sensor {s['name']!r} at {pos.tolist()} "
                                  "is outside the tank " + _box(tank.size))
        try:
            probes.add_pressure(s["name"], pos, s["radius"],
                                kinds=[KIND_IDS[n] for n in s["kinds"]], order=s["order"])
        except ValueError as exc:
            raise CaseConfigError(key, str(exc)) from exc
    for k, g in enumerate(cfg["probes"]["water_level"]):
        key = f"probes.water_level[{k}]"
        pos = np.atleast_1d(np.asarray(g["position"], float))
        pos = _length(pos, d - 1, f"{key}.position", d, " (horizontal: x in 2D, [x, y] in 3D)")
        if np.any(pos < -tol) or np.any(pos > tank.size[:-1] + tol):
            raise CaseConfigError(f"{key}.position", f"gauge {g['name']!r} at {pos.tolist()} "
                                  "is outside the tank " + _box(tank.size[:-1]))
        try:
            probes.add_water_level(g["name"], pos, g["radius"], max_gap=g["max_gap"])
        except ValueError as exc:
            raise CaseConfigError(key, str(exc)) from exc
    return probes


def _box(size: np.ndarray) -> str:
    return " x ".join(f"[0, {s:g}]" for s in size)


# -- output plan ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Event:
    """One stop of the time loop: the run lands on ``time`` and writes what is flagged."""

    time: float
    snapshot: bool
    checkpoint: bool
    probes: bool


@dataclass
class OutputPlan:
    """End time, output cadence and snapshot layout of a run."""

    end_time: float
    output_interval: float | None = None
    checkpoint_interval: float | None = None
    probe_interval: float | None = None
    keep_checkpoints: int = 0
    progress: bool = True
    fields: tuple[str, ...] = ("velocity", "pressure", "number_density", "kind", "gid")
    kinds: tuple[int, ...] = (0, 1)
    float32: bool = True
    compression: str | None = None
    checkpoint_compression: str | None = None

    @property
    def tolerance(self) -> float:
        """Two stops closer than this are one (k x interval rounds differently per interval)."""
        return 1e-9 * self.end_time

    def schedule(self) -> list[Event]:
        """The stops from the first after t = 0 to the end time, in order. Stop k of an
        interval is at ``k * interval`` (never a running sum), so a restarted run recomputes
        exactly the stops of the uninterrupted one and takes exactly its steps."""
        end, tol = self.end_time, self.tolerance
        raw: list[tuple[float, str]] = []
        probe = self.probe_interval if self.probe_interval is not None else self.output_interval
        for interval, what in ((self.output_interval, "snapshot"),
                               (self.checkpoint_interval, "checkpoint"), (probe, "probes")):
            if interval is None:
                continue
            k = 1
            while k * interval < end - tol:
                raw.append((k * interval, what))
                k += 1
        raw.sort(key=lambda e: e[0])
        stops: list[tuple[float, set[str]]] = []
        for t, what in raw:
            if stops and t - stops[-1][0] <= tol:
                stops[-1][1].add(what)
            else:
                stops.append((t, {what}))
        events = [Event(t, "snapshot" in w, "checkpoint" in w, "probes" in w) for t, w in stops]
        events.append(Event(end, True, self.checkpoint_interval is not None, True))
        return events


def _plan(cfg: dict) -> OutputPlan:
    run, out = cfg["run"], cfg["output"]
    end = float(run["end_time"])
    for name in ("output_interval", "checkpoint_interval", "probe_interval"):
        interval = run[name]
        if interval is not None and end / interval > MAX_EVENTS:
            raise CaseConfigError(f"run.{name}", f"{interval:g} s makes {end / interval:.3g} "
                                  f"outputs up to end_time = {end:g} s (at most {MAX_EVENTS})")

    def comp(name: str) -> str | None:
        return None if out[name] == "none" else out[name]

    return OutputPlan(end_time=end, output_interval=run["output_interval"],
                      checkpoint_interval=run["checkpoint_interval"],
                      probe_interval=run["probe_interval"],
                      keep_checkpoints=int(run["keep_checkpoints"]),
                      progress=bool(run["progress"]), fields=tuple(out["fields"]),
                      kinds=tuple(KIND_IDS[k] for k in out["kinds"]),
                      float32=bool(out["float32"]), compression=comp("compression"),
                      checkpoint_compression=comp("checkpoint_compression"))


# -- the case -------------------------------------------------------------------------------

@dataclass
class Case:
    """A built case: particles (fluid, walls, dummies), parameters, probes and output plan."""

    name: str
    type: str
    config: dict  # the validated config, defaults filled in
    tank: Tank
    particles: Particles
    params: Params
    probes: ProbeSet
    plan: OutputPlan
    info: dict = field(default_factory=dict)

    def config_sha256(self) -> str:
        """Hash of the config sections that decide the physics (case, mps)."""
        text = json.dumps({k: self.config[k] for k in ("case", "mps")}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def build(config: dict) -> Case:
    """Turn a validated config (:func:`validate` or :func:`load`) into a :class:`Case`;
    raises CaseConfigError naming the key. Nothing is written."""
    cfg = config
    kind = cfg["case"]["type"]
    ctype = CASE_TYPES[kind]
    tank = ctype.tank(cfg["case"])
    _check_tank(tank)
    params = _params(cfg, tank)
    _check_count(tank, params.re_max)
    particles = ctype.particles(cfg["case"], tank, params.re_max)
    _check_fluid(particles, tank)
    lo, hi = _domain(particles, tank)
    params = params.replace(domain_lo=lo, domain_hi=hi)
    probes = _probes(cfg, tank, params)
    plan = _plan(cfg)
    snap_fields = set(plan.fields) - {"velocity", "pressure", "number_density", "kind", "gid",
                                      "body"}
    if snap_fields:
        raise CaseConfigError("output.fields", f"unknown snapshot field(s) "
                              f"{sorted(snap_fields)} (known: body, gid, kind, "
                              "number_density, pressure, velocity)")
    info = {"depth_m": tank.depth, "c_m_s": params.c, "tank_size_m": tank.size.tolist()}
    return Case(name=cfg["name"], type=kind, config=cfg, tank=tank, particles=particles,
                params=params, probes=probes, plan=plan, info=info)


def make_simulation(case: Case, comm=None):
    """The :class:`mps_core.simulation.Simulation` of ``case``, or on a communicator of
    more than one rank the :class:`mps_core.parallel.driver.ParallelSimulation` with the
    ``parallel`` section (partition, balance threshold, load model); a refusal of the
    parameters (a fixed dt above the stable limit, a bad LS-MPS order, a scheme that does
    not run distributed) or an initial state that fails the checks is a CaseConfigError."""
    from mps_core.simulation import InstabilityError, Simulation

    try:
        if comm is not None and comm.Get_size() > 1:
            from mps_core.parallel.driver import ParallelSimulation, kind_cost

            par = case.config.get("parallel", {})
            if par.get("load", "pairs") == "kinds":
                weights = par.get("cost", {})
                cost = kind_cost(weights) if any(w != 1 for w in weights.values()) else None
            else:
                cost = "pairs"
            try:
                return ParallelSimulation(
                    case.particles, case.params, comm=comm,
                    method=par.get("partition", "rcb"),
                    threshold=par.get("balance_threshold", 0.05), cost=cost,
                    halo_layers=par.get("halo_layers", 2))
            except NotImplementedError as exc:
                key = "mps.laplacian" if case.params.scheme == "simps" else "mps.scheme"
                raise CaseConfigError(key, str(exc)) from exc
        return Simulation(case.particles, case.params)
    except InstabilityError as exc:
        raise CaseConfigError("case", f"the initial state fails the checks: {exc}") from exc
    except ValueError as exc:
        if isinstance(exc, CaseConfigError):
            raise
        raise CaseConfigError(param_key(str(exc)), str(exc)) from exc


def expected_dt(case: Case, sim) -> tuple[float, str]:
    """The first step's dt and the limit that sets it (fluid at rest)."""
    from mps_core.timestep import stable_dt

    return stable_dt(case.params, 0.0, sim.scheme.explicit)


def estimated_steps(case: Case, sim) -> int:
    """Steps to the end time at the first step's dt (a lower bound once the fluid moves)."""
    dt, _ = expected_dt(case, sim)
    return int(math.ceil(case.plan.end_time / dt))
