"""Scoring a model on a flight: open-loop rollouts from measured initial conditions and their
NMAE (thesis sec. 4.6.2, eq. 4.20), held in a `Prediction`; the white box scored alike."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import DataError
from ..linear import LinearModel
from ..numerics import single_threaded_blas
from ..table import Flight
from .disturbance import OnlineOffset, online_offsets
from .fitting import AXES, table_arrays
from .metrics import nmae, output_range
from .protocol import (HORIZON_SECONDS, ROLLOUTS, TEST_SECONDS, Windows, check_protocol, input_offset, rollout_starts,
                       samples_before, samples_for, smoothing_guard, split, starts_from_seconds)
from .rollout import delay_states, run_rollouts


@dataclass(frozen=True)
class Prediction:
    """Rollouts and their scores: predicted and measured (runs, R, ny), NMAE per output (ny,)."""

    outputs: list[str]
    starts: np.ndarray  # 0-based start samples
    predicted: np.ndarray
    measured: np.ndarray
    scale: np.ndarray  # NMAE normaliser per output (range)
    nmae: np.ndarray

    @property
    def nmae_mean(self) -> float:
        return float(np.mean(self.nmae))

    @property
    def diverged(self) -> list[str]:
        """The outputs whose rollouts ran away: NMAE above DIVERGED_NMAE (a mean error that many
        times the output's range) or not finite, as an unstable model's do."""
        return [o for o, v in zip(self.outputs, self.nmae) if not v <= DIVERGED_NMAE]

    def summary(self) -> dict:
        return {"nmae": {o: float(v) for o, v in zip(self.outputs, self.nmae)}, "nmae_mean": self.nmae_mean}


#: an NMAE above this is no prediction: the rollout diverged (mean error ten times the output's range)
DIVERGED_NMAE = 10.0


def plan_scoring(n_samples: int, ts: float, delays: int, windows: Windows, n_rollouts: int = ROLLOUTS,
                 horizon_seconds: float = HORIZON_SECONDS,
                 start_seconds: list[float] | None = None) -> tuple[np.ndarray, int]:
    """(0-based rollout starts, horizon in samples) for a score."""
    horizon = samples_for(horizon_seconds, ts)
    if start_seconds:
        starts = starts_from_seconds(start_seconds, ts, delays)
    else:
        starts = rollout_starts(windows, delays, horizon, n_rollouts)
    return starts, horizon


def scoring_windows(model_windows: dict, n_samples: int, ts: float, protocol: str | None) -> Windows:
    """The windows to score on: the model's test window; normalisation as `protocol` says
    (default the model's own protocol)."""
    w = Windows.from_dict(model_windows)
    protocol = check_protocol(protocol or w.protocol)
    test_seconds = float(model_windows.get("test_seconds", TEST_SECONDS))
    n_test = samples_before(test_seconds, ts)
    if n_test > n_samples:
        raise DataError(f"the table has {n_samples} samples, fewer than the model's {n_test}-sample test window")
    scale = (0, n_samples) if protocol == "thesis" else (0, n_test)
    return Windows(protocol, (0, n_test), w.train, w.offset, scale, w.guard)


def with_scoring(model: LinearModel, horizon_seconds: float, n_rollouts: int, rule: dict | None = None) -> LinearModel:
    """`model` with its rollout horizon [s], rollout count and the windows rule's choice
    (protocol.FlightWindows.to_dict) recorded in its windows: what `score` then uses by default."""
    windows = {**model.windows, "horizon_seconds": float(horizon_seconds), "rollouts": int(n_rollouts)}
    if rule is not None:
        windows["rule"] = rule
    return replace(model, identification=replace(model.identification, windows=windows))


def score(model: LinearModel, flight: Flight, protocol: str | None = None, n_rollouts: int | None = None,
          horizon_seconds: float | None = None, start_seconds: list[float] | None = None,
          online_offset: bool = True) -> Prediction:
    """Open-loop rollouts of `model` on `flight` from measured initial conditions (the newest
    output and the q - 1 before it) driven by the measured input minus u_bar; NMAE (eq. 4.20).
    Rollout count and horizon [s] default to the model's own (`with_scoring`), else 10 and 20 s.
    Where the model records an online input-disturbance estimate (options.online_offset,
    models.disturbance) and `online_offset`, each rollout's input is also minus its own estimate
    from the samples before its start."""
    n_rollouts = int(model.windows.get("rollouts", ROLLOUTS)) if n_rollouts is None else n_rollouts
    horizon_seconds = float(model.windows.get("horizon_seconds", HORIZON_SECONDS)) if horizon_seconds is None else horizon_seconds
    if abs(flight.ts - model.ts) > 1e-9 * model.ts:
        raise DataError(f"the table's sample time {flight.ts} s differs from the model's {model.ts} s")
    y, u = table_arrays(flight, model.outputs, model.inputs, "the prediction")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise DataError("the table holds NaN or infinite values in the model's outputs or inputs")
    windows = scoring_windows(model.windows, len(y), flight.ts, protocol)
    starts, horizon = plan_scoring(len(y), flight.ts, model.delays, windows, n_rollouts, horizon_seconds, start_seconds)
    x0 = delay_states(y, starts, model.delays)
    estimate = model.options.get("online_offset") if online_offset else None
    with single_threaded_blas():
        offsets = None if estimate is None else online_offsets(model.output_rows, y, u - model.u_bar, starts,
                                                               OnlineOffset.from_dict(estimate), model.ts)
        predicted, measured = run_rollouts(model.A, model.B, x0, y, u - model.u_bar, starts, horizon, offsets)
    scale = output_range(y, windows.scale)
    return Prediction(list(model.outputs), starts, predicted, measured, scale, nmae(predicted, measured, scale))


def score_whitebox(flight: Flight, vehicle_mass: float, payload_mass: float, length: float, damping: float = 0.0,
                   test_seconds: float = TEST_SECONDS, n_rollouts: int = ROLLOUTS,
                   horizon_seconds: float = HORIZON_SECONDS, start_seconds: list[float] | None = None) -> Prediction:
    """Rollouts of the linearised pendulum on a cart (thesis Figs. 4.15-4.16) on the honest test
    window, scored as `score` scores an identified model: outputs [vn, swing_n], input an_sp minus
    its mean outside the test window; the initial swing rate by backward difference."""
    from ..whitebox.cart_pendulum import cart_pendulum, initial_states

    outputs, inputs = AXES["n"]
    y, u = table_arrays(flight, outputs, inputs, "white-box prediction")
    guard = smoothing_guard(flight.meta.get("history", []))
    windows = split(len(y), flight.ts, "honest", test_seconds, guard=guard)
    a, b = cart_pendulum(vehicle_mass, payload_mass, length, flight.ts, damping)
    starts, horizon = plan_scoring(len(y), flight.ts, 2, windows, n_rollouts, horizon_seconds, start_seconds)
    x0 = initial_states(y[:, 0], y[:, 1], starts, flight.ts)
    predicted, measured = run_rollouts(a, b, x0, y, u - input_offset(u, windows), starts, horizon)
    scale = output_range(y, windows.scale)
    return Prediction(outputs, starts, predicted, measured, scale, nmae(predicted, measured, scale))
