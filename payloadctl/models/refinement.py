"""Refinements of a fitted delay model on its own training data by its simulation error (sec.
4.6.2) rather than the one-step error the fit minimises: the input offset (`refine_offset`) and
the output rows with it (`refine_rows`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..linear import LinearModel, from_output_rows, spectral_radius
from ..numerics import single_threaded_blas
from ..table import Flight
from .fitting import table_arrays
from .methods import method_of
from .metrics import output_range
from .protocol import HORIZON_SECONDS, samples_for
from .rollout import delay_embedding, delay_states, input_windows, output_windows


def _starts_every(q: int, n_samples: int, horizon: int, every: int) -> np.ndarray:
    """Rollout starts every `every`-th sample of a record of `n_samples` (the first with q samples of history)."""
    return np.arange(q - 1, n_samples - horizon + 1, max(1, every))


def _step_response(a: np.ndarray, b: np.ndarray, horizon: int, ny: int) -> np.ndarray:
    """(horizon, ny, nu): the outputs from rest with input j held at 1 from step 0, for every j."""
    from .fast_rollout import fast_rollout

    return np.stack([fast_rollout(a, b[:, [j]], np.zeros((1, len(a))), np.ones((1, horizon - 1, 1)), ny)[0]
                     for j in range(b.shape[1])], axis=2)


def training_arrays(model: LinearModel, flight: Flight, for_what: str) -> tuple[np.ndarray, np.ndarray]:
    """y (N, ny) and the centred u - u_bar (N, nu) of `model`'s training window of `flight`."""
    y, u = table_arrays(flight, model.outputs, model.inputs, for_what)
    t0, t1 = model.windows["train"]["start_sample"], model.windows["train"]["stop_sample"]
    return y[t0:t1], u[t0:t1] - model.u_bar


def offset_correction(G: np.ndarray, y: np.ndarray, u: np.ndarray, horizon: int, every: int,
                      weights: np.ndarray | None = None) -> np.ndarray:
    """The input offset d (nu,) that minimises the simulation error of the delay model G = [B, A, A_d]
    (ny, nu + ny q) on its own training data y (N, ny), u (N, nu) (u already centred): open-loop
    rollouts of `horizon` samples from every `every`-th sample, each output's error weighted by
    1 / its range (or by `weights`, ny); the model predicts with u - d. Linear least squares: a rollout is linear in d
    (its prediction minus d times the model's step response). The mean training input is a poor
    offset where the record's mean acceleration or velocity is not zero (the offset then carries
    dv/T and the drag at the mean speed), and a 20 s rollout drifts with every 0.01 m/s^2 of it."""
    ny, nu = y.shape[1], u.shape[1]
    q = (G.shape[1] - nu) // ny
    a, b = from_output_rows(G, nu)
    starts = _starts_every(q, len(y), horizon, every)
    if len(starts) == 0:
        return np.zeros(nu)
    from .fast_rollout import fast_rollout

    predicted = fast_rollout(a, b, delay_states(y, starts, q), input_windows(u, starts, horizon), ny)
    measured = output_windows(y, starts, horizon)
    step = _step_response(a, b, horizon, ny)
    w = 1.0 / output_range(y, (0, len(y))) if weights is None else np.asarray(weights, dtype=float)
    M = np.tile((step * w[None, :, None]).reshape(horizon * ny, nu), (len(starts), 1))
    return np.linalg.lstsq(M, ((predicted - measured) * w).reshape(-1), rcond=None)[0]


#: spacing [s] of the rollout starts the input-offset refinement fits on
OFFSET_EVERY_SECONDS = 1.0


def refine_offset(model: LinearModel, flight: Flight, horizon_seconds: float = HORIZON_SECONDS,
                  every_seconds: float = OFFSET_EVERY_SECONDS) -> LinearModel:
    """`model` with u_bar moved by offset_correction on its training window of `flight` (rollouts
    of `horizon_seconds` from every `every_seconds`); options.input_offset records it."""
    y, u = training_arrays(model, flight, "the input-offset refinement")
    with single_threaded_blas():
        d = offset_correction(model.output_rows, y, u, samples_for(horizon_seconds, model.ts),
                              samples_for(every_seconds, model.ts))
    options = {**model.options, "input_offset": {"refined": True, "mean_input": model.u_bar.tolist()}}
    return replace(model, u_bar=model.u_bar + d, identification=replace(model.identification, options=options))


