"""The local frame of a run-up domain whose seaward edge is a straight polyline of the
stage-1 frame.

    (x, y) = o + s t + X n

o is the first vertex of the edge, t the unit tangent along it, n the unit normal into the
domain (inland) and s, X the distances along the edge and inland. An MPS run in this frame
has X on its first axis, s on its second (3D only) and the elevation z on its last; a 2D
vertical slice is the (X, z) plane at one s. Velocities rotate alike: u_n = (u, v) . n,
u_s = (u, v) . t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EdgeFrame:
    """Origin ``o``, unit tangent ``t`` and unit inland normal ``n`` of a straight edge."""

    origin: tuple[float, float]
    tangent: tuple[float, float]
    normal: tuple[float, float]
    length: float

    @classmethod
    def from_polyline(cls, polyline, inland: str = "left", tol: float | None = None
                      ) -> EdgeFrame:
        """The frame of ``polyline`` ((k, 2), k >= 2), inland on its ``left`` or ``right``
        (looking from the first vertex to the last). Its vertices must lie on one straight
        line (within ``tol`` m, default 1e-6 of its length)."""
        pts = np.asarray(polyline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"an edge polyline needs at least 2 points (x, y), got shape "
                             f"{pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("edge polyline has a non-finite coordinate")
        chord = pts[-1] - pts[0]
        length = float(np.hypot(*chord))
        if length <= 0.0:
            raise ValueError("edge polyline has zero length")
        t = chord / length
        left = np.array([-t[1], t[0]])
        if inland not in ("left", "right"):
            raise ValueError(f"inland must be 'left' or 'right', got {inland!r}")
        n = left if inland == "left" else -left
        off = (pts - pts[0]) @ left
        tol = 1e-6 * length if tol is None else tol
        if np.max(np.abs(off)) > tol:
            k = int(np.argmax(np.abs(off)))
            raise ValueError(f"edge polyline is not straight: vertex {k} lies "
                             f"{abs(off[k]):.3g} m off the chord (curved edges are not "
                             "supported)")
        return cls(tuple(pts[0]), tuple(t), tuple(n), length)

    def to_world(self, s, X) -> tuple[np.ndarray, np.ndarray]:
        """Stage-1 (x, y) of the points at distance ``s`` along and ``X`` inland."""
        s = np.asarray(s, float)
        X = np.asarray(X, float)
        o, t, n = self.origin, self.tangent, self.normal
        return o[0] + s * t[0] + X * n[0], o[1] + s * t[1] + X * n[1]

    def to_local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(s, X) of stage-1 points (x, y)."""
        dx = np.asarray(x, float) - self.origin[0]
        dy = np.asarray(y, float) - self.origin[1]
        return (dx * self.tangent[0] + dy * self.tangent[1],
                dx * self.normal[0] + dy * self.normal[1])

    def rotate(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """(u_s, u_n): stage-1 velocity (u, v) along the edge and inland."""
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        return (u * self.tangent[0] + v * self.tangent[1],
                u * self.normal[0] + v * self.normal[1])

    def unrotate(self, us, un) -> tuple[np.ndarray, np.ndarray]:
        """Stage-1 (u, v) of a velocity with components ``us`` along and ``un`` inland."""
        us = np.asarray(us, float)
        un = np.asarray(un, float)
        return (us * self.tangent[0] + un * self.normal[0],
                us * self.tangent[1] + un * self.normal[1])
