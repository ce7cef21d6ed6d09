"""Fixtures shared by the MPS engine's tests."""

from __future__ import annotations

import numba
import pytest


@pytest.fixture
def one_numba_thread():
    """Small cases: one numba thread (parallel launches dominate them on a busy machine);
    the thread count of before afterwards. Modules use it with
    ``pytestmark = pytest.mark.usefixtures("one_numba_thread")``."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)
