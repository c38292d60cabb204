"""Exhaustive hyperparameter search for DMDc and HAVOK (thesis sec. 4.6.2-4.6.3, 4.6.8), without refitting.

One QR factorisation per training length serves every delay count q and rank p:
- with the regressor x_k = [u_k, y_k, ..., y_{k-Q+1}] for the largest Q, every smaller q uses a column
  prefix; the few early rows only a smaller q can use are added by a small QR of [R_prefix; extra rows];
- the SVD of the data matrix Omega (DMDc, eq. 4.9) or [H; u] (HAVOK, eq. 4.14) equals, up to a row
  permutation of U, the SVD of the small triangular factor R (Omega^T = Q R => Omega = V_R S (Q U_R)^T);
- DMDc's rank-p solution (eq. 4.10) is the rank-(p-1) one plus a rank-one term;
- HAVOK's V2^T V1 over all modes is U_R^T (Q[1:]^T Q[:-1]) U_R; each rank takes its leading block.
The rollouts, scores and spectral radii run in compiled kernels (search_kernels.py); the radius of
each rank starts from the previous rank's eigenvalues (Aberth iteration on the characteristic
polynomial), within segments of consecutive ranks. A core module: no files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError
from ..numerics import single_threaded_blas
from . import protocol as P
from . import search_kernels as kernels
from .identified import average_rows, output_factors, table_arrays
from .metrics import nmae_per_run, output_range
from ..linear import delay_shift, spectral_radius as radius_of

METHODS = ("dmdc", "havok")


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


@dataclass
class Scores:
    """Scores of every (delays, rank) combination for one training length (rows in grid order)."""

    delays: np.ndarray  # (n,) int
    rank: np.ndarray  # (n,) int
    nmae: np.ndarray  # (n, ny)
    second: np.ndarray  # (n,) mean over rollouts of the squared per-rollout NMAE (mean over outputs)
    radius: np.ndarray  # (n,) largest eigenvalue magnitude of the delay-embedded state matrix
    seconds: float = 0.0


def rank_limit(delays: int, n_outputs: int, n_inputs: int, n_train: int, method: str) -> int:
    """The largest rank the data matrix of this combination can have (min of its two sizes)."""
    c = n_inputs + n_outputs * delays
    columns = n_train - delays + (1 if method == "havok" else 0)
    return max(0, min(c, columns))


def _regressors(y: np.ndarray, u: np.ndarray, first: int, last: int, q: int) -> np.ndarray:
    """Rows k = first..last-1 of [u_k, y_k, y_{k-1}, ..., y_{k-q+1}] (needs k >= q - 1)."""
    n = last - first
    ny, nu = y.shape[1], u.shape[1]
    X = np.empty((n, nu + ny * q))
    X[:, :nu] = u[first:last]
    for j in range(q):
        X[:, nu + j * ny:nu + (j + 1) * ny] = y[first - j:last - j]
    return X


def _ranks_for(q: int, ranks, ny: int, nu: int, n_train: int, method: str, numerical: int) -> list[int]:
    top = min(rank_limit(q, ny, nu, n_train, method), numerical)
    candidates = ranks(q)  # a range of step 1
    return list(range(max(candidates.start, 1), min(candidates.stop, top + 1)))


def dmdc_blocks(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """The DMDc factors of every delay count (sorted), as the kernels take them: (delays, terms,
    term_offsets, svals, sval_offsets, pmax); delay index j's rank-one terms of G^T (eq. 4.10), in
    singular-value order, are terms[term_offsets[j]:] as (pmax[j], ny, c_j) (G_p = sum of the first
    p), its singular values svals[sval_offsets[j]:][:c_j]. Columns of Omega are k = q-1..N-2 (0-based)
    with target y_{k+1} (thesis-protocol.md step 7).
    """
    N, ny = y.shape
    nu = u.shape[1]
    order = np.array(sorted(set(int(q) for q in delays)), dtype=np.int64)
    Q = int(order[-1]) if largest is None else int(largest)
    if N - Q < 1:
        raise DataError(f"{N} training samples are too few for {Q} delays")
    main = _regressors(y, u, Q - 1, N - 1, Q)
    R = np.ascontiguousarray(np.linalg.qr(np.hstack([main, y[Q:N]]), mode="r"))
    widths = nu + ny * order
    term_offsets = np.concatenate([[0], np.cumsum(widths * ny * widths)]).astype(np.int64)
    sval_offsets = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)
    terms, svals = np.zeros(term_offsets[-1]), np.zeros(sval_offsets[-1])
    pmax = np.zeros(len(order), dtype=np.int64)
    kernels.dmdc_prefix_factors(R, np.ascontiguousarray(y), np.ascontiguousarray(u), order, Q, terms,
                                term_offsets[:-1], svals, sval_offsets[:-1], pmax)
    return order, terms, term_offsets[:-1], svals, sval_offsets[:-1], pmax


def dmdc_factors(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """Per delay count: the rank-one terms of G^T (eq. 4.10) in singular-value order, and the singular
    values: {q: (terms (pmax, ny, c), s)} where G_p = sum of the first p terms (see dmdc_blocks)."""
    ny, nu = y.shape[1], u.shape[1]
    order, terms, term_offsets, svals, sval_offsets, pmax = dmdc_blocks(y, u, delays, largest)
    out = {}
    for j, q in enumerate(order):
        c = nu + ny * int(q)
        block = terms[term_offsets[j]:term_offsets[j] + pmax[j] * ny * c].reshape(pmax[j], ny, c)
        out[int(q)] = (block, svals[sval_offsets[j]:sval_offsets[j] + c])
    return out


def havok_factors(y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None):
    """Per delay count: M = V2^T V1 over all modes (eq. 4.16-4.17), the last row of V, U and s of [H; u].

    Columns of [H; u] are k = q-1..N-1 (0-based; thesis-protocol.md step 8). Returns
    {q: (M (c, c), last (c,), U (c, c), s (c,), pmax)}.
    """
    N, ny = y.shape
    nu = u.shape[1]
    Q = max(delays) if largest is None else largest
    if N - Q + 1 < 2:
        raise DataError(f"{N} training samples are too few for {Q} delays")
    main = _regressors(y, u, Q - 1, N, Q)
    Q1, R1 = np.linalg.qr(main, mode="reduced")
    lag = Q1[1:].T @ Q1[:-1]  # sum_t Q1[t]^T Q1[t-1]
    out = {}
    for q in sorted(delays):
        c = nu + ny * q
        e = Q - q
        r = min(c, R1.shape[0])
        extra = _regressors(y, u, q - 1, Q - 1, q)  # rows k = q-1..Q-2, the earliest in time
        B = np.vstack([extra, R1[:r, :c]])
        Qs, Rq = np.linalg.qr(B, mode="reduced")
        # K = W[1:]^T W[:-1] with W = blockdiag(I_e, Q1[:, :c]) in time order (extra rows first)
        K = np.zeros((e + r, e + r))
        for t in range(1, e):
            K[t, t - 1] = 1.0
        if e > 0:
            K[e:, e - 1] = Q1[0, :r]
        K[e:, e:] = lag[:r, :r]
        Cq = Qs.T @ K @ Qs
        last_q = Q1[-1, :r] @ Qs[e:]  # last row of Qf = W Qs
        k = Rq.shape[0]
        Rcc = np.zeros((c, c))
        Rcc[:k] = Rq[:k, :c]
        Ur, s, Vrt = np.linalg.svd(Rcc)
        kk = Ur.shape[0]
        Cfull = np.zeros((c, c))
        Cfull[:Cq.shape[0], :Cq.shape[1]] = Cq
        lastfull = np.zeros(c)
        lastfull[:last_q.shape[0]] = last_q
        M = Ur.T @ Cfull @ Ur  # V2^T V1 with V = Qf Ur
        last = lastfull @ Ur
        w = N - q + 1
        pmax = min(kernels.numerical_rank(s, c, w), c, w - 1)
        out[q] = (M, last, np.ascontiguousarray(Vrt.T), s, pmax)
    return out


SEGMENT = 64  # most consecutive ranks of one delay count in a segment (one warm-started chain)


def segments(delays: list[int], ranks_by_q: dict[int, list[int]], ny: int, samples: int, rollouts: int, bins: int):
    """Split each delay count's ranks into segments of at most SEGMENT consecutive ranks, as equal as
    possible (boundaries depend only on the rank list, so results do not depend on the split), and
    spread them over `bins` threads, longest first onto the least loaded bin.

    Returns (pair, first, last, bin_start): segment h covers combinations first[h]..last[h] of delay
    index pair[h]; segments are ordered by bin, bin b holding bin_start[b]..bin_start[b + 1].
    """
    # measured cost per combination [ns]: rollout steps (a fixed part, then the delay window) and
    # the eigenvalues (Aberth sweeps, ~ (ny q)^2)
    cost = {q: samples * rollouts * (7.9 + 0.085 * ny * ny * q) + 24.0 * (ny * q) ** 2 for q in delays}
    pieces, offset = [], 0
    for j, q in enumerate(delays):
        n = len(ranks_by_q[q])
        parts = -(-n // SEGMENT)
        size, longer = divmod(n, parts)  # the first `longer` parts are one longer (as np.array_split)
        for i in range(parts):
            first = offset + i * size + min(i, longer)
            length = size + (i < longer)
            pieces.append((cost[q] * length, j, first, first + length))
        offset += n
    load, assigned = [0.0] * max(bins, 1), [[] for _ in range(max(bins, 1))]
    for k in sorted(range(len(pieces)), key=lambda k: (-pieces[k][0], k)):
        b = load.index(min(load))
        load[b] += pieces[k][0]
        assigned[b].append(k)
    order = [k for b in assigned for k in sorted(b)]
    as_int = lambda v: np.asarray(v, dtype=np.int64)  # noqa: E731
    bin_start = as_int(np.cumsum([0] + [len(b) for b in assigned]))
    return (as_int([pieces[k][1] for k in order]), as_int([pieces[k][2] for k in order]),
            as_int([pieces[k][3] for k in order]), bin_start)


def score_training_length(method: str, window: ScoringWindow, delays: list[int], ranks, stabilise: bool = True,
                          largest: int | None = None, eigenvalues: bool = True, bins: int | None = None) -> Scores:
    """Score every (delays, rank) combination on one training length.

    `ranks(q)` gives the candidate ranks for q as a range (clipped here to what the data matrix allows); `largest`
    the Q of the shared factorisation (pass the grid's largest q when `delays` is part of a grid, so
    every split of the grid gives the same bits). Rows come out ordered by delays, then rank. Without
    `eigenvalues` the spectral radius is left NaN (see `select`, which can evaluate it
    lazily). `bins`: how many threads share the work (default: numba's thread count; the results do
    not depend on it). Scores equal fit + rollouts + NMAE of payloadctl.models up to rounding.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}")
    t0 = time.perf_counter()
    delays = sorted(set(int(q) for q in delays))
    y = np.ascontiguousarray(window.y_train, dtype=float)
    u = np.ascontiguousarray(window.u_train, dtype=float)
    N, ny = y.shape
    nu = u.shape[1]
    if method == "dmdc":
        blocks = dmdc_blocks(y, u, delays, largest)
        numerical = dict(zip(blocks[0].tolist(), blocks[5].tolist()))
    else:
        factors = havok_factors(y, u, delays, largest)
        numerical = {q: factors[q][4] for q in delays}
    ranks_by_q = {q: _ranks_for(q, ranks, ny, nu, N, method, numerical[q]) for q in delays}
    delays = [q for q in delays if ranks_by_q[q]]
    n = sum(len(ranks_by_q[q]) for q in delays)
    q_col = np.concatenate([[q] * len(ranks_by_q[q]) for q in delays]).astype(np.int64) if n else np.empty(0, np.int64)
    p_col = np.concatenate([ranks_by_q[q] for q in delays]).astype(np.int64) if n else np.empty(0, np.int64)
    nmae = np.zeros((n, ny))
    second = np.zeros(n)
    radius = np.zeros(n)
    if n:
        dims = np.array([[q, nu + ny * q, max(ranks_by_q[q])] for q in delays], dtype=np.int64)
        starts = np.array([np.asarray(window.starts[q], dtype=np.int64) for q in delays], dtype=np.int64)
        if bins is None:
            from numba import get_num_threads

            bins = get_num_threads()
        pair, first, last, bin_start = segments(delays, ranks_by_q, ny, window.samples, starts.shape[1], bins)
        rows = np.arange(n, dtype=np.int64)
        yt = np.ascontiguousarray(window.y_test, dtype=float)
        ut = np.ascontiguousarray(window.u_test, dtype=float)
        weights = np.ascontiguousarray(window.weights, dtype=float)
        low = starts.min(axis=1) - (dims[:, 0] - 1)
        if starts.size and (low.min() < 0 or starts.max() + window.samples > len(yt)):
            raise DataError("the rollouts do not fit the test window for these delays")
        if method == "dmdc":
            order, terms, term_offsets = blocks[:3]
            at = {q: term_offsets[j] for j, q in enumerate(order.tolist())}
            kernels.score_dmdc(terms, np.array([at[q] for q in delays], dtype=np.int64), dims, pair, first, last,
                               bin_start, p_col, rows, yt, ut, starts, int(window.samples), weights, bool(eigenvalues), nmae, second, radius)
        else:
            parts, offsets, at = [], [], 0
            for q in delays:
                M, lastrow, U, s, _ = factors[q]
                block = np.concatenate([M.ravel(), lastrow, U.ravel(), s])
                offsets.append(at)
                parts.append(block)
                at += block.size
            kernels.score_havok(np.concatenate(parts), np.asarray(offsets, np.int64), dims, pair, first, last,
                                bin_start, p_col, rows, bool(stabilise), yt, ut, starts, int(window.samples), weights,
                                bool(eigenvalues), nmae, second, radius)
    return Scores(q_col, p_col, nmae, second, radius, time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# The grid on flight tables: windows per training length, units of work, pooling, selection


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


SELECT_ON = ("validation", "test")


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
    lengths, notes = [], []
    for seconds in spec.train_seconds:
        n = P.samples_for(seconds, ts)
        if n > most:
            where = "the flight holds" if len(flights) == 1 else "every flight holds"
            after = "" if spec.protocol == "thesis" else f" after the {spec.test_seconds:g} s test window"
            notes.append(f"training length {seconds:g} s clipped to {most * ts:.2f} s ({most} samples), what {where}{after}")
            n = most
        if n not in lengths:
            lengths.append(n)
    if most < 2:
        raise DataError("no training samples remain after the test window")
    return lengths, notes


def _arrays(flight, spec: SearchSpec) -> tuple[np.ndarray, np.ndarray]:
    """(outputs scaled for the fit, raw inputs) of a flight table."""
    y, u = table_arrays(flight, list(spec.outputs), list(spec.inputs), "search")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise DataError("the table holds NaN or infinite values in the outputs or inputs")
    return y * output_factors(list(spec.outputs), spec.scaling), u


def _window(ys, u, windows: P.Windows, spec: SearchSpec, ts: float, rollouts: int, scored=None) -> ScoringWindow:
    """Fit on windows.train (input centred with its u_bar), score on windows.test, exactly as
    models.identified fits and scores; `scored` (ys, u, Windows) scores on another record instead."""
    u_bar = P.input_offset(u, windows)
    ys_s, u_s, on = (ys, u, windows) if scored is None else scored
    t0, t1 = windows.train
    horizon = P.samples_for(spec.horizon_seconds, ts)
    starts = {q: np.asarray(P.rollout_starts(on, q, horizon, rollouts), dtype=np.int64) for q in spec.delays}
    return ScoringWindow(ys[t0:t1], u[t0:t1] - u_bar, ys_s, u_s - u_bar, starts, horizon,
                         1.0 / output_range(ys_s, on.scale), u_bar)


def _split(flight, spec: SearchSpec, n_train: int | None) -> P.Windows:
    guard = P.smoothing_guard(flight.meta.get("history", [])) if spec.protocol == "honest" else 0
    return P.split(len(flight), flight.ts, spec.protocol, spec.test_seconds, train_samples=n_train, guard=guard)


def scoring_window(flight, spec: SearchSpec, n_train: int) -> tuple[ScoringWindow, dict]:
    """The arrays one training length is scored on (test window), prepared exactly as
    models.identified does (windows, u_bar, output scaling, NMAE normaliser, rollout starts)."""
    ys, u = _arrays(flight, spec)
    windows = _split(flight, spec, n_train)
    return _window(ys, u, windows, spec, flight.ts, spec.rollouts), windows.to_dict(flight.ts)


def validation_windows(flight, spec: SearchSpec, lengths: list[int], other=None) -> list[tuple[int, tuple, ScoringWindow]]:
    """(fold, training-length indices served, window) of every distinct validation fit of `flight`.

    Without `other`: the rolling-origin folds of protocol.validation_folds inside the honest training
    span (the test window is never read). With `other` (a flight of the same vehicle): the fit of each
    training length scored on the whole of `other` (spec.rollouts rollouts, normalised by its range)."""
    ys, u = _arrays(flight, spec)
    if other is not None:
        yo, uo = _arrays(other, spec)
        whole = P.Windows("honest", (0, len(yo)), (0, len(yo)), (0, len(yo)), (0, len(yo)), 0)
        return [(0, (j,), _window(ys, u, _split(flight, spec, n), spec, flight.ts, spec.rollouts, (yo, uo, whole)))
                for j, n in enumerate(lengths)]
    span = _split(flight, spec, None)
    n_val = P.samples_for(spec.validation_seconds, flight.ts)
    out = []
    for f in range(spec.folds):
        fits = {}  # fit window -> training-length indices it serves
        for j, n in enumerate(lengths):
            fits.setdefault(P.validation_folds(span, n, n_val, spec.folds)[f], []).append(j)
        out.extend((f, tuple(js), _window(ys, u, w, spec, flight.ts, spec.validation_rollouts)) for w, js in fits.items())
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
            window, _ = scoring_window(flight, spec, n)
            units.extend(Unit(i, (j,), [int(q) for q in part], largest, window) for part in parts)
        if spec.select_on == "validation":
            for fold, js, window in validation_windows(flight, spec, lengths, validate_on):
                units.extend(Unit(i, js, [int(q) for q in part], largest, window, fold) for part in parts)
    return units, lengths, notes


def run_unit(spec: SearchSpec, unit: Unit) -> Scores:
    """Score one unit with BLAS single-threaded; the kernels parallelise over combinations with
    numba's threads (which the OpenMP limit of payloadctl.numerics would also cap, hence BLAS only).
    Validation units skip the spectral radius: a row's stability is that of its training-span fit."""
    with single_threaded_blas():
        return score_training_length(spec.method, unit.window, unit.delays, spec.ranks, spec.stabilise, unit.largest,
                                     spec.eigenvalues and unit.fold < 0)


def warm_up(methods=METHODS) -> float:
    """Load (or compile, the first time) the kernels of `methods`; returns the seconds it took."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    y, u = rng.standard_normal((40, 1)), rng.standard_normal((40, 1))
    window = ScoringWindow(y, u, y, u, {2: np.array([1, 5])}, 4, np.ones(1))
    for method in [methods] if isinstance(methods, str) else methods:
        score_training_length(method, window, [2], RankRange(2, 2))
    return time.perf_counter() - t0


@dataclass
class SearchResult:
    """Every combination's scores per flight (and pooled over flights), as columns."""

    spec: SearchSpec
    flights: list[str]
    ts: float
    lengths: list[int]  # training lengths [samples]
    columns: dict  # column name -> array, one row per (flight, length, delays, rank)
    notes: list[str] = field(default_factory=list)
    windows: list[dict] = field(default_factory=list)  # per flight, the longest training length's windows

    def rows(self, flight: str) -> np.ndarray:
        return np.flatnonzero(self.columns["flight"] == flight)

    @property
    def scope(self) -> str:
        """The rows a selection is made from: the pooled rows for several flights."""
        return "pooled" if len(self.flights) > 1 else self.flights[0]


def _spread(mean: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Standard deviation from a mean and a second moment (the spread over rollouts and folds)."""
    return np.sqrt(np.maximum(second - mean * mean, 0.0))


def assemble(spec: SearchSpec, names: list[str], ts: float, lengths: list[int], units: list[Unit],
             scores: list[Scores], notes: list[str]) -> SearchResult:
    """Join the units' scores into one table, ordered flight, training length, delays, rank, and
    add pooled rows (mean NMAE over flights, stable only if stable on every flight).

    Test units give the test columns; validation units (folds) give validation_nmae, the mean over
    folds of each fold's mean NMAE (NaN where a fold's fit does not allow the rank), and its spread
    over all rollouts of all folds."""
    ny = len(spec.outputs)
    test = [k for k in range(len(units)) if units[k].fold < 0]
    order = sorted(test, key=lambda k: (units[k].flight, units[k].length_index, units[k].delays[0]))
    parts = {k: [] for k in ("flight", "length", "delays", "rank", "nmae", "second", "radius")}
    for k in order:
        sc = scores[k]
        n = len(sc.delays)
        parts["flight"].append(np.full(n, units[k].flight))
        parts["length"].append(np.full(n, units[k].length_index))
        parts["delays"].append(sc.delays)
        parts["rank"].append(sc.rank)
        parts["nmae"].append(sc.nmae.reshape(n, ny))
        parts["second"].append(sc.second)
        parts["radius"].append(sc.radius)
    cat = {k: np.concatenate(v) if v else np.empty(0) for k, v in parts.items()}
    flight_idx, length_idx = cat["flight"].astype(int), cat["length"].astype(int)
    delays, rank = cat["delays"].astype(np.int64), cat["rank"].astype(np.int64)
    nmae, second, radius = cat["nmae"].reshape(-1, ny), cat["second"].astype(float), cat["radius"].astype(float)
    row_of = {key: i for i, key in enumerate(zip(flight_idx.tolist(), length_idx.tolist(), delays.tolist(), rank.tolist()))}
    folds = max([u.fold for u in units] + [-1]) + 1
    val = np.full((len(delays), max(folds, 1)), np.nan)
    val_second = np.full((len(delays), max(folds, 1)), np.nan)
    for k in range(len(units)):
        unit, sc = units[k], scores[k]
        if unit.fold < 0:
            continue
        fold_mean = sc.nmae.reshape(len(sc.delays), ny).mean(axis=1)
        for j in unit.lengths:
            for t, key in enumerate(zip(sc.delays.tolist(), sc.rank.tolist())):
                i = row_of.get((unit.flight, j, *key))
                if i is not None:
                    val[i, unit.fold], val_second[i, unit.fold] = fold_mean[t], sc.second[t]
    val_mean, val_second = val.mean(axis=1), val_second.mean(axis=1)  # NaN unless every fold scored the row
    if folds == 0:
        val_mean[:], val_second[:] = np.nan, np.nan
    if len(names) > 1:
        keys = list(zip(length_idx, delays, rank))
        per = [dict(zip([keys[i] for i in np.flatnonzero(flight_idx == f)], np.flatnonzero(flight_idx == f)))
               for f in range(len(names))]
        common = [key for key in dict.fromkeys(keys) if all(key in p for p in per)]  # on every flight
        idx = np.array([[p[key] for p in per] for key in common], dtype=int).reshape(len(common), len(names))
        flight_idx = np.concatenate([flight_idx, np.full(len(common), len(names))])
        length_idx = np.concatenate([length_idx, np.array([k[0] for k in common], dtype=int)])
        delays = np.concatenate([delays, np.array([k[1] for k in common], dtype=np.int64)])
        rank = np.concatenate([rank, np.array([k[2] for k in common], dtype=np.int64)])
        nmae = np.vstack([nmae, nmae[idx].mean(axis=1)])
        second = np.concatenate([second, second[idx].mean(axis=1)])
        val_mean = np.concatenate([val_mean, val_mean[idx].mean(axis=1)])
        val_second = np.concatenate([val_second, val_second[idx].mean(axis=1)])
        radius = np.concatenate([radius, radius[idx].max(axis=1)])
        labels = np.array(list(names) + ["pooled"], dtype=object)
    else:
        labels = np.array(list(names), dtype=object)
    n_train = np.asarray(lengths, dtype=np.int64)[length_idx]
    columns = {
        "flight": labels[flight_idx],
        "method": np.full(len(delays), spec.method, dtype=object),
        "delays": delays,
        "rank": rank,
        "train_samples": n_train,
        "train_seconds": np.round(n_train * ts, 9),
    }
    for o, name in enumerate(spec.outputs):
        columns[f"nmae_{name}"] = nmae[:, o]
    columns["nmae_mean"] = nmae.mean(axis=1)
    columns["nmae_spread"] = _spread(columns["nmae_mean"], second)
    columns["validation_nmae"] = val_mean
    columns["validation_spread"] = _spread(val_mean, val_second)
    columns["model_dimension"] = model_dimension(delays, ny, len(spec.inputs))
    columns["stable"] = radius < 1.0
    columns["max_eigenvalue_magnitude"] = radius
    return SearchResult(spec, list(names), ts, list(lengths), columns, list(notes))


def select(result: SearchResult, how: str = "best", tolerance: float = 0.05, allow_unstable: bool = False,
           scope: str | None = None, evaluate=None, on: str | None = None) -> int | None:
    """Row index of the selected combination among `scope`'s rows (default: pooled for several flights).

    The error is `on` (default spec.select_on): "validation" the validation_nmae column (folds inside
    the training span, or another flight), "test" the test window's nmae_mean (the thesis's
    selection, which makes the reported test error optimistic). best: lowest mean NMAE. elbow: the most parsimonious model on the Pareto front of mean NMAE
    against model dimension (eq. 4.23) whose error is within `tolerance` (relative) of the best
    (thesis sec. 4.6.3, Figs. 4.6-4.7); at that dimension, the lowest error. Unstable models
    (largest eigenvalue magnitude >= 1) only with `allow_unstable`. None if nothing qualifies.
    Ties go to fewer delays, lower rank, shorter training. Rows whose spectral radius was not
    computed (NaN) get it from `evaluate(row)` when given (it fills the columns in), else count
    as unstable.
    """
    if how not in ("best", "elbow"):
        raise ValueError(f"unknown selection {how!r}")
    cols = result.columns
    rows = result.rows(scope or result.scope)
    column = "nmae_mean" if (on or result.spec.select_on) == "test" else "validation_nmae"
    err = np.asarray(cols[column][rows], dtype=float)
    rows, err = rows[np.isfinite(err)], err[np.isfinite(err)]

    def stable(i) -> bool:
        if allow_unstable:
            return True
        if np.isnan(cols["max_eigenvalue_magnitude"][i]) and evaluate is not None:
            evaluate(int(i))
        return bool(cols["max_eigenvalue_magnitude"][i] < 1.0)

    ties = (cols["train_samples"][rows], cols["rank"][rows], cols["delays"][rows])
    best = next((i for i in rows[np.lexsort(ties + (err,))] if stable(i)), None)
    if best is None or how == "best":
        return None if best is None else int(best)
    within = err <= cols[column][best] * (1.0 + tolerance)
    sub, sub_err = rows[within], err[within]
    order = np.lexsort((cols["train_samples"][sub], cols["rank"][sub], cols["delays"][sub], sub_err,
                        cols["model_dimension"][sub]))
    return int(next(i for i in sub[order] if stable(i)))


def combination_matrix(method: str, factors: dict, q: int, p: int, ny: int, nu: int, stabilise: bool = True) -> np.ndarray:
    """G (ny, nu + ny q) of one combination from the shared factors, as the kernels build it:
    y_{k+1} = G [u_k, y_k, ..., y_{k-q+1}]."""
    if method == "dmdc":
        G = np.zeros(factors[q][0].shape[1:])
        for term in factors[q][0][:p]:
            G += term
        return G
    M, last, U, s, _ = factors[q]
    L = kernels.havok_lambda(M, last, p)
    if stabilise:
        L = kernels.havok_correct_eigenvalues(L)
    return (U[nu:nu + ny, :p] * s[:p]) @ L @ (U[:, :p] / s[:p]).T


def spectral_radius(G: np.ndarray, q: int, nu: int) -> float:
    """Largest eigenvalue magnitude of the delay-embedded state matrix whose output rows G gives."""
    return radius_of(delay_shift(G[:, nu:], G[:, :nu], q)[0])


def lazy_radius(result: SearchResult, flights) -> callable:
    """An `evaluate` for `select` (--stability selected): the spectral radius of one row, from the
    training length's shared factors (computed once per flight and length, then cached)."""
    spec, cols = result.spec, result.columns
    ny, nu = len(spec.outputs), len(spec.inputs)
    largest = max(spec.delays)
    index = {(cols["flight"][i], cols["train_samples"][i], cols["delays"][i], cols["rank"][i]): i
             for i in range(len(cols["delays"]))}
    cache = {}

    def one(k: int, row: int) -> float:
        n_train, q, p = int(cols["train_samples"][row]), int(cols["delays"][row]), int(cols["rank"][row])
        with single_threaded_blas():
            if (k, n_train) not in cache:
                window, _ = scoring_window(flights[k], spec, n_train)
                factor = dmdc_factors if spec.method == "dmdc" else havok_factors
                cache[(k, n_train)] = factor(window.y_train, window.u_train, sorted(set(spec.delays)), largest)
            G = combination_matrix(spec.method, cache[(k, n_train)], q, p, ny, nu, spec.stabilise)
            return spectral_radius(G, q, nu)

    def evaluate(row: int) -> None:
        key = (cols["train_samples"][row], cols["delays"][row], cols["rank"][row])
        if cols["flight"][row] == "pooled":
            per = [index[(name, *key)] for name in result.flights]
            for k, i in enumerate(per):
                if np.isnan(cols["max_eigenvalue_magnitude"][i]):
                    cols["max_eigenvalue_magnitude"][i] = one(k, i)
                    cols["stable"][i] = cols["max_eigenvalue_magnitude"][i] < 1.0
            radius = max(cols["max_eigenvalue_magnitude"][i] for i in per)
        else:
            radius = one(result.flights.index(cols["flight"][row]), row)
        cols["max_eigenvalue_magnitude"][row] = radius
        cols["stable"][row] = radius < 1.0

    return evaluate


