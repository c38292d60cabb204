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
                        x = load4(x0 + m); A0 += h0 * x; B0 += h1 * x;
                        x = load4(x1 + m); A1 += h0 * x; B1 += h1 * x;
                        x = load4(x2 + m); A2 += h0 * x; B2 += h1 * x;
                        x = load4(x3 + m); A3 += h0 * x; B3 += h1 * x;
                        x = load4(x4 + m); A4 += h0 * x; B4 += h1 * x;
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
                        x = load4(x0 + m); A0 += h0 * x; B0 += h1 * x;
                        x = load4(x1 + m); A1 += h0 * x; B1 += h1 * x;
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
 * by division by the real quadratic (t - z)(t - conj z) (Knuth, TAOCP 4.6.4), for z = (zr, zi). */
static inline void quadratic_horner(const double *poly, const double *mags, i64 n, double zr, double zi,
                                    cplx *value, cplx *slope, double *bound)
{
    double a = 2.0 * zr, b = -(zr * zr + zi * zi), sz = hypot(zr, zi);
    double z2 = 0.0, z1 = poly[0], d2 = 0.0, d1 = poly[0], bd = fabs(poly[0]);
    for (i64 k = 1; k < n - 1; k++) {
        double nz = (poly[k] + b * z2) + a * z1;
        z2 = z1; z1 = nz;
        double nd = (z1 + b * d2) + a * d1;
        d2 = d1; d1 = nd;
        bd = bd * sz + mags[k];
    }
    double nz = (poly[n - 1] + b * z2) + a * z1;
    z2 = z1; z1 = nz;
    double z0 = (poly[n] + b * z2) + a * z1;
    *bound = (bd * sz + mags[n - 1]) * sz + mags[n];
    cplx zs = {-zr, zi};  /* z - a */
    *value = (cplx){z1 * zs.re + z0, z1 * zs.im};
    cplx inner = {d2 * zs.re + d1, d2 * zs.im};
    cplx t = cmul((cplx){0.0, 2.0 * zi}, inner);
    *slope = (cplx){t.re + z1, t.im};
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
        for (i64 t = 0; t < count; t++) {  /* every unfinished root's p, p' first (Gauss-Seidel below) */
            i64 i = active[t];
            cplx v, s;
            quadratic_horner(poly, mags, n, re[i], im[i], &v, &s, &bounds[i]);
            vre[i] = v.re; vim[i] = v.im; sre[i] = s.re; sim[i] = s.im;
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
 * from x0[r] (n) under u[r] (steps - 1, nu); out (runs, steps, ny). */
void delay_rollouts(const double *top_a, const double *top_b, i64 ny, i64 nu, i64 n, const double *x0,
                    const double *u, i64 runs, i64 steps, double *out)
{
    double *buf = malloc(sizeof(double) * ((steps - 1) * ny + n));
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

/* models.fast_rollout.row_jacobian: out[r, m, o, i k + c] (runs, steps, ny, width = ny k), the change
 * of output o (times weights[o]) at step m of run r per unit move of row i of G along direction c,
 * the run's best input offset projected out. The rollout's linearisation: the predicted regressor
 * along c, z_m = along[:, c] . [u_m; x_m] (along (nu + n, k)), injected into output row i at every
 * step and fed back through top_a (ny, n); then out[r] -= step (drop out[r]) over the (step, output)
 * rows (step (steps ny, nu), drop (nu, steps ny)). seq (runs, q + steps - 1, ny): each run's measured
 * history (oldest first) then its predicted outputs. Runs in parallel. */
void row_jacobian(const double *top_a, const double *along, i64 ny, i64 nu, i64 n, i64 k_dir, const double *u,
                  const double *seq, const double *weights, const double *step, const double *drop, i64 runs,
                  i64 steps, double *out, int threads)
{
    const i64 width = ny * k_dir, q = n / ny, rows = steps * ny;
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (i64 r = 0; r < runs; r++) {
        double *buf = calloc(((steps - 1) * ny + n) * width, sizeof(double));
        double *acc = malloc(sizeof(double) * (ny * width + k_dir + nu * width));
        double *z = acc + ny * width, *offset = z + k_dir;
        double *o_r = out + r * rows * width;
        for (i64 v = 0; v < ny * width; v++)
            o_r[v] = 0.0;
        i64 at = (steps - 1) * ny;
        for (i64 m = 0; m < steps - 1; m++) {
            for (i64 c = 0; c < k_dir; c++)
                z[c] = 0.0;
            for (i64 j = 0; j < nu; j++)
                for (i64 c = 0; c < k_dir; c++)
                    z[c] += along[j * k_dir + c] * u[(r * (steps - 1) + m) * nu + j];
            for (i64 d = 0; d < q; d++)
                for (i64 o = 0; o < ny; o++) {
                    double x = seq[(r * (q + steps - 1) + q - 1 + m - d) * ny + o];
                    for (i64 c = 0; c < k_dir; c++)
                        z[c] += along[(nu + d * ny + o) * k_dir + c] * x;
                }
            for (i64 v = 0; v < ny * width; v++)
                acc[v] = 0.0;
            for (i64 mm = 0; mm < n; mm++) {
                const double *bm = buf + (at + mm) * width;
                for (i64 o = 0; o < ny; o++) {
                    double coefficient = top_a[o * n + mm];
                    double *ao = acc + o * width;
                    for (i64 v = 0; v < width; v++)
                        ao[v] += coefficient * bm[v];
                }
            }
            at -= ny;
            for (i64 o = 0; o < ny; o++) {
                double *ao = acc + o * width;
                for (i64 c = 0; c < k_dir; c++)
                    ao[o * k_dir + c] += z[c];
                memcpy(buf + (at + o) * width, ao, sizeof(double) * width);
                double *dst = o_r + ((m + 1) * ny + o) * width;
                for (i64 v = 0; v < width; v++)
                    dst[v] = ao[v] * weights[o];
            }
        }
        for (i64 v = 0; v < nu * width; v++)
            offset[v] = 0.0;
        for (i64 t = 0; t < rows; t++)
            for (i64 j = 0; j < nu; j++) {
                double d = drop[j * rows + t];
                for (i64 v = 0; v < width; v++)
                    offset[j * width + v] += d * o_r[t * width + v];
            }
        for (i64 t = 0; t < rows; t++)
            for (i64 j = 0; j < nu; j++) {
                double s = step[t * nu + j];
                for (i64 v = 0; v < width; v++)
                    o_r[t * width + v] -= s * offset[j * width + v];
            }
        free(buf);
        free(acc);
    }
}
