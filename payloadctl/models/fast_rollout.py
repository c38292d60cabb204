"""The compiled copy of rollout.rollout for delay models (numba), for the rows refinement's many
rollouts (refinement.rows_refinement); tests/test_refinement.py checks it against the numpy one."""

from __future__ import annotations

import numpy as np
from numba import njit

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
