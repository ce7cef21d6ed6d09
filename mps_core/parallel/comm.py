"""Communicator helpers: the default communicator, a one-rank stand-in, and the array
reductions that the drivers need (rigid-body sums, dt, global checks).

Every exchange in :mod:`mps_core.parallel` calls the uppercase (buffer) mpi4py methods with
contiguous NumPy arrays; with one rank the same calls run (MPI copies to itself), so a
serial run goes through the code path of a parallel one. :class:`SerialComm` offers those
few methods without MPI, for when mpi4py is not importable or an MPI start is unwanted.
Importing this module does not initialise MPI; :func:`get_comm` does, on first use.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _spec(spec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Buffer, counts and displacements of ``[buf, (counts, displs)]``; counts index the
    first axis of ``buf`` (elements of a 1-D buffer, rows of a 2-D one)."""
    buf, (counts, displs) = spec[0], spec[1]
    return (np.asarray(buf), np.asarray(counts, dtype=np.int64),
            np.asarray(displs, dtype=np.int64))


class SerialComm:
    """One-rank communicator with the subset of ``mpi4py.MPI.Intracomm`` used here."""

    rank = 0
    size = 1

    def Get_rank(self) -> int:
        return 0

    def Get_size(self) -> int:
        return 1

    def Barrier(self) -> None:
        return None

    def Alltoall(self, sendbuf, recvbuf) -> None:
        np.asarray(recvbuf).reshape(-1)[:] = np.asarray(sendbuf).reshape(-1)

    def Alltoallv(self, sendspec, recvspec) -> None:
        sbuf, scount, sdispl = _spec(sendspec)
        rbuf, rcount, rdispl = _spec(recvspec)
        if scount[0] != rcount[0]:
            raise ValueError(f"Alltoallv: sending {scount[0]} to self, expecting {rcount[0]}")
        rbuf[rdispl[0]:rdispl[0] + rcount[0]] = sbuf[sdispl[0]:sdispl[0] + scount[0]]

    def Allreduce(self, sendbuf, recvbuf, op=None) -> None:
        np.asarray(recvbuf)[...] = np.asarray(sendbuf)

    def Allgather(self, sendbuf, recvbuf) -> None:
        np.asarray(recvbuf).reshape(-1)[:] = np.asarray(sendbuf).reshape(-1)

    def Bcast(self, buf, root: int = 0) -> None:
        return None

    def allgather(self, obj: Any) -> list:
        return [obj]

    def allreduce(self, obj: Any, op=None) -> Any:
        return obj

    def bcast(self, obj: Any, root: int = 0) -> Any:
        return obj


def get_comm(comm=None):
    """``comm`` itself, else ``MPI.COMM_WORLD``, else (no mpi4py) a :class:`SerialComm`."""
    if comm is not None:
        return comm
    try:
        from mpi4py import MPI
    except ImportError:
        return SerialComm()
    return MPI.COMM_WORLD


#: environment variables by which MPI launchers (MPICH/Hydra and Intel MPI, Open MPI,
#: MVAPICH, PMIx launchers such as srun) tell a process that it runs as one of several
LAUNCH_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE", "PMIX_RANK")


def launched_comm():
    """``MPI.COMM_WORLD`` when this process was started by an MPI launcher (one of
    :data:`LAUNCH_VARIABLES` is set) and mpi4py imports, else None; a plain serial start
    never initialises MPI."""
    import os

    if not any(v in os.environ for v in LAUNCH_VARIABLES):
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    return MPI.COMM_WORLD


def _op(comm, name: str):
    if isinstance(comm, SerialComm):
        return None
    from mpi4py import MPI

    return {"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}[name]


def allreduce(values, op: str = "sum", comm=None) -> np.ndarray:
    """Element-wise reduction (``"sum"``, ``"max"`` or ``"min"``) of an array over ranks;
    returns a new array of the same shape and dtype on every rank."""
    comm = get_comm(comm)
    send = np.ascontiguousarray(values)
    out = np.empty_like(send)
    comm.Allreduce(send, out, op=_op(comm, op))
    return out


def allreduce_sum(values, comm=None) -> np.ndarray:
    """Sum of an array over ranks (the home of the rigid-body sums: mass, centre, momentum,
    angular momentum, inertia per body). Rank order sets the rounding of the sum, so it
    equals the serial sum to round-off, not to the bit."""
    return allreduce(values, "sum", comm)


def allreduce_max(values, comm=None) -> np.ndarray:
    """Maximum of an array over ranks (the largest speed for dt, rebuild displacements)."""
    return allreduce(values, "max", comm)


def any_rank(flag: bool, comm=None) -> bool:
    """True on every rank when ``flag`` is true on any rank (collective)."""
    return bool(allreduce(np.array([1 if flag else 0], dtype=np.int64), "max", comm)[0])


#: seconds a rank that failed waits for the others to reach an agreement before it aborts
AGREE_TIMEOUT_S = 10.0


def agree_error(comm, error: str | None, timeout: float = AGREE_TIMEOUT_S,
                code: int = 2) -> str | None:
    """The first error (by rank) of those the ranks bring, on every rank alike, or None
    when no rank brings one (collective). ``comm`` should be a communicator kept for these
    agreements (``COMM_WORLD.Dup()``), so that a rank that failed while the others are
    inside a collective of the run cannot mismatch theirs.

    A rank with an error waits at most ``timeout`` seconds for the others to arrive (they
    may be stuck in a collective that the failed rank left); then it prints its error and
    aborts the job with exit status ``code``: an error never hangs the ranks."""
    import sys
    import time

    if comm is None or comm.Get_size() == 1:
        return error
    flag = np.array([0 if error is None else 1], dtype=np.int64)
    anyone = np.zeros(1, dtype=np.int64)
    req = comm.Iallreduce(flag, anyone, op=_op(comm, "max"))
    if error is None:
        req.Wait()
    else:
        deadline = time.monotonic() + timeout
        while not req.Test():
            if time.monotonic() > deadline:
                print(error, file=sys.stderr, flush=True)
                comm.Abort(code)
            time.sleep(0.01)
    if not anyone[0]:
        return None
    return next(e for e in comm.allgather(error) if e is not None)
