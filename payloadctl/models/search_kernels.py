"""Compiled kernels of the hyperparameter search: build each model from shared factors, roll it out, score it.

Every combination is computed by one thread from start to end in a fixed order, so the scores do
not depend on how the combinations are split over threads, processes or machines.

Coefficient layout (both methods): the prediction y_{k+1} = G x_k with the regressor
x_k = [u_k, y_k, y_{k-1}, ..., y_{k-q+1}] (inputs first, so every smaller q is a column prefix).
A trajectory buffer holds the outputs newest-first, so x_k's output part is one contiguous slice
and the delay shift is exact (values are never moved, only written once).
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numpy as np
from numba import njit, prange, types
from numba.extending import get_cython_function_address

# LAPACK dgeev from SciPy's Cython LAPACK, bound by symbol name so that compiled code can be cached
llvm.add_symbol("payloadctl_dgeev", get_cython_function_address("scipy.linalg.cython_lapack", "dgeev"))
_dgeev = types.ExternalFunction("payloadctl_dgeev", types.void(*[types.voidptr] * 14))


@njit(cache=True, fastmath=True, inline="always")
def _dot(a, b, n):
    """sum a[m] b[m], m < n, reassociated freely (vectorised); rounding differs from BLAS only at 1e-16."""
    acc = 0.0
    for m in range(n):
        acc += a[m] * b[m]
    return acc


@njit(cache=True, fastmath={"reassoc", "contract"})
def _rollouts(G, q, y_test, u_test, starts, samples, weights, buf, err):
    """Mean-absolute error per output, weighted, averaged over rollouts (thesis sec. 4.6.2, eq. 4.20).

    Each rollout starts from the measured y at `starts[r]` and the q - 1 samples before it, is fed the
    measured input and its own predictions; `samples` counts the scored samples, the exact first one
    included. The rollouts advance in lockstep (independent chains keep the CPU busy). `buf` is
    scratch of at least len(starts) * (samples + q) * ny; `err` (ny,) receives the score.
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    nr = starts.shape[0]
    width = ny * q
    stride = (samples + q) * ny
    for o in range(ny):
        err[o] = 0.0
    for r in range(nr):
        s = starts[r]
        top = r * stride + (samples - 1) * ny  # slot of time s; time t sits at (s + samples - 1 - t) * ny
        for j in range(q):
            for i in range(ny):
                buf[top + j * ny + i] = y_test[s - j, i]
    gy = np.ascontiguousarray(G[:, nu:])
    for step in range(samples - 1):
        for r in range(nr):
            k = starts[r] + step
            pos = r * stride + (samples - 1 - step) * ny
            nxt = pos - ny
            for o in range(ny):
                acc = 0.0
                for i in range(nu):
                    acc += G[o, i] * u_test[k, i]
                acc += _dot(gy[o], buf[pos:pos + width], width)
                buf[nxt + o] = acc
                err[o] += abs(acc - y_test[k + 1, o])
    scale = 1.0 / (nr * samples)
    for o in range(ny):
        err[o] *= weights[o] * scale


@njit(cache=True)
def _spectral_radius(G, q, ny, nu, comp, work):
    """Largest eigenvalue magnitude of the delay-embedded state matrix built from G's output rows.

    LAPACK dgeev (eigenvalues only) on the companion matrix; `comp` scratch (n*n), `work` scratch (>= 6n).
    """
    n = ny * q
    comp[: n * n] = 0.0
    # column-major: entry (a, b) at b * n + a
    for o in range(ny):
        for m in range(n):
            comp[m * n + o] = G[o, nu + m]
    for a in range(ny, n):
        comp[(a - ny) * n + a] = 1.0
    jobs = np.array([ord("N")], dtype=np.uint8)
    dims = np.array([n, n, 1, 1, work.shape[0] - 2 * n, 0], dtype=np.int32)
    wr = work[:n]
    wi = work[n:2 * n]
    rest = work[2 * n:]
    dummy = np.empty(1)
    _dgeev(jobs.ctypes, jobs.ctypes, dims[0:].ctypes, comp.ctypes, dims[1:].ctypes, wr.ctypes, wi.ctypes,
           dummy.ctypes, dims[2:].ctypes, dummy.ctypes, dims[3:].ctypes, rest.ctypes, dims[4:].ctypes,
           dims[5:].ctypes)
    if dims[5] != 0:
        return np.nan
    largest = 0.0
    for a in range(n):
        mag = np.hypot(wr[a], wi[a])
        if mag > largest:
            largest = mag
    return largest


