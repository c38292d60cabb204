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

import math
from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..eigen import correct_eigenvalues, largest_magnitude

ABERTH_ITERATIONS = 200


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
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
def _dot_fives(g0, g1, x0, x1, x2, x3, x4, n):
    """_dot_pairs for five rollouts (ten rollouts, the default, take two passes): (g0.x0, g1.x0, ...,
    g1.x4). Ten accumulators still fit the 16 vector registers with the loaded operands."""
    a0 = 0.0
    b0 = 0.0
    a1 = 0.0
    b1 = 0.0
    a2 = 0.0
    b2 = 0.0
    a3 = 0.0
    b3 = 0.0
    a4 = 0.0
    b4 = 0.0
    for m in range(n):
        a0 += g0[m] * x0[m]
        b0 += g1[m] * x0[m]
        a1 += g0[m] * x1[m]
        b1 += g1[m] * x1[m]
        a2 += g0[m] * x2[m]
        b2 += g1[m] * x2[m]
        a3 += g0[m] * x3[m]
        b3 += g1[m] * x3[m]
        a4 += g0[m] * x4[m]
        b4 += g1[m] * x4[m]
    return a0, b0, a1, b1, a2, b2, a3, b3, a4, b4


# Only the dot kernels may reassociate (that is what vectorises them); they stay separate functions
# so that the flag does not spread to the short input loop below, which vectorised would cost a
# tenth of a rollout step in trip-count checks.
@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _advance(G, o, o2, a, b, k, slot, buf, y_test, u_test, err, e):
    """Finish outputs o, o2 of one rollout at time k + 1 from their state parts a, b: add the input
    term, write them into the trajectory buffer at `slot`, add their absolute errors to the
    rollout's accumulators err[e:e + ny]."""
    for i in range(u_test.shape[1]):
        a += G[o, i] * u_test[k, i]
        b += G[o2, i] * u_test[k, i]
    buf[slot + o] = a
    buf[slot + o2] = b
    err[e + o] += abs(a - y_test[k + 1, o])
    if o2 != o:
        err[e + o2] += abs(b - y_test[k + 1, o2])


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _rollouts(G, q, y_test, u_test, starts, samples, weights, buf, runs, err):
    """Mean-absolute error per output, weighted, averaged over rollouts (thesis sec. 4.6.2, eq. 4.20);
    returns the mean over rollouts of the squared per-rollout NMAE (mean over outputs), the second
    moment behind the spread over rollouts.

    Each rollout starts from the measured y at `starts[r]` and the q - 1 samples before it, is fed the
    measured input and its own predictions; `samples` counts the scored samples, the exact first one
    included. The rollouts advance in lockstep, two outputs of five (then two) rollouts per pass over
    the delay window (independent chains keep the CPU busy; an odd output or rollout is paired with
    itself). `buf` is scratch of at least len(starts) * (samples + q) * ny, `runs` of len(starts) * ny
    (each rollout's error sums); `err` (ny,) receives the score.
    """
    ny = y_test.shape[1]
    nu = u_test.shape[1]
    nr = starts.shape[0]
    width = ny * q
    stride = (samples + q) * ny
    for m in range(nr * ny):
        runs[m] = 0.0
    for r in range(nr):
        s = starts[r]
        top = r * stride + (samples - 1) * ny  # slot of time s; time t sits at (s + samples - 1 - t) * ny
        for j in range(q):
            for i in range(ny):
                buf[top + j * ny + i] = y_test[s - j, i]
    gy = np.ascontiguousarray(G[:, nu:])
    for step in range(samples - 1):
        row = (samples - 1 - step) * ny
        r = 0
        while r < nr:
            if nr - r >= 5:
                p0 = r * stride + row
                p1, p2, p3, p4 = p0 + stride, p0 + 2 * stride, p0 + 3 * stride, p0 + 4 * stride
                o = 0
                while o < ny:  # not range(0, ny, 2): its trip count costs an integer division per pass
                    o2 = min(o + 1, ny - 1)
                    a0, b0, a1, b1, a2, b2, a3, b3, a4, b4 = _dot_fives(
                        gy[o], gy[o2], buf[p0:p0 + width], buf[p1:p1 + width], buf[p2:p2 + width],
                        buf[p3:p3 + width], buf[p4:p4 + width], width)
                    _advance(G, o, o2, a0, b0, starts[r] + step, p0 - ny, buf, y_test, u_test, runs, r * ny)
                    _advance(G, o, o2, a1, b1, starts[r + 1] + step, p1 - ny, buf, y_test, u_test, runs, (r + 1) * ny)
                    _advance(G, o, o2, a2, b2, starts[r + 2] + step, p2 - ny, buf, y_test, u_test, runs, (r + 2) * ny)
                    _advance(G, o, o2, a3, b3, starts[r + 3] + step, p3 - ny, buf, y_test, u_test, runs, (r + 3) * ny)
                    _advance(G, o, o2, a4, b4, starts[r + 4] + step, p4 - ny, buf, y_test, u_test, runs, (r + 4) * ny)
                    o += 2
                r += 5
            else:
                r2 = min(r + 1, nr - 1)
                p0, p1 = r * stride + row, r2 * stride + row
                o = 0
                while o < ny:
                    o2 = min(o + 1, ny - 1)
                    a0, b0, a1, b1 = _dot_pairs(gy[o], gy[o2], buf[p0:p0 + width], buf[p1:p1 + width], width)
                    _advance(G, o, o2, a0, b0, starts[r] + step, p0 - ny, buf, y_test, u_test, runs, r * ny)
                    if r2 != r:
                        _advance(G, o, o2, a1, b1, starts[r2] + step, p1 - ny, buf, y_test, u_test, runs, r2 * ny)
                    o += 2
                r += 2
    for o in range(ny):
        err[o] = 0.0
    second = 0.0
    for r in range(nr):
        run = 0.0
        for o in range(ny):
            err[o] += runs[r * ny + o]
            run += runs[r * ny + o] * weights[o]
        run /= samples * ny
        second += run * run
    scale = 1.0 / (nr * samples)
    for o in range(ny):
        err[o] *= weights[o] * scale
    return second / nr


