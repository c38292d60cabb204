/* The compiled kernels of payloadctl (models.native builds this file with the system C compiler at
 * first use and loads it with ctypes): the search's rollout scores and spectral radii
 * (models.search.kernels), the delay-model rollouts and the rows refinement's Jacobian
 * (models.fast_rollout). Each is the fast copy of a numpy function, tested against it.
 *
 * Arrays are C-contiguous float64 / int64. Every kernel follows IEEE arithmetic (no -ffast-math):
 * a division by zero or a diverged rollout gives inf or NaN, which the scores carry. Only the dot
 * products reassociate (four lanes; omp simd in the radius), which vectorises them (rounding at 1e-16).
 *
 * Delay-model layout: output rows G = [B, A, A_d] (ny, nu + ny q), the regressor
 * x_k = [u_k, y_k, ..., y_{k-q+1}]; a trajectory buffer holds the outputs newest-first, so the
 * state is one contiguous slice and the delay shift moves no values.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <float.h>
#ifdef _OPENMP
#include <omp.h>
#endif

typedef int64_t i64;
typedef double v4 __attribute__((vector_size(32)));  /* four doubles: one AVX register (two SSE ones) */

static inline v4 load4(const double *p)
{
    v4 v;
    memcpy(&v, p, sizeof v);  /* unaligned */
    return v;
}

static inline double hsum(v4 v) { return (v[0] + v[2]) + (v[1] + v[3]); }

/* Keep a loaded vector in a register: gcc would fold the load into both of its multiply-adds,
 * two loads where one does (the dot products are load-bound on two load ports). */
#if defined(__x86_64__) || defined(__i386__)
#define IN_REGISTER(x) __asm__("" : "+x"(x))
#else
#define IN_REGISTER(x) ((void)0)
#endif

#define ABERTH_ITERATIONS 200

/* ---------------------------------------------------------------- rollout score (eq. 4.20) */

static inline __attribute__((always_inline)) void advance(const double *restrict G, i64 c, i64 nu, i64 ny, i64 o,
                                                          i64 o2, double a, double b, i64 k, i64 slot,
                                                          double *restrict buf, const double *restrict y,
                                                          const double *restrict u, double *restrict runs, i64 e)
{
    for (i64 i = 0; i < nu; i++) {
        a += G[o * c + i] * u[k * nu + i];
        b += G[o2 * c + i] * u[k * nu + i];
    }
    buf[slot + o] = a;
    buf[slot + o2] = b;
    runs[e + o] += fabs(a - y[(k + 1) * ny + o]);
    if (o2 != o)
        runs[e + o2] += fabs(b - y[(k + 1) * ny + o2]);
}

/* models.search.kernels.rollout_score: the mean-absolute error per output, weighted, averaged over
 * rollouts, into err (ny); returns the mean over rollouts of the squared per-rollout NMAE. Rollout r
 * starts from the measured y at starts[r] (and the q - 1 samples before it), fed the measured input
 * and its own predictions; `samples` counts the scored samples, the exact first one included.
 * Five (then two) rollouts advance in lockstep, two outputs per pass over the delay window.
 * buf: scratch of nr (samples + q) ny, runs: of nr ny. */
__attribute__((optimize("no-tree-vectorize")))  /* its dot products are vectorised by hand; gcc's own
                                                    vectorising of the rest costs a tenth */