def rows_refinement(G: np.ndarray, y: np.ndarray, u: np.ndarray, horizon: int, every: int, radius_limit: float,
                    directions: int | None = None, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(G', d): the output rows G = [B, A, A_d] (ny, nu + ny q) of a delay model refined by Gauss-Newton
    on the simulation error instead of the one-step error the fit minimises, then the input offset d
    (nu,) of offset_correction for G' (the model predicts with u - d). The error is offset_correction's:
    open-loop rollouts (sec. 4.6.2) of `horizon` samples from every `every`-th sample of y (N, ny), u (N, nu,
    centred), each output weighted by 1 / its range, here squared and with each rollout's own best
    input offset removed (its step response projected out), so that the rows fit the dynamics, not
    the offset's drift over the record. Each row moves within the `directions` (default 8 ny)
    leading principal directions of the scaled regressor [u_k; x_k]; a rollout's sensitivity to a row
    is the rollout's linearisation driven by its predicted regressor along each direction
    (fast_rollout.row_jacobian; its normal equations compiled, fast_rollout.row_normal_equations).
    A step is halved until the plain error falls and the largest eigenvalue magnitude stays below
    `radius_limit`."""
    from .fast_rollout import fast_rollout, row_normal_equations

    ny, nu = y.shape[1], u.shape[1]
    q = (G.shape[1] - nu) // ny
    k_dir = directions or 8 * ny
    starts = _starts_every(q, len(y), horizon, every)
    if len(starts) == 0:
        return G, np.zeros(nu)
    w = 1.0 / output_range(y, (0, len(y)))
    measured, x0 = output_windows(y, starts, horizon), delay_states(y, starts, q)
    inputs = input_windows(u, starts, horizon)
    regressor = np.hstack([u[q - 1:-1], delay_embedding(y[:-1], q)])  # [u_k; x_k], k = q-1 .. N-2
    scale = 1.0 / np.concatenate([u.std(axis=0) + 1e-12, np.tile(1.0 / w, q)])
    basis = np.linalg.svd((regressor * scale).T, full_matrices=False)[0][:, :k_dir].T * scale  # (k, nu + n)
    k_dir = len(basis)
    width = ny * k_dir
    history = np.stack([y[s - q + 1:s + 1] for s in starts])  # (runs, q, ny), oldest first

    def simulate(G):
        a, b = from_output_rows(G, nu)
        predicted = fast_rollout(a, b, x0, inputs, ny)
        return predicted, a, b, float(np.sum(((predicted - measured) * w) ** 2))

    predicted, a, b, current = simulate(G)
    for _ in range(iterations):
        step = (_step_response(a, b, horizon, ny) * w[:, None]).reshape(horizon * ny, nu)
        seq = np.concatenate([history, predicted[:, 1:]], axis=1)  # (runs, q + R - 1, ny)
        normal, rhs = row_normal_equations(a[:ny], basis, inputs, seq, w, step, (predicted - measured) * w)
        delta = -np.linalg.solve(normal + 1e-6 * np.trace(normal) / width * np.eye(width), rhs)
        for halving in range(6):
            trial_G = G + 0.5 ** halving * delta.reshape(ny, k_dir) @ basis
            trial = simulate(trial_G)
            if trial[3] < current and spectral_radius(trial[1]) < radius_limit:
                break
        else:
            break
        G, (predicted, a, b, current) = trial_G, trial
    return G, offset_correction(G, y, u, horizon, every)


def refine_rows(model: LinearModel, flight: Flight, radius_limit: float, horizon_seconds: float = HORIZON_SECONDS,
                every_seconds: float = OFFSET_EVERY_SECONDS) -> LinearModel:
    """`model` with its output rows and input offset refined by rows_refinement on its training
    window of `flight` (rollouts of `horizon_seconds` from every `every_seconds`), its largest
    eigenvalue magnitude kept below `radius_limit`; options.rows_refinement records it."""
    y, u = training_arrays(model, flight, "the rows refinement")
    ny, nu = model.n_outputs, len(model.inputs)
    with single_threaded_blas():
        G, d = rows_refinement(model.output_rows, y, u, samples_for(horizon_seconds, model.ts),
                               samples_for(every_seconds, model.ts), radius_limit)
    a, b = from_output_rows(G, nu)
    options = {**model.options, "rows_refinement": {"radius_limit": float(radius_limit),
                                                    "input_offset_before": model.u_bar.tolist()}}
    return replace(model, A=a, B=b, u_bar=model.u_bar + d,
                   identification=replace(model.identification, matrices=method_of(model.method).matrices(a, b, ny, model.delays),
                                          options=options))
