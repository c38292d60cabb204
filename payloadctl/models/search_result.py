"""A finished search as an object: its table, the selection, and the refit of the pick.

    found = search(flight, "dmdc", delays=range(2, 21), ranks=(2, None))
    found.to_pandas()                      # one row per flight and combination
    pick = found.select("best")            # chosen on validation data unless the spec says test
    model = found.fit_selected()           # the pick as a fitted DMDc/HAVOK estimator

The selection rules are models.search's (select, ensemble); this module runs them in the order
the `search` command reports them and fits the pick exactly as fit-dmdc/fit-havok do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, SettingError
from ..numerics import single_threaded_blas
from ..table import Flight
from . import protocol as P
from .identified import AXES, IdentifiedModel, identify
from .search import (METHODS, SELECT_ON, RankRange, SearchResult, SearchSpec, ensemble, lazy_radius,
                     model_dimension, search as run_search, select as choose)

SELECTIONS = ("ensemble", "best", "elbow")


@dataclass
class Selection:
    """A pick of `Search.select`.

    Parameters
    ----------
    how : str
        "ensemble", "best" or "elbow".
    rows : list of int
        Its row(s) in the table (the ensemble's members); empty when nothing qualifies.
    summary : dict or None
        What the search command reports as `selected`.
    per_flight : dict
        The best and elbow picks per flight (and pooled).
    model : IdentifiedModel, optional
        The ensemble's averaged model.
    """

    how: str
    rows: list[int]
    summary: dict | None
    per_flight: dict
    model: IdentifiedModel | None = None


@dataclass
class Search:
    """Every combination's scores with the flights they were scored on, and the select-then-refit
    workflow (`search` returns one).

    Parameters
    ----------
    result : models.search.SearchResult
        The scores, as columns.
    flights : list of Flight
        The flights scored (the first is refitted on).
    validate_on : Flight, optional
        The cross-flight validation flight, if any.
    selection : Selection, optional
        The last pick.
    """

    result: SearchResult
    flights: list = field(default_factory=list)
    validate_on: Flight | None = None
    selection: Selection | None = None

    def __post_init__(self):
        self._evaluate = None if self.result.spec.eigenvalues else lazy_radius(self.result, self.flights)

    def to_pandas(self):
        """The search table as a DataFrame.

        Returns
        -------
        pandas.DataFrame
            One row per flight and combination, the columns of the search table file.
        """
        import pandas as pd

        cols = self.result.columns
        names = ["flight", "method", "delays", "rank", "train_samples", "train_seconds"]
        names += [f"nmae_{o}" for o in self.result.spec.outputs]
        names += ["nmae_mean", "nmae_spread", "validation_nmae", "validation_spread", "model_dimension", "stable",
                  "max_eigenvalue_magnitude"]
        return pd.DataFrame({n: cols[n] for n in names})

    def select(self, how: str | None = None, tolerance: float = 0.05, allow_unstable: bool = False) -> Selection:
        """Select one model (thesis sec. 4.6.3, issue 13) and remember it for `fit_selected`.

        Parameters
        ----------
        how : str, optional
            "ensemble" (default when selecting on validation data), "best" (default on the test
            window) or "elbow".
        tolerance : float
            Relative NMAE tolerance of the elbow pick.
        allow_unstable : bool
            Let models with an eigenvalue magnitude >= 1 be picked (best, elbow).

        Returns
        -------
        Selection
            The pick; its `summary` is None when nothing qualifies.
        """
        result, spec = self.result, self.result.spec
        how = how or ("best" if spec.select_on == "test" else "ensemble")
        if how not in SELECTIONS:
            raise SettingError(f"the selection must be one of {', '.join(SELECTIONS)}, got {how!r}")
        if how == "ensemble" and (spec.select_on == "test" or not spec.eigenvalues):
            raise SettingError("the ensemble pick needs validation data and every spectral radius")
        evaluate = self._evaluate
        picks = {h: choose(result, h, tolerance, allow_unstable, evaluate=evaluate) for h in ("best", "elbow")}
        per_flight = {name: {h: row_summary(result, choose(result, h, tolerance, allow_unstable, name, evaluate),
                                            evaluate) for h in ("best", "elbow")} for name in result.flights}
        if len(result.flights) > 1:
            per_flight["pooled"] = {h: row_summary(result, picks[h], evaluate) for h in ("best", "elbow")}
        if how == "ensemble":
            pick = ensemble(result, self.flights, self.validate_on)
            self.selection = (Selection(how, [], None, per_flight) if pick is None else
                              Selection(how, list(pick.rows), ensemble_summary(result, pick), per_flight, pick.model))
        else:
            row = picks[how]
            self.selection = Selection(how, [] if row is None else [row], row_summary(result, row, evaluate), per_flight)
        return self.selection

    def fit_selected(self, selection: Selection | None = None, flight: Flight | None = None):
        """The selected model, fitted as fit-dmdc/fit-havok fit it (the ensemble: its averaged model).

        Parameters
        ----------
        selection : Selection, optional
            A pick of `select` (default the last one).
        flight : Flight, optional
            The flight to fit on (default the first searched).

        Returns
        -------
        DMDc or HAVOK
            The fitted estimator; its `model_` is the IdentifiedModel to write or export.
        """
        from .estimators import estimator

        selection = selection or self.selection or self.select()
        if not selection.rows:
            raise DataError("no stable model in the grid to fit (allow_unstable selects anyway)")
        if selection.model is not None and flight is None:
            return estimator(selection.model)
        return estimator(fit_row(self.result, selection.rows[0], flight or self.flights[0]))


def search(flights, method: str = "dmdc", delays=range(2, 61), ranks=(2, 60), train_seconds=(30, 60, 90, 120), *,
           axes: str = "n", outputs=None, inputs=None, protocol: str = "honest", test_seconds: float = P.TEST_SECONDS,
           rollouts: int = P.ROLLOUTS, horizon_seconds: float = P.HORIZON_SECONDS, stabilise: bool = True,
           select_on: str | None = None, validate_on: Flight | None = None, folds: int = 2,
           validation_seconds: float = 30.0, validation_rollouts: int = 5, every_radius: bool = True,
           jobs: int = 1, scheduler: str | None = None, names=None, on_start=None, on_done=None) -> Search:
    """Score every (delays, rank, training length) on one or several flights (thesis sec. 4.6.2).

    Parameters
    ----------
    flights : Flight or list of Flight
        Smoothed flight tables of one sample time.
    method : str
        "dmdc" or "havok".
    delays : iterable of int
        Delay counts q [samples].
    ranks : tuple (low, high)
        SVD ranks p; high None means up to q (the thesis's p <= q).
    train_seconds : iterable of float
        Training lengths [s], clipped to what the flights hold after the test window.
    axes, outputs, inputs : optional
        The plant: preset "n" or "ne", or explicit column names.
    protocol, test_seconds, rollouts, horizon_seconds : optional
        The scoring protocol (honest: training after the test window).
    stabilise : bool
        HAVOK: the thesis code's eigenvalue correction of Lambda.
    select_on : str, optional
        "validation" (default with the honest protocol) or "test".
    validate_on : Flight, optional
        Another flight to validate on instead of folds inside the training span.
    folds, validation_seconds, validation_rollouts : optional
        The validation folds.
    every_radius : bool
        Compute every combination's spectral radius (else only those a selection examines).
    jobs, scheduler : optional
        Worker processes, or a Dask scheduler address.
    names : list of str, optional
        Labels of the flights in the table (default flight0, flight1, ...).
    on_start, on_done : callable, optional
        Progress callbacks (total combinations; combinations done).

    Returns
    -------
    Search
        The scores, ready to select and refit.
    """
    flights = [flights] if isinstance(flights, Flight) else list(flights)
    if method not in METHODS:
        raise SettingError(f"the method must be one of {', '.join(METHODS)}, got {method!r}")
    P.check_protocol(protocol)
    select_on = select_on or ("test" if protocol == "thesis" else "validation")
    if select_on not in SELECT_ON or (select_on == "validation" and protocol != "honest"):
        raise SettingError(f"selection on {select_on!r} needs the honest protocol and is validation or test")
    if axes not in AXES:
        raise SettingError(f"axes must be one of {', '.join(AXES)}, got {axes!r}")
    low, high = ranks
    spec = SearchSpec(method, tuple(int(q) for q in delays), RankRange(int(low), None if high in (None, "q") else int(high)),
                      tuple(float(t) for t in train_seconds), tuple(outputs or AXES[axes][0]),
                      tuple(inputs or AXES[axes][1]), protocol, test_seconds, rollouts, horizon_seconds, stabilise,
                      eigenvalues=every_radius, select_on=select_on, folds=folds,
                      validation_seconds=validation_seconds, validation_rollouts=validation_rollouts)
    names = list(names or [f"flight{i}" for i in range(len(flights))])
    result = run_search(flights, names, spec, jobs, scheduler, on_start, on_done, validate_on)
    return Search(result, flights, validate_on)


def row_summary(result: SearchResult, i, evaluate=None) -> dict | None:
    """A pick as a JSON object; its spectral radius evaluated first where it was not computed."""
    if i is None:
        return None
    c = result.columns
    if evaluate is not None and np.isnan(c["max_eigenvalue_magnitude"][i]):
        evaluate(int(i))
    return {"delays": int(c["delays"][i]), "rank": int(c["rank"][i]), "train_seconds": float(c["train_seconds"][i]),
            "train_samples": int(c["train_samples"][i]), "nmae_mean": float(c["nmae_mean"][i]),
            "test_nmae": float(c["nmae_mean"][i]), "test_spread": float(c["nmae_spread"][i]),
            "validation_nmae": _number(c["validation_nmae"][i]), "validation_spread": _number(c["validation_spread"][i]),
            "nmae": {o: float(c[f"nmae_{o}"][i]) for o in result.spec.outputs},
            "model_dimension": int(c["model_dimension"][i]), "stable": bool(c["max_eigenvalue_magnitude"][i] < 1.0),
            "max_eigenvalue_magnitude": float(c["max_eigenvalue_magnitude"][i])}


def ensemble_summary(result: SearchResult, pick) -> dict:
    """The ensemble pick as a JSON object: its members, the averaged model's size and stability, its
    validation and test NMAE with their spreads."""
    c, m = result.columns, pick.model
    ny, nu = m.n_outputs, len(m.inputs)
    radius = float(m.eigenvalue_magnitudes[0])
    return {"ensemble": [{"delays": int(c["delays"][i]), "rank": int(c["rank"][i]), "train_seconds": float(c["train_seconds"][i]),
                          "validation_nmae": float(c["validation_nmae"][i])} for i in pick.rows],
            "delays": int(m.delays), "rank": int(m.rank), "train_samples": int(m.windows["train"]["samples"]),
            "train_seconds": round(m.windows["train"]["samples"] * m.ts, 9), "nmae_mean": pick.test_nmae,
            "nmae": {o: float(v) for o, v in zip(result.spec.outputs, pick.nmae)},
            "test_nmae": pick.test_nmae, "test_spread": pick.test_spread,
            "validation_nmae": pick.validation_nmae, "validation_spread": pick.validation_spread,
            "model_dimension": int(model_dimension(m.delays, ny, nu)), "stable": radius < 1.0,
            "max_eigenvalue_magnitude": radius}


def _number(x) -> float | None:
    """A float for JSON; None where it is not a number (no validation on the test window)."""
    return float(x) if np.isfinite(x) else None


def fit_row(result: SearchResult, i: int, flight: Flight) -> IdentifiedModel:
    """The combination of row `i`, fitted exactly as fit-dmdc/fit-havok fit it (same function, same options)."""
    spec, c = result.spec, result.columns
    with single_threaded_blas():
        return identify(flight, spec.method, int(c["delays"][i]), int(c["rank"][i]), list(spec.outputs),
                        list(spec.inputs), spec.protocol, spec.test_seconds, None, int(c["train_samples"][i]),
                        spec.stabilise, spec.scaling)