double rollout_score(const double *restrict G, i64 ny, i64 nu, i64 q, const double *restrict y,
                     const double *restrict u, const i64 *restrict starts, i64 nr, i64 samples,
                     const double *restrict weights, double *restrict buf, double *restrict runs, double *restrict err)
{
    const i64 width = ny * q, stride = (samples + q) * ny, c = nu + width;
    for (i64 m = 0; m < nr * ny; m++)
        runs[m] = 0.0;
    for (i64 r = 0; r < nr; r++) {
        i64 s = starts[r], top = r * stride + (samples - 1) * ny;
        for (i64 j = 0; j < q; j++)
            for (i64 i = 0; i < ny; i++)
                buf[top + j * ny + i] = y[(s - j) * ny + i];
    }
    for (i64 step = 0; step < samples - 1; step++) {
        i64 row = (samples - 1 - step) * ny;
        i64 r = 0;
        while (r < nr) {
            if (nr - r >= 5) {
                i64 p0 = r * stride + row;
                const double *x0 = buf + p0, *x1 = x0 + stride, *x2 = x1 + stride, *x3 = x2 + stride,
                             *x4 = x3 + stride;
                for (i64 o = 0; o < ny; o += 2) {
                    i64 o2 = o + 1 < ny ? o + 1 : ny - 1;
                    const double *g0 = G + o * c + nu, *g1 = G + o2 * c + nu;
                    v4 A0 = {0}, B0 = {0}, A1 = {0}, B1 = {0}, A2 = {0}, B2 = {0}, A3 = {0}, B3 = {0}, A4 = {0},
                       B4 = {0};
                    i64 m = 0;
                    for (; m + 4 <= width; m += 4) {  /* four lanes: the sums reassociate (1e-16) */
                        v4 h0 = load4(g0 + m), h1 = load4(g1 + m), x;
                        x = load4(x0 + m); IN_REGISTER(x); A0 += h0 * x; B0 += h1 * x;
                        x = load4(x1 + m); IN_REGISTER(x); A1 += h0 * x; B1 += h1 * x;
                        x = load4(x2 + m); IN_REGISTER(x); A2 += h0 * x; B2 += h1 * x;
                        x = load4(x3 + m); IN_REGISTER(x); A3 += h0 * x; B3 += h1 * x;
                        x = load4(x4 + m); IN_REGISTER(x); A4 += h0 * x; B4 += h1 * x;
                    }
                    double a0 = hsum(A0), b0 = hsum(B0), a1 = hsum(A1), b1 = hsum(B1), a2 = hsum(A2), b2 = hsum(B2),
                           a3 = hsum(A3), b3 = hsum(B3), a4 = hsum(A4), b4 = hsum(B4);
                    for (; m < width; m++) {
                        a0 += g0[m] * x0[m]; b0 += g1[m] * x0[m];
                        a1 += g0[m] * x1[m]; b1 += g1[m] * x1[m];
                        a2 += g0[m] * x2[m]; b2 += g1[m] * x2[m];
                        a3 += g0[m] * x3[m]; b3 += g1[m] * x3[m];
                        a4 += g0[m] * x4[m]; b4 += g1[m] * x4[m];
                    }
                    advance(G, c, nu, ny, o, o2, a0, b0, starts[r] + step, p0 - ny, buf, y, u, runs, r * ny);
                    advance(G, c, nu, ny, o, o2, a1, b1, starts[r + 1] + step, p0 + stride - ny, buf, y, u, runs,
                            (r + 1) * ny);
                    advance(G, c, nu, ny, o, o2, a2, b2, starts[r + 2] + step, p0 + 2 * stride - ny, buf, y, u, runs,
                            (r + 2) * ny);
                    advance(G, c, nu, ny, o, o2, a3, b3, starts[r + 3] + step, p0 + 3 * stride - ny, buf, y, u, runs,
                            (r + 3) * ny);
                    advance(G, c, nu, ny, o, o2, a4, b4, starts[r + 4] + step, p0 + 4 * stride - ny, buf, y, u, runs,
                            (r + 4) * ny);
                }
                r += 5;
            } else {
                i64 r2 = r + 1 < nr ? r + 1 : nr - 1;
                i64 p0 = r * stride + row, p1 = r2 * stride + row;
                const double *x0 = buf + p0, *x1 = buf + p1;
                for (i64 o = 0; o < ny; o += 2) {
                    i64 o2 = o + 1 < ny ? o + 1 : ny - 1;
                    const double *g0 = G + o * c + nu, *g1 = G + o2 * c + nu;
                    v4 A0 = {0}, B0 = {0}, A1 = {0}, B1 = {0};
                    i64 m = 0;
                    for (; m + 4 <= width; m += 4) {
                        v4 h0 = load4(g0 + m), h1 = load4(g1 + m), x;
                        x = load4(x0 + m); IN_REGISTER(x); A0 += h0 * x; B0 += h1 * x;
                        x = load4(x1 + m); IN_REGISTER(x); A1 += h0 * x; B1 += h1 * x;
                    }
                    double a0 = hsum(A0), b0 = hsum(B0), a1 = hsum(A1), b1 = hsum(B1);
                    for (; m < width; m++) {
                        a0 += g0[m] * x0[m]; b0 += g1[m] * x0[m];
                        a1 += g0[m] * x1[m]; b1 += g1[m] * x1[m];
                    }
                    advance(G, c, nu, ny, o, o2, a0, b0, starts[r] + step, p0 - ny, buf, y, u, runs, r * ny);
                    if (r2 != r)
                        advance(G, c, nu, ny, o, o2, a1, b1, starts[r2] + step, p1 - ny, buf, y, u, runs, r2 * ny);
                }
                r += 2;
            }
        }
    }
    for (i64 o = 0; o < ny; o++)
        err[o] = 0.0;
    double second = 0.0;
    for (i64 r = 0; r < nr; r++) {
        double run = 0.0;
        for (i64 o = 0; o < ny; o++) {
            err[o] += runs[r * ny + o];
            run += runs[r * ny + o] * weights[o];
        }
        run /= (double)(samples * ny);
        second += run * run;
    }
    double scale = 1.0 / (double)(nr * samples);
    for (i64 o = 0; o < ny; o++)
        err[o] *= weights[o] * scale;
    return second / (double)nr;
}

