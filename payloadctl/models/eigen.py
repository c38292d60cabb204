"""Compiled eigenvalue routines shared by the fits and the search kernels: the largest eigenvalue
magnitude of a square matrix, and the thesis code's eigenvalue correction of HAVOK's Lambda.

Compiled with numba so the search's kernels call them inside their loops; a fit calls the same
functions from Python, so a refit and the search's score apply one rule.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address

#: at most this many passes of the correction (thesis-protocol.md step 8: c = 0..3)
CORRECTION_PASSES = 4


def _scipy_cython(name: str):
    """SciPy's Cython BLAS or LAPACK module (`name`: cython_blas, cython_lapack), loaded on its own:
    importing it by name runs the scipy.linalg package's __init__ (about 0.2 s of imports neither
    the search nor numba uses; numba imports cython_blas when it sets up, this module cython_lapack
    for dgeev). Registered under its own name in sys.modules, so every later import of it (numba's
    np.linalg, scipy.linalg's own modules) finds this one instance."""
    full = f"scipy.linalg.{name}"
    if full not in sys.modules:
        scipy = importlib.util.find_spec("scipy")  # locates the package without importing it
        folder = Path(scipy.submodule_search_locations[0]) / "linalg"
        path = next((folder / f"{name}{s}" for s in importlib.machinery.EXTENSION_SUFFIXES
                     if (folder / f"{name}{s}").is_file()), None)
        if path is None:  # not a wheel's layout: the ordinary import
            return importlib.import_module(full)
        loader = importlib.machinery.ExtensionFileLoader(full, str(path))
        module = importlib.util.module_from_spec(importlib.util.spec_from_loader(full, loader))
        sys.modules[full] = module
        loader.exec_module(module)
    return sys.modules[full]


# LAPACK dgeev from SciPy's Cython LAPACK (numba loads SciPy's LAPACK anyway), bound by symbol name
# so that compiled code can be cached; numba's own np.linalg.eigvals refuses complex eigenvalues of
# a real matrix
_scipy_cython("cython_blas")  # before numba sets up its typing (numba.np.arraymath imports it)
_scipy_cython("cython_lapack")  # then numba finds it by name
llvm.add_symbol("payloadctl_dgeev", get_cython_function_address("scipy.linalg.cython_lapack", "dgeev"))
_dgeev = types.ExternalFunction("payloadctl_dgeev", types.void(*[types.voidptr] * 14))


@njit(cache=True, error_model="numpy")
def largest_magnitude(A):
    """Largest eigenvalue magnitude of the square matrix A by LAPACK dgeev (eigenvalues only); NaN if
    it fails."""
    n = A.shape[0]
    work = np.empty(n * n + 8 * n)
    columns = work[: n * n]  # A in column-major order: entry (a, b) at b * n + a
    for a in range(n):
        for b in range(n):
            columns[b * n + a] = A[a, b]
    wr, wi, rest = work[n * n:n * n + n], work[n * n + n:n * n + 2 * n], work[n * n + 2 * n:]
    jobs = np.array([ord("N")], dtype=np.uint8)
    dims = np.array([n, n, 1, 1, rest.shape[0], 0], dtype=np.int32)
    dummy = np.empty(1)
    _dgeev(jobs.ctypes, jobs.ctypes, dims[0:].ctypes, columns.ctypes, dims[1:].ctypes, wr.ctypes, wi.ctypes,
           dummy.ctypes, dims[2:].ctypes, dummy.ctypes, dims[3:].ctypes, rest.ctypes, dims[4:].ctypes,
           dims[5:].ctypes)
    if dims[5] != 0:
        return np.nan
    largest = 0.0
    for a in range(n):
        largest = max(largest, np.hypot(wr[a], wi[a]))
    return largest


@njit(cache=True, error_model="numpy")
def correct_eigenvalues(L):
    """The thesis code's eigenvalue correction of Lambda (thesis-protocol.md step 8): while an
    eigenvalue has |lambda| > 1 (at most CORRECTION_PASSES passes, c = 0..3), move each such one to
    lambda/|lambda| - 10^(-14 + 2c) and rebuild the matrix from its eigendecomposition, keeping the
    real part. Returns (the corrected matrix, the number of passes that changed it); a Lambda
    without such eigenvalues (the usual case) is returned after an eigenvalues-only check."""
    p = L.shape[0]
    if largest_magnitude(L) <= 1.0:
        return L, 0
    passes = 0
    for c in range(CORRECTION_PASSES):
        lam, W = np.linalg.eig(L.astype(np.complex128))
        mags = np.abs(lam)
        if not np.any(mags > 1.0):
            break
        shrink = 10.0 ** (-14 + 2 * c)
        for a in range(p):
            if mags[a] > 1.0:
                lam[a] = lam[a] / mags[a] - shrink
        WD = W * lam  # columns scaled: W diag(lam)
        # W diag(lam) W^{-1}: solve X W = WD, i.e. W^T X^T = WD^T
        X = np.linalg.solve(W.T, WD.T).T
        L = X.real.copy()
        passes += 1
    return L, passes
