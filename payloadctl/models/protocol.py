"""Train/test windows, rollout starts, input offset and NMAE normalisation (thesis sec. 4.6.1-4.6.2).

Two protocols:

- ``honest`` (default): the test window is the first `test_seconds`; training starts after it
  plus a guard of half the smoothing window (so no smoothed training sample saw test data);
  u_bar is the mean training input; NMAE is normalised by each output's range over the test
  window; 10 rollout starts spread evenly from the first start with full delays to the last
  one that ends inside the test window.
- ``thesis``: what the thesis code did for practical flights (reference/thesis-protocol.md):
  training from t = 0 (overlapping the test window), u_bar and the normaliser over the whole
  record, run i starting at q + i * floor((N_test - R - q) / 10) (0-based).

Sample counts: the test window holds the samples with t - t0 < test_seconds (50 s at 0.03 s:
1667); a training length or horizon of T seconds is floor(T / ts) samples (20 s: 666).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DataError, SettingError, WindowError
from ..linear import PROTOCOLS, Windows

TEST_SECONDS = 50.0
HORIZON_SECONDS = 20.0
VALIDATION_SECONDS = 30.0
TRAIN_SECONDS = (30.0, 60.0, 90.0, 120.0)
DELAYS = (2, 60)
ROLLOUTS = 10
FULL_SECONDS = 90.0  # the thesis's windows from here up: 50 s test, 30 s validation, 10 s fits beside it
SHORTEST_SECONDS = 30.0  # below this the scaled windows leave fits of under 3.3 s: no default model
_EPS = 1e-9


def samples_for(seconds: float, ts: float) -> int:
    """floor(seconds / ts): samples in a span of `seconds` (training length, horizon)."""
    return int(math.floor(seconds / ts + _EPS))


def samples_before(seconds: float, ts: float) -> int:
    """Samples with t - t0 < seconds: ceil(seconds / ts) (the test window)."""
    return int(math.ceil(seconds / ts - _EPS))


def check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise SettingError(f"unknown protocol {protocol!r} (choose from {', '.join(PROTOCOLS)})")
    return protocol


def smoothing_guard(history: list[dict]) -> int:
    """Half the widest smoothing window in a table's history (ceil), 0 if it was never smoothed."""
    widest = 0
    for stage in history or []:
        if stage.get("stage") == "smooth":
            params = stage.get("params", {})
            for key in ("state_window", "input_window"):
                method = params.get(key.replace("window", "method"))
                if method != "none" and params.get(key) is not None:
                    widest = max(widest, int(params[key]))
    return (widest + 1) // 2


def split(n_samples: int, ts: float, protocol: str = "honest", test_seconds: float = TEST_SECONDS,
          train_seconds: float | None = None, train_samples: int | None = None, guard: int = 0) -> Windows:
    """Train/test windows of a record of `n_samples` samples at step `ts` [s].

    Training length: `train_samples`, else floor(train_seconds / ts), else (honest) the rest
    of the record. DataError if the record is too short.
    """
    check_protocol(protocol)
    if train_seconds is not None and train_samples is not None:
        raise SettingError("give train_seconds or train_samples, not both")
    n_test = samples_before(test_seconds, ts)
    if n_test < 2:
        raise SettingError(f"a test window of {test_seconds:g} s holds {n_test} samples of {ts:g} s; it needs at least 2",
                           setting="test_seconds")
    if n_test > n_samples:
        raise WindowError(f"the record has {n_samples} samples ({n_samples * ts:.2f} s), too short for a {test_seconds:g} s test window", "test")
    n_train = train_samples if train_samples is not None else (
        samples_for(train_seconds, ts) if train_seconds is not None else None)
    if protocol == "thesis":
        if n_train is None:
            n_train = n_samples
        if n_train > n_samples:
            raise DataError(f"{n_train} training samples requested but the record has {n_samples}")
        whole = (0, n_samples)
        return Windows("thesis", (0, n_test), (0, n_train), whole, whole, 0)
    start = n_test + guard
    available = n_samples - start
    if n_train is None:
        n_train = available
    if n_train > available or n_train < 2:
        raise WindowError(
            f"{n_train} training samples requested but only {max(available, 0)} follow the {test_seconds:g} s test window "
            f"({n_test} samples) and the {guard}-sample smoothing guard", "training" if available >= 2 else "test")
    train = (start, start + n_train)
    return Windows("honest", (0, n_test), train, train, (0, n_test), guard)