/* ---------------------------------------------------------------- spectral radius (Aberth) */

/* Coefficients, highest power first, of det(z^q I - sum_j A_j z^(q-j)), A_j = G[:, nu + (j-1) ny:
 * nu + j ny]: the characteristic polynomial (monic, degree ny q) of the delay-embedded state
 * matrix; ny is 1 or 2. poly: n + 1, p: scratch of 4 (q + 1). */
static void characteristic(const double *G, i64 ny, i64 nu, i64 q, double *poly, double *p)
{
    i64 c = nu + ny * q, n = ny * q;
    for (i64 k = 0; k <= n; k++)
        poly[k] = 0.0;
    poly[0] = 1.0;
    if (ny == 1) {
        for (i64 j = 1; j <= q; j++)
            poly[j] = -G[nu + j - 1];
        return;
    }
    i64 w = q + 1;
    for (i64 k = 0; k < 4 * w; k++)
        p[k] = 0.0;
    p[0] = 1.0;
    p[3 * w] = 1.0;
    for (i64 j = 1; j <= q; j++) {
        i64 at = nu + (j - 1) * 2;
        p[j] = -G[at];
        p[w + j] = -G[at + 1];
        p[2 * w + j] = -G[c + at];
        p[3 * w + j] = -G[c + at + 1];
    }
    poly[0] = 0.0;
    for (i64 a = 0; a < w; a++)
        for (i64 b = 0; b < w; b++)
            poly[a + b] += p[a] * p[3 * w + b] - p[w + a] * p[2 * w + b];
}

typedef struct { double re, im; } cplx;

static inline cplx cmul(cplx a, cplx b) { return (cplx){a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re}; }

/* a / b as a conj(b) / |b|^2 (no scaling branches: an overflow fails the convergence test) */
static inline cplx cdiv(cplx a, cplx b)
{
    double s = 1.0 / (b.re * b.re + b.im * b.im);
    return (cplx){(a.re * b.re + a.im * b.im) * s, (a.im * b.re - a.re * b.im) * s};
}

/* p(z), p'(z) and Horner's rounding bound sum |c_k| |z|^(n-k) of the real polynomial (degree n >= 2)
 * at two points z = (zr, zi) and w = (wr, wi), the two recurrences interleaved (independent chains:
 * twice the throughput of one), by division by the real quadratic (t - z)(t - conj z) = t^2 - a t - b:
 * the remainder B1 (t - a) + B0 gives p(z) = B1 (z - a) + B0, the quotient s gives p'(z) =
 * (z - conj z) s(z) + B1 (Knuth, TAOCP 4.6.4). Each recurrence adds its older term first, so that
 * only one multiply-add per step waits for the previous step. */
