"""The thesis code's eigenvalue correction of HAVOK's Lambda, shared by the HAVOK fit and the search
(methods.HAVOKMethod.output_rows), so that a refit and the search's score apply one rule. The
spectral radius itself is linear.spectral_radius (numpy) and its compiled copy in models.native.
"""

from __future__ import annotations

import numpy as np

from ..linear import spectral_radii, spectral_radius

#: at most this many passes of the correction (thesis-protocol.md step 8: c = 0..3)
CORRECTION_PASSES = 4


def lambda_radii(Ls: list) -> np.ndarray:
    """The largest eigenvalue magnitude of each of the square matrices Ls (one size), as
    linear.spectral_radius gives it (linear.spectral_radii); NaN for one with non-finite entries."""
    stack = np.asarray(Ls, dtype=float)
    finite = np.all(np.isfinite(stack), axis=(1, 2))
    radii = np.full(len(stack), np.nan)
    if np.any(finite):
        radii[finite] = spectral_radii(stack[finite])
    return radii


def correct_eigenvalues(L: np.ndarray, radius: float | None = None) -> tuple[np.ndarray, int]:
    """The thesis code's eigenvalue correction of Lambda (thesis-protocol.md step 8): while an
    eigenvalue has |lambda| > 1 (at most CORRECTION_PASSES passes, c = 0..3), move each such one to
    lambda/|lambda| - 10^(-14 + 2c) and rebuild the matrix from its eigendecomposition, keeping the
    real part. Returns (the corrected matrix, the number of passes that changed it); a Lambda
    without such eigenvalues (the usual case), or with non-finite entries, is returned after an
    eigenvalues-only check (`radius`: its result when already known, lambda_radii)."""
    if radius is None:
        radius = spectral_radius(L) if np.all(np.isfinite(L)) else np.nan
    if not radius > 1.0:  # NaN: non-finite entries
        return L, 0
    passes = 0
    for c in range(CORRECTION_PASSES):
        lam, W = np.linalg.eig(L.astype(np.complex128))
        mags = np.abs(lam)
        if not np.any(mags > 1.0):
            break
        lam = np.where(mags > 1.0, lam / mags - 10.0 ** (-14 + 2 * c), lam)
        L = np.linalg.solve(W.T, (W * lam).T).T.real.copy()  # W diag(lam) W^{-1}: X W = W diag(lam)
        passes += 1
    return L, passes