ENSEMBLE_BANDS = 5  # equal bands of the delay grid, one member per band and training length
MARGINAL = 1.003  # largest eigenvalue magnitude an ensemble (and its members) may have


def ensemble_members(result: SearchResult, scope: str | None = None, bands: int = ENSEMBLE_BANDS,
                     radius_limit: float = MARGINAL) -> list[int]:
    """Candidate members of the ensemble pick (issue 13), best validation NMAE first: for every
    training length and each of `bands` equal bands of the delay grid, the row with the lowest
    validation NMAE whose spectral radius is below `radius_limit` (marginally unstable allowed)."""
    cols, spec = result.columns, result.spec
    rows = result.rows(scope or result.scope)
    err = np.asarray(cols["validation_nmae"][rows], dtype=float)
    ok = np.isfinite(err) & (cols["max_eigenvalue_magnitude"][rows] < radius_limit)
    edges = np.linspace(min(spec.delays), max(spec.delays) + 1, bands + 1)
    band = np.searchsorted(edges, cols["delays"][rows], side="right") - 1
    picks = []
    for n in result.lengths:
        for b in range(bands):
            here = np.flatnonzero(ok & (band == b) & (cols["train_samples"][rows] == n))
            if len(here):
                k = here[np.lexsort((cols["rank"][rows][here], cols["delays"][rows][here], err[here]))[0]]
                picks.append((err[k], int(rows[k])))
    return [i for _, i in sorted(picks)]


