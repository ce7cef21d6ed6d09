"""Registry of spatial operator sets: gradient, Laplacian, divergence and the PPE matrix.

A scheme asks for its operators by name (``Params.gradient``, ``Params.laplacian``):

- ``"mps"``: original MPS (Koshizuka & Oka 1996), :mod:`mps_core.operators`; the PPE matrix
  is the symmetric MPS Laplacian, assembled here as CSR (solved by CG).
- ``"mps_corrected"``: the original MPS operators with the corrective matrix on the
  pressure gradient (Khayyer & Gotoh 2011) where the neighbourhood is full.
- ``"lsmps"``: least-squares MPS (Tamai & Koshizuka 2014) from :mod:`mps_core.lsmps`
  (``lsmps_gradient(x, f, start, index, re, order, active, out)`` with ``f[n] -> out[n, d]``,
  ``lsmps_laplacian(x, f, start, index, re, order, active, out)`` with ``f[n] -> out[n]``).
  Its Laplacian is not symmetric: the PPE matrix comes from
  :func:`mps_core.poisson.laplacian_matrix` and is solved by BiCGStab. Instantiating the
  set without :mod:`mps_core.lsmps` raises ``NotImplementedError`` (and an LS-MPS PPE
  without :mod:`mps_core.poisson` does too).

Every operator works on an :class:`OperatorContext` (positions, the step's one CSR list, the
mask of neighbours that take part (no dummy particles), radii, n0, λ0) and writes into
caller-owned arrays. The original MPS kernels apply the mask inside their pair loops; the
LS-MPS kernels and the PPE assembly use :meth:`OperatorContext.pressure_list`, the list
without the masked neighbours, built on first use and kept for the step.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mps_core import operators as mps_ops
from mps_core.particles import FLUID
from mps_core.schemes import kernels

OPERATORS: dict[str, type[OperatorSet]] = {}


def register_operator(name: str):
    """Class decorator: make an :class:`OperatorSet` selectable as ``name``."""
    def deco(cls):
        if name in OPERATORS:
            raise ValueError(f"operator set {name!r} registered twice")
        cls.name = name
        OPERATORS[name] = cls
        return cls
    return deco


def get_operator_set(name: str, params) -> OperatorSet:
    """Instantiate the operator set ``name`` for ``params``."""
    try:
        cls = OPERATORS[name]
    except KeyError:
        raise ValueError(f"unknown operator set {name!r}; known: {sorted(OPERATORS)}") from None
    return cls(params)


@dataclass
class OperatorContext:
    """What the operators of one step read: positions, the neighbour list and its mask."""

    x: np.ndarray  #: positions (n, d)
    start: np.ndarray  #: CSR start of the step's neighbour list
    index: np.ndarray  #: CSR index of that list
    re: float  #: gradient / divergence radius
    re_lap: float  #: Laplacian radius
    n0: float  #: n0 at re
    n0_lap: float  #: n0 at re_lap
    lam0: float  #: λ0 at re_lap
    kind: np.ndarray | None = None  #: particle kinds (int8)
    full: np.ndarray | None = None  #: bool, full neighbourhood (n >= β n0, last known n)
    include: np.ndarray | None = None  #: bool, neighbours that take part (None: all)
    _plist: tuple | None = field(default=None, repr=False)

    def pressure_list(self) -> tuple[np.ndarray, np.ndarray]:
        """(start, index) without the neighbours j where ``include[j]`` is False."""
        if self.include is None:
            return self.start, self.index
        key = (self.start, self.include)
        if self._plist is None or any(a is not b for a, b in zip(self._plist[0], key, strict=True)):
            self._plist = (key, kernels.filter_neighbours(self.start, self.index,
                                                          self.include))
        return self._plist[1]


class OperatorSet:
    """Interface of an operator set (see the module docstring)."""

    name = ""
    symmetric_poisson = True
    #: the operator reads ``ctx.full`` (n >= β n0): the scheme sets it before the call
    #: (:meth:`mps_core.schemes.base.Scheme.mark_full`), and only then
    gradient_needs_full = False
    laplacian_needs_full = False

    def __init__(self, params) -> None:
        self.params = params

    def gradient(self, ctx: OperatorContext, p, active, form: int, out) -> None:
        """out[i] = <grad P>_i for the active particles (0 elsewhere)."""
        raise NotImplementedError

    def laplacian(self, ctx: OperatorContext, f, active, out) -> None:
        """out[i, c] = <lap f_c>_i for ``f[n, c]`` (0 where not active)."""
        raise NotImplementedError

    #: :meth:`gradient_and_laplacian` exists (``Params.fuse_viscosity`` needs it)
    fuses_laplacian = False

    def gradient_and_laplacian(self, ctx: OperatorContext, p, active, form: int, out,
                               f, f_include, lap_out) -> None:
        """:meth:`gradient` into ``out`` and the MPS Laplacian of ``f[n, d]`` at re (over
        the neighbours where ``f_include``) into ``lap_out``, in one pass."""
        raise NotImplementedError

    def divergence(self, ctx: OperatorContext, u, active, out) -> None:
        """out[i] = <div u>_i for ``u[n, d]``."""
        raise NotImplementedError

    def poisson_operator(self, ctx: OperatorContext, rows, unknown, shift):
        """A = -<lap> + shift I restricted to the unknowns ``rows`` (P = 0 elsewhere):
        (A as a scipy sparse matrix or LinearOperator, diagonal of A or None)."""
        raise NotImplementedError


@register_operator("mps")
class MPSOperators(OperatorSet):
    """Original MPS operators (gradient forms 0: P_i + P_j, 1: P_j - min P)."""

    symmetric_poisson = True
    fuses_laplacian = True

    def gradient(self, ctx, p, active, form, out):
        mps_ops.pressure_gradient(ctx.x, p, ctx.start, ctx.index, ctx.re, ctx.n0, active,
                                  int(form), out, include=ctx.include)

    def _correct(self, ctx, active):
        """The rows whose gradient is corrected (None: the plain gradient)."""
        return None

    def gradient_and_laplacian(self, ctx, p, active, form, out, f, f_include, lap_out):
        mps_ops.pressure_gradient_and_laplacian(
            ctx.x, p, f, ctx.start, ctx.index, ctx.re, ctx.n0, ctx.lam0, active, int(form),
            out, lap_out, include=ctx.include, f_include=f_include,
            correct=self._correct(ctx, active))

    def laplacian(self, ctx, f, active, out):
        mps_ops.laplacian(ctx.x, f, ctx.start, ctx.index, ctx.re_lap, ctx.n0_lap, ctx.lam0,
                          active, out, include=ctx.include)

    def divergence(self, ctx, u, active, out):
        start, index = ctx.pressure_list()
        kernels.divergence(ctx.x, u, start, index, ctx.re, ctx.n0, active, out)

    def poisson_operator(self, ctx, rows, unknown, shift):
        d = ctx.x.shape[1]
        coef = 2.0 * d / (ctx.lam0 * ctx.n0_lap)
        start, index = ctx.pressure_list()
        indptr, cols, vals = kernels.mps_poisson_csr(ctx.x, rows, unknown, start, index,
                                                     ctx.re_lap, coef, shift)
        a = sp.csr_matrix((vals, cols, indptr), shape=(rows.size, rows.size))
        return a, vals[indptr[:-1]]


@register_operator("mps_corrected")
class CorrectedMPSOperators(MPSOperators):
    """Original MPS operators with the corrective matrix on the pressure gradient
    (:func:`mps_core.operators.corrected_pressure_gradient`), applied where the
    neighbourhood is full (n* >= β n0, ``ctx.full``): a linear pressure field gets its exact
    gradient on any particle arrangement there, which is what lets E-MPS settle at the
    hydrostatic pressure when its lattice has rearranged (tests/mps/test_hydrostatic.py)."""

    gradient_needs_full = True

    def _correct(self, ctx, active):
        return active if ctx.full is None else active & ctx.full

    def gradient(self, ctx, p, active, form, out):
        mps_ops.corrected_pressure_gradient(ctx.x, p, ctx.start, ctx.index, ctx.re, ctx.n0,
                                            active, int(form), self._correct(ctx, active),
                                            out, include=ctx.include)


def _import_optional(name: str):
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        if err.name == name:
            return None
        raise


@register_operator("lsmps")
class LSMPSOperators(OperatorSet):
    """LS-MPS operators of :mod:`mps_core.lsmps` (gradient order ``lsmps_gradient_order``,
    Laplacian order ``lsmps_laplacian_order``, the module's default weight). The gradient
    is the consistent least-squares fit of P_j - P_i whatever ``form`` says (there is no
    P_i + P_j form of least squares). The PPE matrix is
    :func:`mps_core.poisson.laplacian_matrix` restricted to the unknowns (not symmetric)."""

    symmetric_poisson = False
    laplacian_needs_full = True

    def __init__(self, params) -> None:
        super().__init__(params)
        mod = _import_optional("mps_core.lsmps")
        if mod is None or not all(hasattr(mod, f) for f in ("lsmps_gradient",
                                                             "lsmps_laplacian")):
            raise NotImplementedError(
                "the 'lsmps' operators need mps_core/lsmps.py with lsmps_gradient and "
                "lsmps_laplacian, which this checkout does not have; choose 'mps'")
        self._lsmps = mod
        self._poisson = _import_optional("mps_core.poisson")

    def gradient(self, ctx, p, active, form, out):
        start, index = ctx.pressure_list()
        self._lsmps.lsmps_gradient(ctx.x, np.ascontiguousarray(p), start, index,
                                   ctx.re, self.params.lsmps_gradient_order, active, out)

    def laplacian(self, ctx, f, active, out):
        """LS-MPS where the neighbourhood is full; the original MPS Laplacian at the free
        surface, where a one-sided second-order fit is anti-diffusive (explicit viscosity
        with it blows up within a few tenths of a second)."""
        full = active if ctx.full is None else active & ctx.full
        start, index = ctx.pressure_list()
        self._lsmps.lsmps_laplacian(ctx.x, f, start, index, ctx.re_lap,
                                    self.params.lsmps_laplacian_order, full, out)
        rest = active & ~full
        if rest.any():
            tmp = np.zeros_like(out)
            mps_ops.laplacian(ctx.x, f, start, index, ctx.re_lap, ctx.n0_lap,
                              ctx.lam0, rest, tmp)
            out[rest] = tmp[rest]

    def divergence(self, ctx, u, active, out):
        start, index = ctx.pressure_list()
        g = self._lsmps.lsmps_gradient(ctx.x, u, start, index, ctx.re,
                                       self.params.lsmps_gradient_order, active)
        np.einsum("ikk->i", g, out=out)

    def poisson_operator(self, ctx, rows, unknown, shift):
        """Rows of fluid unknowns: the LS-MPS Laplacian. Rows of wall unknowns: the
        original MPS Laplacian (a one-sided least-squares fit at a wall particle, whose
        dummy neighbours take no part, is not a usable diffusion stencil)."""
        if self._poisson is None or not hasattr(self._poisson, "laplacian_matrix"):
            raise NotImplementedError(
                "an SI-MPS pressure Poisson equation with the 'lsmps' Laplacian needs "
                "mps_core/poisson.py (laplacian_matrix), which this checkout does not have")
        fluid_row = ctx.kind[rows] == FLUID
        ls_active = np.zeros(ctx.x.shape[0], dtype=np.bool_)
        ls_active[rows[fluid_row]] = True
        start, index = ctx.pressure_list()
        lap = self._poisson.laplacian_matrix(ctx.x, start, index, ctx.re_lap, "lsmps",
                                             order=self.params.lsmps_laplacian_order,
                                             active=ls_active)
        a_ls = -lap[rows][:, rows]
        d = ctx.x.shape[1]
        coef = 2.0 * d / (ctx.lam0 * ctx.n0_lap)
        wall_rows = rows[~fluid_row]
        indptr, cols, vals = kernels.mps_poisson_csr(ctx.x, wall_rows, unknown, start,
                                                     index, ctx.re_lap, coef, 0.0)
        # mps_poisson_csr puts row r's diagonal at column r (its local row); move it to the
        # row's unknown index
        cols = cols.copy()
        cols[indptr[:-1]] = unknown[wall_rows]
        a_mps = sp.csr_matrix((vals, cols, indptr), shape=(wall_rows.size, rows.size))
        a = sp.vstack([a_ls[fluid_row], a_mps]).tocsr()
        perm = np.concatenate([np.flatnonzero(fluid_row), np.flatnonzero(~fluid_row)])
        inv = np.empty_like(perm)
        inv[perm] = np.arange(perm.size)
        a = (a[inv] + shift * sp.identity(rows.size, format="csr")).tocsr()
        return a, a.diagonal()
