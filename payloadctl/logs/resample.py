"""Resampling onto the uniform grid, and the gaps (dropouts) that it bridges."""

from __future__ import annotations

import numpy as np

from ..errors import DataError, SettingError


#: the most rows a flight table may have (10 h at 0.03 s; 190 MB of float64 at 20 columns)
MAX_ROWS = 1_200_000
#: the shortest sample step a flight table may have [s] (1 kHz; the loggers record at most 250 Hz)
TS_MIN = 0.001


def make_grid(start: float, end: float, ts: float) -> np.ndarray:
    """start, start + ts, ... up to end [s] (end included when it falls on the grid)."""
    if not ts >= TS_MIN:
        raise SettingError(f"sample step ts = {ts} s is below {TS_MIN} s")
    n = int(np.floor((end - start) / ts + 1e-6)) + 1
    if n > MAX_ROWS:
        raise SettingError(f"window {start:.3f}..{end:.3f} s at ts = {ts} s would be {n} rows, more than {MAX_ROWS}: "
                         "a larger ts or a shorter start..end window")
    if n < 2:
        raise DataError(f"window {start:.3f}..{end:.3f} s holds fewer than two samples of ts = {ts} s")
    return start + ts * np.arange(n)


def linear(time: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of `values` (n, k) onto `grid`; quaternions go
    component-wise (not renormalised), as the thesis extraction did."""
    out = np.empty((len(grid), values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.interp(grid, time, values[:, j])
    return out


def find_gaps(time: np.ndarray, start: float, end: float, ts: float, steps_apart: float = 3.0) -> list[tuple[float, float, float]]:
    """Dropouts within [start, end]: (last sample before, first sample after, time missing [s]),
    where an interval between consecutive samples exceeds both ts and `steps_apart` times the
    signal's median step (1.5 for a signal sampled on a log's own fixed grid: one row missing is a gap); the time
    missing is the interval minus the median step."""
    lo = max(np.searchsorted(time, start, side="right") - 1, 0)
    hi = min(np.searchsorted(time, end, side="left") + 1, len(time))
    t = time[lo:hi]
    if len(t) < 2:
        return []
    steps = np.diff(t)
    step = float(np.median(steps))
    idx = np.flatnonzero(steps > max(ts, steps_apart * step))
    return [(float(t[i]), float(t[i + 1]), float(steps[i] - step)) for i in idx]


def merge_gaps(gaps: list[tuple[float, float]]) -> list[list[float]]:
    """Sorted union of overlapping intervals, rounded to the microsecond."""
    merged: list[list[float]] = []
    for a, b in sorted(gaps):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [[round(a, 6), round(b, 6)] for a, b in merged]
