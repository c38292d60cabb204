"""Numerical housekeeping shared by the kernels."""

from __future__ import annotations

import sys

_controllers: dict[int, object] = {}


def single_threaded_blas():
    """A context limiting BLAS to one thread: on two cores, threaded BLAS makes small matrix work far slower.

    OpenMP is left alone: it is numba's threading layer for the parallel search kernels. The scan
    for BLAS libraries (about 1.5 ms) is redone only when modules were imported since the last one.
    """
    from threadpoolctl import ThreadpoolController

    key = len(sys.modules)
    if key not in _controllers:
        _controllers.clear()
        _controllers[key] = ThreadpoolController()
    return _controllers[key].limit(limits=1, user_api="blas")