static inline void quadratic_horner2(const double *poly, const double *mags, i64 n, double zr, double zi, double wr,
                                     double wi, cplx *zvalue, cplx *zslope, double *zbound, cplx *wvalue,
                                     cplx *wslope, double *wbound)
{
    double az = 2.0 * zr, bz = -(zr * zr + zi * zi), sz = sqrt(-bz);  /* |z|: an overflow only fails the test */
    double aw = 2.0 * wr, bw = -(wr * wr + wi * wi), sw = sqrt(-bw);
    double z2 = 0.0, z1 = poly[0], zd2 = 0.0, zd1 = poly[0], zb = fabs(poly[0]);
    double w2 = 0.0, w1 = poly[0], wd2 = 0.0, wd1 = poly[0], wb = zb;
    for (i64 k = 1; k < n - 1; k++) {
        double nz = (poly[k] + bz * z2) + az * z1, nw = (poly[k] + bw * w2) + aw * w1;
        z2 = z1; z1 = nz;
        w2 = w1; w1 = nw;
        double ndz = (z1 + bz * zd2) + az * zd1, ndw = (w1 + bw * wd2) + aw * wd1;
        zd2 = zd1; zd1 = ndz;
        wd2 = wd1; wd1 = ndw;
        zb = zb * sz + mags[k];
        wb = wb * sw + mags[k];
    }
    double nz = (poly[n - 1] + bz * z2) + az * z1, nw = (poly[n - 1] + bw * w2) + aw * w1;
    z2 = z1; z1 = nz;
    w2 = w1; w1 = nw;
    double z0 = (poly[n] + bz * z2) + az * z1, w0 = (poly[n] + bw * w2) + aw * w1;
    *zbound = (zb * sz + mags[n - 1]) * sz + mags[n];
    *wbound = (wb * sw + mags[n - 1]) * sw + mags[n];
    cplx zs = {-zr, zi}, ws = {-wr, wi};  /* z - a */
    *zvalue = (cplx){z1 * zs.re + z0, z1 * zs.im};
    *wvalue = (cplx){w1 * ws.re + w0, w1 * ws.im};
    cplx tz = cmul((cplx){0.0, 2.0 * zi}, (cplx){zd2 * zs.re + zd1, zd2 * zs.im});
    cplx tw = cmul((cplx){0.0, 2.0 * wi}, (cplx){wd2 * ws.re + wd1, wd2 * ws.im});
    *zslope = (cplx){tz.re + z1, tz.im};
    *wslope = (cplx){tw.re + w1, tw.im};
}

/* sum over first <= j < last of 1 / (z - x_j) */
static inline cplx repulsion(const double *re, const double *im, double zr, double zi, i64 first, i64 last)
{
    double across = 0.0, along = 0.0;
#pragma omp simd reduction(+ : across, along)
    for (i64 j = first; j < last; j++) {
        double gr = zr - re[j], gi = zi - im[j];
        double s = 1.0 / (gr * gr + gi * gi);
        across += gr * s;
        along -= gi * s;
    }
    return (cplx){across, along};
}

/* All roots of the monic polynomial (degree n) by Aberth-Ehrlich iteration in place in re, im,
 * from a circle (cold) or the given roots; a root is final once |p(z)| is within Horner's rounding
 * bound. 0 if some root did not get there. scratch: 6 n doubles + n bytes. */
static int aberth(const double *poly, i64 n, double *re, double *im, int cold, double *mags, double *work,
                  i64 *active, char *final)
{
    for (i64 k = 0; k <= n; k++)
        mags[k] = fabs(poly[k]);
    if (cold) {
        double radius = pow(mags[n], 1.0 / (double)n);
        if (!(0.0 < radius && radius < INFINITY))
            radius = 1.0;
        for (i64 i = 0; i < n; i++) {
            double angle = 2.0 * M_PI * (double)i / (double)n + 0.4;
            re[i] = radius * cos(angle);
            im[i] = radius * sin(angle);
        }
    }
    double *vre = work, *vim = work + n, *sre = work + 2 * n, *sim = work + 3 * n, *bounds = work + 4 * n;
    for (i64 i = 0; i < n; i++)
        final[i] = 0;
    double tolerance = 4.0 * (double)n * DBL_EPSILON;
    for (int it = 0; it < ABERTH_ITERATIONS; it++) {
        i64 count = 0;
        for (i64 i = 0; i < n; i++)
            if (!final[i])
                active[count++] = i;
        if (count == 0)
            return 1;
        for (i64 t = 0; t < count; t += 2) {  /* every unfinished root's p, p' first, two at a time */
            i64 i = active[t], j = active[t + 1 < count ? t + 1 : count - 1];
            cplx vi, si, vj, sj;
            quadratic_horner2(poly, mags, n, re[i], im[i], re[j], im[j], &vi, &si, &bounds[i], &vj, &sj, &bounds[j]);
            vre[i] = vi.re; vim[i] = vi.im; sre[i] = si.re; sim[i] = si.im;
            vre[j] = vj.re; vim[j] = vj.im; sre[j] = sj.re; sim[j] = sj.im;
        }
        for (i64 t = 0; t < count; t++) {
            i64 i = active[t];
            double limit = tolerance * bounds[i];
            if (fabs(vre[i]) + fabs(vim[i]) <= limit && limit < INFINITY) {
                final[i] = 1;
                continue;
            }
            cplx newton = cdiv((cplx){vre[i], vim[i]}, (cplx){sre[i], sim[i]});
            cplx r1 = repulsion(re, im, re[i], im[i], 0, i), r2 = repulsion(re, im, re[i], im[i], i + 1, n);
            cplx rep = {r1.re + r2.re, r1.im + r2.im};
            cplx nr = cmul(newton, rep);
            cplx move = cdiv(newton, (cplx){1.0 - nr.re, -nr.im});
            re[i] -= move.re;
            im[i] -= move.im;
        }
    }
    return 0;
}