@njit(cache=True, error_model="numpy")
def _radius_lapack(G, q, nu):
    """Largest eigenvalue magnitude of the delay-embedded state matrix built from G's output rows
    (the block companion matrix), by LAPACK."""
    ny = G.shape[0]
    n = ny * q
    comp = np.zeros((n, n))
    comp[:ny] = G[:, nu:]
    for a in range(ny, n):
        comp[a, a - ny] = 1.0
    return largest_magnitude(comp)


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


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _quadratic_horner(poly, mags, n, z, w):
    """For two points z and w: p, p' and Horner's rounding scale sum |c_k| |x|^(n-k) of the real
    polynomial poly (highest power first, degree n >= 2), in real arithmetic, the two recurrences
    interleaved (independent chains). Dividing p by the real quadratic (t - z)(t - conj z) = t^2 - a t - b
    leaves the remainder B1 (t - a) + B0, so p(z) = B1 (z - a) + B0; the quotient s gives
    p'(z) = (z - conj z) s(z) + B1, and s(z) comes the same way (Knuth, TAOCP 4.6.4)."""
    az, bz, sz = 2.0 * z.real, -(z.real * z.real + z.imag * z.imag), abs(z)
    aw, bw, sw = 2.0 * w.real, -(w.real * w.real + w.imag * w.imag), abs(w)
    z2, z1, zd2, zd1 = 0.0, poly[0], 0.0, poly[0]  # B_(k-2), B_(k-1) and the same on the B's, for z
    w2, w1, wd2, wd1 = 0.0, poly[0], 0.0, poly[0]  # ... for w
    zbound = wbound = abs(poly[0])
    # each recurrence adds its older term first, so that only one multiply-add per step waits for
    # the previous step (half the latency of the textbook order)
    for k in range(1, n - 1):
        z2, z1 = z1, (poly[k] + bz * z2) + az * z1
        w2, w1 = w1, (poly[k] + bw * w2) + aw * w1
        zd2, zd1 = zd1, (z1 + bz * zd2) + az * zd1
        wd2, wd1 = wd1, (w1 + bw * wd2) + aw * wd1
        zbound = zbound * sz + mags[k]
        wbound = wbound * sw + mags[k]
    z2, z1 = z1, (poly[n - 1] + bz * z2) + az * z1
    w2, w1 = w1, (poly[n - 1] + bw * w2) + aw * w1
    z0 = (poly[n] + bz * z2) + az * z1
    w0 = (poly[n] + bw * w2) + aw * w1
    zbound = (zbound * sz + mags[n - 1]) * sz + mags[n]
    wbound = (wbound * sw + mags[n - 1]) * sw + mags[n]
    zs, ws = complex(-z.real, z.imag), complex(-w.real, w.imag)  # z - a
    zvalue, wvalue = z1 * zs + z0, w1 * ws + w0
    zslope = complex(0.0, 2.0 * z.imag) * (zd2 * zs + zd1) + z1
    wslope = complex(0.0, 2.0 * w.imag) * (wd2 * ws + wd1) + w1
    return zvalue, zslope, zbound, wvalue, wslope, wbound


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract", "arcp"}, inline="always")
def _repulsion(real, imag, z, first, last):
    """sum of 1 / (z - x_j) over first <= j < last, x_j = real[j] + i imag[j], as conj(gap) / |gap|^2
    (vectorised; the roots split into real and imaginary parts for that)."""
    across, along = 0.0, 0.0
    zr, zi = z.real, z.imag
    for j in range(first, last):
        gr, gi = zr - real[j], zi - imag[j]
        scale = 1.0 / (gr * gr + gi * gi)
        across += gr * scale
        along -= gi * scale
    return complex(across, along)


