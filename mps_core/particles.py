"""Structure-of-arrays particle storage shared by every MPS kernel.

Arrays (n particles, d = 2 or 3): ``x[n, d]`` position, ``v[n, d]`` velocity, ``p[n]``
pressure, ``n[n]`` number density, ``kind[n]`` (int8, see the constants), ``body[n]``
(int32, rigid body index or -1), ``gid[n]`` (int64, global id, kept through reordering and,
later, MPI migration). All arrays are contiguous and float64 (state) so that a restart is
bit-for-bit.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from mps_core.jit import PARALLEL, SERIAL

FLUID = 0  #: fluid particle: moves, pressure computed
WALL = 1  #: wall particle: fixed, pressure computed (the Dirichlet/Neumann layer)
DUMMY = 2  #: dummy particle: fixed, counted in the number density only
RIGID = 3  #: rigid-body particle (floating bodies, a later issue)
BUFFER = 4  #: inflow buffer particle (a later issue)

KIND_NAMES = {FLUID: "fluid", WALL: "wall", DUMMY: "dummy", RIGID: "rigid", BUFFER: "buffer"}

FIELDS = ("x", "v", "p", "n", "kind", "body", "gid")


@dataclass
class Particles:
    """Particle arrays (SoA). Construct with :meth:`from_positions`."""

    x: np.ndarray
    v: np.ndarray
    p: np.ndarray
    n: np.ndarray
    kind: np.ndarray
    body: np.ndarray
    gid: np.ndarray
    extra: dict = field(default_factory=dict)  # scheme work arrays that follow reordering

    @classmethod
    def from_positions(cls, x: np.ndarray, kind: np.ndarray | int = FLUID,
                       gid_start: int = 0) -> Particles:
        """Particles at rest at ``x[n, d]`` of the given kind(s); gids numbered from 0."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] not in (2, 3):
            raise ValueError(f"positions must have shape (n, 2) or (n, 3), got {x.shape}")
        n = x.shape[0]
        kinds = np.broadcast_to(np.asarray(kind, dtype=np.int8), (n,)).copy()
        return cls(x=x, v=np.zeros_like(x), p=np.zeros(n), n=np.zeros(n), kind=kinds,
                   body=np.full(n, -1, dtype=np.int32),
                   gid=np.arange(gid_start, gid_start + n, dtype=np.int64))

    @property
    def size(self) -> int:
        return int(self.x.shape[0])

    @property
    def dim(self) -> int:
        return int(self.x.shape[1])

    def permute(self, order: np.ndarray) -> None:
        """Reorder every array (and the extras) by ``order`` (new[i] = old[order[i]]).

        A permutation (``order`` of the rows' length) is applied in place, through one
        scratch array, to the arrays that an earlier reordering made (:func:`mark_owned`):
        writing into fresh arrays cost 3.4x more (page faults of new memory: 1.34 vs 0.39
        ms for the 9 arrays of 32 k particles), and the peak is one array instead of one
        per field. Arrays handed in from outside (the caller may hold them), views and
        any ``order`` that is a selection get new arrays, as before."""
        order = np.asarray(order)
        n = self.size
        in_place = order.shape == (n,) and order.dtype.kind in "iu" and is_permutation(order)
        scratch = None
        done: set[int] = set()
        for holder, key in [(None, f) for f in FIELDS] + [(self.extra, k) for k in self.extra]:
            arr = getattr(self, key) if holder is None else holder[key]
            if id(arr) in done:
                continue  # the same array under two names: permuted once
            if in_place and _permutable_in_place(arr, n) and is_owned(arr):
                if scratch is None:
                    scratch = np.empty(max(_nbytes(a) for a in self._arrays()), dtype=np.uint8)
                _permute_in_place(arr, order, scratch)
                done.add(id(arr))
                continue
            new = take_rows(arr, order)
            if holder is None:
                setattr(self, key, new)
            else:
                holder[key] = new

    def _arrays(self) -> list[np.ndarray]:
        return [getattr(self, f) for f in FIELDS] + list(self.extra.values())

    @staticmethod
    def concatenate(parts: list[Particles]) -> Particles:
        """Join particle sets; gids are renumbered 0..n-1 in order."""
        out = Particles(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in FIELDS})
        out.gid = np.arange(out.size, dtype=np.int64)
        return out

    def nbytes(self) -> int:
        """Memory held by the particle arrays (bytes)."""
        total = sum(getattr(self, f).nbytes for f in FIELDS)
        return total + sum(a.nbytes for a in self.extra.values())


