"""Packing of particle rows into one contiguous byte buffer per message.

A :data:`Layout` lists the columns of a message (a :data:`~mps_core.particles.FIELDS`
array or an ``extra`` array, with dtype and trailing shape); each particle is one row of
``sum(column bytes)`` bytes, so one ``Alltoallv`` moves every field of a particle at once
and counts are in rows (one MPI contiguous type per row). Ranks agree on the layout by
:func:`agree_layout` (a rank without particles takes the others' columns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL
from mps_core.parallel.comm import SerialComm
from mps_core.particles import FIELDS, Particles


@dataclass(frozen=True)
class Column:
    """One array of a message: name, dtype (``np.dtype.str``) and per-row shape."""

    name: str
    dtype: str
    trail: tuple[int, ...]

    @property
    def nbytes(self) -> int:
        return np.dtype(self.dtype).itemsize * math.prod(self.trail)  # (np.prod: 7 us)


Layout = tuple[Column, ...]


def get_array(particles: Particles, name: str) -> np.ndarray:
    """A particle array by name: a field of :data:`FIELDS` or a key of ``extra``."""
    return getattr(particles, name) if name in FIELDS else particles.extra[name]


def set_array(particles: Particles, name: str, values: np.ndarray) -> None:
    """Replace a particle array by name (field or ``extra`` key)."""
    if name in FIELDS:
        setattr(particles, name, values)
    else:
        particles.extra[name] = values


def all_names(particles: Particles) -> tuple[str, ...]:
    """Every per-particle array: the fields, then the extras in sorted order."""
    return FIELDS + tuple(sorted(particles.extra))


def layout_of(arrays: dict[str, np.ndarray]) -> Layout:
    """The layout of named arrays (their first axis is the particle)."""
    return tuple(Column(k, np.asarray(a).dtype.str, tuple(np.asarray(a).shape[1:]))
                 for k, a in arrays.items())


def row_bytes(layout: Layout) -> int:
    return int(sum(c.nbytes for c in layout))


def agree_layout(comm, layout: Layout, nrows: int) -> Layout:
    """The layout every rank uses (collective): that of the ranks holding particles, which
    must all agree; ranks without particles take it."""
    views = comm.allgather((int(nrows), layout))
    holders = [(r, lay) for r, (n, lay) in enumerate(views) if n > 0]
    if not holders:
        return layout
    ref_rank, ref = holders[0]
    for r, lay in holders[1:]:
        if lay != ref:
            raise ValueError(f"particle arrays differ between rank {ref_rank} ({ref}) and "
                             f"rank {r} ({lay}): every rank needs the same fields and extras")
    return ref


def empty_like_layout(layout: Layout, n: int = 0) -> dict[str, np.ndarray]:
    """Arrays of ``n`` rows for every column of the layout."""
    return {c.name: np.empty((n,) + c.trail, dtype=np.dtype(c.dtype)) for c in layout}


def pack(arrays: dict[str, np.ndarray], layout: Layout, index: np.ndarray) -> np.ndarray:
    """Rows ``index`` of the arrays as a contiguous ``uint8`` buffer ``(len(index), row)``."""
    m = int(index.size)
    buf = np.empty((m, row_bytes(layout)), dtype=np.uint8)
    off = 0
    for c in layout:
        vals = np.ascontiguousarray(arrays[c.name][index], dtype=np.dtype(c.dtype))
        buf[:, off:off + c.nbytes] = vals.reshape(-1).view(np.uint8).reshape(m, c.nbytes)
        off += c.nbytes
    return buf


def unpack(buf: np.ndarray, layout: Layout) -> dict[str, np.ndarray]:
    """The arrays held by a buffer from :func:`pack` (new contiguous arrays)."""
    m = buf.shape[0]
    out = {}
    off = 0
    for c in layout:
        raw = np.ascontiguousarray(buf[:, off:off + c.nbytes])
        out[c.name] = raw.view(np.dtype(c.dtype)).reshape((m,) + c.trail)
        off += c.nbytes
    return out


@njit(**PARALLEL)
def scatter_rows(buf, offset, dst, index):
    """dst[index[q], :] = buf[q, offset:offset + w] (dst (n, w)): a received float column
    written straight into the ghost rows."""
    w = dst.shape[1]
    for q in prange(index.size):
        r = index[q]
        for k in range(w):
            dst[r, k] = buf[q, offset + k]


def float_columns(arrays: list[np.ndarray]) -> list[np.ndarray] | None:
    """2-D views ``(n, w)`` of C-contiguous float64 arrays, or None if any array is not one
    (then the byte-packing path is taken)."""
    views = []
    for a in arrays:
        if a.dtype != np.float64 or not a.flags.c_contiguous or a.ndim not in (1, 2):
            return None
        views.append(a.reshape(a.shape[0], 1 if a.ndim == 1 else a.shape[1]))
    return views


_ROW_TYPES: dict[int, object] = {}


def _row_type(width: int):
    """The committed MPI contiguous type of ``width`` bytes (made once per width)."""
    if width not in _ROW_TYPES:
        from mpi4py import MPI

        _ROW_TYPES[width] = MPI.BYTE.Create_contiguous(width).Commit()
    return _ROW_TYPES[width]


def alltoallv_rows(comm, send: np.ndarray, send_counts: np.ndarray,
                   recv_counts: np.ndarray, width: int) -> np.ndarray:
    """Exchange packed rows: ``send`` holds ``send_counts[r]`` rows for rank r in rank order;
    returns the ``recv_counts.sum()`` rows received, grouped by source rank. Counts are in
    rows (an MPI contiguous type of ``width`` bytes), so a message may exceed 2 GiB."""
    sc = np.asarray(send_counts, dtype=np.int64)
    rc = np.asarray(recv_counts, dtype=np.int64)
    recv = np.empty((int(rc.sum()), width), dtype=np.uint8)
    sd = np.zeros_like(sc)
    rd = np.zeros_like(rc)
    np.cumsum(sc[:-1], out=sd[1:])
    np.cumsum(rc[:-1], out=rd[1:])
    send = np.ascontiguousarray(send).reshape(-1, width)
    if isinstance(comm, SerialComm):
        comm.Alltoallv([send, (sc, sd)], [recv, (rc, rd)])
        return recv
    row = _row_type(width)
    comm.Alltoallv([send, (sc, sd), row], [recv, (rc, rd), row])
    return recv


def alltoall_counts(comm, send_counts: np.ndarray) -> np.ndarray:
    """How many items each rank sends to this one, from what this one sends to each."""
    send = np.ascontiguousarray(send_counts, dtype=np.int64)
    recv = np.empty_like(send)
    comm.Alltoall(send, recv)
    return recv
