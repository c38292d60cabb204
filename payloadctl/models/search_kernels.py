"""Compiled kernels of the hyperparameter search: build each model from shared factors, roll it out, score it.

Work comes in segments: consecutive ranks of one delay count, computed by one thread in rank order.
A segment's boundaries depend only on the delay count's rank list (see search.segments), so the
scores do not depend on how the segments are spread over threads, processes or machines.

Every kernel uses numpy's error model: a division by zero (coinciding roots, a diverged rollout)
gives inf or NaN, which the convergence tests and scores carry, instead of raising inside a thread.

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

# LAPACK dgeev from SciPy's Cython LAPACK (numba loads SciPy's LAPACK anyway), bound by symbol name
# so that compiled code can be cached; numba's own np.linalg.eigvals refuses complex eigenvalues of
# a real matrix
llvm.add_symbol("payloadctl_dgeev", get_cython_function_address("scipy.linalg.cython_lapack", "dgeev"))
_dgeev = types.ExternalFunction("payloadctl_dgeev", types.void(*[types.voidptr] * 14))

ABERTH_ITERATIONS = 200


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def _dot_pairs(g0, g1, x0, x1, n):
    """(g0.x0, g1.x0, g0.x1, g1.x1) over m < n: two output rows against two rollouts' states in one
    pass, reassociated freely (vectorised); rounding differs from BLAS only at 1e-16."""
    a = 0.0
    b = 0.0
    c = 0.0
    d = 0.0
    for m in range(n):
        a += g0[m] * x0[m]
        b += g1[m] * x0[m]
        c += g0[m] * x1[m]
        d += g1[m] * x1[m]
    return a, b, c, d


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _rollouts(G, q, y_test, u_test, starts, samples, weights, buf, err):
    """Mean-absolute error per output, weighted, averaged over rollouts (thesis sec. 4.6.2, eq. 4.20).

    Each rollout starts from the measured y at `starts[r]` and the q - 1 samples before it, is fed the
    measured input and its own predictions; `samples` counts the scored samples, the exact first one
    included. The rollouts advance in lockstep, two rollouts and two outputs per pass (independent
    chains keep the CPU busy; an odd one out is paired with itself). `buf` is scratch of at least
    len(starts) * (samples + q) * ny; `err` (ny,) receives the score.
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
        row = (samples - 1 - step) * ny
        for r in range(0, nr, 2):
            r2 = min(r + 1, nr - 1)
            k, k2 = starts[r] + step, starts[r2] + step
            pos, pos2 = r * stride + row, r2 * stride + row
            for o in range(0, ny, 2):
                o2 = min(o + 1, ny - 1)
                a, b, c, d = _dot_pairs(gy[o], gy[o2], buf[pos:pos + width], buf[pos2:pos2 + width], width)
                for i in range(nu):
                    a += G[o, i] * u_test[k, i]
                    b += G[o2, i] * u_test[k, i]
                    c += G[o, i] * u_test[k2, i]
                    d += G[o2, i] * u_test[k2, i]
                buf[pos - ny + o] = a
                buf[pos - ny + o2] = b
                buf[pos2 - ny + o] = c
                buf[pos2 - ny + o2] = d
                err[o] += abs(a - y_test[k + 1, o])
                if o2 != o:
                    err[o2] += abs(b - y_test[k + 1, o2])
                if r2 != r:
                    err[o] += abs(c - y_test[k2 + 1, o])
                    if o2 != o:
                        err[o2] += abs(d - y_test[k2 + 1, o2])
    scale = 1.0 / (nr * samples)
    for o in range(ny):
        err[o] *= weights[o] * scale


@njit(cache=True, error_model="numpy")
def _radius_lapack(G, q, nu):
    """Largest eigenvalue magnitude of the delay-embedded state matrix built from G's output rows:
    LAPACK dgeev (eigenvalues only) on the block companion matrix; NaN if it fails."""
    ny = G.shape[0]
    n = ny * q
    comp = np.zeros(n * n)  # column-major: entry (a, b) at b * n + a
    for o in range(ny):
        for m in range(n):
            comp[m * n + o] = G[o, nu + m]
    for a in range(ny, n):
        comp[(a - ny) * n + a] = 1.0
    work = np.empty(8 * n)
    jobs = np.array([ord("N")], dtype=np.uint8)
    dims = np.array([n, n, 1, 1, work.shape[0] - 2 * n, 0], dtype=np.int32)
    wr, wi, rest = work[:n], work[n:2 * n], work[2 * n:]
    dummy = np.empty(1)
    _dgeev(jobs.ctypes, jobs.ctypes, dims[0:].ctypes, comp.ctypes, dims[1:].ctypes, wr.ctypes, wi.ctypes,
           dummy.ctypes, dims[2:].ctypes, dummy.ctypes, dims[3:].ctypes, rest.ctypes, dims[4:].ctypes,
           dims[5:].ctypes)
    if dims[5] != 0:
        return np.nan
    largest = 0.0
    for a in range(n):
        largest = max(largest, np.hypot(wr[a], wi[a]))
    return largest


