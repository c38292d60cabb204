"""The shared factorisations (thesis sec. 4.6.8): one QR per training length serves every delay
count q and rank p (module docstring of payloadctl.models.search), and the ranks a combination
allows (methods.DelayMethod.output_rows builds a combination's G = [B, A, A_d] from these factors)."""

from __future__ import annotations

import numpy as np

from ...errors import DataError
from . import kernels

def _regressors(y: np.ndarray, u: np.ndarray, first: int, last: int, q: int) -> np.ndarray:
    """Rows k = first..last-1 of [u_k, y_k, y_{k-1}, ..., y_{k-q+1}] (needs k >= q - 1)."""
    n = last - first
    ny, nu = y.shape[1], u.shape[1]
    X = np.empty((n, nu + ny * q))
    X[:, :nu] = u[first:last]
    for j in range(q):
        X[:, nu + j * ny:nu + (j + 1) * ny] = y[first - j:last - j]
    return X


def _ranks_for(q: int, ranks, ny: int, nu: int, n_train: int, method, numerical: int) -> list[int]:
    """The ranks of `ranks(q)` that `method` (methods.DelayMethod) allows on `n_train` samples, at
    most the factorisation's `numerical` rank."""
    top = min(method.rank_limit(q, ny, nu, n_train), numerical)
    candidates = ranks(q)  # a range of step 1
    return list(range(max(candidates.start, 1), min(candidates.stop, top + 1)))


def dmdc_blocks(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """The DMDc factors of every delay count (sorted), as the kernels take them: (delays, terms,
    term_offsets, svals, sval_offsets, pmax); delay index j's rank-one terms of G^T (eq. 4.10), in
    singular-value order, are terms[term_offsets[j]:] as (pmax[j], ny, c_j) (G_p = sum of the first
    p), its singular values svals[sval_offsets[j]:][:c_j]. Columns of Omega are k = q-1..N-2 (0-based)
    with target y_{k+1} (thesis-protocol.md step 7).
    """
    N, ny = y.shape
    nu = u.shape[1]
    order = np.array(sorted(set(int(q) for q in delays)), dtype=np.int64)
    Q = int(order[-1]) if largest is None else int(largest)
    if N - Q < 1:
        raise DataError(f"{N} training samples are too few for {Q} delays")
    main = _regressors(y, u, Q - 1, N - 1, Q)
    R = np.ascontiguousarray(np.linalg.qr(np.hstack([main, y[Q:N]]), mode="r"))
    widths = nu + ny * order
    term_offsets = np.concatenate([[0], np.cumsum(widths * ny * widths)]).astype(np.int64)
    sval_offsets = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)
    terms, svals = np.zeros(term_offsets[-1]), np.zeros(sval_offsets[-1])
    pmax = np.zeros(len(order), dtype=np.int64)
    for j, q in enumerate(order.tolist()):
        block, s = _prefix_terms(R, y, u, q, Q)
        terms[term_offsets[j]:term_offsets[j] + block.size] = block.ravel()
        svals[sval_offsets[j]:sval_offsets[j] + len(s)] = s
        pmax[j] = len(block)
    return order, terms, term_offsets[:-1], svals, sval_offsets[:-1], pmax