@dataclass
class Ensemble:
    """The ensemble pick: the accepted member rows, the averaged model (fitted on the first flight),
    and its validation and test NMAE with their spreads (over rollouts, and folds), mean over flights."""

    rows: list[int]
    model: object  # models.identified.IdentifiedModel
    validation_nmae: float
    validation_spread: float
    test_nmae: float
    test_spread: float
    nmae: np.ndarray  # test NMAE per output


def _member_row(spec: SearchSpec, window: ScoringWindow, q: int, p: int, factors: np.ndarray, u_bar) -> np.ndarray:
    """Output rows G = [B, A, A_d] of one combination fitted on `window` with the input offset
    `u_bar` instead of the window's own, in table units."""
    factor = dmdc_factors if spec.method == "dmdc" else havok_factors
    ny, nu = len(spec.outputs), len(spec.inputs)
    u = np.ascontiguousarray(window.u_train + (window.u_bar - u_bar))
    G = combination_matrix(spec.method, factor(window.y_train, u, [q], q), q, p, ny, nu, spec.stabilise)
    t = np.tile(factors, q)
    return np.hstack([G[:, :nu] / factors[:, None], G[:, nu:] * t[None, :] / factors[:, None]])


def _score_rows(spec: SearchSpec, G: np.ndarray, u_bar: np.ndarray, window: ScoringWindow, factors: np.ndarray):
    """(mean NMAE per output, second moment) of the table-unit model (G, u_bar) on `window`'s rollouts."""
    ny, nu = len(spec.outputs), len(spec.inputs)
    q = (G.shape[1] - nu) // ny
    t = np.tile(factors, q)
    Gs = np.ascontiguousarray(np.hstack([G[:, :nu] * factors[:, None], G[:, nu:] * factors[:, None] / t[None, :]]))
    u = np.ascontiguousarray(window.u_test + (window.u_bar - u_bar))
    starts = np.asarray(window.starts[q], dtype=np.int64)
    err = np.empty(ny)
    second = kernels._rollouts(Gs, q, np.ascontiguousarray(window.y_test), u, starts, int(window.samples),
                               np.ascontiguousarray(window.weights), np.empty(len(starts) * (window.samples + q) * ny),
                               np.empty(len(starts) * ny), err)
    return err, second