@njit(cache=True, error_model="numpy", inline="always")
def _divide(a, b):
    """a / b for complex numbers as a conj(b) / |b|^2, without the scaling branches of complex
    division (an overflow only fails the convergence test; the caller then starts over or uses LAPACK)."""
    scale = 1.0 / (b.real * b.real + b.imag * b.imag)
    return complex((a.real * b.real + a.imag * b.imag) * scale, (a.imag * b.real - a.real * b.imag) * scale)


@njit(cache=True, error_model="numpy")
def _aberth(poly, n, roots, cold):
    """All roots of the monic polynomial poly (highest power first, degree n) by Aberth-Ehrlich
    iteration, in place in `roots` (2, >= n: real parts, imaginary parts): from a circle (cold) or
    from the given roots (a
    nearby polynomial's, e.g. the previous rank's). A root is final once |p(z)| (as |Re| + |Im|) is
    within Horner's finite rounding bound (backward error of order eps). False if some root did not
    get there."""
    mags = np.abs(poly[: n + 1])
    if cold:
        # a circle of the roots' geometric mean magnitude |c_n|^(1/n): about 4x fewer sweeps here
        # than a circle enclosing them all
        radius = mags[n] ** (1.0 / n)
        if not 0.0 < radius < np.inf:
            radius = 1.0
        for i in range(n):
            angle = 2.0 * np.pi * i / n + 0.4
            roots[0, i], roots[1, i] = radius * np.cos(angle), radius * np.sin(angle)
    final = np.zeros(n, dtype=np.bool_)
    active = np.empty(n, dtype=np.int64)
    values, slopes, bounds = np.empty(n, dtype=np.complex128), np.empty(n, dtype=np.complex128), np.empty(n)
    tolerance = 4.0 * n * np.finfo(np.float64).eps
    for _ in range(ABERTH_ITERATIONS):
        count = 0
        for i in range(n):
            if not final[i]:
                active[count] = i
                count += 1
        if count == 0:
            return True
        # p and p' at every unfinished root first, two at a time: a root moves only in its own
        # update below, so this is the Gauss-Seidel sweep's evaluation
        for t in range(0, count, 2):
            i, j = active[t], active[min(t + 1, count - 1)]
            values[i], slopes[i], bounds[i], values[j], slopes[j], bounds[j] = _quadratic_horner(
                poly, mags, n, complex(roots[0, i], roots[1, i]), complex(roots[0, j], roots[1, j]))
        for t in range(count):
            i = active[t]
            value, limit = values[i], tolerance * bounds[i]
            if abs(value.real) + abs(value.imag) <= limit < np.inf:
                final[i] = True
                continue
            z = complex(roots[0, i], roots[1, i])
            newton = _divide(value, slopes[i])
            repulsion = _repulsion(roots[0], roots[1], z, 0, i) + _repulsion(roots[0], roots[1], z, i + 1, n)
            z -= _divide(newton, 1.0 - newton * repulsion)
            roots[0, i], roots[1, i] = z.real, z.imag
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
                largest = max(largest, np.hypot(roots[0, i], roots[1, i]))
            if np.isfinite(largest):
                return largest, True
    return _radius_lapack(G, q, nu), False


