"""Smoothers of the thesis's preprocessing (sec. 4.6.6): MATLAB ``smoothdata`` semantics.

The thesis smooths the states with ``smoothdata(x, 'loess', 20)`` and the acceleration
setpoint with ``smoothdata(u, 'gaussian', 6)``. Matched semantics
(/work/shared/reference/thesis-protocol.md step 2, MATLAB's moving-window convention):

- a window of ``window`` samples; odd: centred; even: ``window/2`` samples before the point
  and ``window/2 - 1`` after.
- ``loess``: local quadratic least squares with tricube weights
  ``w = (1 - |d/dmax|^3)^3``, d the sample distance from the point, dmax the largest |d| in
  its window. At the ends the window keeps its ``window`` samples and shifts inward.
- ``gaussian``: weights ``exp(-d^2 / (2 sigma^2))``, ``sigma = window / 5``; at the ends the
  window is truncated and the remaining weights renormalised to sum to one.
- ``sgolay``: ``scipy.signal.savgol_filter`` (quadratic, ``mode='interp'``, odd window).
- ``none``: a copy.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .constants import SMOOTHED_INPUTS, SMOOTHED_STATES, SMOOTHERS
from .errors import DataError, SettingError



def window_offsets(window: int) -> np.ndarray:
    """Sample offsets of a centred window: odd -> symmetric, even -> window/2 before, window/2-1 after."""
    before = window // 2
    after = window - 1 - before
    return np.arange(-before, after + 1)


def loess_weights(offsets: np.ndarray, at: float = 0.0) -> np.ndarray:
    """Linear weights h with sum(h * y) = value at `at` of the tricube-weighted quadratic fit to y(offsets)."""
    d = offsets - at
    dmax = np.max(np.abs(d))
    w = (1.0 - np.abs(d / dmax) ** 3) ** 3
    basis = np.vander(d, 3, increasing=True)  # [1, d, d^2]
    normal = basis.T @ (w[:, None] * basis)
    # value at d = 0 is the intercept: e1^T (X^T W X)^-1 X^T W
    coef = np.linalg.solve(normal, np.eye(3)[:, 0])
    return (basis @ coef) * w


def _sliding(y: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """out[i] = sum_j kernel[j] * y[i + j] for every full window (samples first)."""
    view = sliding_window_view(y, len(kernel), axis=0)  # (n - w + 1, channels, w)
    return view @ kernel


def _loess(y: np.ndarray, window: int) -> np.ndarray:
    n = y.shape[0]
    if n < 3:
        raise DataError(f"loess needs at least 3 samples, got {n}")
    window = min(window, n)
    if window < 3:
        raise DataError(f"loess needs a window of at least 3 samples, got {window}")
    offsets = window_offsets(window)
    before = -offsets[0]
    out = np.empty_like(y)
    # interior: the same weights everywhere, a correlation with the window
    first, last = before, n - 1 - offsets[-1]
    if last >= first:
        out[first : last + 1] = _sliding(y, loess_weights(offsets.astype(float)))
    # ends: the window shifted inward, the point off its centre
    grid = np.arange(window, dtype=float)
    for i in range(min(first, n)):
        out[i] = loess_weights(grid, at=float(i)) @ y[:window]
    for i in range(max(last + 1, first), n):
        out[i] = loess_weights(grid, at=float(i - (n - window))) @ y[n - window :]
    return out


def _gaussian(y: np.ndarray, window: int) -> np.ndarray:
    n = y.shape[0]
    offsets = window_offsets(window)
    sigma = window / 5.0
    kernel = np.exp(-(offsets.astype(float) ** 2) / (2.0 * sigma**2))
    before = -offsets[0]
    padded = np.zeros((n + window - 1,) + y.shape[1:])
    padded[before : before + n] = y
    present = np.zeros(n + window - 1)
    present[before : before + n] = 1.0
    total = _sliding(padded, kernel)
    norm = _sliding(present[:, None], kernel)
    return total / norm


def _sgolay(y: np.ndarray, window: int) -> np.ndarray:
    from scipy.signal import savgol_filter

    if window % 2 == 0:
        raise DataError(f"sgolay needs an odd window, got {window}")
    if window > y.shape[0]:
        raise DataError(f"sgolay window {window} is longer than the signal ({y.shape[0]} samples)")
    return savgol_filter(y, window, 2, axis=0, mode="interp")


def check_method(method: str, setting: str = "method") -> None:
    """SettingError (naming the parameter `setting`) unless `method` is one of SMOOTHERS."""
    if method not in SMOOTHERS:
        raise SettingError(f"unknown smoothing method {method!r} (choose from {', '.join(SMOOTHERS)})", setting=setting)


def smooth(x: np.ndarray, method: str, window: int) -> np.ndarray:
    """Smooth `x` (samples,) or (samples, channels) along samples with MATLAB smoothdata semantics.

    `window` is in samples. NaN in `x` raises DataError (the caller names column and time).
    """
    check_method(method)
    y = np.asarray(x, dtype=np.float64)
    if y.ndim not in (1, 2):
        raise DataError(f"smooth expects (samples,) or (samples, channels), got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(y.reshape(len(y), -1)), axis=1))[0])
        raise DataError(f"signal has a non-finite value at sample {bad}")
    if method == "none":
        return y.copy()
    if int(window) != window or window < 1:
        raise DataError(f"smoothing window must be a positive whole number of samples, got {window}")
    window = int(window)
    flat = y[:, None] if y.ndim == 1 else y
    if len(flat) == 0:
        return y.copy()
    out = {"loess": _loess, "gaussian": _gaussian, "sgolay": _sgolay}[method](flat, window)
    return out[:, 0] if y.ndim == 1 else out




def smooth_flight(flight, state_method: str = "loess", state_window: int = 20,
                  input_method: str = "gaussian", input_window: int = 8):
    """A new Flight with the state and input columns smoothed and the stage in its history
    (thesis sec. 4.6.1). Other columns are untouched; NaN raises DataError naming the column and the time.

    Parameters
    ----------
    flight : Flight
        The table (vn, ve, vd, swing_n, swing_e; an_sp, ae_sp, ad_sp).
    state_method, input_method : str
        "loess", "gaussian", "sgolay" or "none", for the states and the inputs.
    state_window, input_window : int
        Window lengths [samples] (thesis: loess 20 on the states, gaussian 8 on the inputs).

    Returns
    -------
    Flight
    """
    check_method(state_method, "state_method")
    check_method(input_method, "input_method")
    flight.require(SMOOTHED_STATES + SMOOTHED_INPUTS, "smoothing")
    data = flight.data.copy()
    time = flight.data["time"].to_numpy()
    for columns, method, window in ((SMOOTHED_STATES, state_method, state_window), (SMOOTHED_INPUTS, input_method, input_window)):
        block = data[list(columns)].to_numpy(dtype=np.float64)
        bad = ~np.isfinite(block)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise DataError(f"column {columns[col]} is NaN or infinite at t = {time[row]:.3f} s; "
                            "re-ingest with gap interpolation or trim the flight before smoothing")
        data[list(columns)] = smooth(block, method, window)
    params = {"state_method": state_method, "state_window": int(state_window),
              "input_method": input_method, "input_window": int(input_window)}
    return flight.with_stage("smooth", params, data)
