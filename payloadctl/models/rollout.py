"""Delay-embedded state space and open-loop rollouts (thesis sec. 4.6.2).

The state of both identified models is x_k = [y_k; y_{k-1}; ...; y_{k-q+1}] (newest first);
the outputs are its first ny entries. A rollout starts from measured samples, is driven by
the measured (centred) input, and feeds its own predictions back.
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..linear import is_delay_shift


def delay_embedding(y: np.ndarray, delays: int) -> np.ndarray:
    """Rows x_k = [y_k; y_{k-1}; ...; y_{k-q+1}] for k = q-1 .. N-1 (0-based): shape (N-q+1, ny*q)."""
    n, ny = y.shape
    rows = n - delays + 1
    if rows < 1:
        raise DataError(f"{n} samples are too few for {delays} delays")
    return np.hstack([y[delays - 1 - j : delays - 1 - j + rows] for j in range(delays)])


def oldest_first(ny: int, delays: int) -> np.ndarray:
    """Indices into x_k (newest first) in the thesis's a_k order [y_{k-q+1}; ...; y_k] (eq. 4.11)."""
    return np.concatenate([np.arange(j * ny, (j + 1) * ny) for j in reversed(range(delays))])


def delay_states(y: np.ndarray, starts: np.ndarray, delays: int) -> np.ndarray:
    """Initial states x_s = [y_s; ...; y_{s-q+1}] for each start s (0-based): (runs, ny*q)."""
    starts = np.asarray(starts, dtype=int)
    if np.any(starts < delays - 1):
        raise DataError(f"a rollout start lies within the first {delays - 1} samples, before the delays are filled")
    return np.stack([y[s - delays + 1 : s + 1][::-1].reshape(-1) for s in starts])


def input_windows(u: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Inputs u_s .. u_{s+horizon-2} per run: (runs, horizon-1, nu); the last sample needs none."""
    return np.stack([u[s : s + horizon - 1] for s in starts])


def output_windows(y: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Measured outputs y_s .. y_{s+horizon-1} per run: (runs, horizon, ny)."""
    return np.stack([y[s : s + horizon] for s in starts])


def rollout(a: np.ndarray, b: np.ndarray, x0: np.ndarray, u: np.ndarray, n_outputs: int) -> np.ndarray:
    """Simulate x_{k+1} = A x_k + B u_k from each row of x0 (runs, n) under u (runs, R-1, nu).

    Returns the first `n_outputs` state entries at every step, the initial one included:
    (runs, R, n_outputs).
    """
    runs, steps = u.shape[0], u.shape[1] + 1
    out = np.empty((runs, steps, n_outputs))
    x = np.array(x0, dtype=np.float64).T  # (n, runs)
    out[:, 0] = x[:n_outputs].T
    ny = n_outputs
    if is_delay_shift(a, b, ny):  # only the newest outputs need computing; the rest is a shift
        # the outputs newest-first in one buffer: x_k is the contiguous slice at slot `at` (y_k there,
        # y_{k-1} in the next slot, ...), so the shift moves no values
        top_a, top_b = np.ascontiguousarray(a[:ny]), np.ascontiguousarray(b[:ny])
        q = len(x) // ny
        buf = np.empty(((steps - 1 + q) * ny, runs))
        at = (steps - 1) * ny
        buf[at:] = x
        inputs = np.ascontiguousarray(u.transpose(1, 2, 0))  # (R-1, nu, runs)
        for k in range(steps - 1):
            newest = top_a @ buf[at:at + q * ny] + top_b @ inputs[k]
            at -= ny
            buf[at:at + ny] = newest
            out[:, k + 1] = newest.T
        return out
    for k in range(steps - 1):
        x = a @ x + b @ u[:, k].T
        out[:, k + 1] = x[:ny].T
    return out


def check_in_range(starts: np.ndarray, horizon: int, n_samples: int) -> None:
    """DataError unless every rollout [s, s+horizon) lies inside the record."""
    if len(starts) and (np.max(starts) + horizon > n_samples or np.min(starts) < 0):
        raise DataError(f"rollouts of {horizon} samples from starts {list(map(int, starts))} run past the {n_samples}-sample record")


def run_rollouts(a: np.ndarray, b: np.ndarray, x0: np.ndarray, y: np.ndarray, u: np.ndarray,
                 starts: np.ndarray, horizon: int, offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of (A, B) from initial states x0 (runs, n) at `starts`, driven by the centred
    input u (N, nu), each run's minus its own constant `offsets` row (runs, nu) where given:
    (predicted, measured), each (runs, horizon, ny) with ny = y.shape[1]."""
    check_in_range(starts, horizon, len(y))
    inputs = input_windows(u, starts, horizon)
    if offsets is not None:
        inputs = inputs - np.asarray(offsets, dtype=float)[:, None, :]
    predicted = rollout(a, b, x0, inputs, y.shape[1])
    return predicted, output_windows(y, starts, horizon)
