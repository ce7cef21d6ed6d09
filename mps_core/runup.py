"""Stage 2: the MPS run-up over the coast, fed by the stage-1 handoff (``mps-stage runup``).

The ``stage2`` section of a scenario config (``mps_core/stage2.schema.yaml``, documented
key by key in ``docs/runup.md``) and the handoff file of stage 1 make a :class:`Runup`:

- the frame of the handoff's polyline (the seaward edge; inland on the side where the bed
  rises unless ``edge.inland`` says), the run window on the handoff's clock (default: from
  ``start_lead`` of the file's span before the first arrival at the edge to its end);
- the terrain (``stage2.terrain``, default the ``stage1.bathymetry`` source) sampled into
  wall and dummy particles, still water at ``level`` (default: the handoff's mean level at
  the start) at rest (:mod:`mps_core.terrain`);
- the seaward open boundary driven by the handoff (:mod:`mps_core.boundaries`), a wall or a
  level outflow at the land end;
- the products raster, the gauges (its own and every stage-1 gauge inside the domain) and
  the stage-3 handoff sampler (:mod:`mps_core.products`, :mod:`mps_core.gauges`,
  :mod:`mps_core.handoff_sampler`).

:func:`run_runup` steps it and writes ``products.nc``, ``gauges.nc``, the stage-3 handoff,
snapshots (``particles.xdmf``), checkpoints and, last, ``run.json`` with the mass balance:
the volume the handoff carried through the edge against the change of the fluid volume in
the domain (particle count times l0^d).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mps_core.boundaries import EdgeFrame, HandoffForcing, OpenBoundary
from mps_core.boundaries.forcing import ConstantForcing
from mps_core.case import (
    CaseConfigError,
    RestartError,
    _apply_defaults,
    read_mapping,
    schema_errors,
)
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import Particles
from tsunami_io.inputs import first_nonfinite

#: the stage-3 handoff's and the products' producer
PRODUCER = "mps_core runup"


@lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON schema of the ``stage2`` section."""
    return yaml.safe_load((Path(__file__).with_name("stage2.schema.yaml")).read_text())


def validate(section: Any) -> dict:
    """Schema check (keys named ``stage2.<key>``) and defaults of the ``stage2`` section."""
    if not isinstance(section, dict):
        raise CaseConfigError("stage2", "the stage2 section must be a mapping")
    bad = first_nonfinite(section, "stage2")
    if bad is not None:
        raise CaseConfigError(*bad)
    schema_errors(section, schema(), "stage2")
    return _apply_defaults(section, schema(), schema())


def load_scenario(path: str | Path) -> tuple[dict, dict, Path, str]:
    """(the validated ``stage2`` section, the raw ``stage1`` section or {}, the config's
    directory, the scenario name) of the scenario YAML at ``path``."""
    path = Path(path)
    doc = read_mapping(path)
    if "stage2" not in doc:
        raise CaseConfigError("stage2", f"missing required section 'stage2' in {path}")
    stage1 = doc.get("stage1") or {}
    if not isinstance(stage1, dict):
        raise CaseConfigError("stage1", "the stage1 section must be a mapping")
    name = str(doc.get("scenario", path.stem))
    return validate(doc["stage2"]), stage1, path.parent, name


# -- the run-up --------------------------------------------------------------------------------