/* ---------------------------------------------------------------- scoring a grid */

/* models.search.kernels.score_rows: combination i has output rows Gs[offset[i]:] (ny, nu + ny q[i]),
 * rollout starts starts[start_row[i] * nr:] (nr); its NMAE per output into nmae[i * ny:], the second
 * moment into second[i], with `eigen` its spectral radius into radius[i] (NaN where the Aberth
 * iteration failed or ny > 2: the caller takes LAPACK's), else NaN. Segment h: combinations
 * first[h]..last[h] - 1 (consecutive ranks of one q, each warm-starting the next radius from the
 * previous roots); thread b runs segments bin_start[b]..bin_start[b + 1] - 1. */
void score_rows(const double *Gs, const i64 *offset, const i64 *q_of, const i64 *start_row, i64 ny, i64 nu,
                const i64 *first, const i64 *last, const i64 *bin_start, i64 bins, const double *y, const double *u,
                const i64 *starts, i64 nr, i64 samples, const double *weights, int eigen, double *nmae,
                double *second, double *radius, int threads)
{
    i64 qmax = 1;
    for (i64 h = 0; h < bin_start[bins]; h++)
        for (i64 i = first[h]; i < last[h]; i++)
            if (q_of[i] > qmax)
                qmax = q_of[i];
    i64 nmax = ny * qmax;
#pragma omp parallel for schedule(static, 1) num_threads(threads)
    for (i64 b = 0; b < bins; b++) {
        double *buf = malloc(sizeof(double) * (nr * (samples + qmax) * ny + nr * ny + ny));
        double *runs = buf + nr * (samples + qmax) * ny, *err = runs + nr * ny;
        double *scratch = malloc(sizeof(double) * (nmax + 1 + 4 * (qmax + 1) + 2 * nmax + nmax + 1 + 5 * nmax));
        double *poly = scratch, *p4 = poly + nmax + 1, *re = p4 + 4 * (qmax + 1), *im = re + nmax,
               *mags = im + nmax, *work = mags + nmax + 1;
        i64 *active = malloc(sizeof(i64) * nmax);
        char *final = malloc(nmax);
        for (i64 h = bin_start[b]; h < bin_start[b + 1]; h++) {
            int warm = 0;
            for (i64 i = first[h]; i < last[h]; i++) {
                const double *G = Gs + offset[i];
                i64 q = q_of[i], n = ny * q;
                second[i] = rollout_score(G, ny, nu, q, y, u, starts + start_row[i] * nr, nr, samples, weights, buf,
                                          runs, err);
                for (i64 o = 0; o < ny; o++)
                    nmae[i * ny + o] = err[o];
                radius[i] = NAN;
                if (!eigen)
                    continue;
                int ok = 0;
                if (ny <= 2 && n >= 2) {
                    characteristic(G, ny, nu, q, poly, p4);
                    ok = aberth(poly, n, re, im, !warm, mags, work, active, final) ||
                         (warm && aberth(poly, n, re, im, 1, mags, work, active, final));
                    if (ok) {
                        double largest = 0.0;
                        for (i64 k = 0; k < n; k++) {
                            double m = hypot(re[k], im[k]);
                            if (m > largest)
                                largest = m;
                        }
                        ok = isfinite(largest);
                        if (ok)
                            radius[i] = largest;
                    }
                }
                warm = ok;
            }
        }
        free(buf);
        free(scratch);
        free(active);
        free(final);
    }
}

/* models.search.kernels.polynomial_radius: the spectral radius of one G by the characteristic
 * polynomial's roots (warm: from roots re, im of a nearby G; they are updated in place); NaN where
 * it fails (ny > 2, or no convergence from the circle either). */
double polynomial_radius(const double *G, i64 ny, i64 nu, i64 q, int warm, double *re, double *im)
{
    i64 n = ny * q;
    if (ny > 2 || n < 2)
        return NAN;
    double *scratch = malloc(sizeof(double) * (n + 1 + 4 * (q + 1) + n + 1 + 5 * n));
    double *poly = scratch, *p4 = poly + n + 1, *mags = p4 + 4 * (q + 1), *work = mags + n + 1;
    i64 *active = malloc(sizeof(i64) * n);
    char *final = malloc(n);
    characteristic(G, ny, nu, q, poly, p4);
    double largest = NAN;
    if (aberth(poly, n, re, im, !warm, mags, work, active, final) ||
        (warm && aberth(poly, n, re, im, 1, mags, work, active, final))) {
        largest = 0.0;
        for (i64 k = 0; k < n; k++) {
            double m = hypot(re[k], im[k]);
            if (m > largest)
                largest = m;
        }
        if (!isfinite(largest))
            largest = NAN;
    }
    free(scratch);
    free(active);
    free(final);
    return largest;
}

