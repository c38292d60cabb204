"""Velocity-setpoint schedules: piecewise-constant steps (thesis Table 4.1 or scripted)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SettingError

#: thesis Table 4.1: velocity step [m/s] and step interval [s] ranges
STEP_RANGE = (0.0, 3.0)
INTERVAL_RANGE = (10.0, 25.0)


@dataclass(frozen=True)
class Schedule:
    """Velocity setpoint steps: from `time_s[k]` [s after the flight's start] the setpoint is
    (vn_sp[k], ve_sp[k]) [m/s] until the next step; before the first step it is zero."""

    time_s: tuple[float, ...]
    vn_sp: tuple[float, ...]
    ve_sp: tuple[float, ...]

    def __post_init__(self):
        t = np.asarray(self.time_s, dtype=float)
        if not (len(t) == len(self.vn_sp) == len(self.ve_sp)):
            raise SettingError("schedule columns time_s, vn_sp, ve_sp differ in length")
        values = np.concatenate([t, np.asarray(self.vn_sp, float), np.asarray(self.ve_sp, float)])
        if not np.all(np.isfinite(values)):
            raise SettingError("schedule holds a non-finite value")
        if len(t) and (t[0] < 0 or np.any(np.diff(t) <= 0)):
            raise SettingError("schedule times must be non-negative and strictly increasing")

    @classmethod
    def steps(cls, steps) -> "Schedule":
        """From rows (time_s, vn_sp[, ve_sp])."""
        rows = [tuple(float(v) for v in r) + (0.0,) * (3 - len(r)) for r in steps]
        if not rows:
            return cls((), (), ())
        t, n, e = zip(*rows)
        return cls(t, n, e)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vn_sp, ve_sp) at times t [s after the start]."""
        t = np.asarray(t, dtype=float)
        if not self.time_s:
            return np.zeros_like(t), np.zeros_like(t)
        k = np.searchsorted(np.asarray(self.time_s), t, side="right") - 1
        vn = np.where(k >= 0, np.asarray(self.vn_sp)[np.maximum(k, 0)], 0.0)
        ve = np.where(k >= 0, np.asarray(self.ve_sp)[np.maximum(k, 0)], 0.0)
        return vn, ve

    def to_dict(self) -> dict:
        return {"time_s": list(self.time_s), "vn_sp": list(self.vn_sp), "ve_sp": list(self.ve_sp)}


def random_step_schedule(
    duration_s: float,
    seed: int,
    axes: str = "n",
    min_step: float = STEP_RANGE[0],
    max_step: float = STEP_RANGE[1],
    min_interval: float = INTERVAL_RANGE[0],
    max_interval: float = INTERVAL_RANGE[1],
    start_s: float = 2.0,
) -> Schedule:
    """Thesis Table 4.1 random velocity steps.

    From `start_s` on, each interval lasts U(min_interval, max_interval) s and holds a setpoint
    of magnitude U(min_step, max_step) m/s with a random sign, per axis ("n": north only,
    "ne": north and east drawn independently). Same arguments, same schedule.
    """
    if axes not in ("n", "ne"):
        raise SettingError(f"axes must be 'n' or 'ne', got {axes!r}")
    if not (0 <= min_step <= max_step) or not (0 < min_interval <= max_interval):
        raise SettingError("step range must satisfy 0 <= min <= max and interval range 0 < min <= max")
    rng = np.random.default_rng([seed, 41])
    times, vn, ve = [], [], []
    t = float(start_s)
    while t < duration_s:
        times.append(round(t, 6))
        mag = rng.uniform(min_step, max_step, size=2)
        sign = rng.choice([-1.0, 1.0], size=2)
        vn.append(round(float(sign[0] * mag[0]), 6))
        ve.append(round(float(sign[1] * mag[1]), 6) if axes == "ne" else 0.0)
        t += rng.uniform(min_interval, max_interval)
    return Schedule(tuple(times), tuple(vn), tuple(ve))
