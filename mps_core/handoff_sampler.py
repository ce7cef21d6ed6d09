"""The stage-3 handoff sampled from the particles of a stage-2 run (``handoff_stage3.nc``,
format: ``docs/handoff.md``, written by :func:`tsunami_io.handoff.write_handoff`).

The points are those of stage 1's handoff along the same kind of polyline
(:func:`tsunami_io.handoff.polyline_points`: every vertex, plus equal divisions of each
segment no longer than ``spacing``), in the stage-1 frame. At each :meth:`HandoffSampler.
record` that has reached the next output time (``start + k interval``; ``start`` defaults to
the first call's time) every point reads the fluid particles within ``radius`` (default
1.5 l0) of it horizontally (:class:`mps_core.gauges.DiscSampler`):

    eta    = max(max_p z_p + l0/2, b)               (top of the fluid column, not below the bed)
    (u, v) = unrotate(mean_p u_s, mean_p u_n)       (column mean, stage-1 frame)
    depth  = eta - b,   b = bed(x, y) at the point  (evaluated once)

A dry point (no fluid particle within the radius) holds eta = b, u = v = 0, depth = 0, as
stage 1 writes its dry points (its surface sits on the bed there) and as the handoff
validator requires (finite values, depth >= 0). The recorded time is the call's ``t``, not
the nominal multiple, as stage 1's snapshots.

**2D runs.** A vertical slice is the line s = s_slice of the edge frame. The polyline must
cross it exactly once (else ValueError), and the one sample is the crossing point. A
handoff file needs at least two points, so the file holds the two ends of a segment of
length l0 along the polyline, centred on the crossing, both with the crossing's values
(``polyline`` attribute: that segment; ``requested_polyline``: the polyline asked for;
``crossing_x``, ``crossing_y``, ``crossing_s_m``: the crossing and its distance along it).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mps_core.boundaries.frame import EdgeFrame
from mps_core.gauges import DiscSampler, OutputSchedule, ScheduledColumns
from mps_core.products import PRODUCER, BedFunction, ColumnStats, Footprint, evaluate_bed
from tsunami_io.handoff import polyline_points, write_handoff

__all__ = ["HandoffSampler", "slice_crossings"]


def slice_crossings(vertices: np.ndarray, frame: EdgeFrame, s_slice: float
                    ) -> list[tuple[float, float, float, np.ndarray]]:
    """Where the polyline ``vertices`` (k, 2) crosses the line s = ``s_slice`` of ``frame``:
    a list of (x, y, distance along the polyline, unit tangent of the polyline there)."""
    s, _ = frame.to_local(vertices[:, 0], vertices[:, 1])
    d = s - s_slice
    seg = np.diff(vertices, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    along = np.concatenate([[0.0], np.cumsum(lengths)])
    out: list[tuple[float, float, float, np.ndarray]] = []
    eps = 1e-12 * max(1.0, float(along[-1]))
    for j in range(seg.shape[0]):
        if lengths[j] == 0.0:
            continue
        a, b = d[j], d[j + 1]
        if (a > 0.0 and b > 0.0) or (a < 0.0 and b < 0.0):
            continue
        f = 0.0 if a == b else a / (a - b)
        f = min(max(f, 0.0), 1.0)
        dist = float(along[j] + f * lengths[j])
        if out and abs(out[-1][2] - dist) <= eps:
            continue  # the same crossing at a shared vertex
        p = vertices[j] + f * seg[j]
        out.append((float(p[0]), float(p[1]), dist, seg[j] / lengths[j]))
    return out


class HandoffSampler(ScheduledColumns):
    """The stage-3 handoff along ``polyline`` (stage-1 frame) of a run in ``frame`` (module
    docstring for the definitions). ``length`` and ``s_range`` (optional) describe the
    domain; when given, a point outside it is refused by index."""

    def __init__(self, polyline: Any, frame: EdgeFrame, *, spacing: float, interval: float,
                 l0: float, dim: int, bed: BedFunction, s_slice: float = 0.0,
                 radius: float | None = None, start: float | None = None,
                 length: float | None = None,
                 s_range: tuple[float, float] | None = None) -> None:
        if not (math.isfinite(l0) and l0 > 0.0):
            raise ValueError(f"l0 must be positive, got {l0!r}")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        verts = np.asarray(polyline, dtype=np.float64)
        if verts.ndim != 2 or verts.shape[1] != 2 or verts.shape[0] < 2:
            raise ValueError(f"the stage-3 handoff polyline needs at least 2 points (x, y), "
                             f"got shape {verts.shape}")
        self.l0 = float(l0)
        self.dim = int(dim)
        self.frame = frame
        self.radius = 1.5 * self.l0 if radius is None else float(radius)
        self.requested_polyline = verts
        self.s_slice = float(s_slice)
        self.crossing: tuple[float, float, float] | None = None
        if self.dim == 3:
            x, y, s = polyline_points(verts, spacing)
            self.polyline = verts
            sample_xy = np.column_stack([x, y])
        else:
            found = slice_crossings(verts, frame, self.s_slice)
            if len(found) != 1:
                where = ", ".join(f"({c[0]:g}, {c[1]:g})" for c in found) or "nowhere"
                raise ValueError(f"a 2D run's stage-3 handoff polyline must cross the slice "
                                 f"s = {self.s_slice:g} once; it crosses it {len(found)} "
                                 f"time(s): {where}")
            cx, cy, cs, tan = found[0]
            self.crossing = (cx, cy, cs)
            ends = np.array([[cx, cy]]) + np.outer([-0.5 * self.l0, 0.5 * self.l0], tan)
            x, y, s = ends[:, 0], ends[:, 1], np.array([0.0, self.l0])
            self.polyline = ends
            sample_xy = np.array([[cx, cy]])
        if length is not None:
            fp = Footprint(frame, float(length), self.dim, s_range, self.s_slice)
            for k, (px, py) in enumerate(sample_xy):
                fp.check_point(str(k), px, py, self.radius, "stage-3 handoff point")
        self.x, self.y, self.s = x, y, s
        self._sample_bed = evaluate_bed(bed, sample_xy[:, 0], sample_xy[:, 1],
                                        "stage-3 handoff point")
        self.bed = np.resize(self._sample_bed, x.size)  # 2D: the crossing's bed at both ends
        self.sampler = DiscSampler(frame, sample_xy, self.radius, self.dim, self.s_slice)
        self.schedule = OutputSchedule(interval, start)
        self.times: list[float] = []
        self._rows: list[np.ndarray] = []  # (3, points): eta, u, v

    def record_stats(self, stats: ColumnStats, t: float) -> None:
        """Record the (merged, for MPI) per-point sums of :meth:`DiscSampler.stats` at ``t``."""
        eta, u, v = stats.surface(self.l0, self.frame)
        bed = self._sample_bed
        dry = ~np.isfinite(eta)
        eta = np.where(dry, bed, np.maximum(eta, bed))
        u = np.where(dry, 0.0, u)
        v = np.where(dry, 0.0, v)
        row = np.stack([eta, u, v])
        if self.dim == 2:
            row = np.repeat(row, 2, axis=1)
        self.times.append(float(t))
        self._rows.append(row)
        self.schedule.advance(t)

    def values(self) -> dict[str, np.ndarray]:
        """``eta``, ``u``, ``v``, ``depth`` as (time, point) arrays."""
        rows = np.stack(self._rows) if self._rows else np.zeros((0, 3, self.x.size))
        out = {k: rows[:, i, :] for i, k in enumerate(("eta", "u", "v"))}
        out["depth"] = np.maximum(out["eta"] - self.bed[None, :], 0.0)
        return out

    def state_dict(self) -> dict[str, Any]:
        """The series so far and the schedule, for a checkpoint."""
        vals = self.values()
        return {"times": np.asarray(self.times), "eta": vals["eta"], "u": vals["u"],
                "v": vals["v"], "schedule": self.schedule.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.times = [float(t) for t in np.asarray(state["times"])]
        self._rows = [np.stack([np.asarray(state[k])[i] for k in ("eta", "u", "v")])
                      for i in range(len(self.times))]
        self.schedule.load_state_dict(state["schedule"])

    def write(self, path: str | os.PathLike[str], crs: str,
              attrs: Mapping[str, Any] | None = None) -> Path:
        """Write the series with :func:`tsunami_io.handoff.write_handoff` (producer
        "mps_core runup", resolution_m = l0), atomically; needs at least two records."""
        if len(self.times) < 2:
            raise ValueError(f"the stage-3 handoff has {len(self.times)} record(s); a handoff "
                             "file needs at least two times (run longer than one interval)")
        vals = self.values()
        extra: dict[str, Any] = {"title": "stage-2 to stage-3 handoff (mps_core runup)",
                                 "sampling_radius_m": self.radius, "dim": self.dim}
        if self.crossing is not None:
            cx, cy, cs = self.crossing
            extra.update({"requested_polyline": json.dumps(self.requested_polyline.tolist()),
                          "crossing_x": cx, "crossing_y": cy, "crossing_s_m": cs,
                          "s_slice_m": self.s_slice,
                          "comment": "2D run: one sample at the slice's crossing of the "
                          "requested polyline, written at both ends of a segment of length "
                          "l0 centred on it"})
        extra.update(attrs or {})
        return write_handoff(path, np.asarray(self.times), self.x, self.y, vals["eta"],
                             vals["u"], vals["v"], self.bed, producer=PRODUCER,
                             resolution_m=self.l0, crs=crs, polyline=self.polyline, s=self.s,
                             depth=vals["depth"], attrs=extra)
