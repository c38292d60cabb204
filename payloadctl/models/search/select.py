"""Selection (thesis sec. 4.6.3, issue 13): the best and elbow picks, the lazy spectral radius,
the default rule (auto_pick: the ensemble and the single best compared on validation) and the ensemble pick (an average of the best validated models, or the
given members, with its input offset and output rows refined)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from ...numerics import single_threaded_blas
from .. import native
from .. import protocol as P
from ..disturbance import DEFAULT_GAIN, DEFAULT_PAST_SECONDS, with_online_offset
from ..ensemble import average_models, average_rows
from ..fitting import identify, output_factors
from ..prediction import score as score_model
from ..refinement import OFFSET_EVERY_SECONDS, offset_correction, refine_offset, refine_rows, rows_refinement
from ..metrics import nmae_per_run
from . import kernels
from ...linear import LinearModel, from_output_rows, spectral_radius
from ..methods import method_of
from .grid import ScoringWindow, SearchSpec, _split, scoring_window, validation_windows

if TYPE_CHECKING:
    from .result import SearchResult

def _spread(mean: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Standard deviation from a mean and a second moment (the spread over rollouts and folds)."""
    return np.sqrt(np.maximum(second - mean * mean, 0.0))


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


def lazy_radius(result: SearchResult, flights) -> callable:
    """An `evaluate` for `select` (--stability selected): the spectral radius of one row, from the
    training length's shared factors (computed once per flight and length, then cached)."""
    spec, cols = result.spec, result.columns
    ny, nu = len(spec.outputs), len(spec.inputs)
    largest, method = max(spec.delays), method_of(spec.method)
    index = {(cols["flight"][i], cols["train_samples"][i], cols["delays"][i], cols["rank"][i]): i
             for i in range(len(cols["delays"]))}
    cache = {}

    def one(k: int, row: int) -> float:
        n_train, q, p = int(cols["train_samples"][row]), int(cols["delays"][row]), int(cols["rank"][row])
        with single_threaded_blas():
            if (k, n_train) not in cache:
                window = scoring_window(flights[k], spec, n_train)
                cache[(k, n_train)] = method.factors(window.y_train, window.u_train, sorted(set(spec.delays)), largest)
            G = method.output_rows(cache[(k, n_train)], q, p, ny, nu, spec.stabilise)
            return spectral_radius(from_output_rows(G, nu)[0])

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


def folds_cover_lengths(flights, spec: SearchSpec, lengths: list[int], validate_on=None) -> bool:
    """True when validation scores every training length at its real length: every fold of every
    flight fits on the full `lengths[j]` samples (protocol.validation_folds clips none), or the
    validation is on another flight (each training fit scored as it is)."""
    if validate_on is not None:
        return True
    for flight in flights:
        span = _split(flight, spec, None)
        n_val = P.samples_for(spec.validation_seconds, flight.ts)
        for n in lengths:
            if any(w.train[1] - w.train[0] < n for w in P.validation_folds(span, n, n_val, spec.folds)):
                return False
    return True


# Relative margin of the auto rule: the ensemble unless its validation NMAE exceeds the single best's by
# more than this (issue 24; chosen leave-one-flight-out over the shared real flights and nine simulated
# windy ones, benchmarks/bench_identification.py: 0.1 with no shortcut by record length on 12 of 13 folds).
AUTO_MARGIN = 0.1

#: the online input-disturbance estimate (past seconds, gain) the ensemble and auto picks record by default
#: (issue 24: chosen leave one flight out, benchmarks/bench_identification.py --online-offset)
ONLINE_OFFSET = (DEFAULT_PAST_SECONDS, DEFAULT_GAIN)


