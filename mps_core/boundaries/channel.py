"""A straight open channel over a flat bed: the test and benchmark case of the open
boundaries.

Fluid of depth ``h`` fills 0 <= X <= ``length`` (3D: 0 <= s <= ``breadth``, between side
walls) over a floor whose face is at z = 0 and which runs under the buffer strips. The
seaward edge X = 0 has an inflow strip driven by ``forcing`` (default: the constant level
``h`` and velocity ``U``); the far edge X = ``length`` has a level outflow strip (the level
``h``, the velocity ``U`` out of the domain) or, with ``outflow=False``, a wall. The fluid
starts with the velocity ``U`` everywhere, the steady uniform flow.
"""

from __future__ import annotations

import numpy as np

from mps_core import geometry as G
from mps_core.boundaries.buffer import OpenBoundary
from mps_core.boundaries.forcing import ConstantForcing, EdgeForcing
from mps_core.params import Params
from mps_core.particles import FLUID, Particles


def open_channel(params: Params, h: float, length: float, U: float = 0.0, *,
                 breadth: float | None = None, outflow: bool = True,
                 forcing: EdgeForcing | None = None, s_slice: float = 0.0,
                 t0: float = 0.0) -> tuple[Particles, list[OpenBoundary], Params]:
    """(particles, open boundaries, params with the domain box) of the channel above.

    ``h``, ``length`` and ``breadth`` are whole multiples of ``params.l0``; ``forcing``
    (e.g. a :class:`~mps_core.boundaries.forcing.HandoffForcing`) replaces the constant
    inflow; ``s_slice`` is the 2D slice's place along the edge (for the forcing)."""
    l0, dim = params.l0, params.dim
    for name, value in (("h", h), ("length", length), ("breadth", breadth)):
        if value is not None and abs(value / l0 - round(value / l0)) > 1e-6:
            raise ValueError(f"open channel: {name} = {value:g} is not a multiple of "
                             f"l0 = {l0:g}")
    if dim == 3 and breadth is None:
        raise ValueError("a 3D open channel needs its breadth")
    re = params.re_max
    lr = params.list_radius
    s_range = (0.0, breadth) if dim == 3 else None
    gauge = dict(l0=l0, dim=dim, list_radius=lr, s_range=s_range, s_slice=s_slice)
    inflow = OpenBoundary(forcing if forcing is not None else ConstantForcing(eta=h, un=U),
                          edge=0.0, side=1, name="inflow", **gauge)
    boundaries = [inflow]
    D = inflow.depth
    t = G.thickness(l0, re)
    far = length + D if outflow else length
    if outflow:
        boundaries.append(OpenBoundary(ConstantForcing(eta=h, un=-U), edge=length, side=-1,
                                       name="outflow", **gauge))
        far = length + boundaries[-1].depth
    top = h + 4.0 * l0
    if dim == 2:
        lo, hi = [-D, 0.0], [far, top]
        flo, fhi = [0.0, 0.0], [length, h]
    else:
        lo, hi = [-D, 0.0, 0.0], [far, breadth, top]
        flo, fhi = [0.0, 0.0, 0.0], [length, breadth, h]
    tank = G.box_tank(lo, hi, l0, re)
    # no end walls at the open edges: the floor (and side walls) run on under the strips
    ends = tank.x[:, -1] > 0.0
    ends &= (tank.x[:, 0] < -D) | ((tank.x[:, 0] > far) if outflow else False)
    solid = Particles.from_positions(tank.x[~ends], tank.kind[~ends])
    fluid = G.fluid_block(flo, fhi, l0)
    g = -float(params.gravity[-1])
    strips = [b.initial_particles(t0, g, params.rho) for b in boundaries]
    particles = Particles.concatenate([fluid, solid] + strips)
    particles.v[particles.kind == FLUID, 0] = U
    pad = 0.5 + 2.0 * t
    box_lo = tuple(np.array(lo) - t - pad)
    box_hi = tuple(np.array(hi) + t + pad + np.r_[np.zeros(dim - 1), h])
    return particles, boundaries, params.replace(domain_lo=box_lo, domain_hi=box_hi)
