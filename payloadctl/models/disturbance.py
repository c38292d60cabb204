"""The input disturbance estimated online (issue 24): before each rollout, the input offset that the
measured past asks for, shrunk toward the model's own, held over the rollout.

A delay model (eq. 4.5) predicts with the centred input u_k - u_bar, u_bar fitted on its training
data. Where the gust level, the payload's lean or a setpoint bias differs from the training data's,
the same model predicts with u_k - u_bar - d, d (nu,) a constant input disturbance. Before a rollout
from start s, d is estimated from the record up to y_s only (causal: honest for the k-step protocol),
by the simulation error the refinement minimises (refinement.offset_correction): open-loop rollouts of
P = `past_seconds` from every second of the past, each ending by s, outputs weighted by 1 / their
training range w,

    d_LS(s) = argmin_d  sum_{past rollouts} sum_j || w (y_hat_j - d S_j - y_j) ||^2,

S_j the model's step response (a rollout is linear in d), and the rollout uses d(s) = kappa d_LS(s),
kappa = `gain` in [0, 1]: the least-squares offset shrunk toward the training offset (kappa = 0 is the
model as fitted; kappa = 1/(1 + mu) is the ridge mu tr(M'M) / nu toward 0 for one input). A moving-
horizon estimate of a constant disturbance state shrunk by a fixed fraction toward its prior, the
training offset (a prior of fixed weight, n / (n + mu) d_LS over n past rollouts, lost leave one flight
out, as did the one-step (Kalman) filter of the same state: a near-integrating delay model explains each step
from its own delays, so one-step residuals hardly see an offset that shows over seconds). The past
spans at most PAST_WINDOW_SECONDS, starting at the record's first full delay state; a start with less
than P seconds before it keeps the training offset. P and kappa were chosen leave-one-flight-out over
the shared real and simulated windy flights (benchmarks/bench_identification.py)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .metrics import output_range
from .protocol import samples_for
from .refinement import OFFSET_EVERY_SECONDS, training_arrays, offset_correction

#: the longest past [s] an estimate looks at (the honest test window's last start has 30 s before it)
PAST_WINDOW_SECONDS = 30.0


@dataclass(frozen=True)
class OnlineOffset:
    """The online estimate of a model's input disturbance: rollouts of `past_seconds` [s] in the past,
    shrink `gain` (kappa, 0..1), `weights` (ny,) the outputs' 1 / training range (per output unit)."""

    past_seconds: float
    gain: float
    weights: np.ndarray

    def to_dict(self) -> dict:
        return {"past_seconds": float(self.past_seconds), "gain": float(self.gain), "weights": self.weights.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "OnlineOffset":
        return cls(float(d["past_seconds"]), float(d["gain"]), np.asarray(d["weights"], dtype=float))


def online_offsets(G: np.ndarray, y: np.ndarray, u: np.ndarray, starts, estimate: OnlineOffset, ts: float) -> np.ndarray:
    """d(s) (runs, nu) for each of `starts` (0-based samples of y (N, ny), u (N, nu) centred with the
    model's u_bar) of the delay model G = [B, A, A_d] (ny, nu + ny q): kappa times the input offset
    that minimises the weighted simulation error of the past rollouts ending by s (offset_correction)."""
    ny, nu = y.shape[1], u.shape[1]
    q = (G.shape[1] - nu) // ny
    past, every = samples_for(estimate.past_seconds, ts), samples_for(OFFSET_EVERY_SECONDS, ts)
    window = samples_for(PAST_WINDOW_SECONDS, ts)
    out = np.zeros((len(starts), nu))
    if estimate.gain == 0.0:
        return out
    for i, s in enumerate(np.asarray(starts, dtype=int)):
        first = max(q - 1, s - window)  # the newest sample of the oldest past rollout's initial state
        if s - first + 1 < past:
            continue
        part = slice(first - q + 1, s + 1)
        out[i] = estimate.gain * offset_correction(G, y[part], u[part], past, every, estimate.weights)
    return out


#: the default estimate of `search`'s pick (chosen leave-one-flight-out, benchmarks/bench_identification.py)
DEFAULT_PAST_SECONDS = 2.0
DEFAULT_GAIN = 1.0 / 3.0


def with_online_offset(model, flight, past_seconds: float = DEFAULT_PAST_SECONDS, gain: float = DEFAULT_GAIN):
    """`model` recording the online input-disturbance estimate (OnlineOffset: rollouts of
    `past_seconds`, shrink `gain`, outputs weighted by 1 / their range over its training window of
    `flight`) in options.online_offset, which prediction.score applies; gain 0 removes it."""
    options = {k: v for k, v in model.options.items() if k != "online_offset"}
    if gain > 0.0:
        y, _ = training_arrays(model, flight, "the online input-disturbance estimate")
        options["online_offset"] = OnlineOffset(past_seconds, gain, 1.0 / output_range(y, (0, len(y)))).to_dict()
    return replace(model, identification=replace(model.identification, options=options))