def ensemble(result: SearchResult, flights, validate_on=None, scope: str | None = None, bands: int = ENSEMBLE_BANDS,
             radius_limit: float = MARGINAL) -> Ensemble | None:
    """The ensemble pick: ensemble_members averaged into one delay model (identified.average_models),
    greedily in validation order, a member kept only if the average stays below `radius_limit`
    (decided on the fits of the first flight's training span). Every member is fitted with one input
    offset, the mean input over the longest training length (so the average is exact). Scored on the
    validation data (each member refitted on each fold's fit window, with the offset of the fold's
    longest fit) and once on every flight's test window. None if no member qualifies. Nothing here
    reads the test window before the members are fixed."""
    from .identified import average_models, identify
    from .identified import score as score_model

    spec, cols = result.spec, result.columns
    candidates = ensemble_members(result, scope, bands, radius_limit)
    if not candidates:
        return None
    ny, nu = len(spec.outputs), len(spec.inputs)
    factors = output_factors(list(spec.outputs), spec.scaling)
    combo = lambda i: (int(cols["delays"][i]), int(cols["rank"][i]), int(cols["train_samples"][i]))  # noqa: E731
    with single_threaded_blas():
        def fitted(flight):
            u_bar = scoring_window(flight, spec, max(result.lengths))[0].u_bar
            return {i: identify(flight, spec.method, *combo(i)[:2], list(spec.outputs), list(spec.inputs), spec.protocol,
                                spec.test_seconds, None, combo(i)[2], spec.stabilise, spec.scaling, u_bar)
                    for i in candidates}

        first = fitted(flights[0])
        kept = []
        for i in candidates:
            trial = average_models([first[k] for k in kept + [i]])
            if not kept or np.max(trial.eigenvalue_magnitudes) < radius_limit:
                kept.append(i)
        val, val2, test, test2, per_output = [], [], [], [], []
        for k, flight in enumerate(flights):
            models = first if k == 0 else fitted(flight)
            model = average_models([models[i] for i in kept])
            if k == 0:
                chosen = model
            pred = score_model(model, flight, n_rollouts=spec.rollouts, horizon_seconds=spec.horizon_seconds)
            runs = nmae_per_run(pred.predicted, pred.measured, pred.scale).mean(axis=1)
            test.append(runs.mean())
            test2.append(np.mean(runs * runs))
            per_output.append(pred.nmae)
            windows = {}
            for fold, js, window in validation_windows(flight, spec, result.lengths, validate_on):
                for j in js:
                    windows[fold, j] = window
            for fold in sorted({f for f, _ in windows}):
                u_bar = windows[fold, len(result.lengths) - 1].u_bar
                G = average_rows([_member_row(spec, windows[fold, result.lengths.index(combo(i)[2])], *combo(i)[:2],
                                              factors, u_bar) for i in kept])
                err, second = _score_rows(spec, G, u_bar, windows[fold, 0], factors)
                val.append(err.mean())
                val2.append(second)
    v, t = float(np.mean(val)), float(np.mean(test))
    return Ensemble(kept, chosen, v, float(_spread(v, np.mean(val2))), t, float(_spread(t, np.mean(test2))),
                    np.mean(per_output, axis=0))