/* ---------------------------------------------------------------- refinement rollouts */

/* models.fast_rollout.fast_rollout (rollout.rollout's delay-shift branch): out[r, k] = y_k of run r
 * from x0[r] (n) under u[r] (steps - 1, nu); out (runs, steps, ny). Runs in parallel. */
void delay_rollouts(const double *top_a, const double *top_b, i64 ny, i64 nu, i64 n, const double *x0,
                    const double *u, i64 runs, i64 steps, double *out, int threads)
{
#pragma omp parallel num_threads(runs > 1 ? threads : 1)
    {
    double *buf = malloc(sizeof(double) * ((steps - 1) * ny + n));
#pragma omp for schedule(static)
    for (i64 r = 0; r < runs; r++) {
        i64 at = (steps - 1) * ny;
        memcpy(buf + at, x0 + r * n, sizeof(double) * n);
        double *o_r = out + r * steps * ny;
        for (i64 o = 0; o < ny; o++)
            o_r[o] = x0[r * n + o];
        for (i64 k = 0; k < steps - 1; k++) {
            for (i64 o = 0; o < ny; o++) {
                double acc = 0.0;
                for (i64 m = 0; m < n; m++)
                    acc += top_a[o * n + m] * buf[at + m];
                for (i64 j = 0; j < nu; j++)
                    acc += top_b[o * nu + j] * u[(r * (steps - 1) + k) * nu + j];
                buf[at - ny + o] = acc;
                o_r[(k + 1) * ny + o] = acc;
            }
            at -= ny;
        }
    }
    free(buf);
    }
}

/* acc[o, v] = sum over mm < n of top_a[o, mm] b[mm, v] (b: n rows of `width`), the accumulators in
 * registers: blocks of 32, then 8 columns, then single ones. */
static inline void feedback(const double *restrict top_a, const double *restrict b, i64 ny, i64 n, i64 width,
                            double *restrict acc)
{
    for (i64 o = 0; o < ny; o++) {
        const double *ta = top_a + o * n;
        double *ao = acc + o * width;
        i64 v = 0;
        for (; v + 32 <= width; v += 32) {
            v4 s0 = {0}, s1 = {0}, s2 = {0}, s3 = {0}, s4 = {0}, s5 = {0}, s6 = {0}, s7 = {0};
            for (i64 mm = 0; mm < n; mm++) {
                const double *bm = b + mm * width + v;
                double t = ta[mm];
                s0 += t * load4(bm); s1 += t * load4(bm + 4); s2 += t * load4(bm + 8); s3 += t * load4(bm + 12);
                s4 += t * load4(bm + 16); s5 += t * load4(bm + 20); s6 += t * load4(bm + 24);
                s7 += t * load4(bm + 28);
            }
            memcpy(ao + v, &s0, 32); memcpy(ao + v + 4, &s1, 32); memcpy(ao + v + 8, &s2, 32);
            memcpy(ao + v + 12, &s3, 32); memcpy(ao + v + 16, &s4, 32); memcpy(ao + v + 20, &s5, 32);
            memcpy(ao + v + 24, &s6, 32); memcpy(ao + v + 28, &s7, 32);
        }
        for (; v + 8 <= width; v += 8) {
            v4 s0 = {0}, s1 = {0};
            for (i64 mm = 0; mm < n; mm++) {
                const double *bm = b + mm * width + v;
                s0 += ta[mm] * load4(bm);
                s1 += ta[mm] * load4(bm + 4);
            }
            memcpy(ao + v, &s0, 32);
            memcpy(ao + v + 4, &s1, 32);
        }
        for (; v < width; v++) {
            double s0 = 0.0;
            for (i64 mm = 0; mm < n; mm++)
                s0 += ta[mm] * b[mm * width + v];
            ao[v] = s0;
        }
    }
}

/* z[c] = sum over i < len of along[i, c] x[i] (along: len x k), the sums in registers: blocks of
 * 8 directions (two chains each), then single ones. */