@njit(cache=True, error_model="numpy")
def _characteristic(G, q, nu, poly):
    """Coefficients, highest power first, of det(z^q I - sum_j A_j z^(q-j)) with A_j = G[:, nu + (j-1) ny:
    nu + j ny]: the characteristic polynomial (monic, degree ny q) of the delay-embedded state matrix.
    ny is 1 or 2 (for two outputs, the product of the 2 x 2 polynomial matrix's entries)."""
    ny = G.shape[0]
    n = ny * q
    poly[: n + 1] = 0.0
    poly[0] = 1.0
    if ny == 1:
        for j in range(1, q + 1):
            poly[j] = -G[0, nu + j - 1]
        return
    p = np.zeros((4, q + 1))  # entries 00, 01, 10, 11
    p[0, 0] = 1.0
    p[3, 0] = 1.0
    for j in range(1, q + 1):
        at = nu + (j - 1) * 2
        p[0, j], p[1, j] = -G[0, at], -G[0, at + 1]
        p[2, j], p[3, j] = -G[1, at], -G[1, at + 1]
    poly[0] = 0.0
    for a in range(q + 1):
        for b in range(q + 1):
            poly[a + b] += p[0, a] * p[3, b] - p[1, a] * p[2, b]


@njit(cache=True, error_model="numpy", inline="always")
def _value_and_slope(poly, mags, n, z):
    """p(z), p'(z) and Horner's rounding scale sum |c_k| |z|^(n-k) of the real polynomial poly (highest
    power first, degree n >= 2), in real arithmetic: dividing p by the real quadratic (t - z)(t - conj z)
    = t^2 - a t - b leaves the remainder B1 (t - a) + B0, so p(z) = B1 (z - a) + B0; the quotient
    s gives p'(z) = (z - conj z) s(z) + B1, and s(z) comes the same way (Knuth, TAOCP 4.6.4)."""
    a, b, size = 2.0 * z.real, -(z.real * z.real + z.imag * z.imag), abs(z)
    b2, b1 = 0.0, poly[0]  # quotient recurrence B_k = c_k + a B_(k-1) + b B_(k-2)
    d2, d1 = 0.0, poly[0]  # the same on the B's (up to k = n - 2)
    bound = abs(poly[0])
    for k in range(1, n - 1):
        b2, b1 = b1, poly[k] + a * b1 + b * b2
        d2, d1 = d1, b1 + a * d1 + b * d2
        bound = bound * size + mags[k]
    b2, b1 = b1, poly[n - 1] + a * b1 + b * b2
    b0 = poly[n] + a * b1 + b * b2
    bound = (bound * size + mags[n - 1]) * size + mags[n]
    w = complex(-z.real, z.imag)  # z - a
    value = b1 * w + b0
    slope = complex(0.0, 2.0 * z.imag) * (d2 * w + d1) + b1
    return value, slope, bound


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"}, inline="always")
def _repulsion(roots, z, first, last):
    """sum of 1 / (z - roots[j]) over first <= j < last, as conj(gap) / |gap|^2 (vectorised)."""
    across, along = 0.0, 0.0
    for j in range(first, last):
        gr, gi = z.real - roots[j].real, z.imag - roots[j].imag
        scale = 1.0 / (gr * gr + gi * gi)
        across += gr * scale
        along -= gi * scale
    return complex(across, along)


@njit(cache=True, error_model="numpy")
def _aberth(poly, n, roots, cold):
    """All roots of the monic polynomial poly (highest power first, degree n) by Aberth-Ehrlich
    iteration, in place in `roots`: from a circle enclosing them (cold) or from the given roots (a
    nearby polynomial's, e.g. the previous rank's). A root is final once |p(z)| is within Horner's
    rounding bound (backward error of order eps). False if some root did not get there."""
    mags = np.abs(poly[: n + 1])
    if cold:
        radius = 0.0
        for k in range(1, n + 1):
            radius = max(radius, mags[k] ** (1.0 / k))  # Fujiwara-type bound, up to a factor 2
        for i in range(n):
            roots[i] = radius * np.exp(1j * (2.0 * np.pi * i / n + 0.4))
    final = np.zeros(n, dtype=np.bool_)
    tolerance = 4.0 * n * np.finfo(np.float64).eps
    for _ in range(ABERTH_ITERATIONS):
        moving = 0
        for i in range(n):
            if final[i]:
                continue
            z = roots[i]
            value, slope, bound = _value_and_slope(poly, mags, n, z)
            if abs(value) <= tolerance * bound:
                final[i] = True
                continue
            moving += 1
            newton = value / slope
            repulsion = _repulsion(roots, z, 0, i) + _repulsion(roots, z, i + 1, n)
            roots[i] = z - newton / (1.0 - newton * repulsion)
        if moving == 0:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _radius(G, q, nu, warm, poly, roots):
    """(largest eigenvalue magnitude of the delay-embedded state matrix, roots usable as the next warm start).

    One or two outputs: the characteristic polynomial's roots by Aberth iteration, O((ny q)^2) per
    iteration and few iterations from the previous rank's roots (`warm`; from a circle if that
    fails). More outputs, or no convergence: LAPACK on the block companion matrix, O((ny q)^3).
    """
    ny = G.shape[0]
    n = ny * q
    if ny <= 2 and n >= 2:
        _characteristic(G, q, nu, poly)
        if _aberth(poly, n, roots, not warm) or (warm and _aberth(poly, n, roots, True)):
            largest = 0.0
            for i in range(n):
                largest = max(largest, abs(roots[i]))
            if np.isfinite(largest):
                return largest, True
    return _radius_lapack(G, q, nu), False


