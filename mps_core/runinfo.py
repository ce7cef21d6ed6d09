"""Pieces of an MPS run's ``run.json``: particle counts, phase times, throughput, memory.

The driver times its phases (:class:`PhaseTimer`), then calls :func:`run_summary` once at the
end and writes the result with :func:`write_run_json` (atomic, strict JSON). The keys are
documented in ``docs/mps_outputs.md``. Throughput is quoted in particle-steps per second
(particles × steps / wall time), the unit of the seed's and the peers' figures (DESIGN §7).
"""

from __future__ import annotations

import contextlib
import os
import resource
import sys
import time
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from mps_core.particles import KIND_NAMES, Particles
from tsunami_io.runjson import to_jsonable, write_run_json

__all__ = ["PhaseTimer", "count_by_kind", "current_rss_bytes", "peak_rss_bytes",
           "return_large_frees_to_os", "run_summary", "to_jsonable", "write_run_json"]


def return_large_frees_to_os(threshold: int = 1 << 20) -> bool:
    """Serve allocations of ``threshold`` bytes and more by mmap, so that freed particle-size
    arrays go back to the system (glibc ``mallopt(M_MMAP_THRESHOLD)``).

    glibc raises its mmap threshold to the size of each large block freed (up to 32 MiB):
    the per-step arrays of a run of ~1 M particles (neighbour lists, temporaries of n
    values) then come from the heap, whose freed space stays resident: +115 bytes per
    particle on the 3D dam break (1.16 M particles, list rebuilt every step: 364 -> 250
    bytes per particle). A process-wide setting: the command lines and benchmarks call it,
    the library does not. Returns False where it is not glibc."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(-3, int(threshold)))  # M_MMAP_THRESHOLD = -3
    except (OSError, AttributeError):
        return False


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far, in bytes (``getrusage``; Linux reports
    KiB, macOS bytes). Children and other MPI ranks are not included."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024


def current_rss_bytes() -> int | None:
    """Resident set size now, in bytes (Linux ``/proc/self/statm``); None where unavailable.
    Taken before the particles are allocated, it is the baseline for memory per particle."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            resident_pages = int(fh.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return resident_pages * os.sysconf("SC_PAGE_SIZE")


class PhaseTimer:
    """Wall time accumulated per named phase (``time.perf_counter``)::

        timer = PhaseTimer()
        with timer("neighbours"):
            search.update(particles)
        timer.times  # {"neighbours": 0.0123}
    """

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    def add(self, phase: str, seconds: float) -> None:
        self.times[phase] = self.times.get(phase, 0.0) + float(seconds)

    @contextlib.contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(phase, time.perf_counter() - t0)


def count_by_kind(kind: np.ndarray) -> dict[str, int]:
    """{"fluid": n, "wall": n, "dummy": n, "rigid": n, "buffer": n, "total": n}."""
    kind = np.asarray(kind)
    known = np.array(sorted(KIND_NAMES), dtype=np.int64)
    if kind.size and not np.isin(kind, known).all():
        bad = np.unique(kind[~np.isin(kind, known)]).tolist()
        raise ValueError(f"unknown particle kinds {bad}; known: {KIND_NAMES}")
    counts = np.bincount(kind.astype(np.int64), minlength=int(known.max()) + 1) if kind.size \
        else np.zeros(int(known.max()) + 1, dtype=np.int64)
    out = {KIND_NAMES[k]: int(counts[k]) for k in sorted(KIND_NAMES)}
    out["total"] = int(kind.size)
    return out


def _rate(num: float, den: float) -> float | None:
    return num / den if den > 0 else None


def run_summary(*, particles: Particles | None = None, counts: Mapping[str, int] | None = None,
                steps: int, wall_time_s: float, phase_times: Mapping[str, float] | None = None,
                simulated_time_s: float | None = None, threads: int = 1, ranks: int = 1,
                particle_steps: float | None = None, baseline_rss_bytes: int | None = None,
                peak_rss: int | None = None, scenario: str | None = None,
                stage: str | None = None, scheme: str | None = None,
                extra: Mapping[str, Any] | None = None) -> dict:
    """The run summary as a dict (see ``docs/mps_outputs.md`` for every key).

    Counts come from ``particles`` (the final state) or ``counts`` (a :func:`count_by_kind`
    dict). ``particle_steps`` defaults to total particles × steps; a run whose particle count
    changes (inflow, outflow) passes the exact sum over its steps. ``wall_time_s`` is the time
    loop; ``phase_times`` (seconds per phase, e.g. ``PhaseTimer.times``) are reported with
    their fraction of it, and the rest of the loop as ``"other"``. Memory per particle is
    (peak RSS − ``baseline_rss_bytes``) / total particles: take the baseline with
    :func:`current_rss_bytes` before allocating the particles, or it includes the
    interpreter and libraries (≈100 MB). ``extra`` (mass balance, files, ...) is merged in
    at the top level.
    """
    if counts is None:
        if particles is None:
            raise TypeError("run_summary needs particles or counts")
        counts = count_by_kind(particles.kind)
    counts = {k: int(v) for k, v in counts.items()}
    n_total = counts.get("total", sum(counts.values()))
    steps = int(steps)
    wall = float(wall_time_s)
    cores = max(1, int(threads)) * max(1, int(ranks))
    if particle_steps is None:
        particle_steps = float(n_total) * steps
    out: dict[str, Any] = {}
    if scenario is not None:
        out["scenario"] = scenario
    if stage is not None:
        out["stage"] = stage
    if scheme is not None:
        out["scheme"] = scheme
    if particles is not None:
        out["dim"] = particles.dim
    out.update({
        "particles": counts,
        "steps": steps,
        "simulated_time_s": None if simulated_time_s is None else float(simulated_time_s),
        "wall_time_s": round(wall, 6),
        "threads": int(threads),
        "ranks": int(ranks),
        "particle_steps": float(particle_steps),
        "particle_steps_per_s": _rate(particle_steps, wall),
        "particle_steps_per_s_per_core": _rate(particle_steps, wall * cores),
        "wall_time_per_step_s": _rate(wall, steps),
    })
    if phase_times:
        phases = {}
        for name, seconds in phase_times.items():
            seconds = float(seconds)
            phases[name] = {"wall_s": round(seconds, 6), "fraction": _rate(seconds, wall),
                            "per_step_ms": _rate(1e3 * seconds, steps)}
        rest = wall - sum(float(s) for s in phase_times.values())
        if "other" not in phases:
            phases["other"] = {"wall_s": round(rest, 6), "fraction": _rate(rest, wall),
                               "per_step_ms": _rate(1e3 * rest, steps)}
        out["phases"] = phases
    peak = peak_rss_bytes() if peak_rss is None else int(peak_rss)
    memory = {"peak_rss_bytes": peak, "peak_rss_mb": peak / 2**20,
              "baseline_rss_bytes": baseline_rss_bytes,
              "bytes_per_particle": _rate(peak - (baseline_rss_bytes or 0), n_total)}
    if particles is not None:
        nbytes = particles.nbytes()
        memory["particle_arrays_bytes"] = nbytes
        memory["particle_arrays_bytes_per_particle"] = _rate(nbytes, particles.size)
    out["peak_rss_mb"] = memory["peak_rss_mb"]
    out["memory"] = memory
    if extra:
        clash = set(extra) & set(out)
        if clash:
            raise ValueError(f"extra keys {sorted(clash)} collide with run_summary keys")
        out.update(extra)
    return out


