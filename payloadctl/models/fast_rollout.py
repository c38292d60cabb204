"""Compiled rollouts of delay models (numba) for the rows refinement (refinement.rows_refinement):
the copy of rollout.rollout (`fast_rollout`) and the rollouts' Jacobian with respect to the output
rows (`row_jacobian`); tests/test_refinement.py checks them against the numpy rollout and the
impulse-response convolution."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..linear import is_delay_shift
from .rollout import rollout


@njit(cache=True, error_model="numpy")
def _delay_rollouts(top_a, top_b, x0, u, out):
    """rollout.rollout's delay-shift branch: out[r, k] = y_k of run r from x0[r] under u[r]; the
    outputs newest-first in one buffer, so the state x_k is a contiguous slice (nothing moves)."""
    runs, n = x0.shape
    ny, nu = top_a.shape[0], top_b.shape[1]
    steps = u.shape[1] + 1
    buf = np.empty((steps - 1) * ny + n)
    for r in range(runs):
        at = (steps - 1) * ny
        buf[at:] = x0[r]
        for o in range(ny):
            out[r, 0, o] = x0[r, o]
        for k in range(steps - 1):
            for o in range(ny):
                acc = 0.0
                for m in range(n):
                    acc += top_a[o, m] * buf[at + m]
                for j in range(nu):
                    acc += top_b[o, j] * u[r, k, j]
                buf[at - ny + o] = acc
                out[r, k + 1, o] = acc
            at -= ny


def fast_rollout(a: np.ndarray, b: np.ndarray, x0: np.ndarray, u: np.ndarray, n_outputs: int) -> np.ndarray:
    """rollout.rollout (same arguments and result, to rounding), compiled for delay models; other
    models go to rollout.rollout."""
    if not is_delay_shift(a, b, n_outputs):
        return rollout(a, b, x0, u, n_outputs)
    out = np.empty((u.shape[0], u.shape[1] + 1, n_outputs))
    _delay_rollouts(np.ascontiguousarray(a[:n_outputs], dtype=np.float64),
                    np.ascontiguousarray(b[:n_outputs], dtype=np.float64),
                    np.ascontiguousarray(x0, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64), out)
    return out




@njit(cache=True, error_model="numpy", fastmath={"contract"}, parallel=True)
def _row_jacobian(top_a, along, u, seq, weights, step, drop, out):
    """out[r, m, o, i k + c]: the change of output o (times weights[o]) at step m of run r per unit
    move of row i of G along direction c, with the run's best input offset projected out. The
    rollout's linearisation: the predicted regressor along c, z_k = along[:, c] . [u_k; x_k], injected
    into output row i at every step k and fed back through the output rows top_a = A[:ny] of the
    delay model (the state's sensitivity newest-first in one buffer, as _delay_rollouts); then
    out[r] -= step (drop out[r]) over the (step, output) rows."""
    runs, steps, ny, width = out.shape
    n, k_dir, nu = top_a.shape[1], along.shape[1], u.shape[2]
    q = n // ny
    for r in prange(runs):
        buf = np.zeros(((steps - 1) * ny + n, width))
        acc = np.empty((ny, width))
        z = np.empty(k_dir)
        out[r, 0] = 0.0
        at = (steps - 1) * ny
        for m in range(steps - 1):
            z[:] = 0.0
            for j in range(nu):
                for c in range(k_dir):
                    z[c] += along[j, c] * u[r, m, j]
            for d in range(q):
                for o in range(ny):
                    x = seq[r, q - 1 + m - d, o]
                    for c in range(k_dir):
                        z[c] += along[nu + d * ny + o, c] * x
            acc[:] = 0.0
            for mm in range(n):
                for o in range(ny):
                    coefficient = top_a[o, mm]
                    for v in range(width):
                        acc[o, v] += coefficient * buf[at + mm, v]
            at -= ny
            for o in range(ny):
                for c in range(k_dir):
                    acc[o, o * k_dir + c] += z[c]
                buf[at + o] = acc[o]
                for v in range(width):
                    out[r, m + 1, o, v] = acc[o, v] * weights[o]
        offset = np.zeros((nu, width))
        for m in range(steps):
            for o in range(ny):
                for j in range(nu):
                    for v in range(width):
                        offset[j, v] += drop[j, m * ny + o] * out[r, m, o, v]
        for m in range(steps):
            for o in range(ny):
                for j in range(nu):
                    for v in range(width):
                        out[r, m, o, v] -= step[m * ny + o, j] * offset[j, v]


def row_jacobian(top_a: np.ndarray, basis: np.ndarray, u: np.ndarray, seq: np.ndarray, weights: np.ndarray,
                 step: np.ndarray) -> np.ndarray:
    """The Jacobian (runs, R, ny, ny k) of weighted delay-model rollouts with respect to moves of the
    model's output rows along `basis` (k, nu + ny q) (refinement.rows_refinement's; column i k + c:
    row i along direction c), each run's best input offset projected out (its weighted step response
    `step` (R ny, nu)). top_a (ny, ny q): the output rows of A; u (runs, R - 1, nu): the inputs;
    seq (runs, q + R - 1, ny): each run's measured history (q samples, oldest first), then its
    predicted outputs y_1 .. y_{R-1}; weights (ny,): each output's weight."""
    ny = top_a.shape[0]
    out = np.empty((u.shape[0], u.shape[1] + 1, ny, ny * basis.shape[0]))
    c = lambda x: np.ascontiguousarray(x, dtype=np.float64)  # noqa: E731
    _row_jacobian(c(top_a), c(basis.T), c(u), c(seq), c(weights), c(step), c(np.linalg.pinv(step)), out)
    return out
