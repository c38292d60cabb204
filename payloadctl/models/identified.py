"""Identified models as plain data, and the flight-level fit and score that CLI and search share.

`identify` fits DMDc or HAVOK to a flight table under a protocol; `score` rolls a model out on a
table and reports NMAE (sec. 4.6.2). Both only compute: files are read and written by
payloadctl.store.model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import __version__
from ..errors import DataError, SettingError
from ..numerics import single_threaded_blas
from ..table import UNITS, Flight
from .protocol import (HORIZON_SECONDS, ROLLOUTS, TEST_SECONDS, Windows, check_protocol, input_offset, rollout_starts,
                       samples_before, samples_for, smoothing_guard, split, starts_from_seconds)
from .dmdc import fit_dmdc
from .havok import fit_havok
from .metrics import nmae, output_range
from ..linear import Identification, LinearModel, delay_model, from_output_rows, spectral_radius
from .rollout import delay_states, oldest_first, run_rollouts

METHODS = ("dmdc", "havok")
#: how outputs are scaled inside the fit (the truncated SVD is not scale-invariant):
#: "degrees" turns rad columns into degrees, as the thesis code fitted them; "none" keeps table units
SCALINGS = ("degrees", "none")
#: --axes presets: (outputs, inputs); the thesis's north-axis plant and its -xy flight
AXES = {
    "n": (["vn", "swing_n"], ["an_sp"]),
    "ne": (["vn", "ve", "swing_n", "swing_e"], ["an_sp", "ae_sp"]),
}


def check_signals(outputs, inputs) -> None:
    """SettingError (setting "outputs" or "inputs") unless the outputs and the inputs are non-empty
    lists of distinct column names, none of them `time` and none both an output and an input."""
    for setting, names in (("outputs", list(outputs)), ("inputs", list(inputs))):
        if not names or not all(isinstance(n, str) and n for n in names):
            raise SettingError(f"the model needs at least one {setting[:-1]} column, got {names}", setting=setting)
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise SettingError(f"{setting} name {', '.join(twice)} more than once", setting=setting)
        if "time" in names:
            raise SettingError(f"time is the table's clock, not a signal ({setting})", setting=setting)
    both = [n for n in outputs if n in inputs]
    if both:
        raise SettingError(f"{', '.join(both)} cannot be both an output and an input: a model cannot be driven by "
                           "what it predicts", setting="inputs")


def validate_model(model: LinearModel) -> None:
    """DataError (no path) naming the first thing that makes `model` one no stage can use: what
    store.model checks before it writes a model and after it reads one. A poor model (unstable,
    or an input moving its velocity the wrong way) is still a model: that is judged where a
    controller is made (control.export)."""
    from .protocol import PROTOCOLS

    if model.identification is None or model.layout != "delay":
        raise DataError("not an identified delay model (x_k = [y_k; ...; y_{k-q+1}] with its identification)")
    if model.method not in METHODS:
        raise DataError(f"unknown model method {model.method!r}")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (model.delays, model.rank)):
        raise DataError("model delays and rank must be positive integers")
    check_seconds(model.ts)
    try:
        check_signals(model.outputs, model.inputs)
    except SettingError as exc:
        raise DataError(f"model {exc.message}") from None
    n, nu = model.n_outputs * model.delays, len(model.inputs)
    for key, shape in (("A", (n, n)), ("B", (n, nu)), ("u_bar", (nu,))):
        a = np.asarray(getattr(model, key))
        if a.shape != shape:
            raise DataError(f"model entry {key!r} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise DataError(f"model entry {key!r} holds non-finite values")
    for key, a in model.matrices.items():
        if not np.all(np.isfinite(a)):
            raise DataError(f"model entry {key!r} holds non-finite values")
    try:
        windows = Windows.from_dict(model.windows)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"model windows are incomplete or garbled ({exc})") from None
    if windows.protocol not in PROTOCOLS:
        raise DataError(f"unknown protocol {windows.protocol!r} in the model windows")
    _check_scoring(model.windows)


def check_seconds(ts) -> None:
    """DataError unless the sample time `ts` is a positive finite number [s]."""
    if not (isinstance(ts, (int, float)) and not isinstance(ts, bool) and np.isfinite(ts) and ts > 0):
        raise DataError("model ts must be a positive number of seconds")


def _check_scoring(windows: dict) -> None:
    """The scoring entries of the windows (model file v3, `with_scoring`), where present: horizon
    [s] positive, test window [s] non-negative (0 for an array fit), rollouts a positive integer,
    rule a mapping."""
    for key, zero_ok in (("horizon_seconds", False), ("test_seconds", True)):
        value = windows.get(key, 1.0)
        number = not isinstance(value, bool) and isinstance(value, (int, float)) and bool(np.isfinite(value))
        if not (number and (value > 0 or (zero_ok and value == 0))):
            raise DataError(f"model windows.{key} must be a {'non-negative' if zero_ok else 'positive'} number "
                            f"of seconds, got {value!r}")
    rollouts = windows.get("rollouts", 1)
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise DataError(f"model windows.rollouts must be a positive integer, got {rollouts!r}")
    if not isinstance(windows.get("rule", {}), dict):
        raise DataError("model windows.rule must be a mapping (the windows rule's choice)")


def table_arrays(flight: Flight, outputs: list[str], inputs: list[str], for_what: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(y (N, ny), u (N, nu)) from a flight table; DataError naming missing columns (and `for_what` needs them)."""
    flight.require(list(outputs) + list(inputs), for_what)
    y = np.column_stack([flight.column(c) for c in outputs])
    u = np.column_stack([flight.column(c) for c in inputs])
    return y, u


