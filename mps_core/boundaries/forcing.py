"""The state imposed along an open edge: water level η, velocity into the domain u_n and
along the edge u_s, the rate dη/dt, and the bed elevation, at the edge's rows of particles.

:class:`HandoffForcing` reads them from a handoff file (``docs/handoff.md``; linear in time
and along the polyline, never extrapolated: a run the file does not cover is refused before
it starts), :class:`ConstantForcing` holds them fixed (still water, a steady current, a
level outflow). dη/dt is the slope of the file's piecewise-linear time series.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mps_core.boundaries.frame import EdgeFrame


@dataclass
class EdgeState:
    """Per row: ``eta`` (m), ``un`` (m/s, into the domain), ``us`` (m/s, along the edge),
    ``deta_dt`` (m/s), ``bed`` (m, elevation)."""

    eta: np.ndarray
    un: np.ndarray
    us: np.ndarray
    deta_dt: np.ndarray
    bed: np.ndarray


class EdgeForcing(Protocol):
    def bind(self, s_rows: np.ndarray) -> None:
        """Fix the rows (distances along the edge, m) that :meth:`sample` answers for."""

    def sample(self, t: float) -> EdgeState:
        """The imposed state at the rows at time ``t``."""

    def time_range(self) -> tuple[float, float]:
        """The times the forcing covers."""


@dataclass
class ConstantForcing:
    """A fixed level ``eta``, velocity ``un`` into the domain (negative: out of it) and
    ``us`` along the edge, over a bed at ``bed`` (one value, or one per row)."""

    eta: float
    un: float = 0.0
    us: float = 0.0
    bed: float | np.ndarray = 0.0

    def __post_init__(self) -> None:
        self._state = EdgeState(*(np.zeros(0) for _ in range(5)))

    def bind(self, s_rows: np.ndarray) -> None:
        n = int(np.asarray(s_rows).size)
        bed = np.broadcast_to(np.asarray(self.bed, float), (n,)).copy()
        self._state = EdgeState(np.full(n, float(self.eta)), np.full(n, float(self.un)),
                                np.full(n, float(self.us)), np.zeros(n), bed)

    def sample(self, t: float) -> EdgeState:
        """The one state (shared: callers read it, never write it)."""
        return self._state

    def time_range(self) -> tuple[float, float]:
        return (-np.inf, np.inf)


class HandoffForcing:
    """The state along ``frame``'s edge from a :class:`tsunami_io.handoff.Handoff`:
    (u, v) rotated into (u_s, u_n), the rows located on the handoff polyline (each within
    ``tol`` m of it, else :class:`~tsunami_io.handoff.HandoffError`). ``bed`` is the file's
    unless ``bed`` is given (the run's terrain at the edge: one value, or one per row)."""

    def __init__(self, handoff, frame: EdgeFrame, *, tol: float = 1.0,
                 bed: float | np.ndarray | None = None,
                 consumer: str = "mps_core runup") -> None:
        self.handoff = handoff
        self.frame = frame
        self.tol = float(tol)
        self.bed_override = bed
        self.consumer = consumer
        self._s = np.zeros(0)
        #: the last two samples by time: a step asks for t and t + dt several times
        self._cache: dict[float, EdgeState] = {}

    def bind(self, s_rows: np.ndarray) -> None:
        s_rows = np.atleast_1d(np.asarray(s_rows, float))
        self._cache = {}
        x, y = self.frame.to_world(s_rows, np.zeros_like(s_rows))
        self._s = self.handoff.require_edge(np.column_stack([x, y]), self.tol,
                                            consumer=self.consumer)

    def time_range(self) -> tuple[float, float]:
        return self.handoff.t_range

    def sample(self, t: float) -> EdgeState:
        """The state at the rows at ``t`` (shared: callers read it, never write it)."""
        hit = self._cache.get(t)
        if hit is not None:
            return hit
        state = self._sample(t)
        if len(self._cache) >= 2:
            self._cache.pop(next(iter(self._cache)))
        self._cache[t] = state
        return state

    def _sample(self, t: float) -> EdgeState:
        h = self.handoff
        f = h.sample(t, self._s)
        us, un = self.frame.rotate(f["u"], f["v"])
        i, _ = h._time_index(t)
        rate = (h.eta[i + 1] - h.eta[i]) / (h.time[i + 1] - h.time[i])
        deta = np.interp(self._s, h.s, rate)
        bed = f["bed"] if self.bed_override is None else np.broadcast_to(
            np.asarray(self.bed_override, float), self._s.shape).copy()
        return EdgeState(np.asarray(f["eta"], float), np.asarray(un, float),
                         np.asarray(us, float), deta, np.asarray(bed, float))
