"""Input shaping of the velocity setpoint (numpy only: the onboard runner flies it).

A shaper is a train of impulses (times t_i from 0, amplitudes A_i summing to 1); the shaped
setpoint is sum_i A_i r(t - t_i). Tuned to a mode of damped frequency f_d [Hz] and damping
ratio zeta, with K = exp(-zeta pi / sqrt(1 - zeta^2)) and the damped half period T/2 = 1 / (2 f_d):

    ZV  (zero vibration):             A = [1, K] / (1 + K),             t = [0, T/2]
    ZVD (zero vibration, derivative): A = [1, 2K, K^2] / (1 + K)^2,     t = [0, T/2, T]

and a two-mode shaper (double pendulum) is the convolution of one shaper per mode. The mode to
tune to is the swing mode of the closed loop the shaper drives: the vehicle's velocity PID
around the pendulum (`closed_loop_swing_modes`), not the free pendulum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..constants import SHAPER_KINDS
from ..errors import SettingError
from ..linear import SWING_DAMPING_MAX, oscillatory_modes


@dataclass(frozen=True)
class Shaper:
    """Impulse times [s, from 0, increasing] and amplitudes [1, sum 1]."""

    times_s: np.ndarray
    amplitudes: np.ndarray

    def __post_init__(self):
        t, a = np.asarray(self.times_s, dtype=float), np.asarray(self.amplitudes, dtype=float)
        if t.ndim != 1 or t.shape != a.shape or not len(t):
            raise ValueError("shaper times and amplitudes must be equal-length non-empty vectors")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a))) or t[0] < 0 or np.any(np.diff(t) <= 0):
            raise ValueError("shaper times must be finite, non-negative and increasing")
        if abs(a.sum() - 1.0) > 1e-9:
            raise ValueError(f"shaper amplitudes sum to {a.sum()}, not 1")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "amplitudes", a)

    @property
    def duration_s(self) -> float:
        """Delay of the last impulse [s] (the rise-time cost of the shaper)."""
        return float(self.times_s[-1])

    def shape(self, time_s, setpoint) -> np.ndarray:
        """The shaped setpoint of a sampled schedule (held between samples, its first value before them)."""
        t = np.asarray(time_s, dtype=float)
        r = np.asarray(setpoint, dtype=float)
        out = np.zeros_like(r)
        for ti, ai in zip(self.times_s, self.amplitudes):
            k = np.searchsorted(t, t - ti + 1e-12, side="right") - 1
            out += ai * r[np.maximum(k, 0)]
        return out


def _k(damping_ratio: float) -> float:
    if not 0 <= damping_ratio < 1:
        raise ValueError(f"damping ratio must be in [0, 1), got {damping_ratio}")
    return math.exp(-damping_ratio * math.pi / math.sqrt(1.0 - damping_ratio**2))


def _half_period(frequency_hz: float) -> float:
    if not (frequency_hz > 0 and math.isfinite(frequency_hz)):
        raise ValueError(f"mode frequency must be positive, got {frequency_hz}")
    return 0.5 / frequency_hz


def zv(frequency_hz: float, damping_ratio: float) -> Shaper:
    """ZV shaper for a mode of damped frequency `frequency_hz` [Hz] and damping ratio [1]."""
    K, h = _k(damping_ratio), _half_period(frequency_hz)
    return Shaper(np.array([0.0, h]), np.array([1.0, K]) / (1.0 + K))


def zvd(frequency_hz: float, damping_ratio: float) -> Shaper:
    """ZVD shaper (robust to frequency error, one damped period long)."""
    K, h = _k(damping_ratio), _half_period(frequency_hz)
    return Shaper(np.array([0.0, h, 2 * h]), np.array([1.0, 2 * K, K * K]) / (1.0 + K) ** 2)


def two_mode(shaper_a: Shaper, shaper_b: Shaper) -> Shaper:
    """The convolution of two shapers (cancels both modes), impulses at equal times merged."""
    t = (shaper_a.times_s[:, None] + shaper_b.times_s[None, :]).ravel()
    a = (shaper_a.amplitudes[:, None] * shaper_b.amplitudes[None, :]).ravel()
    key = np.round(t, 9)
    times, inverse = np.unique(key, return_inverse=True)
    return Shaper(times, np.bincount(inverse, weights=a) / np.sum(a))


KINDS = {"zv": zv, "zvd": zvd}


def design(kind: str, modes: list) -> Shaper:
    """A shaper of `kind` (zv, zvd; two-mode: ZVD per swing mode, the first two lightly damped
    ones, convolved) for modes [{frequency_hz, damping_ratio}, ...] ranked by weight (the first is
    the swing mode)."""
    if kind in KINDS:
        return KINDS[kind](modes[0]["frequency_hz"], modes[0]["damping_ratio"])
    if kind == "two-mode":
        # swing modes only: a well-damped mode is the velocity loop's (0.08 Hz on the Honeybee), not a link's
        swing = [m for m in modes if m["damping_ratio"] <= SWING_DAMPING_MAX]
        if len(swing) < 2:
            raise ValueError(f"a two-mode shaper needs two swing modes (damping ratio at most {SWING_DAMPING_MAX}); "
                             f"the model shows {len(swing)}")
        return two_mode(zvd(swing[0]["frequency_hz"], swing[0]["damping_ratio"]),
                        zvd(swing[1]["frequency_hz"], swing[1]["damping_ratio"]))
    raise SettingError(f"unknown shaper kind {kind!r} (choose from {', '.join(SHAPER_KINDS)})", setting="kind")


class ShapedSetpoint:
    """The causal per-tick shaper on a grid of `ts` seconds: `.step(setpoint)` returns
    sum_i A_i r(t - t_i), a fractional delay t_i / ts interpolated linearly between ticks
    (exact on a ramp; a step's impulse is split over two ticks around t_i)."""

    def __init__(self, shaper: Shaper, ts: float):
        if not ts > 0:
            raise ValueError(f"shaper tick ts must be positive, got {ts}")
        self.shaper, self.ts = shaper, float(ts)
        d = shaper.times_s / self.ts
        self._whole = np.floor(d + 1e-9).astype(int)
        self._frac = np.clip(d - self._whole, 0.0, 1.0)
        self._history = np.zeros(int(self._whole[-1]) + 2)
        self._primed = False

    def reset(self) -> None:
        """Forget the past setpoints (the next step fills the history with its value)."""
        self._primed = False

    def step(self, setpoint: float) -> float:
        h = self._history
        if not self._primed:
            h[:] = setpoint
            self._primed = True
        h[1:] = h[:-1].copy()
        h[0] = setpoint
        a = self.shaper.amplitudes
        return float(np.sum(a * ((1.0 - self._frac) * h[self._whole] + self._frac * h[self._whole + 1])))


def closed_loop_swing_modes(A, B, C, velocity_output: int, swing_outputs, ts: float, gains) -> list:
    """Oscillatory modes (ranked, as linear.oscillatory_modes) of a linear model x+ = A x + B u,
    y = C x, driven by acceleration u and closed with the vehicle's velocity PID on output
    `velocity_output` (PX4's form, sim/controller.py: u = p e + integral(i e) - d dv/dt, dv/dt
    low-passed at veld_lp_hz), from the velocity setpoint to the swing outputs.

    `gains`: an object or dict with p_xy [1/s], i_xy [1/s^2], d_xy [1], veld_lp_hz [Hz]
    (sim.controller.VelocityGains). The PID is discretised at the model's step `ts`.
    Closed-loop state [x_k, I_{k-1}, D_{k-1}, v_{k-1}]."""
    g = gains if isinstance(gains, dict) else {k: getattr(gains, k) for k in ("p_xy", "i_xy", "d_xy", "veld_lp_hz")}
    kp, ki, kd = float(g["p_xy"]), float(g["i_xy"]), float(g["d_xy"])
    alpha = 1.0 - math.exp(-2.0 * math.pi * float(g["veld_lp_hz"]) * ts)
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    n = A.shape[0]
    B = B[:, :1]
    cv = C[velocity_output]
    # u_k = Fx x_k + f_i I_{k-1} + f_d D_{k-1} + f_v v_{k-1} + (kp + ki ts) r
    Fx = -(kp + ki * ts + kd * alpha / ts) * cv
    f_i, f_d, f_v = 1.0, -kd * (1.0 - alpha), kd * alpha / ts
    Acl = np.zeros((n + 3, n + 3))
    Acl[:n, :n] = A + B @ Fx[None, :]
    Acl[:n, n], Acl[:n, n + 1], Acl[:n, n + 2] = B[:, 0] * f_i, B[:, 0] * f_d, B[:, 0] * f_v
    Acl[n, :n], Acl[n, n] = -ki * ts * cv, 1.0  # I_k = I_{k-1} + ki ts (r - v_k)
    Acl[n + 1, :n], Acl[n + 1, n + 1], Acl[n + 1, n + 2] = alpha / ts * cv, 1.0 - alpha, -alpha / ts
    Acl[n + 2, :n] = cv  # v_{k-1} of the next step
    Bcl = np.zeros((n + 3, 1))
    Bcl[:n, 0] = B[:, 0] * (kp + ki * ts)
    Bcl[n, 0] = ki * ts
    Cs = np.hstack([C[list(swing_outputs)], np.zeros((len(swing_outputs), 3))])
    return oscillatory_modes(Acl, Bcl, Cs, ts)


#: the references a shaper file prefilters (both horizontal axes: the swing mode is the same)
REFERENCES = ("vn_sp", "ve_sp")


def self_test_references(shaper: Shaper, ts: float) -> list:
    """A reference sequence [[vn_sp, ve_sp], ...] covering the shaper's whole length twice:
    hover, a step, a reversal, with the east axis mirrored and halved."""
    ticks = int(math.ceil(shaper.duration_s / ts)) + 3
    north = [0.0] * 2 + [1.5] * ticks + [-2.0] * ticks
    return [[v, -0.5 * v] for v in north]


def shaper_document(shaper: Shaper, kind: str, modes: list, ts: float, provenance: dict | None = None) -> dict:
    """The content of a shaper controller file (kind "shaper", docs/formats.md; unsealed):
    impulses, the modes they were tuned to, and a self-test sequence through `ShapedSetpoint`."""
    references = self_test_references(shaper, ts)
    filters = [ShapedSetpoint(shaper, ts) for _ in REFERENCES]
    expected = [[f.step(v) for f, v in zip(filters, row)] for row in references]
    return {
        "kind": "shaper",
        "ts": float(ts),
        "signals": {"references": [{"name": name, "unit": "m/s"} for name in REFERENCES]},
        "shaper": {"type": kind, "times_s": shaper.times_s.tolist(), "amplitudes": shaper.amplitudes.tolist(),
                   "modes": [{k: float(m[k]) for k in ("frequency_hz", "damping_ratio")} for m in modes]},
        "provenance": provenance or {},
        "self_tests": [{"references": references, "expected": expected}],
    }