@njit(**PARALLEL)
def gather_rows(src, index, out, offset):
    """out[q, offset:offset + w] = src[index[q], :] (2-D arrays, src (n, w)): the gather of
    every reordering and of the halo's messages (a float column packed straight into the
    message, no temporary)."""
    w = src.shape[1]
    for q in prange(index.size):
        r = index[q]
        for k in range(w):
            out[q, offset + k] = src[r, k]


def take_rows(arr: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``arr[order]`` as a new C-contiguous array (rows of any trailing shape), by a gather
    kernel: numpy's fancy indexing of an (n, 3) array costs 12x more (5.2 vs 0.43 ms for
    the 9 arrays of 36 k particles); object and other non-numeric arrays take numpy's."""
    order = np.asarray(order)
    if arr.dtype.kind not in "biuf" or order.dtype.kind not in "iu" or arr.ndim == 0:
        return np.ascontiguousarray(arr[order])
    src = np.ascontiguousarray(arr)
    n = src.shape[0]
    if order.size and (int(order.min()) < -n or int(order.max()) >= n):
        raise IndexError(f"row index out of range for {n} rows")
    if order.size and int(order.min()) < 0:
        order = np.where(order < 0, order + n, order)
    out = np.empty((order.size,) + src.shape[1:], dtype=src.dtype)
    width = math.prod(src.shape[1:])
    if out.size:
        gather_rows(src.reshape(n, width), order, out.reshape(order.size, width), 0)
    return mark_owned(out)


#: arrays that the particle code made itself (no caller holds them): id -> array
_OWNED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def mark_owned(arr: np.ndarray) -> np.ndarray:
    """Mark a freshly made array as the particle set's own: :meth:`Particles.permute` may
    reorder it in place. Returns it."""
    _OWNED[id(arr)] = arr
    return arr


def is_owned(arr: np.ndarray) -> bool:
    """Whether ``arr`` was marked by :func:`mark_owned` (and is that very array)."""
    return _OWNED.get(id(arr)) is arr


@njit(**SERIAL)
def _is_permutation(order, seen):
    ok = True
    n = order.size
    for i in range(n):
        r = order[i]
        if r < 0 or r >= n or seen[r]:
            ok = False
            break
        seen[r] = True
    return ok


def is_permutation(order: np.ndarray) -> bool:
    """Whether ``order`` holds each of 0 .. n-1 exactly once."""
    return bool(_is_permutation(order, np.zeros(order.size, dtype=np.bool_)))


def _nbytes(arr: np.ndarray) -> int:
    return int(arr.nbytes) if isinstance(arr, np.ndarray) else 0


def _permutable_in_place(arr, n: int) -> bool:
    return (isinstance(arr, np.ndarray) and arr.ndim >= 1 and arr.shape[0] == n
            and arr.base is None and arr.flags.c_contiguous and arr.flags.writeable
            and arr.dtype.kind in "biuf")


def _permute_in_place(arr: np.ndarray, order: np.ndarray, scratch: np.ndarray) -> None:
    """arr[:] = arr[order] through ``scratch`` (uint8, at least arr.nbytes)."""
    n = arr.shape[0]
    if n == 0:
        return
    width = math.prod(arr.shape[1:])
    src = arr.reshape(n, width)
    tmp = scratch[:arr.nbytes].view(arr.dtype).reshape(n, width)
    gather_rows(src, order, tmp, 0)
    src[...] = tmp