@njit(cache=True, parallel=True)
def score_dmdc(terms, term_offsets, dims, chunk_pair, chunk_first, chunk_last, ranks, rows,
               y_test, u_test, starts, samples, weights, eigen, nmae, radius):
    """DMDc: G_p = sum of the first p rank-one terms (thesis eq. 4.10 column by column of the SVD).

    terms[term_offsets[j]:] holds, for delay count index j, the (cmax_j, ny, c_j) terms
    v_i (u_i^T z)^T / s_i in the order of the singular values. A chunk covers the combinations
    chunk_first..chunk_last (exclusive) of one delay index; `ranks[i]`, `rows[i]` give each
    combination's rank and output row. dims[j] = (q, c, pmax); starts[j] the rollout starts for
    delay index j. With `eigen` false the spectral radius (an O((ny q)^3) eigenvalue problem per
    combination, the dominant cost for large q) is left NaN.
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    for h in prange(chunk_pair.shape[0]):
        j = chunk_pair[h]
        q = dims[j, 0]
        c = dims[j, 1]
        pmax = dims[j, 2]
        T = terms[term_offsets[j]:term_offsets[j] + pmax * ny * c].reshape((pmax, ny, c))
        G = np.zeros((ny, c))
        buf = np.empty(starts.shape[1] * (samples + q) * ny)
        err = np.empty(ny)
        comp = np.empty(ny * q * ny * q)
        work = np.empty(8 * ny * q)
        done = 0
        for i in range(chunk_first[h], chunk_last[h]):
            p = ranks[i]
            while done < p:
                for o in range(ny):
                    for m in range(c):
                        G[o, m] += T[done, o, m]
                done += 1
            _rollouts(G, q, y_test, u_test, starts[j], samples, weights, buf, err)
            for o in range(ny):
                nmae[rows[i], o] = err[o]
            radius[rows[i]] = _spectral_radius(G, q, ny, nu, comp, work) if eigen else np.nan


@njit(cache=True)
def havok_lambda(M, last, p):
    """Lambda = V2 pinv(V1) (eq. 4.17) for the first p modes, from M = V2^T V1 over all modes and
    the last row `last` of V (so V1^T V1 = I - last last^T, inverted by Sherman-Morrison)."""
    Mp = M[:p, :p].copy()
    lp = last[:p].copy()
    Ml = Mp @ lp
    d = 1.0 - np.dot(lp, lp)
    for a in range(p):
        for b in range(p):
            Mp[a, b] += Ml[a] * lp[b] / d
    return Mp


@njit(cache=True)
def havok_stabilise(L):
    """The thesis code's eigenvalue correction (thesis-protocol.md step 8): up to 4 passes, each
    eigenvalue outside the unit circle moved to lambda/|lambda| - 10^(-14 + 2c), matrix rebuilt
    from its eigendecomposition, real part kept."""
    p = L.shape[0]
    for c in range(4):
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
    return L


@njit(cache=True, parallel=True)
def score_havok(factors, factor_offsets, dims, chunk_pair, chunk_first, chunk_last, ranks, rows,
                stabilise, y_test, u_test, starts, samples, weights, eigen, nmae, radius):
    """HAVOK: per combination, Lambda from the shared factors, the optional stabilisation, then the
    output rows of (U S) Lambda (U S)^+ (eq. 4.18) with the exact shift below them.

    factors[factor_offsets[j]:] holds for delay index j, c = dims[j, 1]: M (c, c), last (c,),
    U (c, c) (left singular vectors of [H; u], regressor order), s (c,).
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    for h in prange(chunk_pair.shape[0]):
        j = chunk_pair[h]
        q = dims[j, 0]
        c = dims[j, 1]
        base = factor_offsets[j]
        M = factors[base:base + c * c].reshape((c, c))
        last = factors[base + c * c:base + c * c + c]
        U = factors[base + c * c + c:base + 2 * c * c + c].reshape((c, c))
        s = factors[base + 2 * c * c + c:base + 2 * c * c + 2 * c]
        buf = np.empty(starts.shape[1] * (samples + q) * ny)
        err = np.empty(ny)
        comp = np.empty(ny * q * ny * q)
        work = np.empty(8 * ny * q)
        for i in range(chunk_first[h], chunk_last[h]):
            p = ranks[i]
            L = havok_lambda(M, last, p)
            if stabilise:
                L = havok_stabilise(L)
            left = U[nu:nu + ny, :p] * s[:p]
            right = np.empty((p, c))
            for a in range(p):
                for m in range(c):
                    right[a, m] = U[m, a] / s[a]
            G = left @ L @ right
            _rollouts(G, q, y_test, u_test, starts[j], samples, weights, buf, err)
            for o in range(ny):
                nmae[rows[i], o] = err[o]
            radius[rows[i]] = _spectral_radius(G, q, ny, nu, comp, work) if eigen else np.nan