def validation_folds(windows: Windows, n_train: int, n_validation: int, folds: int) -> list[Windows]:
    """Rolling-origin validation folds inside the training span of honest `windows` (issue 13).

    `folds` validation windows of `n_validation` samples, evenly spread from the span's end to its
    start; each fold fits on the `n_train` samples next to its window on the side with more room
    (before it on a tie: fit on the earlier part, validate on the later), clipped to what that side
    holds, with the smoothing guard in between. Each fold is a Windows whose `test` is the
    validation window (rollouts) and whose `train` the fit (and u_bar) window; every fold's NMAE is
    normalised by the output range over the whole training span, one yardstick for all folds (a
    window's own range would let a quiet one, a hold with a tiny range, dominate the mean over
    folds); the test window is never touched. DataError if a fold leaves fewer than 2 fit samples.
    """
    a, b = windows.train
    g = windows.guard
    if folds < 1 or n_validation < 2:
        raise SettingError("need at least one validation fold of at least two samples")
    room = b - a - n_validation
    out = []
    for f in range(folds):
        v0 = b - n_validation - (room * f) // max(folds - 1, 1) if folds > 1 else b - n_validation
        v1 = v0 + n_validation
        before, after = v0 - g - a, b - v1 - g
        if before >= after:
            fit = (max(a, v0 - g - n_train), v0 - g)
        else:
            fit = (v1 + g, min(b, v1 + g + n_train))
        if room < 0 or fit[1] - fit[0] < 2:
            raise WindowError(
                f"the {b - a}-sample training span is too short for {folds} validation windows of {n_validation} "
                f"samples and a fit beside each (shorten the validation or the test window, or select on the test window)",
                "validation")
        out.append(Windows("honest", (v0, v1), fit, fit, (a, b), g))
    return out


def rollout_starts(windows: Windows, delays: int, horizon: int, n_rollouts: int = ROLLOUTS,
                   window: str = "test") -> np.ndarray:
    """0-based start samples of the rollouts in the test window (sec. 4.6.2); `window` names it in
    errors ("validation" where `windows` is a validation fold).

    thesis: q + i * floor((N_test - R - q) / n); honest: evenly from q - 1 (the first sample
    with a full delay history) to N_test - R (the last run ends on the window's last sample).
    """
    t0, t1 = windows.test
    n_test = t1 - t0
    if n_rollouts < 1 or horizon < 2:
        raise SettingError("need at least one rollout and a horizon of at least two samples")
    if windows.protocol == "thesis":
        interval = (n_test - horizon - delays) // n_rollouts
        if interval < 0:
            raise _rollouts_too_long(n_test, horizon, delays, window)
        return t0 + delays + interval * np.arange(n_rollouts)
    first, last = t0 + delays - 1, t1 - horizon
    if last < first:
        raise _rollouts_too_long(n_test, horizon, delays, window)
    if n_rollouts == 1:
        return np.array([first])
    return first + (np.arange(n_rollouts) * (last - first)) // (n_rollouts - 1)


def _rollouts_too_long(n_window: int, horizon: int, delays: int, window: str) -> WindowError:
    return WindowError(f"the {n_window}-sample {window} window is too short for {horizon}-sample rollouts "
                       f"with {delays} delays", "horizon" if window == "test" else window)


