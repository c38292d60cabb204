"""Compiled rollouts of delay models (models.native) for the refinements (models.refinement): the
copy of rollout.rollout (`fast_rollout`), the rollouts' Jacobian with respect to the output rows
(`row_jacobian`, numpy) and the Gauss-Newton normal equations built from it (`row_normal_equations`,
compiled: the Jacobian is never stored); tests/test_refinement.py checks them against the numpy
rollout, the impulse-response convolution and J^T J of row_jacobian."""

from __future__ import annotations

import numpy as np

from ..linear import is_delay_shift
from . import native
from .rollout import rollout


def _c(x):
    return np.ascontiguousarray(x, dtype=np.float64)


def fast_rollout(a: np.ndarray, b: np.ndarray, x0: np.ndarray, u: np.ndarray, n_outputs: int) -> np.ndarray:
    """rollout.rollout (same arguments and result, to rounding), compiled for delay models; other
    models (and every model without the compiled library) go to rollout.rollout."""
    lib = native.load()
    if lib is None or not is_delay_shift(a, b, n_outputs):
        return rollout(a, b, x0, u, n_outputs)
    top_a, top_b, x0, u = _c(a[:n_outputs]), _c(b[:n_outputs]), _c(x0), _c(u)
    out = np.empty((u.shape[0], u.shape[1] + 1, n_outputs))
    p = native.ptr
    lib.delay_rollouts(p(top_a), p(top_b), n_outputs, top_b.shape[1], top_a.shape[1], p(x0), p(u), u.shape[0],
                       u.shape[1] + 1, p(out), native.threads())
    return out


def row_jacobian(top_a: np.ndarray, basis: np.ndarray, u: np.ndarray, seq: np.ndarray, weights: np.ndarray,
                           step: np.ndarray) -> np.ndarray:
    """The Jacobian (runs, R, ny, ny k) of weighted delay-model rollouts with respect to moves of the
    model's output rows along `basis` (k, nu + ny q) (refinement.rows_refinement's; column i k + c:
    row i along direction c), each run's best input offset projected out (its weighted step response
    `step` (R ny, nu)). top_a (ny, ny q): the output rows of A; u (runs, R - 1, nu): the inputs;
    seq (runs, q + R - 1, ny): each run's measured history (q samples, oldest first), then its
    predicted outputs y_1 .. y_{R-1}; weights (ny,): each output's weight.

    The rollout's linearisation: the predicted regressor along c, z_m = basis[c] . [u_m; x_m], is
    injected into output row i at every step and fed back through the output rows top_a, all runs
    at once (the sensitivity newest-first in one buffer, as rollout.rollout)."""
    ny, n = top_a.shape
    k_dir = basis.shape[0]
    runs, steps, q = u.shape[0], u.shape[1] + 1, n // ny
    width = ny * k_dir
    regressors = np.concatenate([u, np.stack([seq[:, q - 1 - d:q - 1 - d + steps - 1] for d in range(q)], axis=2)
                                 .reshape(runs, steps - 1, n)], axis=2)  # [u_m; x_m]: (runs, R - 1, nu + n)
    z = regressors @ basis.T  # (runs, R - 1, k)
    buf = np.zeros(((steps - 1) * ny + n, runs, width))
    out = np.zeros((runs, steps, ny, width))
    at = (steps - 1) * ny
    for m in range(steps - 1):
        acc = np.einsum("om,mrv->orv", top_a, buf[at:at + n])
        for o in range(ny):
            acc[o, :, o * k_dir:(o + 1) * k_dir] += z[:, m]
        at -= ny
        buf[at:at + ny] = acc
        out[:, m + 1] = acc.transpose(1, 0, 2) * weights[None, :, None]
    flat = out.reshape(runs, steps * ny, width)
    flat -= step @ (np.linalg.pinv(step) @ flat)
    return out


def row_normal_equations(top_a: np.ndarray, basis: np.ndarray, u: np.ndarray, seq: np.ndarray, weights: np.ndarray,
                         step: np.ndarray, residual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J^T J, J^T r) of the Gauss-Newton step, J = row_jacobian(top_a, basis, u, seq, weights, step)
    as (runs R ny, ny k) and r = residual (runs, R, ny) flattened: compiled, the runs in parallel,
    without storing J (its rows are summed as the linearised rollouts produce them); numpy (through
    row_jacobian) without the compiled library."""
    lib = native.load()
    ny, n = top_a.shape
    width = ny * basis.shape[0]
    if lib is None:
        J = row_jacobian(top_a, basis, u, seq, weights, step).reshape(-1, width)
        return J.T @ J, J.T @ residual.reshape(-1)
    runs, steps = u.shape[0], u.shape[1] + 1
    top_a, along, u, seq, weights, step = _c(top_a), _c(basis.T), _c(u), _c(seq), _c(weights), _c(step)
    drop, residual = _c(np.linalg.pinv(step)), _c(residual)
    normal, rhs = np.empty((width, width)), np.empty(width)
    p = native.ptr
    lib.row_normal_equations(p(top_a), p(along), ny, u.shape[2], n, along.shape[1], p(u), p(seq), p(weights), p(step),
                             p(drop), p(residual), runs, steps, p(normal), p(rhs), native.threads())
    return 0.5 * (normal + normal.T), rhs
