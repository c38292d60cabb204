"""Test oracle for the search: a straightforward refit per combination (thesis-protocol.md steps 6-8).

Only the tests and the benchmark use it; it is the slow, obvious reading of the thesis equations.
"""

from __future__ import annotations

import numpy as np


def _omega(y, u, q, last):
    """Columns k = q-1..last-1 of [y_k; ...; y_{k-q+1}; u_k] (thesis order)."""
    cols = range(q - 1, last)
    return np.array([np.concatenate([*(y[k - j] for j in range(q)), u[k]]) for k in cols]).T


def dmdc_matrix(y, u, q, p):
    Om = _omega(y, u, q, len(y) - 1)
    Yp = y[q:].T
    U, s, Vt = np.linalg.svd(Om, full_matrices=False)
    return Yp @ Vt[:p].T @ np.diag(1 / s[:p]) @ U[:, :p].T  # (ny, ny q + nu)


def stabilise(L):
    for c in range(4):
        lam, W = np.linalg.eig(L)
        if not np.any(np.abs(lam) > 1):
            break
        big = np.abs(lam) > 1
        lam = np.where(big, lam / np.abs(lam) - 10.0 ** (-14 + 2 * c), lam)
        L = np.real(W @ np.diag(lam) @ np.linalg.inv(W))
    return L


def havok_matrix(y, u, q, p, stab=True):
    Pi = _omega(y, u, q, len(y))
    U, s, Vt = np.linalg.svd(Pi, full_matrices=False)
    Vp = Vt[:p].T
    L = Vp[1:].T @ np.linalg.pinv(Vp[:-1].T)
    if stab:
        L = stabilise(L)
    US = U[:, :p] * s[:p]
    AB = US @ L @ np.linalg.pinv(US)
    ny = y.shape[1]
    return AB[:ny]  # newest-output rows: [A part (ny q), B part (nu)]


def score(G, q, y_test, u_test, starts, samples, weights):
    ny = y_test.shape[1]
    n = ny * q
    A = np.zeros((n, n))
    A[:ny] = G[:, :n]
    A[ny:, :-ny] = np.eye(n - ny)
    B = np.zeros((n, u_test.shape[1]))
    B[:ny] = G[:, n:]
    err = np.zeros(ny)
    for s in starts:
        x = np.concatenate([y_test[s - j] for j in range(q)])
        preds = [x[:ny]]
        for k in range(s, s + samples - 1):
            x = A @ x + B @ u_test[k]
            preds.append(x[:ny])
        err += np.mean(np.abs(np.array(preds) - y_test[s:s + samples]), axis=0)
    rho = np.max(np.abs(np.linalg.eigvals(A)))
    return err / len(starts) * weights, rho