@njit(cache=True, error_model="numpy")
def numerical_rank(s, rows, cols):
    """How many singular values s (descending) of a rows x cols matrix exceed max(rows, cols) *
    spacing(s_1), the rule of models.dmdc.truncated_svd (MATLAB's rank tolerance)."""
    if s.shape[0] == 0 or not s[0] > 0.0:
        return 0
    floor = max(rows, cols) * math.ldexp(1.0, math.frexp(s[0])[1] - 53)  # spacing(s_1)
    count = 0
    for value in s:
        count += value > floor
    return count


@njit(cache=True, error_model="numpy", parallel=True)
def dmdc_prefix_factors(R, y, u, delays, largest, terms, term_offsets, svals, sval_offsets, pmax):
    """Per delay count q = delays[j] (in parallel): the rank-one terms v_i (u_i^T z) / s_i of G^T
    (eq. 4.10) into terms[term_offsets[j]:] as (pmax_j, ny, c), the singular values into
    svals[sval_offsets[j]:], the usable rank into pmax[j].

    R is the triangular factor of [x_k, y_{k+1}] over k = Q-1..N-2 for the largest delay count
    Q = `largest`; q uses its column prefix plus the rows k = q-1..Q-2 only it can use (one small
    QR), then the SVD of the c x c factor; the usable rank is its numerical_rank.
    """
    N, ny = y.shape
    nu = u.shape[1]
    C = nu + ny * largest
    count = delays.shape[0]
    for h in prange(count):
        # largest and smallest alternately, so that equal halves of the range (how the threads
        # split it) cost about the same
        j = count - 1 - h // 2 if h % 2 == 0 else h // 2
        q = delays[j]
        c = nu + ny * q
        e = largest - q
        top = min(c, R.shape[0])
        B = np.zeros((top + e, c + ny))
        B[:top, :c] = R[:top, :c]
        B[:top, c:] = R[:top, C:C + ny]
        for t in range(e):  # row k = q - 1 + t: [u_k, y_k, ..., y_{k-q+1}, y_{k+1}]
            k = q - 1 + t
            B[top + t, :nu] = u[k]
            for d in range(q):
                B[top + t, nu + d * ny:nu + (d + 1) * ny] = y[k - d]
            B[top + t, c:] = y[k + 1]
        _, Rq = np.linalg.qr(B)
        kk = min(c, Rq.shape[0])
        Rcc = np.zeros((c, c))
        Rcc[:kk] = Rq[:kk, :c]
        z = np.zeros((c, ny))
        z[:kk] = Rq[:kk, c:c + ny]
        Ur, sv, Vrt = np.linalg.svd(Rcc)
        svals[sval_offsets[j]:sval_offsets[j] + c] = sv
        rank = min(numerical_rank(sv, c, N - q), c, N - q)
        pmax[j] = rank
        base = term_offsets[j]
        for i in range(rank):
            for o in range(ny):
                coeff = 0.0
                for m in range(c):
                    coeff += Ur[m, i] * z[m, o]
                coeff /= sv[i]
                for m in range(c):
                    terms[base + (i * ny + o) * c + m] = Vrt[i, m] * coeff


