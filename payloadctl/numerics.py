"""Numerical housekeeping shared by the kernels."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def single_threaded_blas():
    """Limit BLAS/OpenMP to one thread: on two cores, threaded BLAS makes small matrix work far slower."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield
