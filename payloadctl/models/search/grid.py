"""The grid and its windows: what a search scores (SearchSpec), the training lengths, the arrays
each training length and validation fold is scored on (prepared exactly as models.fitting fits
and scores), and the units of work."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import DataError, WindowError
from .. import protocol as P
from ..fitting import output_factors, table_arrays
from ..metrics import output_range

SELECT_ON = ("validation", "test")


def model_dimension(delays, n_outputs: int, n_inputs: int):
    """Number of model coefficients D = (q ny)^2 + (q ny) nu (thesis eq. 4.23); `delays` an int or
    an integer array."""
    n = delays * n_outputs
    return n * n + n * n_inputs


@dataclass
class ScoringWindow:
    """What one training length is scored on: centred training record, test data, rollout starts.

    y_train (N, ny), u_train (N, nu): the training samples (input already centred with u_bar);
    y_test, u_test: the test window (input centred with the same u_bar); starts[q]: 0-based
    rollout start indices into the test arrays for q delays (the newest measured sample of each
    initial condition);
    samples: scored samples per rollout, the exact first one included; weights (ny,): NMAE weights
    1 / (max - min) of each output (eq. 4.20).
    """

    y_train: np.ndarray
    u_train: np.ndarray
    y_test: np.ndarray
    u_test: np.ndarray
    starts: dict  # delays -> (rollouts,) int array
    samples: int
    weights: np.ndarray
    u_bar: np.ndarray | None = None  # the input offset removed from u_train and u_test


@dataclass(frozen=True)
class RankRange:
    """Candidate ranks low..high; high None means up to the delay count q (the thesis's p <= q)."""

    low: int
    high: int | None

    def __call__(self, delays: int) -> range:
        return range(self.low, (delays if self.high is None else self.high) + 1)


@dataclass(frozen=True)
class SearchSpec:
    """What to search and how to score it (the options of `payloadctl search`)."""

    method: str
    delays: tuple[int, ...]
    ranks: RankRange
    train_seconds: tuple[float, ...]
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    protocol: str = "honest"
    test_seconds: float = 50.0
    rollouts: int = 10
    horizon_seconds: float = 20.0
    stabilise: bool = True
    scaling: str = "degrees"
    eigenvalues: bool = True  # spectral radius of every combination; else only of those a selection examines
    select_on: str = "validation"  # validation: folds inside the training span (or --validate-on); test: the thesis's
    folds: int = 2
    validation_seconds: float = 30.0
    validation_rollouts: int = 5  # per fold


@dataclass
class Unit:
    """One piece of work: one flight, one fit, a group of delay counts. `fold` -1 scores the fit of
    training length `lengths[0]` on the test window; fold f >= 0 scores a validation fit, which
    serves every training length in `lengths` (those clipped to the same fit)."""

    flight: int
    lengths: tuple[int, ...]  # indices into the training lengths
    delays: list[int]
    largest: int
    window: ScoringWindow
    fold: int = -1

    @property
    def length_index(self) -> int:
        """The index of the training length this unit's fit has (the first of `lengths`)."""
        return self.lengths[0]


def training_lengths(flights, spec: SearchSpec) -> tuple[list[int], list[str]]:
    """Training lengths in samples, clipped to what every flight holds, and messages saying so."""
    ts = flights[0].ts
    if any(abs(f.ts - ts) > 1e-9 * ts for f in flights):
        raise DataError("the tables have different sample times; search them separately")
    available = []
    for f in flights:
        n = len(f)
        if spec.protocol == "thesis":
            available.append(n)
        else:
            guard = P.smoothing_guard(f.meta.get("history", []))
            available.append(n - P.samples_before(spec.test_seconds, ts) - guard)
    most = min(available)
    lengths, clipped = [], []
    for seconds in spec.train_seconds:
        n = P.samples_for(seconds, ts)
        if n > most:
            clipped.append(seconds)
            n = most
        if n not in lengths:
            lengths.append(n)
    if most < 2:
        raise WindowError(f"no training samples remain after the {spec.test_seconds:g} s test window", "test")
    notes = []
    if clipped:
        where = "the flight holds" if len(flights) == 1 else "every flight holds"
        after = "" if spec.protocol == "thesis" else f" after the {spec.test_seconds:g} s test window"
        named = ", ".join(f"{s:g}" for s in clipped)
        notes.append(f"training length{'s' if len(clipped) > 1 else ''} {named} s clipped to {most * ts:.2f} s "
                     f"({most} samples), what {where}{after}")
    return lengths, notes


def _arrays(flight, spec: SearchSpec) -> tuple[np.ndarray, np.ndarray]:
    """(outputs scaled for the fit, raw inputs) of a flight table."""
    y, u = table_arrays(flight, list(spec.outputs), list(spec.inputs), "search")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise DataError("the table holds NaN or infinite values in the outputs or inputs")
    return y * output_factors(list(spec.outputs), spec.scaling), u


def _window(ys, u, windows: P.Windows, spec: SearchSpec, ts: float, rollouts: int, scored=None,
            name: str = "test") -> ScoringWindow:
    """Fit on windows.train (input centred with its u_bar), score on windows.test (`name` in errors:
    test or validation), exactly as models.fitting fits and models.prediction scores; `scored` (ys, u, Windows)
    scores on another record instead."""
    u_bar = P.input_offset(u, windows)
    ys_s, u_s, on = (ys, u, windows) if scored is None else scored
    t0, t1 = windows.train
    horizon = P.samples_for(spec.horizon_seconds, ts)
    starts = {q: np.asarray(P.rollout_starts(on, q, horizon, rollouts, name), dtype=np.int64) for q in spec.delays}
    return ScoringWindow(ys[t0:t1], u[t0:t1] - u_bar, ys_s, u_s - u_bar, starts, horizon,
                         1.0 / output_range(ys_s, on.scale), u_bar)


def _split(flight, spec: SearchSpec, n_train: int | None) -> P.Windows:
    guard = P.smoothing_guard(flight.meta.get("history", [])) if spec.protocol == "honest" else 0
    return P.split(len(flight), flight.ts, spec.protocol, spec.test_seconds, train_samples=n_train, guard=guard)


def scoring_window(flight, spec: SearchSpec, n_train: int) -> ScoringWindow:
    """The arrays one training length is scored on (test window), prepared exactly as
    models.fitting and models.prediction do (windows, u_bar, output scaling, NMAE normaliser, rollout starts)."""
    ys, u = _arrays(flight, spec)
    return _window(ys, u, _split(flight, spec, n_train), spec, flight.ts, spec.rollouts)


def validation_windows(flight, spec: SearchSpec, lengths: list[int], other=None) -> list[tuple[int, tuple, ScoringWindow]]:
    """(fold, training-length indices served, window) of every distinct validation fit of `flight`.

    Without `other`: the rolling-origin folds of protocol.validation_folds inside the honest training
    span (the test window is never read). With `other` (a flight of the same vehicle): the fit of each
    training length scored on the whole of `other` (spec.rollouts rollouts, normalised by its range)."""
    ys, u = _arrays(flight, spec)
    if other is not None:
        yo, uo = _arrays(other, spec)
        whole = P.Windows("honest", (0, len(yo)), (0, len(yo)), (0, len(yo)), (0, len(yo)), 0)
        return [(0, (j,), _window(ys, u, _split(flight, spec, n), spec, flight.ts, spec.rollouts, (yo, uo, whole),
                                      "validation"))
                for j, n in enumerate(lengths)]
    span = _split(flight, spec, None)
    n_val = P.samples_for(spec.validation_seconds, flight.ts)
    out = []
    for f in range(spec.folds):
        fits = {}  # fit window -> training-length indices it serves
        for j, n in enumerate(lengths):
            fits.setdefault(P.validation_folds(span, n, n_val, spec.folds)[f], []).append(j)
        out.extend((f, tuple(js), _window(ys, u, w, spec, flight.ts, spec.validation_rollouts, name="validation")) for w, js in fits.items())
    return out


def plan(flights, spec: SearchSpec, groups: int = 1, validate_on=None) -> tuple[list[Unit], list[int], list[str]]:
    """Units of work for every flight and training length (test window), and with spec.select_on
    "validation" for every validation fit (folds, or the flight `validate_on`); `groups` splits each
    one's delay counts into groups of about equal cost (results do not depend on it: every unit
    factorises with the grid's largest q)."""
    if spec.select_on not in SELECT_ON:
        raise DataError(f"unknown selection data {spec.select_on!r} (choose from {', '.join(SELECT_ON)})")
    if spec.select_on == "validation" and spec.protocol != "honest":
        raise DataError("validation folds need the honest protocol (the thesis protocol trains over the test window)")
    lengths, notes = training_lengths(flights, spec)
    delays = sorted(set(spec.delays))
    largest = max(delays)
    cost = np.cumsum([q * q for q in delays], dtype=float)
    bounds = np.searchsorted(cost, cost[-1] * np.arange(1, groups) / groups, side="right")
    parts = [p for p in np.split(np.asarray(delays), bounds) if len(p)]
    units = []
    for i, flight in enumerate(flights):
        for j, n in enumerate(lengths):
            window = scoring_window(flight, spec, n)
            units.extend(Unit(i, (j,), [int(q) for q in part], largest, window) for part in parts)
        if spec.select_on == "validation":
            for fold, js, window in validation_windows(flight, spec, lengths, validate_on):
                units.extend(Unit(i, js, [int(q) for q in part], largest, window, fold) for part in parts)
    return units, lengths, notes

