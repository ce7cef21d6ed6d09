"""The particles of a run-up domain over terrain, in the frame of its seaward edge.

The domain is given in the stage-1 frame by a straight seaward edge
(:class:`~mps_core.boundaries.frame.EdgeFrame`, (x, y) = o + s t + X n) and reaches
``length`` metres inland; the bed elevation z_b(x, y) comes from any callable, usually
the stage-1 source itself (``functools.partial(tsunami_io.bathymetry.elevation_at, cfg)``:
the same analytic generator or DEM, or a finer GEBCO-style netCDF DEM). The run sees the
bed

    b(X, s) = z_b(o + s' t + X' n),   X' = clip(X, 0, length),  s' = clip(s, s_lo, s_hi)

(3D; a 2D run is the slice s = s_slice): flat under the seaward strip (X < 0, the floor
of :class:`~mps_core.boundaries.OpenBoundary`, which holds one bed per row), under a far
strip (X > length) and beyond the side walls. Every node of the lattice

    X_i = (i + 1/2) l0,   s_j = s_lo + (j + 1/2) l0,   z_m = z_origin + (m + 1/2) l0

(the strips' lattice) is classified by its depth into the solid, measured along the bed
normal estimated from the bed's gradient on the columns (central differences at l0):

    d = (b(X_i, s_j) - z_m) cos θ,   cos θ = (1 + |∇b|²)^(-1/2)      (exact for a plane)

combined as in :func:`mps_core.geometry.box_tank` (Chebyshev) with the side walls
(3D, d = max(d, s_lo - s, s - s_hi), up to ``z_top``) and, without a far strip, a wall
closing the land end (d = max(d, X - length)):

    WALL   0 < d <= wall_layers l0          DUMMY  down to the deepest wall + re
    FLUID  d <= 0, z < level, 0 <= X <= length (3D: s_lo <= s <= s_hi)

(:func:`mps_core.geometry.classify_solid`). Each fluid particle near the bed then has a
complete lattice neighbourhood of fluid and solid within re (its number density n0), and
every solid node within l0 of a fluid node is a wall (on a plane bed). The solid extends
seaward under the strip and (wall_layers l0 + re) beyond it, laterally by as much, and
up to ``z_top`` at the walls. The initial state is still water at ``level``, at rest.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mps_core import geometry as G
from mps_core.boundaries.frame import EdgeFrame
from mps_core.particles import DUMMY, FLUID, WALL, Particles

#: fewest particles of water depth at the seaward edge (issue 21: "l0 too coarse")
MIN_EDGE_LAYERS = 3


@dataclass
class RunupDomain:
    """The particles of :func:`runup_domain` and what a run needs besides them.

    ``particles``: FLUID, WALL and DUMMY, gids 0..n-1. ``bed_edge``: the bed at X = 0 per
    strip row ((1,) in 2D; in 3D one per row s_j = s_lo + (j + 1/2) l0, the rows of
    ``s_rows``), for ``ConstantForcing(bed=...)`` / ``HandoffForcing(bed=...)``;
    ``bed_far`` likewise at X = length (None without a far strip). ``bed_local(X, s)``:
    the bed as the run sees it (the flat extrusions included; 2D ignores ``s``).
    ``domain_lo``/``domain_hi``: a box holding every particle with a margin (for
    ``Params.domain_lo/hi``). ``counts``: particles by kind."""

    particles: Particles
    bed_edge: np.ndarray
    bed_far: np.ndarray | None
    bed_local: Callable[..., np.ndarray]
    domain_lo: tuple[float, ...]
    domain_hi: tuple[float, ...]
    counts: dict[str, int]
    frame: EdgeFrame
    l0: float
    dim: int
    length: float
    level: float
    z_origin: float
    z_top: float
    s_rows: np.ndarray
    s_range: tuple[float, float] | None = None
    s_slice: float = 0.0

    @property
    def n(self) -> int:
        return self.particles.size


def _multiple(name: str, value: float, l0: float, positive: bool = True) -> int:
    """value / l0 as a whole number (>= 1, or >= 0 unless ``positive``), else ValueError
    naming ``name``."""
    k = value / l0
    n = round(k) if math.isfinite(k) else -1
    if n < (1 if positive else 0) or abs(k - n) > 1e-6:
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"terrain: {name} = {value:g} is not a {kind} whole multiple of "
                         f"l0 = {l0:g}")
    return int(n)


def _axis(lo: float, hi: float, l0: float, origin: float = 0.0) -> np.ndarray:
    """Lattice coordinates origin + (i + 1/2) l0 inside [lo, hi]."""
    i0 = math.ceil((lo - origin) / l0 - 0.5 - 1e-9)
    i1 = math.floor((hi - origin) / l0 - 0.5 + 1e-9)
    return origin + (np.arange(i0, i1 + 1) + 0.5) * l0


def _sample(elevation: Callable[[np.ndarray, np.ndarray], np.ndarray], frame: EdgeFrame,
            X: np.ndarray, s: np.ndarray) -> np.ndarray:
    """z_b at the local points (X, s) (same shape), refusing a non-finite value."""
    x, y = frame.to_world(s, X)
    z = np.asarray(elevation(x, y), dtype=np.float64)
    z = np.broadcast_to(z, X.shape).astype(np.float64)
    bad = ~np.isfinite(z)
    if bad.any():
        k = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(f"terrain: the elevation is not finite at (x, y) = "
                         f"({x.ravel()[k]:.6g}, {y.ravel()[k]:.6g}) (X = {X.ravel()[k]:.6g}, "
                         f"s = {s.ravel()[k]:.6g})")
    return z


def runup_domain(frame: EdgeFrame, elevation: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 *, l0: float, re: float, dim: int, length: float, level: float,
                 strip_depth: float, far_strip_depth: float = 0.0,
                 s_range: tuple[float, float] | None = None, s_slice: float = 0.0,
                 side_walls: bool = True, wall_layers: int = 1, z_origin: float = 0.0,
                 z_top: float | None = None) -> RunupDomain:
    """Fluid, wall and dummy particles of the run-up domain 0 <= X <= ``length`` inland of
    ``frame``'s edge over the bed ``elevation(x, y)`` (stage-1 frame, m, positive up), with
    still water up to ``level`` (the module docstring).

    ``re``: the largest radius of the run (``Params.re_max``). ``strip_depth``: the seaward
    strip's depth D (``OpenBoundary.depth``); ``far_strip_depth``: a landward strip's (0:
    a wall closes the land end instead). 3D: ``s_range`` (a whole number of l0) along the
    edge, with ``side_walls`` at its ends; 2D: the slice at ``s_slice``. ``z_origin``: the
    lattice's vertical origin (pass the same to the strips); ``z_top``: the top of the
    lattice and of the walls (default: the highest bed or level + wall_layers l0 + re;
    terrain above it is left out).

    Refused (ValueError, one line): water at the edge shallower than 3 l0, a non-finite
    elevation, bad sizes; a DEM that does not cover the domain raises the source's own
    error (``tsunami_io.bathymetry.BathymetryError`` names the file)."""
    if dim not in (2, 3):
        raise ValueError(f"terrain: dim must be 2 or 3, got {dim}")
    for name, value in (("l0", l0), ("re", re)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"terrain: {name} must be positive, got {value}")
    if not math.isfinite(level):
        raise ValueError(f"terrain: level must be finite, got {level}")
    if wall_layers < 1:
        raise ValueError("terrain: at least one wall layer")
    _multiple("length", length, l0)
    _multiple("strip_depth", strip_depth, l0)
    n_far = _multiple("far_strip_depth", far_strip_depth, l0, positive=False)
    if dim == 3:
        if s_range is None:
            raise ValueError("terrain: a 3D domain needs s_range (its extent along the edge)")
        s_lo, s_hi = float(s_range[0]), float(s_range[1])
        _multiple("s_range width", s_hi - s_lo, l0)
        s_rows = _axis(s_lo, s_hi, l0, s_lo)
    else:
        if s_range is not None:
            raise ValueError("terrain: a 2D domain is the slice at s_slice; s_range is for 3D")
        s_lo = s_hi = float(s_slice)
        s_rows = np.array([float(s_slice)])
    thick = G.thickness(l0, re, wall_layers)  # wall band + dummies covering re
    tol = 1e-9 * l0
    end_wall = n_far == 0

    def bed_local(X, s=None) -> np.ndarray:
        """b(X, s): the bed as the run sees it (flat beyond 0 <= X <= length and, 3D,
        beyond s_range; 2D: the slice, ``s`` ignored)."""
        X = np.clip(np.asarray(X, dtype=np.float64), 0.0, length)
        if dim == 2:
            s = np.full(X.shape, float(s_slice))
        elif s is None:
            raise ValueError("terrain: the bed of a 3D domain needs s")
        else:
            s = np.clip(np.asarray(s, dtype=np.float64), s_lo, s_hi)
        X, s = np.broadcast_arrays(X, s)
        return _sample(elevation, frame, X, s)

    # the columns: the bed on the lattice lines, sampled once at their clipped points
    Xc = _axis(-strip_depth - thick, length + far_strip_depth + thick, l0)
    sc = _axis(s_lo - thick, s_hi + thick, l0, s_lo) if dim == 3 else s_rows.copy()
    Xu, ix = np.unique(np.clip(Xc, 0.0, length), return_inverse=True)
    su, js = np.unique(np.clip(sc, s_lo, s_hi), return_inverse=True)
    XX, SS = np.meshgrid(Xu, su, indexing="ij")
    bed_u = _sample(elevation, frame, XX, SS)
    bed = bed_u[np.ix_(ix, js)]  # (n_X, n_s) columns
    edge = int(np.searchsorted(Xu, 0.0))
    row_u = np.searchsorted(su, np.clip(s_rows, s_lo, s_hi))
    bed_edge = bed_u[edge, row_u].copy()
    bed_far = bed_u[-1, row_u].copy() if n_far else None

    depth_edge = level - bed_edge
    k = int(np.argmin(depth_edge))
    if depth_edge[k] < MIN_EDGE_LAYERS * l0 - tol:
        raise ValueError(f"terrain: l0 = {l0:g} m is too coarse for the water depth at the "
                         f"edge: {depth_edge[k]:.4g} m at s = {s_rows[k]:.6g} is "
                         f"{depth_edge[k] / l0:.3g} l0 (fewer than {MIN_EDGE_LAYERS} "
                         "particles deep)")
    if z_top is None:
        z_top = max(float(bed.max()), level) + thick
    z_top = float(z_top)
    if not (math.isfinite(z_top) and z_top > level):
        raise ValueError(f"terrain: z_top = {z_top:g} must lie above the level {level:g}")

    # the bed normal: cos θ from the gradient on the columns (central differences)
    grad2 = np.gradient(bed, l0, axis=0) ** 2
    if dim == 3:
        grad2 = grad2 + np.gradient(bed, l0, axis=1) ** 2
    cos = 1.0 / np.sqrt(1.0 + grad2)

    # walls of whole columns: beside s_range (3D, side walls) and beyond the land end
    Xg, Sg = np.meshgrid(Xc, sc, indexing="ij")
    wall_col = np.zeros(bed.shape, dtype=bool)
    if dim == 3 and side_walls:
        wall_col |= (Sg < s_lo) | (Sg > s_hi)
    if end_wall:
        wall_col |= Xg > length
    z_lo = bed - (thick + tol) / cos
    z_hi = np.where(wall_col, z_top, np.minimum(z_top, np.maximum(bed, level)))
    m_lo = np.ceil((z_lo - z_origin) / l0 - 0.5 - 1e-9).astype(np.int64)
    m_hi = np.floor((z_hi - z_origin) / l0 - 0.5 + 1e-9).astype(np.int64)
    count = np.maximum(m_hi - m_lo + 1, 0).ravel()
    col = np.repeat(np.arange(count.size), count)
    m = m_lo.ravel()[col] + (np.arange(col.size) - np.repeat(np.cumsum(count) - count, count))
    X = Xg.ravel()[col]
    s = Sg.ravel()[col]
    z = z_origin + (m + 0.5) * l0
    d_bed = (bed.ravel()[col] - z) * cos.ravel()[col]
    d = d_bed.copy()
    if dim == 3 and side_walls:
        d = np.maximum(d, np.maximum(s_lo - s, s - s_hi))
    if end_wall:
        d = np.maximum(d, X - length)

    pos = np.column_stack([X, z] if dim == 2 else [X, s, z])
    fluid = (d <= tol) & (z < level) & (X >= 0.0) & (X <= length)
    if dim == 3:
        fluid &= (s >= s_lo) & (s <= s_hi)
    solid = d > tol
    fluid_p = Particles.from_positions(pos[fluid], FLUID)
    solid_p = G.classify_solid(pos[solid], d[solid], l0, re, wall_layers)
    particles = Particles.concatenate([fluid_p, solid_p])
    counts = {"fluid": int(np.count_nonzero(particles.kind == FLUID)),
              "wall": int(np.count_nonzero(particles.kind == WALL)),
              "dummy": int(np.count_nonzero(particles.kind == DUMMY))}

    lo = particles.x.min(axis=0) - 2.0 * thick
    hi = particles.x.max(axis=0) + 2.0 * thick
    hi[-1] = max(hi[-1], z_top + 2.0 * thick + 0.5 * (z_top - lo[-1]))
    return RunupDomain(particles=particles, bed_edge=bed_edge, bed_far=bed_far,
                       bed_local=bed_local, domain_lo=tuple(float(v) for v in lo),
                       domain_hi=tuple(float(v) for v in hi), counts=counts, frame=frame,
                       l0=float(l0), dim=dim, length=float(length), level=float(level),
                       z_origin=float(z_origin), z_top=z_top, s_rows=s_rows,
                       s_range=None if dim == 2 else (s_lo, s_hi), s_slice=float(s_slice))
