"""Thread settings (:mod:`mps_core.jit`): a run's thread count caps numpy's and scipy's BLAS
threads too, so that MPI ranks do not oversubscribe the cores with spinning BLAS threads."""

from __future__ import annotations

import numba
import scipy.sparse.linalg  # noqa: F401  (scipy's BLAS loaded, as in a run)
from threadpoolctl import threadpool_info, threadpool_limits

from mps_core import jit


def test_thread_count_caps_every_loaded_blas_library():
    before = numba.get_num_threads()
    with threadpool_limits(limits=2, user_api="blas"):  # restores the limits on exit
        try:
            assert jit.set_threads(1) == 1
            blas = [lib for lib in threadpool_info() if lib["user_api"] == "blas"]
            assert blas, "numpy has no BLAS library loaded"
            assert all(lib["num_threads"] == 1 for lib in blas), blas
        finally:
            numba.set_num_threads(before)
