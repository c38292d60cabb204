"""HAVOK adapted for control (thesis sec. 4.5, eqs. 4.11-4.18; protocol step 8)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from .dmdc import check_data, pinv, truncated_svd
from .eigen import correct_eigenvalues
from ..linear import delay_shift
from .rollout import delay_embedding

def fit_havok(y: np.ndarray, u: np.ndarray, delays: int, rank: int, stabilise_eigenvalues: bool = True):
    """(A, B, singular values, Lambda, stabilise passes) of HAVOK fitted to outputs y (N, ny) and
    centred inputs u (N, nu) with q = `delays`, p = `rank`: A, B of the delay layout as fit_dmdc's
    (the method's A~, B~ in the thesis's oldest-first order: methods.HAVOKMethod.matrices), every
    singular value of Pi, Lambda (p, p) after the correction and how many passes it took.

    SVD of Pi = [a_k; u_k], k = q-1 .. N-1 (eqs. 4.13-4.14), truncated to rank p;
    Lambda = V2 pinv(V1) over the truncated right singular vectors (eqs. 4.16-4.17), optionally
    stabilised; (U_p S_p) Lambda pinv(U_p S_p) (eq. 4.18) gives the newest-output rows; every
    row below them is the exact shift with zero input.
    """
    y, u = check_data(y, u, delays, rank)
    n, ny = y.shape
    if n - delays < 1:
        raise DataError(f"{n} training samples are too few for {delays} delays (need at least {delays + 1})")
    pi = np.hstack([delay_embedding(y, delays), u[delays - 1 :]]).T
    u_p, s_p, vt_p, s_all = truncated_svd(pi, rank, "HAVOK Hankel matrix Pi")
    lam = vt_p[:, 1:] @ pinv(vt_p[:, :-1])
    passes = 0
    if stabilise_eigenvalues:
        lam, passes = correct_eigenvalues(lam)
    us = u_p * s_p
    top = (us[:ny] @ lam) @ (u_p.T / s_p[:, None])
    return (*delay_shift(top[:, : ny * delays], top[:, ny * delays :], delays), s_all, lam, passes)
