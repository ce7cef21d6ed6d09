"""The one place where the numba options of the MPS kernels are set."""

from __future__ import annotations

import numba

#: parallel particle loops (gather kernels: each particle writes only its own entries)
PARALLEL = dict(cache=True, parallel=True, fastmath=False, error_model="numpy",
                boundscheck=False, nogil=True)
#: the hot pair kernels (number density, MPS gradient and Laplacian, neighbour scan): sums may
#: be reassociated and multiply-adds contracted so that the pair loops vectorise; no
#: no-NaN/no-Inf assumption (the instability checks need NaN to survive). Each particle's
#: sum is computed by one thread, so results do not depend on the thread count; they may
#: differ from the strict kernels in the last bits (tests compare within 1e-12).
FAST = dict(cache=True, parallel=True, fastmath={"reassoc", "contract", "nsz"},
            error_model="numpy", boundscheck=False, nogil=True)
#: inline helpers of the FAST kernels
FAST_INLINE = dict(cache=True, fastmath={"reassoc", "contract", "nsz"}, error_model="numpy",
                   boundscheck=False, nogil=True, inline="always")
#: serial kernels and small helpers
SERIAL = dict(cache=True, fastmath=False, error_model="numpy", boundscheck=False, nogil=True)


def set_threads(threads: int | None) -> int:
    """Set the numba thread count (None or 0: all cores), and cap the BLAS threads of numpy
    and scipy (OpenBLAS) at the same count; returns the count in use.

    The cap matters under MPI: every rank's OpenBLAS otherwise starts one spinning thread per
    core for the dot products of the PPE solver, and two ranks on two cores ran SI-MPS 7x
    slower (2.27 s against 0.29 s per step, 65 k dam break, when OMP_NUM_THREADS was unset).
    """
    if threads:
        count = min(int(threads), numba.config.NUMBA_NUM_THREADS)
        numba.set_num_threads(count)
        limit_blas_threads(count)
    return numba.get_num_threads()


def limit_blas_threads(count: int) -> None:
    """Cap the threads of every BLAS library loaded by numpy and scipy at ``count``
    (threadpoolctl; libraries loaded later are not capped, so scipy's is loaded first)."""
    import scipy.sparse.linalg  # noqa: F401  (loads scipy's own OpenBLAS)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(count), user_api="blas")