#: the work of a scoring kernel: segment h covers the combinations first[h]..last[h] (exclusive) of
#: delay index pair[h]; bin b (one per thread) runs segments bin_start[b]..bin_start[b+1]; ranks[i],
#: rows[i] give each combination's rank and output row (all int64 arrays)
Segments = namedtuple("Segments", "pair first last bin_start ranks rows")
#: what every combination is scored on: the test outputs and centred inputs, rollout starts per
#: delay index (int64), scored samples per rollout, NMAE weights 1 / range per output
TestData = namedtuple("TestData", "y u starts samples weights")
#: where the scores go, one row per combination: NMAE per output, second moment, spectral radius
Outputs = namedtuple("Outputs", "nmae second radius")


@njit(cache=True, error_model="numpy", parallel=True)
def score_dmdc(terms, term_offsets, dims, segs, test, eigen, out):
    """DMDc: G_p = sum of the first p rank-one terms (thesis eq. 4.10 column by column of the SVD).

    terms[term_offsets[j]:] holds, for delay count index j, the (cmax_j, ny, c_j) terms
    v_i (u_i^T z)^T / s_i in the order of the singular values; dims[j] = (q, c, pmax); `segs` a
    Segments, `test` a TestData, `out` the Outputs (`second`: each combination's second moment of
    the per-rollout NMAE, see _rollouts). With `eigen` false the spectral radius is left NaN.
    """
    seg_pair, seg_first, seg_last, bin_start, ranks, rows = segs
    y_test, u_test, starts, samples, weights = test
    nmae, second, radius = out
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
            runs = np.empty(starts.shape[1] * ny)
            poly, roots = np.empty(n + 1), np.empty((2, n))
            warm = False
            done = 0
            for i in range(seg_first[h], seg_last[h]):
                p = ranks[i]
                while done < p:
                    for o in range(ny):
                        for m in range(c):
                            G[o, m] += T[done, o, m]
                    done += 1
                second[rows[i]] = _rollouts(G, q, y_test, u_test, starts[j], samples, weights, buf, runs, err)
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


@njit(cache=True, error_model="numpy", parallel=True)
def score_havok(factors, factor_offsets, dims, segs, stabilise, test, eigen, out):
    """HAVOK: per combination, Lambda from the shared factors, the optional stabilisation, then the
    output rows of (U S) Lambda (U S)^+ (eq. 4.18) with the exact shift below them.

    factors[factor_offsets[j]:] holds for delay index j, c = dims[j, 1]: M (c, c), last (c,),
    U (c, c) (left singular vectors of [H; u], regressor order), s (c,). `segs`, `test`, `out`
    as in score_dmdc.
    """
    seg_pair, seg_first, seg_last, bin_start, ranks, rows = segs
    y_test, u_test, starts, samples, weights = test
    nmae, second, radius = out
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
            runs = np.empty(starts.shape[1] * ny)
            poly, roots = np.empty(n + 1), np.empty((2, n))
            warm = False
            for i in range(seg_first[h], seg_last[h]):
                p = ranks[i]
                L = havok_lambda(M, last, p)
                if stabilise:
                    L, _ = correct_eigenvalues(L)
                left = U[nu:nu + ny, :p] * s[:p]
                right = np.empty((p, c))
                for a in range(p):
                    for m in range(c):
                        right[a, m] = U[m, a] / s[a]
                G = left @ L @ right
                second[rows[i]] = _rollouts(G, q, y_test, u_test, starts[j], samples, weights, buf, runs, err)
                for o in range(ny):
                    nmae[rows[i], o] = err[o]
                if eigen:
                    radius[rows[i]], warm = _radius(G, q, nu, warm, poly, roots)
                else:
                    radius[rows[i]] = np.nan