def _unit_task(spec: SearchSpec, unit: Unit, threads: int) -> Scores:
    """A unit run by a worker process (local pool or Dask): `threads` numba threads."""
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    return run_unit(spec, unit)


def _worker_init(method: str) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent ends the workers
    warm_up(method)


def execute(spec: SearchSpec, units: list[Unit], jobs: int = 1, scheduler: str | None = None,
            on_done=None) -> list[Scores]:
    """Run the units: in this process (jobs 1), in `jobs` local worker processes, or on a Dask
    cluster (`scheduler` an address, or "local" for a LocalCluster of `jobs` workers). `on_done(k,
    scores)` is called as each unit finishes. The scores do not depend on where a unit ran."""
    results: list[Scores | None] = [None] * len(units)

    def finished(k, sc):
        results[k] = sc
        if on_done is not None:
            on_done(k, sc)

    if scheduler is not None:
        try:
            from dask.distributed import Client, LocalCluster, as_completed
        except ImportError:  # pragma: no cover - depends on the install
            raise DataError("a Dask scheduler needs dask.distributed: pip install 'payloadctl[distributed]'") from None
        cluster = None
        if scheduler == "local":
            cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise DataError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            futures = [client.submit(_unit_task, spec, unit, 1, pure=False) for unit in units]
            index = {f.key: k for k, f in enumerate(futures)}
            for future in as_completed(futures):
                finished(index[future.key], future.result())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
    if jobs <= 1:
        for k, unit in enumerate(units):
            finished(k, run_unit(spec, unit))
        return results
    import concurrent.futures as cf
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                initargs=(spec.method,)) as pool:
        futures = {pool.submit(_unit_task, spec, unit, 1): k for k, unit in enumerate(units)}
        for future in cf.as_completed(futures):
            finished(futures[future], future.result())
    return results


def search(flights, names: list[str], spec: SearchSpec, jobs: int = 1, scheduler: str | None = None,
           on_start=None, on_done=None, validate_on=None) -> SearchResult:
    """Score every combination of the grid on every flight (Flight objects; `names` label them), on the
    test window and (spec.select_on "validation") on validation data: folds inside each flight's
    training span, or the flight `validate_on` (cross-flight validation).

    `on_start(total_combinations)` and `on_done(combinations)` report progress."""
    if spec.method not in METHODS:
        raise DataError(f"unknown method {spec.method!r} (choose from {', '.join(METHODS)})")
    groups = 1 if (jobs <= 1 and scheduler is None) else 4
    units, lengths, notes = plan(flights, spec, groups, validate_on)
    if on_start is not None:
        ny, nu = len(spec.outputs), len(spec.inputs)
        total = sum(len(_ranks_for(q, spec.ranks, ny, nu, len(u.window.y_train), spec.method, 10**9)) for u in units
                    for q in u.delays)
        on_start(total)
    scores = execute(spec, units, jobs, scheduler, None if on_done is None else (lambda k, sc: on_done(len(sc.delays))))
    result = assemble(spec, names, flights[0].ts, lengths, units, scores, notes)
    result.windows = [scoring_window(f, spec, max(lengths))[1] for f in flights]
    return result