@njit(cache=True, error_model="numpy", parallel=True)
def score_dmdc(terms, term_offsets, dims, seg_pair, seg_first, seg_last, bin_start, ranks, rows,
               y_test, u_test, starts, samples, weights, eigen, nmae, radius):
    """DMDc: G_p = sum of the first p rank-one terms (thesis eq. 4.10 column by column of the SVD).

    terms[term_offsets[j]:] holds, for delay count index j, the (cmax_j, ny, c_j) terms
    v_i (u_i^T z)^T / s_i in the order of the singular values. Segment h covers the combinations
    seg_first[h]..seg_last[h] (exclusive) of delay index seg_pair[h]; bin b (one per thread) runs
    segments bin_start[b]..bin_start[b+1]. `ranks[i]`, `rows[i]` give each combination's rank and
    output row; dims[j] = (q, c, pmax); starts[j] the rollout starts for delay index j. With `eigen`
    false the spectral radius is left NaN.
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    for b in prange(bin_start.shape[0] - 1):
        for h in range(bin_start[b], bin_start[b + 1]):
            j = seg_pair[h]
            q, c, pmax = dims[j, 0], dims[j, 1], dims[j, 2]
            n = ny * q
            T = terms[term_offsets[j]:term_offsets[j] + pmax * ny * c].reshape((pmax, ny, c))
            G = np.zeros((ny, c))
            buf = np.empty(starts.shape[1] * (samples + q) * ny)
            err = np.empty(ny)
            poly, roots = np.empty(n + 1), np.empty(n, dtype=np.complex128)
            warm = False
            done = 0
            for i in range(seg_first[h], seg_last[h]):
                p = ranks[i]
                while done < p:
                    for o in range(ny):
                        for m in range(c):
                            G[o, m] += T[done, o, m]
                    done += 1
                _rollouts(G, q, y_test, u_test, starts[j], samples, weights, buf, err)
                for o in range(ny):
                    nmae[rows[i], o] = err[o]
                if eigen:
                    radius[rows[i]], warm = _radius(G, q, nu, warm, poly, roots)
                else:
                    radius[rows[i]] = np.nan


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy", parallel=True)
def score_havok(factors, factor_offsets, dims, seg_pair, seg_first, seg_last, bin_start, ranks, rows,
                stabilise, y_test, u_test, starts, samples, weights, eigen, nmae, radius):
    """HAVOK: per combination, Lambda from the shared factors, the optional stabilisation, then the
    output rows of (U S) Lambda (U S)^+ (eq. 4.18) with the exact shift below them.

    factors[factor_offsets[j]:] holds for delay index j, c = dims[j, 1]: M (c, c), last (c,),
    U (c, c) (left singular vectors of [H; u], regressor order), s (c,). Segments and bins as in
    score_dmdc.
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    for b in prange(bin_start.shape[0] - 1):
        for h in range(bin_start[b], bin_start[b + 1]):
            j = seg_pair[h]
            q, c = dims[j, 0], dims[j, 1]
            n = ny * q
            base = factor_offsets[j]
            M = factors[base:base + c * c].reshape((c, c))
            last = factors[base + c * c:base + c * c + c]
            U = factors[base + c * c + c:base + 2 * c * c + c].reshape((c, c))
            s = factors[base + 2 * c * c + c:base + 2 * c * c + 2 * c]
            buf = np.empty(starts.shape[1] * (samples + q) * ny)
            err = np.empty(ny)
            poly, roots = np.empty(n + 1), np.empty(n, dtype=np.complex128)
            warm = False
            for i in range(seg_first[h], seg_last[h]):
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
                if eigen:
                    radius[rows[i]], warm = _radius(G, q, nu, warm, poly, roots)
                else:
                    radius[rows[i]] = np.nan