def starts_from_seconds(start_seconds: list[float], ts: float, delays: int) -> np.ndarray:
    """Start samples for explicit start times [s since the table's first sample] (rounded to the grid)."""
    starts = np.array([int(round(s / ts)) for s in start_seconds], dtype=int)
    if np.any(starts < delays - 1):
        raise SettingError(f"a rollout start before {(delays - 1) * ts:.2f} s leaves no room for the {delays} delays")
    return starts


def in_training(windows: Windows, starts, horizon: int) -> bool:
    """Whether any rollout [start, start + horizon) of a score overlaps the training window (on the
    table the model was fitted on): an in-sample score, not an honest one."""
    lo, hi = windows.train
    return any(int(s) < hi and int(s) + horizon > lo for s in starts)


def input_offset(u: np.ndarray, windows: Windows) -> np.ndarray:
    """u_bar: the mean input over the offset window (thesis sec. 4.6.6). (nu,)"""
    return np.mean(u[windows.offset[0] : windows.offset[1]], axis=0)


@dataclass(frozen=True)
class FlightWindows:
    """The default windows of a fit, score and search of one flight (see `flight_windows`):
    seconds, delays as (lowest, highest) samples, and the rule's reason in words."""

    usable_seconds: float
    scale: float  # 1.0: the thesis's windows; below 1, every window scaled by it
    test_seconds: float
    horizon_seconds: float
    validation_seconds: float
    train_seconds: tuple[float, ...]
    delays: tuple[int, int]
    reason: str

    def to_dict(self) -> dict:
        return {"usable_seconds": self.usable_seconds, "scale": self.scale, "test_seconds": self.test_seconds,
                "horizon_seconds": self.horizon_seconds, "validation_seconds": self.validation_seconds,
                "train_seconds": list(self.train_seconds), "delays": list(self.delays), "reason": self.reason}


def flight_windows(n_samples: int, ts: float) -> FlightWindows:
    """The windows rule: the default windows of a flight of T = n_samples * ts seconds.

    T >= 90 s (50 s test + 30 s validation + 10 s fits beside it): the thesis's windows (sec.
    4.6.2: 50 s test, 20 s rollouts; 30 s validation, 30-120 s training, q = 2..60). Shorter:
    every window, training length and the largest delay count scaled by T / 90 (rounded down to
    0.1 s and whole samples), so the test window stays 5/9 of the flight and a rollout 2/5 of it.

    Parameters
    ----------
    n_samples : int
        Samples in the flight table (the shortest, for several).
    ts : float
        Sample step [s].

    Returns
    -------
    FlightWindows
        The windows and the rule's reason.

    Raises
    ------
    WindowError
        Under 30 s (fits beside the validation windows under 3.3 s); its `suggestion` holds the
        scaled windows, which fit with the selection on the test window.
    """
    seconds = n_samples * ts
    f = min(1.0, seconds / FULL_SECONDS)

    def scaled(value: float) -> float:
        return value if f == 1.0 else math.floor(value * f * 10 + _EPS) / 10

    delays = (DELAYS[0], max(DELAYS[0], int(math.floor(DELAYS[1] * f + _EPS))))
    if f == 1.0:
        reason = f"the thesis's windows (the flight's {seconds:.1f} s hold at least {FULL_SECONDS:g} s)"
    else:
        reason = f"the thesis's windows scaled by {f:.3f} (the flight's {seconds:.1f} s of {FULL_SECONDS:g} s)"
    out = FlightWindows(round(seconds, 6), round(f, 6), scaled(TEST_SECONDS), scaled(HORIZON_SECONDS),
                        scaled(VALIDATION_SECONDS), tuple(scaled(t) for t in TRAIN_SECONDS), delays, reason)
    if seconds < SHORTEST_SECONDS:
        error = WindowError(f"the flight's {seconds:.1f} s are too short for any model with validation folds "
                            f"(the windows rule needs {SHORTEST_SECONDS:g} s)", "flight")
        error.suggestion = out  # the scaled windows, which fit with the selection on the test window
        raise error
    return out
