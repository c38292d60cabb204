"""DMDc with delay coordinates (thesis sec. 4.4, eqs. 4.4-4.10; protocol step 7)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..linear import delay_shift
from .rollout import delay_embedding


def check_data(y: np.ndarray, u: np.ndarray, delays: int, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate a fit's inputs: 2-D float arrays of equal length, finite, delays and rank >= 1."""
    y = np.asarray(y, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    y = y[:, None] if y.ndim == 1 else y
    u = u[:, None] if u.ndim == 1 else u
    if y.ndim != 2 or u.ndim != 2 or len(y) != len(u):
        raise DataError(f"outputs {y.shape} and inputs {u.shape} must be (samples, channels) of equal length")
    if delays < 1 or rank < 1:
        raise DataError(f"delays ({delays}) and rank ({rank}) must be at least 1")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise DataError("the training data hold NaN or infinite values")
    return y, u


def truncated_svd(matrix: np.ndarray, rank: int, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rank-`rank` truncation of the SVD of `matrix` (eqs. 4.9, 4.14): (U_p, s_p, Vt_p, all singular values).

    DataError when the rank exceeds the matrix's dimensions or its numerical rank."""
    rows, cols = matrix.shape
    if rank > min(rows, cols):
        raise DataError(
            f"rank {rank} exceeds what the data allow: the {what} is {rows} x {cols} "
            f"(at most rank {min(rows, cols)}; use more training samples or fewer delays)"
        )
    u, s, vt = svd(matrix)
    tol = max(rows, cols) * np.spacing(s[0])
    if not s[rank - 1] > tol:
        numerical = int(np.sum(s > tol))
        raise DataError(f"rank {rank} exceeds the numerical rank {numerical} of the {what}")
    return u[:, :rank], s[:rank], vt[:rank], s


def svd(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD; a wide matrix is decomposed through its transpose, which LAPACK does faster."""
    rows, cols = matrix.shape
    if cols > rows:
        v, s, ut = np.linalg.svd(matrix.T, full_matrices=False)
        return ut.T, s, v.T
    return np.linalg.svd(matrix, full_matrices=False)


def pinv(matrix: np.ndarray) -> np.ndarray:
    """Moore-Penrose pseudoinverse with MATLAB's tolerance, max(size) * eps(norm)."""
    u, s, vt = svd(matrix)
    keep = s > max(matrix.shape) * np.spacing(s[0])
    return (vt[keep].T / s[keep]) @ u[:, keep].T


def fit_dmdc(y: np.ndarray, u: np.ndarray, delays: int, rank: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, singular values) of DMDc fitted to outputs y (N, ny) and centred inputs u (N, nu) with
    q = `delays`, p = `rank`: A (ny q, ny q), B (ny q, nu) of the delay layout x_k = [y_k; ...;
    y_{k-q+1}] (eq. 4.8), whose top rows are eq. 4.5's [A, A_d] and B and the rows below the exact
    shift (linear.delay_shift), and every singular value of Omega, descending.

    Columns k = q-1 .. N-2 (0-based) of Omega = [y_k; ...; y_{k-q+1}; u_k] (eq. 4.8) regress
    y_{k+1}; G = Y' V_p S_p^-1 U_p^T (eq. 4.10) from the rank-p truncated SVD (eq. 4.9).
    """
    y, u = check_data(y, u, delays, rank)
    n, ny = y.shape
    if n - delays < 1:
        raise DataError(f"{n} training samples are too few for {delays} delays (need at least {delays + 1})")
    states = delay_embedding(y[:-1], delays)  # x_k for k = q-1 .. N-2
    omega = np.hstack([states, u[delays - 1 : n - 1]]).T
    target = y[delays:].T
    u_p, s_p, vt_p, s_all = truncated_svd(omega, rank, "DMDc data matrix Omega")
    g = ((target @ vt_p.T) / s_p) @ u_p.T
    return (*delay_shift(g[:, : ny * delays], g[:, ny * delays :], delays), s_all)