static inline void project(const double *restrict along, const double *restrict x, i64 len, i64 k,
                           double *restrict z)
{
    i64 c = 0;
    for (; c + 8 <= k; c += 8) {
        v4 s0 = {0}, s1 = {0}, t0 = {0}, t1 = {0};
        i64 i = 0;
        for (; i + 2 <= len; i += 2) {
            const double *a0 = along + i * k + c, *a1 = a0 + k;
            s0 += x[i] * load4(a0); s1 += x[i] * load4(a0 + 4);
            t0 += x[i + 1] * load4(a1); t1 += x[i + 1] * load4(a1 + 4);
        }
        if (i < len) {
            s0 += x[i] * load4(along + i * k + c);
            s1 += x[i] * load4(along + i * k + c + 4);
        }
        s0 += t0;
        s1 += t1;
        memcpy(z + c, &s0, 32);
        memcpy(z + c + 4, &s1, 32);
    }
    for (; c < k; c++) {
        double sum = 0.0;
        for (i64 i = 0; i < len; i++)
            sum += along[i * k + c] * x[i];
        z[c] = sum;
    }
}

/* N = K^T K (K: rows x width; N zeroed by the caller): the upper triangle in blocks of 4 x 8 entries
 * held in registers (the rest one entry at a time), then mirrored (each entry is the same sum in
 * the same order wherever it is computed). */
static void gram(const double *restrict K, i64 rows, i64 width, double *restrict N)
{
    i64 a = 0, v8 = width - width % 8;
    for (; a + 4 <= width; a += 4) {
        for (i64 v = a - a % 8; v < v8; v += 8) {
            v4 s00 = {0}, s01 = {0}, s10 = {0}, s11 = {0}, s20 = {0}, s21 = {0}, s30 = {0}, s31 = {0};
            for (i64 t = 0; t < rows; t++) {
                const double *kt = K + t * width;
                v4 x0 = load4(kt + v), x1 = load4(kt + v + 4);
                double k0 = kt[a], k1 = kt[a + 1], k2 = kt[a + 2], k3 = kt[a + 3];
                s00 += k0 * x0; s01 += k0 * x1; s10 += k1 * x0; s11 += k1 * x1;
                s20 += k2 * x0; s21 += k2 * x1; s30 += k3 * x0; s31 += k3 * x1;
            }
            v4 *sums[8] = {&s00, &s01, &s10, &s11, &s20, &s21, &s30, &s31};
            for (int i = 0; i < 4; i++)
                for (int h = 0; h < 2; h++)
                    for (int l = 0; l < 4; l++)
                        N[(a + i) * width + v + 4 * h + l] += (*sums[2 * i + h])[l];
        }
        for (i64 i = a; i < a + 4; i++)
            for (i64 v = v8 > i ? v8 : i; v < width; v++) {
                double sum = 0.0;
                for (i64 t = 0; t < rows; t++)
                    sum += K[t * width + i] * K[t * width + v];
                N[i * width + v] += sum;
            }
    }
    for (; a < width; a++)
        for (i64 v = a; v < width; v++) {
            double sum = 0.0;
            for (i64 t = 0; t < rows; t++)
                sum += K[t * width + a] * K[t * width + v];
            N[a * width + v] += sum;
        }
    for (i64 i = 1; i < width; i++)
        for (i64 j = 0; j < i; j++)
            N[i * width + j] = N[j * width + i];
}

/* models.fast_rollout.row_normal_equations: J^T J (width x width) into normal and J^T res (width)
 * into rhs, J the rows refinement's Jacobian (fast_rollout.row_jacobian_reference: runs, steps, ny,
 * width = ny k) of weighted delay-model rollouts with respect to moves of output row i along
 * direction c (column i k + c), each run's best input offset projected out, res (runs, steps, ny)
 * the weighted residuals; J itself is never stored. Run r's raw rows K (steps ny, width) come from
 * the rollout's linearisation: the predicted regressor along c, z_m = along[:, c] . [u_m; x_m]
 * (along (nu + n, k)), injected into output row i at every step and fed back through top_a (ny, n);
 * its projected rows J_r = K - step (drop K) (step (steps ny, nu), drop = pinv(step)) give
 * J_r^T J_r = K^T K - (step^T K)^T (drop K) and J_r^T res_r = K^T res_r - (drop K)^T (step^T res_r).
 * seq (runs, q + steps - 1, ny): each run's measured history (oldest first) then its predicted
 * outputs. Runs in parallel; the per-run sums are added in run order (deterministic). */
