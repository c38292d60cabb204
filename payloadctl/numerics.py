"""Numerical housekeeping shared by the kernels."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def single_threaded_blas():
    """Limit BLAS to one thread: on two cores, threaded BLAS makes small matrix work far slower.

    OpenMP is left alone: it is numba's threading layer for the parallel search kernels.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
