"""`--segment auto`: the longest span in which every flying condition holds."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from .raw import Signal


def longest_span(conditions: list[Signal]) -> tuple[float, float]:
    """(start, end) [s] of the longest run in which all boolean `conditions` hold, each held
    from one sample to the next (false before its first sample and after its last)."""
    if not conditions:
        raise DataError("automatic segmentation: the log holds no status topic or setpoint pattern to find the flight")
    times = np.unique(np.concatenate([c.time for c in conditions]))
    ok = np.ones(len(times), bool)
    for c in conditions:
        idx = np.searchsorted(c.time, times, side="right") - 1
        held = np.where(idx >= 0, c.values[np.clip(idx, 0, None), 0] != 0, False)
        held &= times <= c.time[-1]
        ok &= held
    if not ok.any():
        names = "; ".join(c.source for c in conditions)
        raise DataError(f"automatic segmentation: no span in which all of ({names}) hold")
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    k = int(np.argmax(times[stops] - times[starts]))
    return float(times[starts[k]]), float(times[stops[k]])


def bridge(time: np.ndarray, ok: np.ndarray, max_false_s: float) -> np.ndarray:
    """`ok` with its False runs that last at most `max_false_s` [s] between two True samples set True
    (PX4's position lock between stick inputs, the hover-thrust estimator's flickering validity)."""
    ok = np.asarray(ok, bool).copy()
    edges = np.diff(np.concatenate([[0], (~ok).astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if a > 0 and b < len(ok) and time[b] - time[a - 1] <= max_false_s:
            ok[a:b] = True
    return ok
