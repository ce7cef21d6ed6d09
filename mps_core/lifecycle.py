"""Particle creation and deletion during a run (open boundaries).

The particle arrays change length only here, and only between steps, just before a list
rebuild (the driver's :meth:`~mps_core.simulation.Simulation.apply_open_boundaries`): every
array of :data:`~mps_core.particles.FIELDS` and every per-particle array of
``Particles.extra`` grows or shrinks together, so reordering, checkpoints and migration see
one consistent set.

Global ids of created particles come from the lattice cell they are created in and the step
they are created at, never from a running counter, so that a run on any number of ranks
gives every new particle the same gid (each rank creates the particles of the places it
owns, without asking the others):

    gid = base + 8 ((step n_cells) + cell) + k,    k = 0..7

``cell`` is the index of the creation cell among the boundary's ``n_cells`` cells and ``k``
orders several creations in one cell at one step (by the gid of the particle that caused
them). ``base`` is above every gid of the initial state.
"""

from __future__ import annotations

import numpy as np

from mps_core.particles import FIELDS, Particles, mark_owned

#: creations per cell and step that :func:`lattice_gids` can number apart
PER_CELL = 8


def _per_particle(arr, n: int) -> bool:
    return isinstance(arr, np.ndarray) and arr.ndim >= 1 and arr.shape[0] == n


def append_particles(particles: Particles, x: np.ndarray, v: np.ndarray, kind: int,
                     gid: np.ndarray, p: np.ndarray | None = None) -> None:
    """Append ``len(x)`` particles of ``kind`` at ``x`` with velocity ``v``, pressure ``p``
    (0 where None) and global ids ``gid``. Per-particle extras grow by rows of zeros (the
    build positions ``x_build`` by the new positions)."""
    m = int(x.shape[0])
    if m == 0:
        return
    n = particles.size
    new = {"x": np.asarray(x, np.float64), "v": np.asarray(v, np.float64),
           "p": np.zeros(m) if p is None else np.asarray(p, np.float64), "n": np.zeros(m),
           "kind": np.full(m, kind, dtype=np.int8), "body": np.full(m, -1, dtype=np.int32),
           "gid": np.asarray(gid, np.int64)}
    for f in FIELDS:
        old = getattr(particles, f)
        setattr(particles, f, mark_owned(np.concatenate([old, new[f].astype(old.dtype)])))
    for key, arr in list(particles.extra.items()):
        if not _per_particle(arr, n):
            continue
        rows = new["x"] if key == "x_build" else np.zeros((m,) + arr.shape[1:], arr.dtype)
        particles.extra[key] = mark_owned(np.concatenate([arr, rows.astype(arr.dtype)]))


def remove_particles(particles: Particles, remove: np.ndarray) -> int:
    """Delete the particles where the bool mask ``remove`` is set (every array and the
    per-particle extras, in their order); returns how many."""
    count = int(np.count_nonzero(remove))
    if count == 0:
        return 0
    n = particles.size
    keep = ~remove
    for f in FIELDS:
        setattr(particles, f, mark_owned(np.ascontiguousarray(getattr(particles, f)[keep])))
    for key, arr in list(particles.extra.items()):
        if _per_particle(arr, n):
            particles.extra[key] = mark_owned(np.ascontiguousarray(arr[keep]))
    return count


def lattice_gids(base: int, step: int, n_cells: int, cells: np.ndarray,
                 parents: np.ndarray) -> np.ndarray:
    """Global ids of particles created at ``step`` in ``cells`` (indices < ``n_cells``),
    caused by the particles of gid ``parents``: unique and independent of the rank count
    (the module docstring). Raises ValueError if a cell gets more than
    :data:`PER_CELL` creations in one step."""
    cells = np.asarray(cells, np.int64)
    parents = np.asarray(parents, np.int64)
    if cells.size == 0:
        return np.zeros(0, np.int64)
    if cells.min() < 0 or cells.max() >= n_cells:
        raise ValueError(f"creation cell outside 0..{n_cells - 1}")
    order = np.lexsort((parents, cells))
    sorted_cells = cells[order]
    first = np.r_[True, sorted_cells[1:] != sorted_cells[:-1]]
    group_start = np.maximum.accumulate(np.where(first, np.arange(cells.size), 0))
    rank_in_cell = np.arange(cells.size) - group_start
    if rank_in_cell.size and rank_in_cell.max() >= PER_CELL:
        raise ValueError(f"more than {PER_CELL} particles created in one cell at step {step}")
    k = np.empty(cells.size, np.int64)
    k[order] = rank_in_cell
    return base + PER_CELL * (np.int64(step) * n_cells + cells) + k