@dataclass
class Runup:
    """A built run-up: particles, parameters, open boundaries, outputs, window."""

    name: str
    config: dict
    frame: EdgeFrame
    params: Params
    particles: Particles
    strips: list
    products: Any
    gauges: Any
    sampler: Any
    start_time: float
    end_time: float
    level: float
    crs: str
    handoff_path: str
    info: dict = field(default_factory=dict)

    def config_sha256(self) -> str:
        """Hash of the stage2 section (a checkpoint belongs to it)."""
        text = json.dumps(self.config, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def schedule(self) -> list[tuple[float, bool, bool]]:
        """The stops (time, snapshot, checkpoint) after the start: start + k interval of each
        output (never a running sum), then the end (a snapshot, and a checkpoint when
        checkpoints are on)."""
        out = self.config["output"]
        t0, t1 = self.start_time, self.end_time
        tol = 1e-9 * max(1.0, abs(t1))
        stops: dict[float, list[bool]] = {}
        for interval, which in ((out["snapshot_interval"], 0), (out["checkpoint_interval"], 1)):
            if interval is None:
                continue
            k = 1
            while t0 + k * interval < t1 - tol:
                t = t0 + k * interval
                key = next((s for s in stops if abs(s - t) <= tol), t)
                stops.setdefault(key, [False, False])[which] = True
                k += 1
        events = [(t, f[0], f[1]) for t, f in sorted(stops.items())]
        events.append((t1, True, out["checkpoint_interval"] is not None))
        return events


def _err(key: str, exc: Exception) -> CaseConfigError:
    return CaseConfigError(key, str(exc))


def _inland_side(frame_left: EdgeFrame, elevation, length: float, s_mid: float) -> str:
    """The side of the edge where the bed rises: the mean bed over a line ``length`` long
    normal to the edge at ``s_mid``, on the left against the right."""
    X = np.linspace(0.1, 1.0, 8) * length
    left = np.mean(elevation(*frame_left.to_world(np.full_like(X, s_mid), X)))
    right = np.mean(elevation(*frame_left.to_world(np.full_like(X, s_mid), -X)))
    return "left" if left >= right else "right"


def _z_top(frame: EdgeFrame, elevation, length: float, s_range, s_slice: float,
           eta_max: float, l0: float, re: float) -> float:
    """The top of the side and end walls: above the highest bed of the domain (sampled at
    2 l0) and the highest level of the handoff, by 4 l0 + re."""
    X = np.arange(0.0, length + l0, 2 * l0)
    s = np.arange(s_range[0], s_range[1] + l0, 2 * l0) if s_range is not None else \
        np.array([s_slice])
    XX, SS = np.meshgrid(X, s)
    bed_max = float(np.max(elevation(*frame.to_world(SS.ravel(), XX.ravel()))))
    top = max(bed_max, eta_max) + 4 * l0 + re
    return math.floor(top / l0) * l0 + l0  # a lattice plane


#: bytes per particle of a run, at its peak (the arrays, the list, the work arrays)
BYTES_PER_PARTICLE = 600


def _check_sizes(cfg: dict, frame: EdgeFrame, elevation, s_range, s_slice: float,
                 eta_max: float, bed_min: float, layers: int, re: float) -> None:
    """Refuse, before anything is allocated, a run whose particles, raster or handoff
    points would not fit the memory (a typo in l0, length, a cell or a spacing)."""
    from tsunami_io.inputs import memory_refusal

    l0, length = float(cfg["l0"]), float(cfg["length"])
    breadth = (s_range[1] - s_range[0]) if s_range is not None else l0
    # the columns times the height from the lowest bed to the highest level, plus the solid
    height = max(eta_max - bed_min, l0) + 2 * re
    count = ((length + 2 * layers * l0) / l0 + 4) * (breadth / l0 + 4) * (height / l0 + 4)
    too_big = memory_refusal(count, BYTES_PER_PARTICLE, "particles")
    if too_big:
        raise CaseConfigError("stage2.l0", too_big)
    cell = cfg["products"]["cell"] or 2 * l0
    span = math.hypot(length, breadth) + 2 * cell
    too_big = memory_refusal((span / cell) ** 2, 6 * 8, "raster cells")
    if too_big:
        raise CaseConfigError("stage2.products.cell", too_big)
    if cfg["handoff"] is not None:
        verts = np.asarray(cfg["handoff"]["polyline"], float)
        run = float(np.sum(np.hypot(*np.diff(verts, axis=0).T))) if verts.ndim == 2 else 0.0
        spacing = cfg["handoff"]["spacing"] or 2 * l0
        too_big = memory_refusal(run / spacing + 2, 1024, "stage-3 handoff points")
        if too_big:
            raise CaseConfigError("stage2.handoff.spacing", too_big)


def _first_arrival(handoff, s_rows: np.ndarray, threshold: float) -> float | None:
    """First time at which η at the rows departs from its first value by ``threshold``."""
    eta = np.stack([np.interp(s_rows, handoff.s, e) for e in handoff.eta])
    moved = np.abs(eta - eta[0]).max(axis=1) > threshold
    return float(handoff.time[int(np.argmax(moved))]) if moved.any() else None


def build(cfg: dict, stage1: dict, base_dir: Path, handoff_path: str | Path,
          name: str = "runup") -> Runup:
    """The :class:`Runup` of the validated ``stage2`` section ``cfg`` fed by the handoff
    file; raises CaseConfigError naming the key (``--inflow`` for the handoff file).
    Nothing is written."""
    from mps_core.gauges import ParticleGauges
    from mps_core.handoff_sampler import HandoffSampler
    from mps_core.products import Footprint, ProductRaster
    from mps_core.terrain import runup_domain
    from tsunami_io.bathymetry import BathymetryError, elevation_at
    from tsunami_io.handoff import HandoffError, read_handoff

    try:
        handoff = read_handoff(handoff_path)
    except HandoffError as exc:
        raise _err("--inflow", exc) from None
    if handoff.spherical:
        raise CaseConfigError("--inflow", f"handoff file {handoff_path} is in lon/lat degrees; "
                              "the run-up needs a projected frame (metres)")
    l0, dim, length = float(cfg["l0"]), int(cfg["dim"]), float(cfg["length"])
    terrain_cfg = cfg["terrain"] if cfg["terrain"] is not None else stage1.get("bathymetry")
    terrain_key = "stage2.terrain" if cfg["terrain"] is not None else "stage1.bathymetry"
    if terrain_cfg is None:
        raise CaseConfigError("stage2.terrain", "no terrain: give stage2.terrain or a "
                              "stage1.bathymetry section")

    @functools.wraps(elevation_at)
    def elevation(x, y):
        try:
            return elevation_at(terrain_cfg, x, y, base_dir=base_dir)
        except CaseConfigError:
            raise
        except BathymetryError as exc:
            raise _err(terrain_key, exc) from None
        except (TypeError, KeyError, ValueError, OverflowError) as exc:  # its parameters
            raise CaseConfigError(terrain_key, f"bad terrain parameters: {exc}") from None

    edge = cfg["edge"]
    try:
        left = EdgeFrame.from_polyline(handoff.polyline, inland="left")
    except CaseConfigError:
        raise
    except ValueError as exc:
        raise _err("--inflow", ValueError(f"handoff file {handoff_path}: {exc}")) from None
    s0, s1 = handoff.s_range
    s_mid = 0.5 * (s0 + s1)
    try:
        inland = edge["inland"] if edge["inland"] != "auto" else \
            _inland_side(left, elevation, length, s_mid)
    except CaseConfigError:
        raise
    except (BathymetryError, ValueError) as exc:
        raise _err(terrain_key, exc) from None
    frame = EdgeFrame.from_polyline(handoff.polyline, inland=inland)
    s_slice = float(edge["s_slice"]) if edge["s_slice"] is not None else s_mid
    if dim == 3:
        if edge["s_range"] is not None:
            s_range = (float(edge["s_range"][0]), float(edge["s_range"][1]))
        else:
            n = int(math.floor((s1 - s0) / l0 + 1e-9))
            s_range = (s0, s0 + n * l0)
        if s_range[1] <= s_range[0]:
            raise CaseConfigError("stage2.edge.s_range", f"{list(s_range)} is empty")
        rows = s_range[0] + (np.arange(int(round((s_range[1] - s_range[0]) / l0))) + 0.5) * l0
    else:
        s_range = None
        rows = np.array([s_slice])
    lo_s = rows.min() - (0.5 * l0 if dim == 3 else 0.0)  # the strip's extent along s
    hi_s = rows.max() + (0.5 * l0 if dim == 3 else 0.0)
    slack = 1e-9 * max(1.0, s1 - s0)
    if lo_s < s0 - slack or hi_s > s1 + slack:
        raise CaseConfigError("stage2.edge", f"the domain's edge s = {lo_s:g}.."
                              f"{hi_s:g} m is not covered by the handoff polyline "
                              f"(s = {s0:g}..{s1:g} m in {handoff_path})")
    # the run window on the handoff's clock
    t0, t1 = handoff.t_range
    arrival = _first_arrival(handoff, rows, max(0.01, 0.05 * l0))
    lead = cfg["start_lead"] * (t1 - t0)
    start = cfg["start_time"] if cfg["start_time"] is not None else \
        (t0 if arrival is None else max(t0, arrival - lead))
    end = cfg["end_time"] if cfg["end_time"] is not None else t1
    if end <= start:
        raise CaseConfigError("stage2.end_time", f"end_time {end:g} s is not after the "
                              f"start {start:g} s")
    try:
        handoff.require_coverage(start, end, consumer="stage 2 (stage2.start_time.."
                                 "end_time)")
    except HandoffError as exc:
        raise _err("--inflow", exc) from None
    level = cfg["level"]
    if level is None:
        level = float(np.mean(np.interp(rows, handoff.s, handoff.at_time(start)["eta"])))
    # parameters: the sound speed from the deepest water and fastest flow at the edge
    bed_rows = np.asarray(elevation(*frame.to_world(rows, np.zeros_like(rows))), float)
    depth_max = float(np.max(handoff.eta) - np.min(bed_rows))
    speed_max = float(np.max(np.hypot(handoff.u, handoff.v)))
    c = cfg["sound_speed"]
    if c is None:
        c = max(sound_speed_for_depth(max(depth_max, l0)), 10.0 * speed_max)
    try:
        params = Params(l0=l0, dim=dim, re_factor=cfg["re_factor"], nu=cfg["viscosity"],
                        c=float(c), scheme=cfg["scheme"], rebuild="auto",
                        collision=cfg["collision"], threads=cfg["threads"])
    except CaseConfigError:
        raise
    except ValueError as exc:
        raise _err("stage2", exc) from None
    layers = math.ceil(params.list_radius / l0 - 1e-9)
    _check_sizes(cfg, frame, elevation, s_range, s_slice, float(np.max(handoff.eta)),
                 float(np.min(bed_rows)), layers, params.re_max)
    out_cfg = cfg["outflow"]
    far = out_cfg["kind"] == "level"
    try:
        domain = runup_domain(frame, elevation, l0=l0, re=params.re_max, dim=dim,
                              length=length, level=level, strip_depth=layers * l0,
                              far_strip_depth=layers * l0 if far else 0.0, s_range=s_range,
                              s_slice=s_slice, side_walls=edge["side_walls"],
                              z_top=_z_top(frame, elevation, length, s_range, s_slice,
                                           float(np.max(handoff.eta)), l0, params.re_max))
    except CaseConfigError:
        raise
    except BathymetryError as exc:
        raise _err(terrain_key, exc) from None
    except ValueError as exc:
        key = "stage2.l0" if "deep" in str(exc) or "l0" in str(exc) else "stage2"
        raise _err(key, exc) from None
    gauge = dict(l0=l0, dim=dim, list_radius=params.list_radius, s_range=s_range,
                 s_slice=s_slice, layers=layers)
    forcing = HandoffForcing(handoff, frame, tol=edge["tolerance"], bed=domain.bed_edge)
    try:
        strips = [OpenBoundary(forcing, edge=0.0, side=1, name="inflow",
                               z_top=float(np.max(handoff.eta)), **gauge)]
        if far:
            far_level = out_cfg["level"] if out_cfg["level"] is not None else level
            bed_far = domain.bed_far if domain.bed_far is not None else domain.bed_edge
            strips.append(OpenBoundary(
                ConstantForcing(eta=float(far_level), un=-float(out_cfg["speed"]),
                                bed=bed_far),
                edge=length, side=-1, name="outflow", **gauge))
    except HandoffError as exc:
        raise _err("--inflow", exc) from None
    g = 9.81
    parts = [domain.particles] + [b.initial_particles(start, g, params.rho) for b in strips]
    particles = Particles.concatenate(parts)
    params = params.replace(domain_lo=domain.domain_lo, domain_hi=domain.domain_hi)
    crs = handoff.crs or str(stage1.get("crs", "local projected metres"))
    prod = cfg["products"]
    threshold = prod["arrival_threshold"] if prod["arrival_threshold"] is not None \
        else 0.1 * l0
    try:
        products = ProductRaster(frame, l0=l0, dim=dim, length=length, bed=elevation,
                                 s_range=s_range, s_slice=s_slice, cell=prod["cell"],
                                 arrival_threshold=threshold)
    except CaseConfigError:
        raise
    except ValueError as exc:
        raise _err("stage2.products", exc) from None
    footprint = Footprint(frame, length, dim, s_range, s_slice)
    gauges = [(g_["name"], g_["x"], g_["y"]) for g_ in cfg["gauges"]]
    names = {g_[0] for g_ in gauges}
    if len(names) != len(gauges):
        raise CaseConfigError("stage2.gauges", "duplicate gauge names")
    if cfg["stage1_gauges"]:
        for g1 in stage1.get("gauges") or []:
            try:
                footprint.check_point(str(g1["name"]), float(g1["x"]), float(g1["y"]),
                                      1.5 * l0, "gauge")
            except CaseConfigError:
                raise
            except (ValueError, KeyError, TypeError):
                continue  # outside the domain: not a stage-2 gauge
            if g1["name"] not in names:
                gauges.append((str(g1["name"]), float(g1["x"]), float(g1["y"])))
                names.add(g1["name"])
    try:
        gauge_set = ParticleGauges(gauges, frame, l0=l0, dim=dim, length=length,
                                   bed=elevation, s_range=s_range, s_slice=s_slice,
                                   interval=cfg["gauge_interval"], start=start) \
            if gauges else None
    except CaseConfigError:
        raise
    except ValueError as exc:
        raise _err("stage2.gauges", exc) from None
    sampler = None
    if cfg["handoff"] is not None:
        h = cfg["handoff"]
        try:
            sampler = HandoffSampler(h["polyline"], frame, spacing=h["spacing"] or 2 * l0,
                                     interval=h["interval"], l0=l0, dim=dim, bed=elevation,
                                     s_slice=s_slice, start=start, length=length,
                                     s_range=s_range)
        except CaseConfigError:
            raise
        except (ValueError, BathymetryError) as exc:
            raise _err("stage2.handoff", exc) from None
    info = dict(edge_inland=inland, s_slice=s_slice, s_range=s_range, level=level,
                sound_speed=params.c, first_arrival=arrival, layers=layers,
                terrain=copy.deepcopy(terrain_cfg), counts=domain.counts)
    return Runup(name=name, config=cfg, frame=frame, params=params, particles=particles,
                 strips=strips, products=products, gauges=gauge_set, sampler=sampler,
                 start_time=float(start), end_time=float(end), level=float(level), crs=crs,
                 handoff_path=str(handoff_path), info=info)


def make_simulation(runup: Runup, comm=None):
    """The serial :class:`~mps_core.simulation.Simulation` (or, on more than one rank, the
    :class:`~mps_core.parallel.driver.ParallelSimulation`) of ``runup``, its clock at the
    run's start; a refused initial state is a CaseConfigError."""
    from mps_core.simulation import InstabilityError, Simulation

    try:
        if comm is not None and comm.Get_size() > 1:
            from mps_core.parallel.driver import ParallelSimulation

            sim = ParallelSimulation(runup.particles, runup.params, comm=comm,
                                     boundaries=runup.strips)
        else:
            sim = Simulation(runup.particles, runup.params, boundaries=runup.strips)
    except InstabilityError as exc:
        raise CaseConfigError("stage2", f"the initial state fails the checks: {exc}") from exc
    except ValueError as exc:
        raise CaseConfigError("stage2", str(exc)) from exc
    sim.time = runup.start_time
    return sim


# -- sampling the particles (serial, or merged over the ranks) ---------------------------------

def _owned_particles(sim) -> Particles:
    """The particles as the samplers see them (they read x, v and kind): serial, all of
    them; distributed, the local arrays with the ghosts' kind set to -1 (no sampler counts
    them: their owners do), one int8 array instead of a copy of every field."""
    pt = sim.particles
    if not hasattr(sim, "gather"):
        return pt
    kind = np.full(pt.size, -1, dtype=np.int8)
    kind[sim._owned_idx] = pt.kind[sim._owned_idx]
    return Particles(x=pt.x, v=pt.v, p=pt.p, n=pt.n, kind=kind, body=pt.body, gid=pt.gid)


def _merged(sim, stats):
    """``stats`` of every rank merged on every rank (serial: as it is)."""
    if not hasattr(sim, "gather"):
        return stats
    from mps_core.products import ColumnStats

    return ColumnStats.merge(sim.comm.allgather(stats))


class Recorder:
    """The products, gauges and stage-3 handoff of a run, sampled after the steps: the
    products every ``products.every`` steps, the gauges and the handoff at their intervals."""

    def __init__(self, runup: Runup) -> None:
        self.runup = runup
        self.every = int(runup.config["products"]["every"])

    def sample(self, sim, force: bool = False) -> None:
        r = self.runup
        t = sim.time
        product_due = force or sim.step_count % self.every == 0
        gauge_due = r.gauges is not None and r.gauges.schedule.due(t)
        handoff_due = r.sampler is not None and r.sampler.schedule.due(t)
        if not (product_due or gauge_due or handoff_due):
            return
        pt = _owned_particles(sim)
        if product_due:
            r.products.accumulate(_merged(sim, r.products.column_stats(pt)), t)
        if gauge_due:
            r.gauges.record_stats(_merged(sim, r.gauges.sampler.stats(pt)), t)
        if handoff_due:
            r.sampler.record_stats(_merged(sim, r.sampler.sampler.stats(pt)), t)

    def state_dict(self) -> dict:
        r = self.runup
        out = {"products": r.products.state_dict()}
        if r.gauges is not None:
            out["gauges"] = r.gauges.state_dict()
        if r.sampler is not None:
            out["handoff"] = r.sampler.state_dict()
        return out

    def load_state_dict(self, state: dict) -> None:
        r = self.runup
        r.products.load_state_dict(state["products"])
        if r.gauges is not None:
            r.gauges.load_state_dict(state["gauges"])
        if r.sampler is not None:
            r.sampler.load_state_dict(state["handoff"])


def fluid_count(sim) -> int:
    """Fluid particles over every rank."""
    return int(sim.counts["fluid"])


def mass_balance(runup: Runup, sim, fluid_start: int, summary: dict | None = None) -> dict:
    """The volume through the edges against the change of fluid volume in the domain:
    ΔV = (N_fluid - N_fluid,start) l0^d against Σ the strips' imposed flux ∫∫ (η - b)⁺ u_n
    (m³; per metre of width in 2D), relative to Σ |flux| (the volume that crossed), and
    the particles' own count through each edge."""
    summary = (sim.summary() if summary is None else summary)["open_boundaries"]
    vol = runup.params.l0 ** runup.params.dim
    change = (fluid_count(sim) - fluid_start) * vol
    flux = float(sum(s["flux_volume"] for s in summary))
    scale = float(sum(abs(s["flux_volume"]) for s in summary))
    through = float(sum(s["particle_volume"] for s in summary))
    return dict(fluid_volume_start=fluid_start * vol, fluid_volume_end=fluid_count(sim) * vol,
                volume_change=change, handoff_flux_volume=flux,
                particle_volume_through_edges=through,
                # against the volume that crossed the edges (in and out)
                relative_difference=(change - flux) / scale if scale else None,
                units="m^3" if runup.params.dim == 3 else "m^2 per metre of width",
                edges=summary)


def run_runup(runup: Runup, sim, out_dir: str | Path, *, restart: dict | None = None,
              progress: bool | None = None) -> dict:
    """Step ``sim`` to the end of the window, writing under ``out_dir`` snapshots,
    checkpoints, ``products.nc``, ``gauges.nc``, the stage-3 handoff and, last,
    ``run.json``; returns the run.json dict. Collective in a distributed run (rank 0
    writes)."""
    import numba

    from mps_core.checkpoint import write_checkpoint
    from mps_core.cli import CHECKPOINT_DIR, _checkpoints
    from mps_core.io import SnapshotWriter
    from mps_core.runinfo import run_summary, write_run_json
    from tsunami_io.progress import progress_bar

    out = Path(out_dir)
    parallel = hasattr(sim, "gather")
    root = not parallel or sim.is_root
    recorder = Recorder(runup)
    snaps = None
    ckpt_dir = out / CHECKPOINT_DIR
    fluid_start = restart["fluid_start"] if restart else fluid_count(sim)
    if restart is not None:
        recorder.load_state_dict(restart["recorder"])
    if root:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").unlink(missing_ok=True)
        snaps = SnapshotWriter(out, append=restart is not None
                               and (out / "particles.xdmf").exists())
    everyone = sim.gather() if parallel else sim.particles
    if root:
        snaps.write(everyone, sim.time, sim.step_count)
    if restart is None:
        recorder.sample(sim, force=True)

    def checkpoint() -> None:
        state = sim.state_dict()
        if not root:
            return
        state["runup"] = {"name": runup.name, "config_sha256": runup.config_sha256(),
                          "fluid_start": fluid_start}
        state["recorder"] = recorder.state_dict()
        write_checkpoint(ckpt_dir / f"checkpoint_{sim.step_count:08d}.h5", state)
        keep = runup.config["output"]["keep_checkpoints"]
        if keep:
            for _, f in _checkpoints(ckpt_dir)[:-keep]:
                f.unlink(missing_ok=True)

    show = (runup.config["output"]["progress"] if progress is None else progress) and root
    bar = progress_bar(runup.end_time, f"{runup.name} run-up", initial=sim.time, show=show)

    def on_step(s) -> None:
        recorder.sample(s)
        bar.update(min(s.time, runup.end_time) - bar.n)

    wall0 = time.perf_counter()
    start_step = sim.step_count
    tol = 1e-9 * max(1.0, abs(runup.end_time))
    for t_stop, snapshot, ckpt in runup.schedule():
        if t_stop <= sim.time + tol:
            continue
        sim.run(t_stop, callback=on_step)
        recorder.sample(sim, force=True)
        if snapshot:
            everyone = sim.gather() if parallel else sim.particles
            if root:
                snaps.write(everyone, sim.time, sim.step_count)
        if ckpt:
            checkpoint()
    bar.close()
    wall = time.perf_counter() - wall0
    if snaps is not None:
        snaps.close()
    summ = sim.summary()  # collective in a distributed run: once
    balance = mass_balance(runup, sim, fluid_start, summ)
    files = {"snapshots": "particles.xdmf", "products": "products.nc"}
    if root:
        runup.products.write(out / "products.nc", runup.crs)
        if runup.gauges is not None and runup.gauges.times:
            runup.gauges.write(out / "gauges.nc", runup.crs)
            files["gauges"] = "gauges.nc"
        if runup.sampler is not None and len(runup.sampler.times) >= 2:
            name = runup.config["handoff"]["file"]
            runup.sampler.write(out / name, runup.crs)
            files["handoff"] = name
    files["checkpoints"] = [f"{CHECKPOINT_DIR}/{f.name}" for _, f in _checkpoints(ckpt_dir)]
    extra = {"status": "ok", "runup": {"name": runup.name, "handoff": runup.handoff_path,
                                       "config_sha256": runup.config_sha256(),
                                       **{k: v for k, v in runup.info.items()}},
             "window_s": [runup.start_time, runup.end_time], "restart": restart and {
                 k: restart[k] for k in ("checkpoint", "step", "time")},
             "params": runup.params.to_dict(), "mass_balance": balance,
             "open_boundary_s": summ.get("open_boundary_s"), "files": files,
             "neighbour_rebuilds": summ["rebuilds"], "solver": summ["solver"]}
    counts = sim.count_by_kind() if parallel else None
    summary = run_summary(particles=None if parallel else sim.particles, counts=counts,
                          steps=sim.step_count - start_step, wall_time_s=wall,
                          phase_times=dict(summ["timers"]),
                          simulated_time_s=sim.time - runup.start_time,
                          threads=numba.get_num_threads(),
                          ranks=sim.size if parallel else 1, scenario=runup.name,
                          stage="mps_runup", scheme=runup.params.scheme, extra=extra)
    if root:
        write_run_json(out / "run.json", summary)
    return summary


def load_restart(runup: Runup, sim, path: str | Path) -> dict:
    """Load the checkpoint at ``path`` into ``sim``; returns what :func:`run_runup` needs
    (the recorder's state, the fluid count at the start). CaseConfigError naming the file
    when it does not belong to this run-up."""
    from mps_core.checkpoint import CheckpointError, read_checkpoint

    try:
        state = read_checkpoint(path)
    except (CheckpointError, OSError) as exc:
        raise RestartError(str(path), f"cannot read the checkpoint: {exc}") from None
    meta = state.get("runup")
    if meta is None or meta.get("config_sha256") != runup.config_sha256():
        raise RestartError(str(path), "the checkpoint is not of this stage2 config")
    try:
        sim.load_state_dict(state)
    except (ValueError, KeyError) as exc:
        raise RestartError(str(path), f"cannot restart from it: {exc}") from None
    return {"checkpoint": str(path), "step": int(state["step"]), "time": float(state["time"]),
            "fluid_start": int(meta["fluid_start"]), "recorder": state["recorder"]}