def auto_pick(result: SearchResult, flights, best: int | None, validate_on=None,
              margin: float = AUTO_MARGIN, online=ONLINE_OFFSET) -> tuple[str, Ensemble | None, dict | None]:
    """The "auto" pick (issue 24): both candidates, the ensemble and the single best row, are refined
    and scored on validation, and the ensemble is taken unless its validation NMAE exceeds the single
    best's by more than `margin` (relative), on every record length (the old shortcut to the single best
    where the folds fit every training length tested up to 4.4x worse on simulated windy flights).
    Returns (how, pick, comparison); the comparison holds both validation NMAEs and spreads and
    `told_apart`: their difference exceeds the larger spread over rollouts and folds. `online`: as ensemble's."""
    single = None if best is None else ensemble(result, flights, validate_on, members=[best], online=online)
    mixed = ensemble(result, flights, validate_on, online=online)
    if mixed is None or single is None:
        return ("best", single, None) if mixed is None else ("ensemble", mixed, None)
    comparison = {"ensemble_validation_nmae": mixed.validation_nmae, "ensemble_validation_spread": mixed.validation_spread,
                  "best_validation_nmae": single.validation_nmae, "best_validation_spread": single.validation_spread,
                  "margin": margin, "told_apart": bool(abs(mixed.validation_nmae - single.validation_nmae)
                                                       > max(mixed.validation_spread, single.validation_spread))}
    if mixed.validation_nmae <= single.validation_nmae * (1.0 + margin):
        return "ensemble", mixed, comparison
    return "best", single, comparison


#: the refinements an ensemble (or single) pick may get: offset and rows (the default), offset only, none
REFINEMENTS = ("rows", "offset", "none")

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
    model: LinearModel  # the averaged (and refined) pick
    validation_nmae: float
    validation_spread: float
    test_nmae: float
    test_spread: float
    nmae: np.ndarray  # test NMAE per output


def _member_rows(spec: SearchSpec, windows: dict, members: list[tuple[int, int, int]], factors: np.ndarray,
                 u_bar) -> list[np.ndarray]:
    """Output rows G = [B, A, A_d] of each member (q, p, training-length index) fitted on its window
    `windows[index]` with the input offset `u_bar` instead of the window's own, in table units: one
    shared factorisation per window serves all its members (methods.DelayMethod.factors)."""
    method = method_of(spec.method)
    ny, nu = len(spec.outputs), len(spec.inputs)
    shared = {}
    for j in sorted({j for _, _, j in members}):
        qs = sorted({q for q, _, jj in members if jj == j})
        window = windows[j]
        u = np.ascontiguousarray(window.u_train + (window.u_bar - u_bar))
        shared[j] = method.factors(window.y_train, u, qs, qs[-1])
    rows = []
    for q, p, j in members:
        G = method.output_rows(shared[j], q, p, ny, nu, spec.stabilise)
        t = np.tile(factors, q)
        rows.append(np.hstack([G[:, :nu] / factors[:, None], G[:, nu:] * t[None, :] / factors[:, None]]))
    return rows


def _score_rows(spec: SearchSpec, G: np.ndarray, u_bar: np.ndarray, window: ScoringWindow, factors: np.ndarray):
    """(mean NMAE per output, second moment) of the table-unit model (G, u_bar) on `window`'s rollouts."""
    ny, nu = len(spec.outputs), len(spec.inputs)
    q = (G.shape[1] - nu) // ny
    t = np.tile(factors, q)
    Gs = np.ascontiguousarray(np.hstack([G[:, :nu] * factors[:, None], G[:, nu:] * factors[:, None] / t[None, :]]))
    u = np.ascontiguousarray(window.u_test + (window.u_bar - u_bar))
    return kernels.rollout_score(Gs, q, window.y_test, u, np.asarray(window.starts[q], dtype=np.int64),
                                 int(window.samples), window.weights)