void row_normal_equations(const double *restrict top_a, const double *restrict along, i64 ny, i64 nu, i64 n,
                          i64 k_dir, const double *restrict u, const double *restrict seq,
                          const double *restrict weights, const double *restrict step, const double *restrict drop,
                          const double *restrict res, i64 runs, i64 steps, double *restrict normal,
                          double *restrict rhs, int threads)
{
    const i64 width = ny * k_dir, q = n / ny, rows = steps * ny, ww = width * width;
    double *per_run = malloc(sizeof(double) * runs * (ww + width));
#pragma omp parallel num_threads(threads)
    {
    /* one set of buffers per thread, reused run after run (fresh pages cost more than the work) */
    double *buf = malloc(sizeof(double) * ((steps - 1) * ny + n) * width);
    double *K = malloc(sizeof(double) * rows * width);  /* a run's weighted rows; row 0 (the data) is zero */
    double *acc = malloc(sizeof(double) * (ny * width + k_dir + 2 * nu * width + nu + nu + n));
    double *z = acc + ny * width, *SK = z + k_dir, *DK = SK + nu * width, *Sr = DK + nu * width, *x = Sr + nu;
#pragma omp for schedule(dynamic, 1)
    for (i64 r = 0; r < runs; r++) {
        for (i64 v = (steps - 1) * ny * width; v < ((steps - 1) * ny + n) * width; v++)
            buf[v] = 0.0;  /* the initial state's sensitivity; every later row is written before it is read */
        for (i64 v = 0; v < ny * width; v++)
            K[v] = 0.0;
        double *N = per_run + r * (ww + width), *R = N + ww;
        const double *res_r = res + r * rows;
        i64 at = (steps - 1) * ny;
        for (i64 m = 0; m < steps - 1; m++) {
            for (i64 j = 0; j < nu; j++)  /* the regressor [u_m; x_m], x_m newest first */
                x[j] = u[(r * (steps - 1) + m) * nu + j];
            for (i64 d = 0; d < q; d++)
                for (i64 o = 0; o < ny; o++)
                    x[nu + d * ny + o] = seq[(r * (q + steps - 1) + q - 1 + m - d) * ny + o];
            project(along, x, nu + n, k_dir, z);
            feedback(top_a, buf + at * width, ny, n, width, acc);
            at -= ny;
            for (i64 o = 0; o < ny; o++) {
                double *ao = acc + o * width, *kt = K + ((m + 1) * ny + o) * width;
                for (i64 c = 0; c < k_dir; c++)
                    ao[o * k_dir + c] += z[c];
                memcpy(buf + (at + o) * width, ao, sizeof(double) * width);
                for (i64 v = 0; v < width; v++)
                    kt[v] = ao[v] * weights[o];
            }
        }
        for (i64 v = 0; v < ww; v++)
            N[v] = 0.0;
        gram(K, rows, width, N);
        for (i64 j = 0; j < nu; j++) {  /* step^T K, drop K, step^T res_r */
            double *sk = SK + j * width, *dk = DK + j * width, sr = 0.0;
            for (i64 v = 0; v < width; v++)
                sk[v] = dk[v] = 0.0;
            for (i64 t = 0; t < rows; t++) {
                double sj = step[t * nu + j], dj = drop[j * rows + t];
                const double *kt = K + t * width;
                for (i64 v = 0; v < width; v++) {
                    sk[v] += sj * kt[v];
                    dk[v] += dj * kt[v];
                }
                sr += sj * res_r[t];
            }
            Sr[j] = sr;
        }
        for (i64 v = 0; v < width; v++)
            R[v] = 0.0;
        for (i64 t = 0; t < rows; t++) {  /* K^T res_r */
            const double *kt = K + t * width;
            double e = res_r[t];
            for (i64 v = 0; v < width; v++)
                R[v] += kt[v] * e;
        }
        for (i64 a = 0; a < width; a++) {
            for (i64 b = 0; b < width; b++) {
                double sum = 0.0;
                for (i64 j = 0; j < nu; j++)
                    sum += SK[j * width + a] * DK[j * width + b];
                N[a * width + b] -= sum;
            }
            double sum = 0.0;
            for (i64 j = 0; j < nu; j++)
                sum += DK[j * width + a] * Sr[j];
            R[a] -= sum;
        }
    }
    free(buf);
    free(K);
    free(acc);
    }
    for (i64 v = 0; v < ww + width; v++) {
        double sum = 0.0;
        for (i64 r = 0; r < runs; r++)
            sum += per_run[r * (ww + width) + v];
        if (v < ww)
            normal[v] = sum;
        else
            rhs[v - ww] = sum;
    }
    free(per_run);
}
