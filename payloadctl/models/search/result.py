"""Search results: the scores as columns (SearchResult, assembled from the units' scores, pooled
over flights) and, around them, the select-then-refit object `Search` (to_pandas, select,
fit_selected) that the search command and the Python API share.


    found = search(flight, "dmdc", delays=range(2, 21), ranks=(2, None))
    found.to_pandas()                      # one row per flight and combination
    pick = found.select("best")            # chosen on validation data unless the spec says test
    model = found.fit_selected()           # the pick as a fitted DMDc/HAVOK estimator

The selection rules are models.search's (select, auto_pick, ensemble); this module runs them in the order
the `search` command reports them and fits the pick exactly as fit-dmdc/fit-havok do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import DataError, SettingError
from ...numerics import single_threaded_blas
from ...table import Flight
from ...linear import LinearModel
from ..fitting import identify
from .grid import RankRange, SearchSpec, Unit, model_dimension
from .scoring import Scores
from .select import ONLINE_OFFSET, _spread, auto_pick, ensemble, lazy_radius, select as choose

SELECTIONS = ("auto", "ensemble", "best", "elbow")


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

    @classmethod
    def from_table(cls, rows, meta: dict) -> "SearchResult":
        """The result a search table holds (store.search.read_search's rows and metadata): the spec
        from the metadata, the columns in the table's types (`stable` from the radius); radii left
        uncomputed (--stability selected) stay NaN and make the spec's `eigenvalues` False."""
        grid, sc = meta["grid"], meta["scoring"]
        radius = rows["max_eigenvalue_magnitude"].to_numpy(dtype=float)
        spec = SearchSpec(meta["method"], tuple(grid["delays"]),
                          RankRange(grid["rank_min"], None if grid["rank_max"] == "q" else grid["rank_max"]),
                          tuple(grid["train_seconds_requested"]), tuple(sc["outputs"]), tuple(sc["inputs"]),
                          sc["protocol"], sc["test_seconds"], sc["rollouts"], sc["horizon_seconds"], sc["stabilise"],
                          sc["output_scaling"], eigenvalues=not np.isnan(radius).any(), select_on=sc["select_on"],
                          folds=sc["folds"], validation_seconds=sc["validation_seconds"],
                          validation_rollouts=sc["validation_rollouts"])
        columns = {name: radius < 1.0 if name == "stable" else rows[name].to_numpy() for name in rows.columns}
        return cls(spec, list(meta["flights"]), float(meta["ts"]), list(grid["train_samples"]), columns,
                   list(meta["notes"]), list(meta["windows"]))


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


@dataclass
class Selection:
    """A pick of `Search.select`.

    Parameters
    ----------
    how : str
        The rule applied: "ensemble", "best" or "elbow" ("auto" takes "best" or "ensemble").
    rows : list of int
        Its row(s) in the table (the ensemble's members); empty when nothing qualifies.
    summary : dict or None
        What the search command reports as `selected`.
    per_flight : dict
        The best and elbow picks per flight (and pooled).
    model : LinearModel, optional
        The auto or ensemble pick's model (averaged, its input offset and output rows refined).
    auto : bool
        True when the "auto" rule chose `how`.
    """

    how: str
    rows: list[int]
    summary: dict | None
    per_flight: dict
    model: LinearModel | None = None
    auto: bool = False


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
    """

    result: SearchResult
    flights: list = field(default_factory=list)
    validate_on: Flight | None = None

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

    def select(self, how: str | None = None, tolerance: float = 0.05, allow_unstable: bool = False,
               online_offset: bool = True) -> Selection:
        """Select one model (thesis sec. 4.6.3, issue 13); the Search is left as it was.

        Parameters
        ----------
        how : str, optional
            "auto" (default when selecting on validation data: the ensemble unless its validation
            NMAE is more than select.AUTO_MARGIN above the single best's
            (select.auto_pick; the summary's `auto_comparison` says whether validation told them apart);
            either with its input offset and output rows refined on its training data), "ensemble",
            "best" (default on the test window) or "elbow".
        tolerance : float
            Relative NMAE tolerance of the elbow pick.
        allow_unstable : bool
            Let models with an eigenvalue magnitude >= 1 be picked (best, elbow).
        online_offset : bool
            The auto and ensemble picks record the online input-disturbance estimate
            (select.ONLINE_OFFSET, models.disturbance) that their test score and `predict` apply.

        Returns
        -------
        Selection
            The pick; its `summary` is None when nothing qualifies.
        """
        with single_threaded_blas():  # small matrices throughout: threaded BLAS only spins on the other core
            return self._select(how, tolerance, allow_unstable, online_offset)

    def _select(self, how, tolerance, allow_unstable, online_offset) -> Selection:
        result, spec = self.result, self.result.spec
        how = how or ("best" if spec.select_on == "test" else "auto")
        if how not in SELECTIONS:
            raise SettingError(f"the selection must be one of {', '.join(SELECTIONS)}, got {how!r}")
        if how in ("auto", "ensemble") and (spec.select_on == "test" or not spec.eigenvalues):
            raise SettingError(f"the {how} pick needs validation data and every spectral radius")
        auto = how == "auto"
        evaluate = self._evaluate
        scopes = result.flights + (["pooled"] if len(result.flights) > 1 else [])
        rows = {name: {h: choose(result, h, tolerance, allow_unstable, name, evaluate) for h in ("best", "elbow")}
                for name in scopes}
        picks = rows[result.scope]
        per_flight = {name: {h: row_summary(result, i, evaluate) for h, i in r.items()} for name, r in rows.items()}
        if auto or how == "ensemble":
            comparison = None
            online = ONLINE_OFFSET if online_offset else None
            if auto:
                how, pick, comparison = auto_pick(result, self.flights, picks["best"], self.validate_on, online=online)
            else:
                pick = ensemble(result, self.flights, self.validate_on, online=online)
            summary = None if pick is None else ensemble_summary(result, pick)
            if summary is not None and comparison is not None:
                summary["auto_comparison"] = comparison
            return (Selection(how, [], None, per_flight, auto=auto) if pick is None else
                    Selection(how, list(pick.rows), summary, per_flight, pick.model, auto))
        row = picks[how]
        return Selection(how, [] if row is None else [row], row_summary(result, row, evaluate), per_flight)

    def fit_selected(self, selection: Selection | None = None, flight: Flight | None = None):
        """The selected model, fitted as fit-dmdc/fit-havok fit it (the auto and ensemble picks: their
        model, averaged and with its input offset and output rows refined).

        Parameters
        ----------
        selection : Selection, optional
            A pick of `select` (default `select()`'s).
        flight : Flight, optional
            The flight to fit on (default the first searched).

        Returns
        -------
        DMDc or HAVOK
            The fitted estimator; its `model_` is the identified LinearModel to write or export.
        """
        from ..estimators import estimator

        selection = selection or self.select()
        if not selection.rows:
            raise DataError("no stable model in the grid to fit (allow_unstable selects anyway)")
        if selection.model is not None and flight is None:
            return estimator(selection.model)
        return estimator(fit_row(self.result, selection.rows[0], flight or self.flights[0]))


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
    validation and test NMAE with their spreads, the online input-disturbance estimate its test score
    applied (None: none)."""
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
            "max_eigenvalue_magnitude": radius, "online_offset": m.options.get("online_offset")}


def _number(x) -> float | None:
    """A float for JSON; None where it is not a number (no validation on the test window)."""
    return float(x) if np.isfinite(x) else None


def fit_row(result: SearchResult, i: int, flight: Flight) -> LinearModel:
    """The combination of row `i`, fitted exactly as fit-dmdc/fit-havok fit it (same function, same options)."""
    spec, c = result.spec, result.columns
    with single_threaded_blas():
        return identify(flight, spec.method, int(c["delays"][i]), int(c["rank"][i]), outputs=list(spec.outputs),
                        inputs=list(spec.inputs), protocol=spec.protocol, test_seconds=spec.test_seconds,
                        train_samples=int(c["train_samples"][i]), stabilise=spec.stabilise, scaling=spec.scaling)

