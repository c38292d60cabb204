"""The search's kernels: score every combination's rollouts (NMAE, second moment) and its spectral
radius, in the compiled library (models.native) on its threads, else by the numpy reference.

Work comes in segments: consecutive ranks of one delay count, computed by one thread in rank order
(each spectral radius starts from the previous rank's eigenvalues). A segment's boundaries depend
only on the delay count's rank list (see scoring.segments), so the scores do not depend on how
the segments are spread over threads, processes or machines.

Coefficient layout (both methods): the prediction y_{k+1} = G x_k with the regressor
x_k = [u_k, y_k, y_{k-1}, ..., y_{k-q+1}] (inputs first, so every smaller q is a column prefix).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from .. import native
from ...linear import from_output_rows, spectral_radii, spectral_radius
from ..rollout import delay_states, input_windows, output_windows, rollout

#: the work of a scoring kernel: segment h covers the combinations first[h]..last[h] (exclusive);
#: bin b (one per thread) runs segments bin_start[b]..bin_start[b+1] (all int64 arrays)
Segments = namedtuple("Segments", "first last bin_start")
#: what every combination is scored on: the test outputs and centred inputs, rollout starts per
#: delay index (int64, (delay indices, rollouts)), scored samples per rollout, NMAE weights 1 / range per output
TestData = namedtuple("TestData", "y u starts samples weights")
#: where the scores go, one row per combination: NMAE per output, second moment, spectral radius
Outputs = namedtuple("Outputs", "nmae second radius")
#: each combination's model: output rows G (ny, nu + ny q) at Gs[offset[i]:], q[i], and the row of
#: TestData.starts its rollouts start at (start_row[i]); all int64 but Gs
Models = namedtuple("Models", "Gs offset q start_row")


def numerical_rank(s: np.ndarray, rows: int, cols: int) -> int:
    """How many singular values s (descending) of a rows x cols matrix exceed max(rows, cols) *
    spacing(s_1), the rule of models.dmdc.truncated_svd (MATLAB's rank tolerance)."""
    if len(s) == 0 or not s[0] > 0.0:
        return 0
    return int(np.sum(s > max(rows, cols) * math.ldexp(1.0, math.frexp(float(s[0]))[1] - 53)))


def companion_radius(G: np.ndarray, q: int, nu: int) -> float:
    """Largest eigenvalue magnitude of the delay-embedded state matrix of output rows G, by LAPACK
    (NaN for a G with non-finite entries)."""
    return spectral_radius(from_output_rows(G, nu)[0]) if np.all(np.isfinite(G)) else float("nan")


def rollout_score_reference(G, q, y, u, starts, samples, weights) -> tuple[np.ndarray, float]:
    """(NMAE per output, second moment) of G's rollouts (thesis sec. 4.6.2, eq. 4.20), by rollout.rollout:
    rollout r starts from the measured y at starts[r] (and the q - 1 samples before), fed the measured
    input u and its own predictions, scored on `samples` samples (the exact first one included); the
    mean absolute error per output, times weights (1 / range), averaged over rollouts; the second moment
    is the mean over rollouts of the squared per-rollout NMAE (mean over outputs)."""
    ny, nu = y.shape[1], u.shape[1]
    a, b = from_output_rows(G, nu)
    with np.errstate(all="ignore"):
        predicted = rollout(a, b, delay_states(y, starts, q), input_windows(u, starts, samples), ny)
        per_run = np.abs(predicted - output_windows(y, starts, samples)).sum(axis=1)  # (runs, ny)
        err = weights * per_run.sum(axis=0) / (len(starts) * samples)
        run = (per_run * weights).sum(axis=1) / (samples * ny)
        return err, float(np.mean(run * run))


def _c(a, dtype=np.float64):
    return np.ascontiguousarray(a, dtype=dtype)


def rollout_score(G, q, y, u, starts, samples, weights) -> tuple[np.ndarray, float]:
    """rollout_score_reference, compiled (same arguments and result, to rounding)."""
    lib = native.load()
    if lib is None:
        return rollout_score_reference(G, q, y, u, starts, samples, weights)
    G, y, u, starts, weights = _c(G), _c(y), _c(u), _c(starts, np.int64), _c(weights)
    ny, nu, nr = y.shape[1], u.shape[1], len(starts)
    if nr == 0:
        return np.full(ny, np.nan), float("nan")
    buf, runs, err = np.empty(nr * (samples + q) * ny), np.empty(nr * ny), np.empty(ny)
    p = native.ptr
    second = lib.rollout_score(p(G), ny, nu, q, p(y), p(u), p(starts), nr, int(samples), p(weights), p(buf), p(runs),
                               p(err))
    return err, second


def polynomial_radius(G, q, nu, roots: np.ndarray | None = None, warm: bool = False) -> float:
    """The spectral radius of output rows G from the characteristic polynomial's roots (Aberth
    iteration, from the circle, or with `warm` from `roots` (2, ny q), a nearby model's; its roots
    are left in `roots`); NaN where that does not apply or converge (more than two outputs, or no
    library): then companion_radius (LAPACK)."""
    lib = native.load()
    G = _c(G)
    if lib is None:
        return float("nan")
    roots = np.zeros((2, G.shape[0] * q)) if roots is None else roots
    return lib.polynomial_radius(native.ptr(G), G.shape[0], nu, q, int(warm), native.ptr(roots[0]),
                                 native.ptr(roots[1]))


def score_rows(models: Models, ny: int, nu: int, segs: Segments, test: TestData, eigen: bool, out: Outputs,
               threads: int | None = None) -> None:
    """Every combination's scores into `out` (its rows in combination order): rollout_score, and with
    `eigen` the spectral radius (Aberth from the previous rank's roots within a segment; LAPACK where
    that fails), else NaN. Compiled on `threads` threads (default native.threads()), else the numpy reference."""
    nmae, second, radius = out
    n = len(models.q)
    lib = native.load()
    y, u, starts, weights = _c(test.y), _c(test.u), _c(test.starts, np.int64), _c(test.weights)

    def G_of(i):
        q = int(models.q[i])
        return models.Gs[models.offset[i]:models.offset[i] + ny * (nu + ny * q)].reshape(ny, nu + ny * q)

    if lib is None:
        for i in range(n):
            q = int(models.q[i])
            nmae[i], second[i] = rollout_score_reference(G_of(i), q, y, u, starts[models.start_row[i]], test.samples,
                                                         weights)
            radius[i] = companion_radius(G_of(i), q, nu) if eigen else np.nan
        return
    Gs, offset, q_of, start_row = (_c(models.Gs), _c(models.offset, np.int64), _c(models.q, np.int64),
                                   _c(models.start_row, np.int64))
    first, last, bin_start = (_c(a, np.int64) for a in segs)
    res = [np.empty((n, ny)), np.empty(n), np.empty(n)]
    p = native.ptr
    lib.score_rows(p(Gs), p(offset), p(q_of), p(start_row), ny, nu, p(first), p(last), p(bin_start), len(bin_start) - 1,
                   p(y), p(u), p(starts), starts.shape[1], int(test.samples), p(weights), int(bool(eigen)),
                   p(res[0]), p(res[1]), p(res[2]), threads or native.threads())
    nmae[:], second[:], radius[:] = res
    if eigen:  # LAPACK where the polynomial roots did not serve: one batched call per delay count
        missing = np.flatnonzero(np.isnan(res[2]))
        for q in np.unique(q_of[missing]).tolist():
            at = [i for i in missing[q_of[missing] == q] if np.all(np.isfinite(G_of(i)))]
            if at:
                radius[at] = spectral_radii(np.stack([from_output_rows(G_of(i), nu)[0] for i in at]))


def havok_lambda(M, last, p):
    """Lambda = V2 pinv(V1) (eq. 4.17) for the first p modes, from M = V2^T V1 over all modes and
    the last row `last` of V (so V1^T V1 = I - last last^T, inverted by Sherman-Morrison)."""
    Mp, lp = M[:p, :p], last[:p]
    return Mp + np.outer(Mp @ lp, lp) / (1.0 - lp @ lp)
