"""The 3D dam break of the parallel contract tests (the case of
``configs/cases/mps_dambreak_3d.yaml``: a = 0.1 m, l0 = a/8, a channel four particles wide;
6,740 particles), its variants, and the state by gid that the tests compare."""

from __future__ import annotations

import numpy as np

from mps_core.geometry import dam_break
from mps_core.params import Params, sound_speed_for_depth
from mps_core.particles import FIELDS, FLUID, Particles

#: variants: the production defaults (list every step); smoothing with lists kept between
#: rebuilds, and a collision distance (0.95 l0) at which the model acts (hundreds of
#: collisions, most in steps that keep the list: the n* recomputed after them is tested);
#: a sound speed so low that the flow reaches it within a few steps. The collision variant
#: also fuses the viscous term into the gradient pass (``fuse_viscosity``): the u* of the
#: ghosts that pass reads are the ones the collisions left, and the fused Laplacian (an
#: extra) travels through migration and the checkpoints
VARIANTS = {
    "step": {},
    "auto_smoothed": {"smoothing": 0.5, "rebuild": "auto", "skin": 0.2,
                      "collision_distance": 0.95, "fuse_viscosity": True},
    "too_slow_c": {"c": 0.6},
    "simps": {"scheme": "simps"},
    "thrown": {"rebuild": "auto", "skin": 0.2},
    # the thrown column with the relative rebuild test (mps_core.skin): a column that moves
    # as a whole keeps its list longer; the ranks bound the same cells as a serial run
    "thrown_relative": {"rebuild": "auto", "skin": 0.2, "rebuild_check": "relative"},
}
#: the "thrown" variant: the column starts at this speed (m/s) along +x, so that within
#: its steps particles move several times half the list radius (1.4 cm): the 2-layer halo
#: decomposes afresh a few times and sorts the rank's rows at the other rebuilds
THROWN_SPEED = 1.0
#: halo depth of the 2-rank runs by variant (default 2): the "step" run decomposes at
#: every rebuild, so that particles migrate before its rebalance
HALO_LAYERS = {"step": 1}
#: load model of the contract runs (the fluid does the most work per particle)
COST = {"fluid": 8}
#: skewed start of the "step" run: two z slabs split at bucket plane 11 (imbalance 0.07
#: under COST), which the falling column crosses from step ~150 on; above THRESHOLD the
#: run repartitions
SLAB_PLANE = 11
THRESHOLD = 0.08
STEPS = {"step": 300, "auto_smoothed": 200, "thrown": 300, "thrown_relative": 300}
#: SI-MPS steps (dt = 6.3e-4 s, 5x the E-MPS step: to t = 0.063 s)
SIMPS_STEPS = 100
CHECKPOINT_STEP = {"step": 240, "auto_smoothed": 150, "thrown": 150, "thrown_relative": 150}
SNAPSHOT_STEPS = (100, 200, 300)


def case(variant: str, **params) -> tuple[Particles, Params]:
    """Particles (gid order) and parameters of a variant, one numba thread."""
    a = 0.1
    l0 = a / 8
    kw = dict(c=sound_speed_for_depth(2 * a), threads=1)
    kw.update(VARIANTS[variant])
    kw.update(params)
    p = Params(l0=l0, dim=3, **kw)
    parts = dam_break(a, l0, p.re_max, dim=3, tank_length=4.5 * a, breadth=4 * l0)
    if variant.startswith("thrown"):
        parts.v[parts.kind == FLUID, 0] = THROWN_SPEED
    return parts, p


def by_gid(particles: Particles) -> dict[str, np.ndarray]:
    """Every field and extra, rows sorted by gid."""
    order = np.argsort(particles.gid, kind="stable")
    out = {f: getattr(particles, f)[order] for f in FIELDS}
    out.update({f"extra_{k}": v[order] for k, v in particles.extra.items()})
    return out


def z_slabs(shape, plane: int = SLAB_PLANE) -> np.ndarray:
    """Owner array of two slabs of buckets: rank 0 below bucket plane ``plane``, rank 1
    from it up."""
    nx, ny, nz = (int(v) for v in shape)
    bz = np.arange(nx * ny * nz) // (nx * ny)
    return (bz >= plane).astype(np.int32)
