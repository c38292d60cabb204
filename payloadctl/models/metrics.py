"""Prediction error: NMAE (thesis eq. 4.20) averaged over rollouts (sec. 4.6.2)."""

from __future__ import annotations

import numpy as np

from ..errors import DataError


def output_range(y: np.ndarray, window: tuple[int, int]) -> np.ndarray:
    """max - min of each output over samples [start, stop): the NMAE normaliser of eq. 4.20."""
    part = y[window[0] : window[1]]
    scale = part.max(axis=0) - part.min(axis=0)
    if np.any(~(scale > 0)):
        raise DataError(f"an output is constant over samples {window[0]}..{window[1] - 1}, so its NMAE is undefined")
    return scale


def nmae(predicted: np.ndarray, measured: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """NMAE per output: per run, mean |prediction - measurement| over the R samples (the exact
    first one included) divided by the output's range; then the mean over runs. (ny,)"""
    return np.mean(nmae_per_run(predicted, measured, scale), axis=0)


def nmae_per_run(predicted: np.ndarray, measured: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """NMAE of each run and output: (runs, ny)."""
    return np.mean(np.abs(predicted - measured), axis=1) / scale