def identify(flight: Flight, method: str, delays: int, rank: int, outputs: list[str] | None = None,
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
    if method not in METHODS:
        raise SettingError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    if scaling not in SCALINGS:
        raise SettingError(f"unknown output scaling {scaling!r} (choose from {', '.join(SCALINGS)})")
    factors = output_factors(outputs, scaling)
    options = {"output_scaling": scaling, "output_factors": factors.tolist()}
    with single_threaded_blas():
        if method == "dmdc":
            fit = fit_dmdc(y * factors, u, delays, rank)
        else:
            fit = fit_havok(y * factors, u, delays, rank, stabilise_eigenvalues=stabilise)
            options.update(stabilise=bool(stabilise), stabilise_passes=fit.stabilise_passes)
    a, b = unscale(*fit.state_space(), factors)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise DataError(f"the {method} fit produced non-finite matrices (q = {delays}, p = {rank})")
    return a, b, fit.singular_values, method_matrices(method, a, b, len(outputs), delays), options


def average_rows(rows: list[np.ndarray]) -> np.ndarray:
    """Average delay models sharing u_bar, given by their output rows G_i = [B_i, A_i, A_d,i]
    (ny, nu + ny q_i): the rows padded with zeros to the largest q, then averaged (one linear model
    whose prediction is the members' mean one-step prediction)."""
    mean = np.zeros((rows[0].shape[0], max(r.shape[1] for r in rows)))
    for r in rows:
        mean[:, :r.shape[1]] += r / len(rows)
    return mean


def _starts_every(q: int, n_samples: int, horizon: int, every: int) -> np.ndarray:
    """Rollout starts every `every`-th sample of a record of `n_samples` (the first with q samples of history)."""
    return np.arange(q - 1, n_samples - horizon + 1, max(1, every))


def _step_response(a: np.ndarray, b: np.ndarray, horizon: int, ny: int) -> np.ndarray:
    """(horizon, ny, nu): the outputs from rest with input j held at 1 from step 0, for every j."""
    from .fast_rollout import fast_rollout

    return np.stack([fast_rollout(a, b[:, [j]], np.zeros((1, len(a))), np.ones((1, horizon - 1, 1)), ny)[0]
                     for j in range(b.shape[1])], axis=2)


def _training_arrays(model: LinearModel, flight: Flight, for_what: str) -> tuple[np.ndarray, np.ndarray]:
    """y (N, ny) and the centred u - u_bar (N, nu) of `model`'s training window of `flight`."""
    y, u = table_arrays(flight, model.outputs, model.inputs, for_what)
    t0, t1 = model.windows["train"]["start_sample"], model.windows["train"]["stop_sample"]
    return y[t0:t1], u[t0:t1] - model.u_bar


def offset_correction(G: np.ndarray, y: np.ndarray, u: np.ndarray, horizon: int, every: int) -> np.ndarray:
    """The input offset d (nu,) that minimises the simulation error of the delay model G = [B, A, A_d]
    (ny, nu + ny q) on its own training data y (N, ny), u (N, nu) (u already centred): open-loop
    rollouts of `horizon` samples from every `every`-th sample, each output's error weighted by
    1 / its range; the model predicts with u - d. Linear least squares: a rollout is linear in d
    (its prediction minus d times the model's step response). The mean training input is a poor
    offset where the record's mean acceleration or velocity is not zero (the offset then carries
    dv/T and the drag at the mean speed), and a 20 s rollout drifts with every 0.01 m/s^2 of it."""
    ny, nu = y.shape[1], u.shape[1]
    q = (G.shape[1] - nu) // ny
    a, b = from_output_rows(G, nu)
    starts = _starts_every(q, len(y), horizon, every)
    if len(starts) == 0:
        return np.zeros(nu)
    predicted, measured = run_rollouts(a, b, delay_states(y, starts, q), y, u, starts, horizon)
    step = _step_response(a, b, horizon, ny)
    w = 1.0 / output_range(y, (0, len(y)))
    M = np.tile((step * w[None, :, None]).reshape(horizon * ny, nu), (len(starts), 1))
    return np.linalg.lstsq(M, ((predicted - measured) * w).reshape(-1), rcond=None)[0]


#: spacing [s] of the rollout starts the input-offset refinement fits on
OFFSET_EVERY_SECONDS = 1.0


def refine_offset(model: LinearModel, flight: Flight, horizon_seconds: float = HORIZON_SECONDS,
                  every_seconds: float = OFFSET_EVERY_SECONDS) -> LinearModel:
    """`model` with u_bar moved by offset_correction on its training window of `flight` (rollouts
    of `horizon_seconds` from every `every_seconds`); options.input_offset records it."""
    y, u = _training_arrays(model, flight, "the input-offset refinement")
    with single_threaded_blas():
        d = offset_correction(model.output_rows, y, u, samples_for(horizon_seconds, model.ts),
                              samples_for(every_seconds, model.ts))
    options = {**model.options, "input_offset": {"refined": True, "mean_input": model.u_bar.tolist()}}
    return replace(model, u_bar=model.u_bar + d, identification=replace(model.identification, options=options))


def average_models(models: list[LinearModel]) -> LinearModel:
    """One delay model from several of one method, outputs, inputs and u_bar (average_rows): a single
    linear model that predict and export-mpc use as any other. Windows and provenance of the member
    with the longest training window; `options.ensemble` lists the members."""
    ny, nu = models[0].n_outputs, len(models[0].inputs)
    if any(not np.array_equal(m.u_bar, models[0].u_bar) for m in models):
        raise SettingError("only models with the same input offset u_bar can be averaged")
    output_rows = average_rows([m.output_rows for m in models])
    u_bar = models[0].u_bar
    q = (output_rows.shape[1] - nu) // ny
    a, b = from_output_rows(output_rows, nu)
    longest = max(models, key=lambda m: (m.windows["train"]["samples"], m.delays))
    members = [{"delays": m.delays, "rank": m.rank, "train_samples": m.windows["train"]["samples"]} for m in models]
    identification = Identification(longest.method, max(m.rank for m in models), np.zeros(0), longest.windows,
                                    method_matrices(longest.method, a, b, ny, q), {**longest.options, "ensemble": members})
    return delay_model(a, b, longest.outputs, longest.inputs, longest.ts, u_bar, q, longest.provenance, identification)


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


def method_matrices(method: str, a: np.ndarray, b: np.ndarray, ny: int, delays: int) -> dict:
    """The method's own matrices from the delay-embedded form: DMDc A, A_d, B (eq. 4.5);
    HAVOK A_tilde, B_tilde (eq. 4.12) in the thesis's oldest-first order a_k."""
    if method == "dmdc":
        return {"A": a[:ny, :ny], "A_d": a[:ny, ny:], "B": b[:ny]}
    order = oldest_first(ny, delays)
    return {"A_tilde": a[np.ix_(order, order)], "B_tilde": b[order]}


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
          horizon_seconds: float | None = None, start_seconds: list[float] | None = None) -> Prediction:
    """Open-loop rollouts of `model` on `flight` from measured initial conditions (the newest
    output and the q - 1 before it) driven by the measured input minus u_bar; NMAE (eq. 4.20).
    Rollout count and horizon [s] default to the model's own (`with_scoring`), else 10 and 20 s."""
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
    with single_threaded_blas():
        predicted, measured = run_rollouts(model.A, model.B, x0, y, u - model.u_bar, starts, horizon)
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


