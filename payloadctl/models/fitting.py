"""Fitting a delay model to a flight or to arrays: the signals, the training window, the output
scaling the truncated SVD needs, and the method's own matrices (thesis secs. 4.4-4.5, protocol
steps 7-8). Only computes: files are read and written by payloadctl.store.model."""

from __future__ import annotations

import numpy as np

from .. import __version__
from ..errors import DataError, SettingError
from ..linear import Identification, LinearModel, delay_model
from ..numerics import single_threaded_blas
from ..table import UNITS, Flight, check_signals
from .methods import method_of
from .protocol import TEST_SECONDS, input_offset, smoothing_guard, split




#: how outputs are scaled inside the fit (the truncated SVD is not scale-invariant):
#: "degrees" turns rad columns into degrees, as the thesis code fitted them; "none" keeps table units
SCALINGS = ("degrees", "none")


#: --axes presets: (outputs, inputs); the thesis's north-axis plant and its -xy flight
AXES = {
    "n": (["vn", "swing_n"], ["an_sp"]),
    "ne": (["vn", "ve", "swing_n", "swing_e"], ["an_sp", "ae_sp"]),
}


def table_arrays(flight: Flight, outputs: list[str], inputs: list[str], for_what: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(y (N, ny), u (N, nu)) from a flight table; DataError naming missing columns (and `for_what` needs them)."""
    flight.require(list(outputs) + list(inputs), for_what)
    y = np.column_stack([flight.column(c) for c in outputs])
    u = np.column_stack([flight.column(c) for c in inputs])
    return y, u


def identify(flight: Flight, method: str, delays: int, rank: int, *, outputs: list[str] | None = None,
             inputs: list[str] | None = None, protocol: str = "honest", test_seconds: float = TEST_SECONDS,
             train_seconds: float | None = None, train_samples: int | None = None,
             stabilise: bool = True, scaling: str = "degrees", u_bar: np.ndarray | None = None) -> LinearModel:
    """Fit `method` ("dmdc" | "havok") with q = `delays`, p = `rank` to the training window of
    `flight` under `protocol`; u_bar (sec. 4.6.6; default the mean training input, or as given, as
    for the members of an ensemble) is removed from the input before fitting.

    With `scaling` "degrees" the angle outputs enter the fit in degrees (the thesis code's
    units); the model is returned in table units either way."""
    outputs = list(outputs or AXES["n"][0])
    inputs = list(inputs or AXES["n"][1])
    check_signals(outputs, inputs)
    y, u = table_arrays(flight, outputs, inputs, f"the {method} fit")
    guard = smoothing_guard(flight.meta.get("history", [])) if protocol == "honest" else 0
    windows = split(len(y), flight.ts, protocol, test_seconds, train_seconds, train_samples, guard)
    u_bar = input_offset(u, windows) if u_bar is None else np.asarray(u_bar, dtype=float)
    t0, t1 = windows.train
    a, b, singular_values, matrices, options = fit_delay_model(method, y[t0:t1], u[t0:t1] - u_bar, delays, rank,
                                                               outputs, stabilise, scaling)
    meta = flight.meta
    windows_doc = windows.to_dict(flight.ts)
    windows_doc["test_seconds"] = float(test_seconds)
    provenance = {"table_sha256": meta.get("sha256"), "source": meta.get("source", {}),
                  "history": meta.get("history", []), "payloadctl_version": __version__}
    return delay_model(a, b, outputs, inputs, flight.ts, u_bar, int(delays), provenance,
                       Identification(method, int(rank), singular_values, windows_doc, matrices, options))


def fit_delay_model(method: str, y: np.ndarray, u: np.ndarray, delays: int, rank: int, outputs: list[str],
                    stabilise: bool = True, scaling: str = "degrees"):
    """Fit `method` to training outputs y (N, ny) and centred inputs u (N, nu): the delay-embedded
    (A, B) in table units, every singular value, the method's own matrices and the fit options.

    With `scaling` "degrees" the rad outputs (by their column names) enter the fit in degrees."""
    fitter = method_of(method)
    if scaling not in SCALINGS:
        raise SettingError(f"unknown output scaling {scaling!r} (choose from {', '.join(SCALINGS)})")
    factors = output_factors(outputs, scaling)
    options = {"output_scaling": scaling, "output_factors": factors.tolist()}
    with single_threaded_blas():
        a, b, singular_values, fit_options = fitter.fit(y * factors, u, delays, rank, stabilise)
    options.update(fit_options)
    a, b = unscale(a, b, factors)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise DataError(f"the {method} fit produced non-finite matrices (q = {delays}, p = {rank})")
    return a, b, singular_values, fitter.matrices(a, b, len(outputs), delays), options


def output_factors(outputs: list[str], scaling: str) -> np.ndarray:
    """Per-output factor applied before fitting: 180/pi for rad columns under "degrees", else 1."""
    deg = 180.0 / np.pi
    return np.array([deg if scaling == "degrees" and UNITS.get(o) == "rad" else 1.0 for o in outputs])


def unscale(a: np.ndarray, b: np.ndarray, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A model fitted on D y, returned for y: A -> T^-1 A T, B -> T^-1 B with T = diag(D, ..., D)."""
    t = np.tile(factors, a.shape[0] // len(factors))
    if np.all(t == 1.0):
        return a, b
    return (a * t[None, :]) / t[:, None], b / t[:, None]