def ensemble(result: SearchResult, flights, validate_on=None, scope: str | None = None, bands: int = ENSEMBLE_BANDS,
             radius_limit: float = MARGINAL, members: list[int] | None = None, refine: str = "rows",
             online=ONLINE_OFFSET) -> Ensemble | None:
    """The ensemble pick: ensemble_members averaged into one delay model (ensemble.average_models),
    greedily in validation order, a member kept only if the average stays below `radius_limit`
    (decided on the fits of the first flight's training span). Every member is fitted with one input
    offset, the mean input over the longest training length (so the average is exact). Scored on the
    validation data (each member refitted on each fold's fit window, with the offset of the fold's
    longest fit) and once on every flight's test window. Before each score the average's input offset,
    then its output rows and offset, are refined on the data it was fitted on (refinement.offset_correction,
    refinement.rows_refinement with `radius_limit`: the fold's fit window, or the longest member's
    training window). `members` (rows) replaces ensemble_members: [row] is that single combination,
    refined. `refine` (REFINEMENTS): "rows" both refinements, "offset" the input offset only, "none"
    neither (the longest training length's mean input as offset). `online` (past seconds, gain) or
    None: the model records that online input-disturbance estimate (disturbance.with_online_offset),
    applied to its test score (each rollout's from the samples before it; the 30 s validation folds
    hold too little past for it and are scored without). None if no member qualifies. Nothing here
    reads the test window before the members are fixed."""
    if refine not in REFINEMENTS:
        raise ValueError(f"unknown refinement {refine!r}")
    spec, cols = result.spec, result.columns
    candidates = ensemble_members(result, scope, bands, radius_limit) if members is None else list(members)
    if not candidates:
        return None
    factors = output_factors(list(spec.outputs), spec.scaling)
    combo = lambda i: (int(cols["delays"][i]), int(cols["rank"][i]), int(cols["train_samples"][i]))  # noqa: E731
    with single_threaded_blas():
        def fitted(flight):
            u_bar = scoring_window(flight, spec, max(result.lengths)).u_bar
            fits = native.parallel_map([partial(identify, flight, spec.method, *combo(i)[:2], outputs=list(spec.outputs),
                                                inputs=list(spec.inputs), protocol=spec.protocol,
                                                test_seconds=spec.test_seconds, train_samples=combo(i)[2],
                                                stabilise=spec.stabilise, scaling=spec.scaling, u_bar=u_bar)
                                        for i in candidates])
            return dict(zip(candidates, fits))

        first = fitted(flights[0])
        kept = []
        for i in candidates:
            trial = average_models([first[k] for k in kept + [i]])
            if not kept or np.max(trial.eigenvalue_magnitudes) < radius_limit:
                kept.append(i)
        val, val2, test, test2, per_output = [], [], [], [], []
        for k, flight in enumerate(flights):
            models = first if k == 0 else fitted(flight)

            def on_flight(models, flight):
                """The pick on this flight: averaged, refined on its training window, scored on its test window."""
                model = average_models([models[i] for i in kept])
                if refine != "none":
                    model = refine_offset(model, flight, spec.horizon_seconds)
                if refine == "rows":
                    model = refine_rows(model, flight, radius_limit, spec.horizon_seconds)
                if online is not None:
                    model = with_online_offset(model, flight, *online)
                pred = score_model(model, flight, n_rollouts=spec.rollouts, horizon_seconds=spec.horizon_seconds)
                runs = nmae_per_run(pred.predicted, pred.measured, pred.scale).mean(axis=1)
                return model, runs.mean(), np.mean(runs * runs), pred.nmae

            windows = {}
            for fold, js, window in validation_windows(flight, spec, result.lengths, validate_on):
                for j in js:
                    windows[fold, j] = window
            every = P.samples_for(OFFSET_EVERY_SECONDS, flight.ts)

            def on_fold(fold, windows, every):
                """The members refitted on this fold's fit window, averaged, refined there, scored on validation."""
                u_bar = windows[fold, len(result.lengths) - 1].u_bar
                G = average_rows(_member_rows(spec, {j: windows[fold, j] for j in range(len(result.lengths))},
                                              [(*combo(i)[:2], result.lengths.index(combo(i)[2])) for i in kept],
                                              factors, u_bar))
                fit = windows[fold, len(result.lengths) - 1]
                if refine != "none":
                    u_bar = u_bar + offset_correction(G, fit.y_train / factors, fit.u_train + (fit.u_bar - u_bar),
                                                      fit.samples, every)
                if refine == "rows":
                    G, d = rows_refinement(G, fit.y_train / factors, fit.u_train + (fit.u_bar - u_bar), fit.samples,
                                           every, radius_limit)
                    u_bar = u_bar + d
                err, second = _score_rows(spec, G, u_bar, windows[fold, 0], factors)
                return err.mean(), second

            (model, mean, moment, nmae), *scored = native.parallel_map(
                [partial(on_flight, models, flight)]
                + [partial(on_fold, fold, windows, every) for fold in sorted({f for f, _ in windows})])
            if k == 0:
                chosen = model
            test.append(mean)
            test2.append(moment)
            per_output.append(nmae)
            for mean, moment in scored:
                val.append(mean)
                val2.append(moment)
    v, t = float(np.mean(val)), float(np.mean(test))
    return Ensemble(kept, chosen, v, float(_spread(v, np.mean(val2))), t, float(_spread(t, np.mean(test2))),
                    np.mean(per_output, axis=0))