def _fft_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n: a length pocketfft transforms fast."""
    best = 1 << max(0, (n - 1).bit_length())
    f5 = 1
    while f5 < best:
        f35 = f5
        while f35 < best:
            f = f35
            while f < n:
                f *= 2
            best = min(best, f)
            f35 *= 3
        f5 *= 5
    return best


def rows_refinement(G: np.ndarray, y: np.ndarray, u: np.ndarray, horizon: int, every: int, radius_limit: float,
                    directions: int | None = None, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(G', d): the output rows G = [B, A, A_d] (ny, nu + ny q) of a delay model refined by Gauss-Newton
    on the simulation error instead of the one-step error the fit minimises, then the input offset d
    (nu,) of offset_correction for G' (the model predicts with u - d). The error is offset_correction's:
    open-loop rollouts (sec. 4.6.2) of `horizon` samples from every `every`-th sample of y (N, ny), u (N, nu,
    centred), each output weighted by 1 / its range, here squared and with each rollout's own best
    input offset removed (its step response projected out), so that the rows fit the dynamics, not
    the offset's drift over the record. Each row moves within the `directions` (default 8 ny)
    leading principal directions of the scaled regressor [u_k; x_k]; a rollout's sensitivity to a row
    is its predicted regressor convolved with the model's impulse response (FFT). A step is halved
    until the plain error falls and the largest eigenvalue magnitude stays below `radius_limit`."""
    from numpy.fft import irfft, rfft  # numpy's pocketfft: no scipy import for the refinement

    from .fast_rollout import fast_rollout

    from .rollout import input_windows, output_windows

    ny, nu = y.shape[1], u.shape[1]
    q = (G.shape[1] - nu) // ny
    n, k_dir = ny * q, directions or 8 * ny
    starts = _starts_every(q, len(y), horizon, every)
    if len(starts) == 0:
        return G, np.zeros(nu)
    w = 1.0 / output_range(y, (0, len(y)))
    measured, x0 = output_windows(y, starts, horizon), delay_states(y, starts, q)
    inputs = input_windows(u, starts, horizon)
    regressor = np.hstack([u[q - 1:-1], delay_states(y, np.arange(q - 1, len(y) - 1), q)])
    scale = 1.0 / np.concatenate([u.std(axis=0) + 1e-12, np.tile(1.0 / w, q)])
    basis = np.linalg.svd((regressor * scale).T, full_matrices=False)[0][:, :k_dir].T * scale  # (k, nu + n)
    k_dir = len(basis)
    width = ny * k_dir
    history = np.stack([y[s - q + 1:s + 1] for s in starts])  # (runs, q, ny), oldest first
    nfft = _fft_length(2 * horizon - 1)  # the circular convolution is the linear one
    impulse = np.zeros((1, horizon - 1, 1))
    impulse[0, 0, 0] = 1.0

    def simulate(G):
        a, b = from_output_rows(G, nu)
        predicted = fast_rollout(a, b, x0, inputs, ny)
        return predicted, a, b, float(np.sum(((predicted - measured) * w) ** 2))

    predicted, a, b, current = simulate(G)
    for _ in range(iterations):
        # h[m, o, i]: output o at step m after a unit injection into row i; step: the response to input j held
        h = np.stack([fast_rollout(a, np.eye(n, 1, -i), np.zeros((1, n)), impulse, ny)[0] for i in range(ny)], axis=2)
        step = (_step_response(a, b, horizon, ny) * w[:, None]).reshape(horizon * ny, nu)
        drop = np.linalg.pinv(step)  # each rollout's offset: (nu, R ny)
        H = rfft(h * w[:, None], nfft, axis=0)
        seq = np.concatenate([history, predicted[:, 1:]], axis=1)  # (runs, q + R - 1, ny)
        residual = ((predicted - measured) * w).reshape(len(starts), horizon * ny)
        normal, rhs = np.zeros((width, width)), np.zeros(width)
        for c in range(0, len(starts), 8):  # 8 runs at a time bound the memory
            z = inputs[c:c + 8] @ basis[:, :nu].T  # the predicted regressor along the directions: (runs, R - 1, k)
            for j in range(q):
                z += seq[c:c + 8, q - 1 - j:q - 1 - j + horizon - 1] @ basis[:, nu + j * ny:nu + (j + 1) * ny].T
            sens = irfft(np.einsum("rfk,foi->rfoik", rfft(z, nfft, axis=1), H), nfft, axis=1)[:, :horizon]
            J = sens.reshape(len(z), horizon * ny, width)  # (runs, R ny, ny k)
            J = (J - np.einsum("ka,raw->rkw", step, np.einsum("ak,rkw->raw", drop, J))).reshape(-1, width)  # offsets out
            normal += J.T @ J
            rhs += J.T @ residual[c:c + 8].reshape(-1)
        delta = -np.linalg.solve(normal + 1e-6 * np.trace(normal) / width * np.eye(width), rhs)
        for halving in range(6):
            trial_G = G + 0.5 ** halving * delta.reshape(ny, k_dir) @ basis
            trial = simulate(trial_G)
            if trial[3] < current and spectral_radius(trial[1]) < radius_limit:
                break
        else:
            break
        G, (predicted, a, b, current) = trial_G, trial
    return G, offset_correction(G, y, u, horizon, every)


def refine_rows(model: LinearModel, flight: Flight, radius_limit: float, horizon_seconds: float = HORIZON_SECONDS,
                every_seconds: float = OFFSET_EVERY_SECONDS) -> LinearModel:
    """`model` with its output rows and input offset refined by rows_refinement on its training
    window of `flight` (rollouts of `horizon_seconds` from every `every_seconds`), its largest
    eigenvalue magnitude kept below `radius_limit`; options.rows_refinement records it."""
    y, u = _training_arrays(model, flight, "the rows refinement")
    ny, nu = model.n_outputs, len(model.inputs)
    with single_threaded_blas():
        G, d = rows_refinement(model.output_rows, y, u, samples_for(horizon_seconds, model.ts),
                               samples_for(every_seconds, model.ts), radius_limit)
    a, b = from_output_rows(G, nu)
    options = {**model.options, "rows_refinement": {"radius_limit": float(radius_limit),
                                                    "input_offset_before": model.u_bar.tolist()}}
    return replace(model, A=a, B=b, u_bar=model.u_bar + d,
                   identification=replace(model.identification, matrices=method_matrices(model.method, a, b, ny, model.delays),
                                          options=options))