def _prefix_terms(R: np.ndarray, y: np.ndarray, u: np.ndarray, q: int, Q: int) -> tuple[np.ndarray, np.ndarray]:
    """(terms (pmax, ny, c), s (c,)) of delay count q: the rank-one terms v_i (u_i^T z) / s_i of G^T
    (eq. 4.10) up to the usable rank pmax (numerical_rank), and the singular values. R is the
    triangular factor of [x_k, y_{k+1}] over k = Q-1..N-2 for the largest delay count Q; q uses its
    column prefix plus the rows k = q-1..Q-2 only it can use (one small QR), then the SVD of the
    c x c factor."""
    N, ny = y.shape
    nu = u.shape[1]
    C, c = nu + ny * Q, nu + ny * q
    top = min(c, R.shape[0])
    B = np.vstack([np.hstack([R[:top, :c], R[:top, C:C + ny]]),
                   np.hstack([_regressors(y, u, q - 1, Q - 1, q), y[q:Q]])])  # rows k = q-1..Q-2: target y_{k+1}
    Rq = np.linalg.qr(B, mode="r")
    kk = min(c, Rq.shape[0])
    Rcc, z = np.zeros((c, c)), np.zeros((c, ny))
    Rcc[:kk], z[:kk] = Rq[:kk, :c], Rq[:kk, c:c + ny]
    Ur, s, Vrt = np.linalg.svd(Rcc)
    rank = min(kernels.numerical_rank(s, c, N - q), c, N - q)
    coeff = (Ur[:, :rank].T @ z) / s[:rank, None]  # (rank, ny)
    return coeff[:, :, None] * Vrt[:rank, None, :], s


def dmdc_factors(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """Per delay count: the rank-one terms of G^T (eq. 4.10) in singular-value order, and the singular
    values: {q: (terms (pmax, ny, c), s)} where G_p = sum of the first p terms (see dmdc_blocks)."""
    ny, nu = y.shape[1], u.shape[1]
    order, terms, term_offsets, svals, sval_offsets, pmax = dmdc_blocks(y, u, delays, largest)
    out = {}
    for j, q in enumerate(order):
        c = nu + ny * int(q)
        block = terms[term_offsets[j]:term_offsets[j] + pmax[j] * ny * c].reshape(pmax[j], ny, c)
        out[int(q)] = (block, svals[sval_offsets[j]:sval_offsets[j] + c])
    return out


def havok_factors(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """Per delay count: M = V2^T V1 over all modes (eq. 4.16-4.17), the last row of V, U and s of [H; u].

    Columns of [H; u] are k = q-1..N-1 (0-based; thesis-protocol.md step 8). Returns
    {q: (M (c, c), last (c,), U (c, c), s (c,), pmax)}.
    """
    N, ny = y.shape
    nu = u.shape[1]
    Q = max(delays) if largest is None else largest
    if N - Q + 1 < 2:
        raise DataError(f"{N} training samples are too few for {Q} delays")
    main = _regressors(y, u, Q - 1, N, Q)
    Q1, R1 = np.linalg.qr(main, mode="reduced")
    lag = Q1[1:].T @ Q1[:-1]  # sum_t Q1[t]^T Q1[t-1]
    out = {}
    for q in sorted(delays):
        c = nu + ny * q
        e = Q - q
        r = min(c, R1.shape[0])
        extra = _regressors(y, u, q - 1, Q - 1, q)  # rows k = q-1..Q-2, the earliest in time
        B = np.vstack([extra, R1[:r, :c]])
        Qs, Rq = np.linalg.qr(B, mode="reduced")
        # K = W[1:]^T W[:-1] with W = blockdiag(I_e, Q1[:, :c]) in time order (extra rows first)
        K = np.zeros((e + r, e + r))
        for t in range(1, e):
            K[t, t - 1] = 1.0
        if e > 0:
            K[e:, e - 1] = Q1[0, :r]
        K[e:, e:] = lag[:r, :r]
        Cq = Qs.T @ K @ Qs
        last_q = Q1[-1, :r] @ Qs[e:]  # last row of Qf = W Qs
        k = Rq.shape[0]
        Rcc = np.zeros((c, c))
        Rcc[:k] = Rq[:k, :c]
        Ur, s, Vrt = np.linalg.svd(Rcc)
        Cfull = np.zeros((c, c))
        Cfull[:Cq.shape[0], :Cq.shape[1]] = Cq
        lastfull = np.zeros(c)
        lastfull[:last_q.shape[0]] = last_q
        M = Ur.T @ Cfull @ Ur  # V2^T V1 with V = Qf Ur
        last = lastfull @ Ur
        w = N - q + 1
        pmax = min(kernels.numerical_rank(s, c, w), c, w - 1)
        out[q] = (M, last, np.ascontiguousarray(Vrt.T), s, pmax)
    return out
