"""HAVOK adapted for control (thesis sec. 4.5, eqs. 4.11-4.18; protocol step 8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from .dmdc import check_data, pinv, truncated_svd
from ..linear import delay_shift
from .rollout import delay_embedding, oldest_first

@dataclass(frozen=True)
class HAVOKFit:
    """A fitted HAVOK model a_{k+1} = A~ a_k + B~ u_k (eq. 4.12) with the shift rows forced (Fig. 4.4).

    The newest-output rows read as DMDc's eq. 4.5: y_{k+1} = A y_k + A_d d_k + B u_k with
    `A` (ny, ny), `A_d` (ny, ny*(q-1)), `B` (ny, nu); `A_tilde`, `B_tilde` are the full
    matrices in the thesis's oldest-first order a_k = [y_{k-q+1}; ...; y_k] (eq. 4.11).
    """

    A: np.ndarray
    A_d: np.ndarray
    B: np.ndarray
    singular_values: np.ndarray  # every singular value of Pi, descending
    Lambda: np.ndarray  # (p, p) after the correction, eq. 4.17
    stabilise_passes: int
    delays: int
    rank: int

    def state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_ss, B_ss) for x_k = [y_k; y_{k-1}; ...; y_{k-q+1}]."""
        return delay_shift(np.hstack([self.A, self.A_d]), self.B, self.delays)

    @property
    def A_tilde(self) -> np.ndarray:
        order = oldest_first(self.A.shape[0], self.delays)
        a, _ = self.state_space()
        return a[np.ix_(order, order)]

    @property
    def B_tilde(self) -> np.ndarray:
        order = oldest_first(self.A.shape[0], self.delays)
        return self.state_space()[1][order]


def fit_havok(y: np.ndarray, u: np.ndarray, delays: int, rank: int, stabilise_eigenvalues: bool = True) -> HAVOKFit:
    """Fit HAVOK to outputs y (N, ny) and centred inputs u (N, nu) with q = `delays`, p = `rank`.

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
        from .eigen import correct_eigenvalues  # compiled (numba): loaded only where a fit needs it

        lam, passes = correct_eigenvalues(lam)
    us = u_p * s_p
    top = (us[:ny] @ lam) @ (u_p.T / s_p[:, None])
    return HAVOKFit(
        A=top[:, :ny],
        A_d=top[:, ny : ny * delays],
        B=top[:, ny * delays :],
        singular_values=s_all,
        Lambda=lam,
        stabilise_passes=passes,
        delays=delays,
        rank=rank,
    )
