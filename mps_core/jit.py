"""The one place where the numba options of the MPS kernels are set.

numba's cache is keyed by each kernel's bytecode and the timestamp of the file that defines
it, not by these options: after changing one, touch the kernel modules (or delete
``mps_core/__pycache__/*.nbi``), or kernels compiled with the old options stay in use.
"""

from __future__ import annotations

import numba

#: parallel particle loops (gather kernels: each particle writes only its own entries)
PARALLEL = dict(cache=True, parallel=True, fastmath=False, error_model="numpy",
                boundscheck=False, nogil=True)
#: the hot pair kernels (number density, MPS gradient and Laplacian, LS-MPS moments, the
#: neighbour scan): strict IEEE arithmetic, no fastmath. With reassociation and contraction
#: allowed, LLVM may vectorise a pair sum (or fuse a multiply-add) differently when it
#: compiles a kernel in the process and when it built the copy numba loads from its cache,
#: and the runs differed (1.35e-13 m after 1,716 steps of a 2D tank, 2.7 cm after 1.5 s of a
#: 3D one): without fastmath every compilation computes the same bits, so a restart, a
#: serial-against-MPI comparison and the first run of a fresh checkout agree to the bit
#: (tests/mps/test_numba_cache.py). Each particle's sum is computed by one thread, so
#: results do not depend on the thread count either.
PAIR = dict(cache=True, parallel=True, fastmath=False, error_model="numpy",
            boundscheck=False, nogil=True)
#: inline helpers of the PAIR kernels
PAIR_INLINE = dict(cache=True, fastmath=False, error_model="numpy", boundscheck=False,
                   nogil=True, inline="always")
#: serial kernels and small helpers
SERIAL = dict(cache=True, fastmath=False, error_model="numpy", boundscheck=False, nogil=True)
#: inline helpers of the SERIAL kernels
SERIAL_INLINE = dict(SERIAL, inline="always")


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
